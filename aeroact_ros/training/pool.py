"""Process pools whose errors reach the caller instead of hanging it.

Two ways a `multiprocessing.Pool` hung our evaluations: it respawns a worker whose initializer
raised, forever; and leaving it at a job's error terminates the workers, one of which may be
killed while it writes its result to the queue, so it keeps the queue's lock and the pool's
shutdown waits on it forever (seen in CI). `pool_map` catches both errors in the workers, joins
the pool and only then raises the first one. After the first error the jobs not yet started are
skipped, not run: a sweep of 300 flights that fails at its fifth stops in seconds, not minutes.
"""
from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from tqdm import tqdm


@dataclass(frozen=True)
class _Failed:
    error: BaseException


_INIT_ERROR: list[BaseException] = []  # this worker's initializer error, if it raised
_FAILED: list[Any] = []  # this worker's handle on the pool's "a job failed" event


def _init(failed: Any, initializer: Callable[..., None] | None, *args: Any) -> None:
    _FAILED.append(failed)
    try:
        if initializer is not None:
            initializer(*args)
    except Exception as exc:  # noqa: BLE001 (any error: it is raised again in the caller)
        _INIT_ERROR.append(exc)


def _call(fn: Callable[[Any], Any], job: tuple[int, Any]) -> tuple[int, Any]:
    index, item = job
    if _FAILED[0].is_set():
        return index, None  # skipped: an earlier job failed, so this call raises anyway
    try:
        if _INIT_ERROR:
            raise _INIT_ERROR[0]
        return index, fn(item)
    except Exception as exc:  # noqa: BLE001
        _FAILED[0].set()
        return index, _Failed(exc)


def pool_map(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int,
             initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = (),
             **bar: Any) -> list[Any]:
    """`[fn(job) for job in jobs]`, in job order, in `workers` spawned processes that each ran
    `initializer(*initargs)` first (all in this process when `workers` <= 1), with a tqdm bar
    (`bar`: its keyword arguments). `fn` and `initializer` must be module-level functions."""
    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        return [fn(job) for job in tqdm(jobs, **bar)]
    results: list[Any] = [None] * len(jobs)
    context = mp.get_context("spawn")
    failed_event = context.Event()
    with context.Pool(workers, initializer=_init, initargs=(failed_event, initializer, *initargs)) as pool:
        for index, result in tqdm(pool.imap_unordered(partial(_call, fn), enumerate(jobs)),
                                  **{"total": len(jobs), **bar}):
            results[index] = result
        pool.close()
        pool.join()
    failed = next((r for r in results if isinstance(r, _Failed)), None)
    if failed is not None:
        raise failed.error
    return results
