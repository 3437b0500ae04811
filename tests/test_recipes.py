"""The recipe scripts' stage helpers (scripts/recipe.sh): what a stage runs, and when it resumes."""
from __future__ import annotations

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _train_stage(runs: Path) -> str:
    """The command `train taught CONFIG --set x=1` runs, with PY standing in for the trainer."""
    script = f'R_DEFAULT=unused; source "{REPO}/scripts/recipe.sh"; train taught config.yaml --set x=1'
    done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, check=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin", "PY": "echo", "RUNS": str(runs)})
    return done.stdout.splitlines()[-1]


def test_a_stage_resumes_only_an_interrupted_run(tmp_path):
    runs = tmp_path / "r"
    fresh = _train_stage(runs)
    assert fresh.startswith("-m aeroact_ros.training.train --config config.yaml --set x=1")
    assert f"train.work_dir={runs}/taught_work" in fresh and "--resume" not in fresh
    (runs / "taught_work" / "tokenizer").mkdir(parents=True)  # a run stopped before its first checkpoint
    assert "--resume" not in _train_stage(runs)
    (runs / "taught_work" / "checkpoint-200").mkdir()
    assert _train_stage(runs).endswith("--resume")
    (runs / "taught_work" / "checkpoint-200").rmdir()
    (runs / "taught_work" / "dagger-1").mkdir()  # a DAgger round's collection, finished
    (runs / "taught_work" / "dagger-1" / "dagger.json").write_text("{}")
    assert _train_stage(runs).endswith("--resume")


def test_a_stage_whose_checkpoint_exists_is_skipped(tmp_path):
    (tmp_path / "r" / "taught").mkdir(parents=True)
    (tmp_path / "r" / "taught" / "model.safetensors").write_bytes(b"")
    assert _train_stage(tmp_path / "r") == "== taught: done, skipped"
