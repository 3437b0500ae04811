"""Recovery flights: the expert's route with injected overshoots, and the expert's way back."""
from __future__ import annotations

import json

import numpy as np
import pytest

from aeroact_ros.actions import ACTION_SPACES, merge_actions
from aeroact_ros.training.dataset import DataConfig, build_samples, flown_merge, nav_prompt, navigation_samples
from sim_bridge.episodes import RADIUS, generate_episodes, scene_for
from sim_bridge.expert import reached
from sim_bridge.export import load_dataset, main
from sim_bridge.recovery import OVERSHOT, RUNS, demonstration_of, recovery_flight
from sim_bridge.uav import UAV, UAVState

EPISODES = generate_episodes("train", 6, 3)


def _flights():
    return [(ep, f) for ep in EPISODES for f in [recovery_flight(ep, 0)] if f is not None]


def test_a_recovery_flight_injects_mistakes_and_the_expert_flies_back_to_the_goal():
    flights = _flights()
    assert len(flights) >= 4
    injected = 0
    for ep, (flown, noise) in flights:
        space = ACTION_SPACES[ep.space]
        assert flown.episode_id == f"{ep.episode_id}-r0" and flown.instruction == ep.instruction
        assert demonstration_of(flown.episode_id) == demonstration_of(ep.episode_id) == ep.episode_id
        assert len(noise) == len(flown.actions) == len(flown.reference_path) == len(flown.reference_yaw)
        assert flown.actions[-1] == "stop" and not noise[-1]
        injected += sum(noise)
        assert all(flown.actions[i] in OVERSHOT for i in range(len(noise)) if noise[i])
        # Flown again from the start, the primitives never collide and end at the goal.
        uav = UAV(scene_for(ep.scene_seed), UAVState(np.array(ep.start_position), ep.start_yaw), RADIUS)
        for i, name in enumerate(flown.actions[:-1]):
            assert np.allclose(uav.state.position, flown.reference_path[i])
            assert not uav.apply(space.primitive(name))
        assert reached(uav.state.position, np.array(ep.goal), space)
        # The segments tile the flight, each starting where the expert heads for its waypoint.
        subs = flown.sub_instructions
        assert subs[0].start == 0 and subs[-1].end == len(flown.actions)
        assert all(a.end == b.start for a, b in zip(subs, subs[1:]))
        assert [s.text for s in subs] == [s.text for s in ep.sub_instructions]
    assert injected > 0


def test_recovery_flights_are_deterministic_and_differ_by_k():
    ep = EPISODES[0]
    a, b = recovery_flight(ep, 0), recovery_flight(ep, 0)
    assert a is not None and a[0].actions == b[0].actions and a[1] == b[1]
    assert recovery_flight(ep, 0, overshoot=0.0, random=0.0)[0].actions == ep.actions  # no noise: the reference
    others = [recovery_flight(ep, k) for k in range(1, 4)]
    assert any(o is not None and o[1] != a[1] for o in others)
    # Climbs overshot too, and random injections: the first attempt's noise (docs/learner.md).
    noisy = [f for f in (recovery_flight(e, 0, random=0.05, overshot=RUNS) for e in EPISODES) if f is not None]
    assert any({n for n, i in zip(f[0].actions, f[1]) if i} & {"ascend", "descend"} for f in noisy)


def test_merging_never_spans_an_injected_run():
    merged = merge_actions(["turn_right"] * 5 + ["forward"], breaks={2, 4})
    assert [(m.count, m.start) for m in merged] == [(2, 0), (2, 2), (1, 4), (1, 5)]


def test_injected_steps_are_history_never_labels(tmp_path):
    assert main(["--split", "train", "--episodes", "3", "--seed", "3", "--out", str(tmp_path), "--workers", "1",
                 "--image-size", "16", "--recovery", "1"]) == 0
    data = json.loads((tmp_path / "train.json").read_text())["episodes"]
    records = load_dataset(tmp_path, "train")
    assert [r.episode_id for r in records] == [e["episode_id"] for e in data]
    assert all(r.episode_id.endswith("-r0") and len(r.noise) == len(r.actions) == len(r.frames) for r in records)
    assert all(not q for r in records for q in r.qa)  # no spatial QA of a recovery flight
    cfg = DataConfig(mirror=False, action_history=6)
    for record in records:
        merged = flown_merge(record, cfg)
        assert all(len({record.noise[i] for i in range(m.start, m.start + m.count)}) == 1 for m in merged)
        samples = navigation_samples(record, cfg)
        labels = [m for m in merged if not record.noise[m.start]]
        assert [s.answer for s in samples] == [m.text for m in labels]
        for sample, step in zip(samples, labels):  # each prompt's history is every step flown before, mistakes too
            before = [m.text for m in merged if m.start < step.start]
            assert sample.prompt == nav_prompt(record.instruction, len(sample.frames), before, cfg)
    built = build_samples([], DataConfig(mirror=False, sp_fraction=1.0), flown=records)
    assert set(built.task_counts) == {"nav"}  # the auxiliary tasks come from the demonstrations only
    assert any(n for r in records for n in r.noise)


@pytest.mark.parametrize("bad", ["-1"])
def test_cli_rejects_a_negative_recovery(tmp_path, bad):
    with pytest.raises(SystemExit):
        main(["--episodes", "1", "--out", str(tmp_path), "--recovery", bad])
