"""scripts/paired.py: two evaluations of the same episodes compared by their discordant episodes."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "paired.py"


def _paired():
    spec = importlib.util.spec_from_file_location("paired", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(("b", "c", "p"), [(0, 0, 1.0), (5, 5, 1.0), (0, 6, 2 / 64), (9, 1, 2 * 11 / 1024),
                                           (3, 4, 1.0)])
def test_mcnemar_p_is_the_exact_two_sided_binomial_tail(b, c, p):
    assert _paired().mcnemar_p(b, c) == pytest.approx(p)


def _write(out: Path, outcomes: dict[str, tuple[str, bool, bool]]) -> None:
    (out / "episodes").mkdir(parents=True)
    for episode, (level, success, collision) in outcomes.items():
        (out / "episodes" / f"{episode}.json").write_text(json.dumps(
            {"episode_id": episode, "difficulty": level, "success": float(success), "collision": float(collision)}))


def test_the_shared_episodes_are_compared_pair_by_pair(tmp_path):
    base = {"e0": ("easy", True, False), "e1": ("easy", True, False), "e2": ("hard", False, False),
            "e3": ("hard", True, False)}
    other = {"e0": ("easy", True, False), "e1": ("easy", False, True), "e2": ("hard", False, True),
             "e9": ("easy", True, True)}
    _write(tmp_path / "base", base)
    _write(tmp_path / "other", other)
    out = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "base"), str(tmp_path / "other")],
                         capture_output=True, text=True, check=True, timeout=120, cwd=REPO).stdout
    # e3 and e9 are not in both, so three episodes count: e1 reached by the base only; e1, e2 collided in the other
    assert out.strip().endswith("3 episodes: SR 66.7 → 33.3 (-33.3); reached by the base only 1, by the other "
                                "only 0, McNemar p = 1.00; easy 2→1/2, hard 0→0/1; collisions 0 → 2, in the base "
                                "only 0, in the other only 2, McNemar p = 0.50")


def test_evaluations_without_shared_episodes_say_what_to_do(tmp_path):
    _write(tmp_path / "base", {"e0": ("easy", True, False)})
    _write(tmp_path / "other", {"e1": ("easy", True, False)})
    done = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "base"), str(tmp_path / "other")],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode != 0 and "same split, seed and count" in done.stderr


def test_a_small_p_value_does_not_print_as_zero():
    paired = _paired()
    assert paired.p_text(paired.mcnemar_p(5, 21)) == "0.002" and paired.p_text(0.4167) == "0.42"
