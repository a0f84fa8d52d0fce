"""The background compile's process (:mod:`dopcbf_gym._compiling`): ``python -m dopcbf_gym._compile_worker
JOBS``, where ``JOBS`` is a pickle of ``(module, file, qualname, parallel, signature)`` tuples: each function is
compiled by :func:`dopcbf_gym._jit.compiled` into the disk cache, then ``JOBS`` is removed.

Workers of several processes (a ``SubprocVecEnv`` of 8 envs starts 8) take turns on one lock file in the cache
folder, so that a kernel is compiled once and the others load what the first saved; the process prints what
it did, ``{"compiled": k, "loaded": k}``, as its last line."""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import os
import pickle
import sys
from collections.abc import Iterator
from typing import Any

from dopcbf_gym._jit import compiled


def _function(module: str, path: str, qualname: str) -> Any:
    """The Python function ``module.qualname``, importing ``module`` by name, or from ``path`` if that fails."""
    try:
        mod = importlib.import_module(module)
    except ImportError:
        spec = importlib.util.spec_from_file_location(module, path)
        if spec is None or spec.loader is None:
            raise
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod
        spec.loader.exec_module(mod)
    obj: Any = mod
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _main(job_file: str) -> None:
    """The compile process: compile each job of ``job_file`` into the disk cache, then remove the file."""
    try:
        with open(job_file, "rb") as fh:
            spec = pickle.load(fh)  # noqa: S301 - written by this package into the user's own cache folder
    finally:
        with contextlib.suppress(OSError):
            os.unlink(job_file)
    with _turn(os.path.dirname(os.path.abspath(job_file))):
        done = {"compiled": 0, "loaded": 0}
        for module, path, qualname, parallel, sig in spec:
            kernel = compiled(_function(module, path, qualname), parallel=parallel)
            disp = kernel.dispatcher
            misses = sum(disp.stats.cache_misses.values())
            disp.compile(sig)
            done["compiled" if sum(disp.stats.cache_misses.values()) > misses else "loaded"] += 1
    print(json.dumps(done))


@contextlib.contextmanager
def _turn(folder: str) -> Iterator[None]:
    """Hold the cache folder's compile lock (where ``fcntl`` exists; elsewhere no lock: a kernel may then be
    compiled by two processes at once, which costs time, not correctness)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover (Windows)
        yield
        return
    with open(os.path.join(folder, "compile.lock"), "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


if __name__ == "__main__":
    _main(sys.argv[1])
