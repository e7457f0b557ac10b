"""The one parallel runner: a job list run in this process, in a spawn pool whose workers die
with their parent, or on Ray — every parallel step of the package (tabulation, the board) goes
through :func:`run_jobs`.

Workers are spawned, never forked (forking a process that holds torch threads can deadlock),
and each starts :func:`~ut3_gym._internal.files.die_with_parent`, so a killed parent (SIGKILL
included) leaves no worker behind.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from ut3_gym._internal.files import die_with_parent, ray_module

ENGINES = ("local", "ray")
"""``local``: this process (one worker) or a spawn pool; ``ray``: a Ray cluster."""


def _start_worker(parent_pid: int, initializer: Callable[[], None] | None) -> None:
    die_with_parent(parent_pid)
    if initializer is not None:
        initializer()


def run_jobs(
    fn: Callable[..., Any],
    jobs: Sequence[tuple],
    engine: str = "local",
    workers: int = 1,
    ordered: bool = True,
    initializer: Callable[[], None] | None = None,
    ray_options: dict[str, Any] | None = None,
) -> Iterator[tuple[int, Any]]:
    """``(i, fn(*jobs[i]))`` for every job: in job order (``ordered``) or as each finishes.

    Args:
        fn: a module-level function (workers import it by name).
        jobs: its positional arguments, one tuple a job.
        engine: one of :data:`ENGINES`.
        workers: processes of the local pool (1: run here, no pool).
        initializer: runs once in each pool worker (a module-level function).
        ray_options: ``ray.remote`` options (e.g. ``{"num_cpus": 2}``).

    Raises:
        ValueError: an unknown engine, naming the valid ones.
    """
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r}; valid: {', '.join(map(repr, ENGINES))}")
    if engine == "ray":
        ray = ray_module()
        remote = ray.remote(**(ray_options or {}))(fn)
        refs = [remote.remote(*a) for a in jobs]
        if ordered:
            for i, ref in enumerate(refs):
                yield i, ray.get(ref)
            return
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield index[ready[0]], ray.get(ready[0])
        return
    if workers <= 1:
        for i, a in enumerate(jobs):
            yield i, fn(*a)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_start_worker,
        initargs=(os.getpid(), initializer),
    )
    try:
        futures = [pool.submit(fn, *a) for a in jobs]
        if ordered:
            for i, fut in enumerate(futures):
                yield i, fut.result()
        else:
            where = {fut: i for i, fut in enumerate(futures)}
            for fut in as_completed(futures):
                yield where[fut], fut.result()
    except BaseException:  # an interrupt, a failed job, a caller that stopped iterating
        _stop(pool)
        raise
    pool.shutdown(wait=True)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop ``pool`` at once: pending jobs cancelled, running workers terminated (a SIGINT to
    the parent alone had left ``shutdown(wait=True)`` waiting for good)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # CPython's worker table
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)
    pool.shutdown(wait=True, cancel_futures=True)  # the pool is broken now: returns at once


class Beside:
    """One job running in a spawned worker beside this process (its worker dies with it):
    :meth:`result` waits for it and shuts the worker down."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(
            max_workers=1, mp_context=ctx, initializer=_start_worker, initargs=(os.getpid(), None)
        )
        self._future = self._pool.submit(fn, *args)

    def result(self) -> Any:
        """``fn(*args)``; its exception re-raised here."""
        try:
            return self._future.result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)
