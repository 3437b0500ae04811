"""scripts/goal_kinds.py on evaluation records: success by the last part's kind, and where the
stops that missed an "above" goal were against the landmark."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# val_unseen-0-00003 ends "fly over the purple stadium and stop there": the stadium spans x 73..119,
# y -119..-73 (46 m square), its centre (96, -96) is the goal, so over its edge is 23 m off it.
EPISODE = "val_unseen-0-00003"


def _record(at: tuple[float, float, float], success: bool) -> dict:
    return {"episode_id": EPISODE, "difficulty": "easy", "success": float(success),
            "oracle_success": float(success), "ended": "stop", "ne": 0.0, "path": [[0.0, 0.0, 1.5], list(at)]}


def test_missed_above_stops_are_placed_against_the_landmark(tmp_path):
    episodes = tmp_path / "eval" / "episodes"
    episodes.mkdir(parents=True)
    for i, (at, success) in enumerate([((96.0, -96.0, 21.5), True),    # on the goal
                                       ((75.0, -96.0, 21.5), False),   # over the stadium, 21 m off its centre
                                       ((96.0, -60.0, 21.5), False)]):  # 13 m short of its edge
        (episodes / f"{i}.json").write_text(json.dumps(_record(at, success)))
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "goal_kinds.py"), str(tmp_path / "eval")],
                         capture_output=True, text=True, check=True, timeout=120, cwd=REPO).stdout.splitlines()
    assert out[0].endswith("3 episodes, success within 20 m of the goal; ended by stop 3")
    assert out[1:] == ["above: 3 episodes, SR 33.3 / OSR 33.3 (easy 1/3)",
                       "  stopped and missed, over it, off the goal: 1, median 21 m",
                       "  stopped and missed, short of it: 1, median 13 m"]


def test_an_empty_directory_says_what_to_run(tmp_path):
    (tmp_path / "episodes").mkdir()
    done = subprocess.run([sys.executable, str(REPO / "scripts" / "goal_kinds.py"), str(tmp_path)],
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert done.returncode != 0 and "run aeroact-eval --out" in done.stderr
