"""The label-predictability probe: history features carry the signal the audit found."""
import numpy as np

from aeroact_ros.policy.decoding import action_candidates
from aeroact_ros.training.probe import INPUT_SETS, history_features, instruction_features, probe
from sim_bridge.episodes import generate_episodes


def test_history_features_encode_the_last_actions_and_odometry():
    labels = action_candidates()
    v = history_features(["The next action is ascend 6 units.", "The next action is move forward 15 units."], labels, 2)
    n = len(labels)
    assert v[labels.index("The next action is move forward 15 units.")] == 1.0  # newest first
    assert v[n + labels.index("The next action is ascend 6 units.")] == 1.0
    np.testing.assert_allclose(v[-3:], [6 / 50, 15 / 100, 2 / 50])
    assert instruction_features("Fly up") @ instruction_features("fly UP") == instruction_features("fly up").sum()


def test_probe_reports_every_input_set_and_history_beats_the_prior():
    result = probe(generate_episodes("train", 30, 0), generate_episodes("val_unseen", 12, 0))
    assert list(result) == list(INPUT_SETS)
    assert all(0.0 <= v <= 100.0 for r in result.values() for v in r.values())
    assert result["history"]["kind"] > result["prior"]["kind"] + 10.0
