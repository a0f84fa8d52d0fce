"""Run independent jobs on a local process pool or as Ray tasks, surviving job failures (used by experiments and sweeps).

:func:`map_jobs` calls a picklable top-level function on each argument, either in a local
process pool (default, sized to the cores, no Ray needed) or as Ray tasks (``backend="ray"``;
Ray is imported only then). A job that raises is reported with its error and does not stop
the others; a local worker that dies (e.g. killed) fails only the jobs it was running, and the
pool is rebuilt for the rest. On Ray, tasks are retried on worker loss (``max_retries``).
"""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

BACKENDS = ("local", "ray")


@dataclass
class JobOutcome:
    index: int
    ok: bool
    value: Any = None
    error: str | None = None


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)


def _call(fn: Callable, arg: Any) -> tuple[bool, Any]:
    try:
        return True, fn(arg)
    except Exception as exc:  # reported, never raised: one bad job must not stop the sweep
        return False, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"


@contextlib.contextmanager
def one_thread_workers() -> Iterator[None]:
    """Worker processes started within inherit one compute thread each (read by numba and OpenMP at their import):
    the workers are the parallelism; a numba parallel loop on every core in every worker oversubscribes them, and
    OpenMP's waiting threads spin (a benchmark ran 3-4x slower)."""
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update(dict.fromkeys(_THREAD_VARS, "1"))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


#: the thread counts a worker gets (numba's parallel loops, torch's and numpy's OpenMP/BLAS pools)
_THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS")


def _worker_call(fn: Callable, arg: Any) -> tuple[bool, Any]:
    """:func:`_call` in a worker process, on one thread: the workers are the parallelism (a numba parallel loop or
    torch would otherwise start a thread per core in every worker; oversubscribed, OpenMP's threads spin)."""
    os.environ.update(dict.fromkeys(_THREAD_VARS, "1"))  # a Ray worker: no pool context of ours around it
    if "numba" in sys.modules:
        sys.modules["numba"].set_num_threads(1)
    return _call(fn, arg)


def map_jobs(
    fn: Callable[[Any], Any],
    args: Sequence[Any],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    max_retries: int = 3,
    on_result: Callable[[JobOutcome], None] | None = None,
) -> list[JobOutcome]:
    """Run ``fn(arg)`` for every ``arg``; returns outcomes in input order.

    ``on_result`` is called in the parent as each job finishes (for progress and for writing
    results as they come). ``workers=1`` with the local backend runs in-process.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    outcomes: list[JobOutcome | None] = [None] * len(args)

    def record(o: JobOutcome) -> None:
        outcomes[o.index] = o
        if on_result is not None:
            on_result(o)

    if backend == "ray":
        _run_ray(fn, args, address, max_retries, workers, record)
    elif (workers or default_workers()) == 1 or len(args) <= 1:
        for i, a in enumerate(args):
            ok, val = _call(fn, a)
            record(JobOutcome(i, ok, val if ok else None, None if ok else val))
    else:
        _run_local(fn, args, workers or default_workers(), record)
    return [o for o in outcomes if o is not None]


def _run_local(fn, args, workers: int, record) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # safe with torch and threads in the parent
    suspects: list[int] = []
    with one_thread_workers(), ProcessPoolExecutor(max_workers=min(workers, len(args)), mp_context=ctx) as pool:
        futures = {pool.submit(_worker_call, fn, a): i for i, a in enumerate(args)}
        not_done = set(futures)
        while not_done:
            done, not_done = wait(not_done, return_when=FIRST_COMPLETED)
            for fut in done:
                i = futures[fut]
                try:
                    ok, val = fut.result()
                    record(JobOutcome(i, ok, val if ok else None, None if ok else val))
                except BrokenProcessPool:
                    suspects.append(i)  # a worker died: which job killed it is unknown
    # rerun every job of a broken pool alone, so only the one that kills its worker fails
    for i in sorted(suspects):
        with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
            try:
                ok, val = pool.submit(_worker_call, fn, args[i]).result()
                record(JobOutcome(i, ok, val if ok else None, None if ok else val))
            except BrokenProcessPool:
                record(JobOutcome(i, False, None, "the worker process died while running this job"))


def _run_ray(fn, args, address, max_retries, workers, record) -> None:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise RuntimeError('the Ray backend needs Ray: pip install "dopcbf-gym[ray]"') from exc
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
        if address:
            kwargs["address"] = address
        elif workers:
            kwargs["num_cpus"] = workers
        ray.init(**kwargs)
    remote = ray.remote(max_retries=max_retries)(_worker_call)
    refs = {remote.remote(fn, a): i for i, a in enumerate(args)}
    left = list(refs)
    while left:
        done, left = ray.wait(left, num_returns=1)
        for ref in done:
            i = refs[ref]
            try:
                ok, val = ray.get(ref)
                record(JobOutcome(i, ok, val if ok else None, None if ok else val))
            except Exception as exc:  # worker lost beyond its retries, etc.
                record(JobOutcome(i, False, None, f"{type(exc).__name__}: {exc}"))


def chunks(n: int, size: int) -> Iterable[tuple[int, int]]:
    """``(start, stop)`` pairs covering ``range(n)`` in pieces of ``size``."""
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size!r}")
    for start in range(0, n, size):
        yield start, min(n, start + size)
