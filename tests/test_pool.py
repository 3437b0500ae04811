"""pool_map: results in job order, and every error reaches the caller instead of hanging it."""
from __future__ import annotations

import math
import time

import pytest

from aeroact_ros.training.dagger import DaggerConfig, collect_round
from aeroact_ros.training.dataset import DataConfig
from aeroact_ros.training.pool import pool_map


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_back_in_job_order(workers):
    assert pool_map(math.sqrt, [16, 9, 4, 1, 0], workers) == [4.0, 3.0, 2.0, 1.0, 0.0]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_jobs_error_is_raised_in_the_caller(workers):
    with pytest.raises(ValueError, match="math domain error"):
        pool_map(math.sqrt, [4, 9, -1, 16, 25, 36], workers)


def test_a_workers_initializer_error_is_raised_in_the_caller():
    # A multiprocessing.Pool respawns a worker whose initializer raised, forever.
    with pytest.raises(ValueError, match="math domain error"):
        pool_map(abs, [1, 2, 3], 2, initializer=math.sqrt, initargs=(-1,))


def test_a_dagger_round_flown_by_a_model_that_does_not_load_says_why(tmp_path):
    cfg = DaggerConfig(rounds=1, episodes=2, workers=2)
    with pytest.raises(FileNotFoundError, match="not a model checkpoint"):
        collect_round(tmp_path, 1, cfg, DataConfig(), 64, tmp_path / "dagger-1")


def _warm():
    """A no-op initializer: handing the workers a function of this module makes each import it
    at start, before it takes a job (else a worker importing it while holding the failing first
    job lets the other run every job meanwhile)."""


def _mark(path):
    """A job that leaves a file, so the test can count the jobs that ran; "" fails."""
    if not path:
        raise ValueError("this job fails")
    time.sleep(0.05)  # paces the jobs: the first job's error is known before the second worker's next
    with open(path, "w"):
        pass


def test_jobs_after_an_error_are_skipped(tmp_path):
    # The first job fails; of the 40 behind it only the one the other worker took at the same time
    # should run (the bound leaves one more), where before all 40 ran before the error was raised.
    jobs = [""] + [str(tmp_path / f"{i}") for i in range(40)]
    with pytest.raises(ValueError, match="this job fails"):
        pool_map(_mark, jobs, 2, initializer=_warm)
    assert len(list(tmp_path.iterdir())) <= 2
