"""Compiled entry points that never make their caller wait for numba: :class:`Kernel`.

numba types and lowers a kernel on its first call, which takes seconds (the ACC's first filtered step: about
9 s with an empty cache). A :class:`Kernel` made with ``background=True`` does not wait: on a call whose
compiled code is neither in memory nor in the disk cache (:func:`dopcbf_gym._jit.compiled`), it runs the same
function interpreted (every formula is plain Python that numba also compiles: :mod:`dopcbf_gym._jit`) and
asks a background process to compile it into the cache. When that process is done, the next call loads the
compiled code (milliseconds) and every call after it runs compiled. Interpreted and compiled code compute the
same floats (``tests/test_compiling.py`` checks that a run that switches midway is bit-identical to a compiled
one), so when the switch happens does not change any result.

``DOPCBF_JIT=eager`` compiles in the caller instead, as numba does; so does :func:`eager` (``warmup()`` uses
it). A cache that cannot be written, or ``background=False`` (the road study: one long call), is eager too.
:func:`wait_for_compiles` waits for the background process (tests, benchmarks).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

#: ``DOPCBF_JIT``: ``"background"`` (the default) or ``"eager"``
MODES = ("background", "eager")
_eager_depth = 0


def mode() -> str:
    """The compile mode now: ``"eager"`` inside :func:`eager` or with ``DOPCBF_JIT=eager``, else ``"background"``."""
    value = os.environ.get("DOPCBF_JIT", "background").strip().lower() or "background"
    if value not in MODES:
        raise ValueError(f"DOPCBF_JIT={value!r}: expected one of {MODES}")
    return "eager" if _eager_depth else value


@contextlib.contextmanager
def eager() -> Iterator[None]:
    """Within this block kernels compile in the caller (what ``warmup()`` wants: compiled code, now)."""
    global _eager_depth
    _eager_depth += 1
    try:
        yield
    finally:
        _eager_depth -= 1


class Kernel:
    """A compiled entry point: ``dispatcher`` (numba's, with the disk cache) called through the entry point of its
    one signature after the first call (no type resolution per call: microseconds for record arrays), or, while
    a background process compiles it (``background=True``), the Python function itself.

    Only for call sites whose argument types never change (the package's own); with ``NUMBA_DISABLE_JIT``
    :func:`~dopcbf_gym._jit.compiled` returns the Python function instead. Other attributes (``stats``,
    ``py_func``, ``signatures``, ...) are the dispatcher's."""

    def __init__(self, dispatcher: Any, background: bool, folder: Path | None = None) -> None:
        self.dispatcher = dispatcher
        self.background = background and folder is not None
        self.folder = folder  # the disk cache's folder (``_jit.cache_dir()``), where the background process writes
        self._entry: Any = None
        self._jobs: dict[Any, str] = {}  # signature -> "pending" | "done" | "failed"

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["dispatcher"], name)

    def __repr__(self) -> str:
        return f"Kernel({self.dispatcher.py_func.__qualname__}, {self.state})"

    @property
    def state(self) -> str:
        """``"compiled"`` (in memory), ``"interpreted"`` (a background compile is pending) or ``"new"``."""
        if self.dispatcher.signatures:
            return "compiled"
        return "interpreted" if "pending" in self._jobs.values() else "new"

    def __call__(self, *args: Any) -> Any:
        entry = self._entry
        if entry is not None:
            return entry(*args)
        return self._first(args)

    def _first(self, args: tuple[Any, ...]) -> Any:
        disp = self.dispatcher
        if disp.signatures or not self.background or mode() == "eager":
            return self._compiled(args)
        sig = tuple(disp.typeof_pyval(a) for a in args)
        job = self._jobs.get(sig)
        if job is None:
            if _cached(disp, sig):  # a cached load: fast, in the caller
                return self._compiled(args)
            self._jobs[sig] = "pending"
            _BACKGROUND.request(self, sig)
            job = "pending"
        if job == "pending":
            return interpreted(disp.py_func, args)
        return self._compiled(args)  # done: a cached load; failed: compiled here, as numba would

    def _compiled(self, args: tuple[Any, ...]) -> Any:
        disp = self.dispatcher
        result = disp(*args)
        if len(disp.signatures) == 1:
            self._entry = disp.overloads[disp.signatures[0]].entry_point
        return result


def interpreted(fn: Any, args: tuple[Any, ...]) -> Any:
    """``fn(*args)`` in Python, with numba's ``error_model="numpy"``: a division by zero or an overflow gives
    inf or NaN silently, as in the compiled code."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return fn(*args)


def _cached(disp: Any, sig: tuple[Any, ...]) -> bool:
    """Does ``disp``'s disk cache hold code for ``sig``? (Its index only: nothing is loaded.)"""
    cache = getattr(disp, "_cache", None)
    has = getattr(cache, "has", None)
    try:
        return bool(has is not None and has(sig, disp.targetctx.codegen()))
    except Exception:  # an unreadable index is a miss (loading it again rebuilds the entry)
        return False


class _Background:
    """One thread that runs one compile process at a time, each for every kernel requested until it starts."""

    #: how long the thread waits for the other requests of the same step before it starts a process [s]
    GATHER_S = 0.05

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._queue: list[tuple[Kernel, tuple[Any, ...]]] = []
        self._thread: threading.Thread | None = None
        self.processes = 0  # compile processes started (what the tests read)

    def request(self, kernel: Kernel, sig: tuple[Any, ...]) -> None:
        with self._lock:
            self._queue.append((kernel, sig))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="dopcbf_gym-compile", daemon=True)
                self._thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for every requested compile; False if ``timeout`` [s] passed first."""
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                thread = self._thread
            if thread is None:
                return True
            thread.join(None if end is None else max(0.0, end - time.monotonic()))
            if thread.is_alive():
                return False

    def _run(self) -> None:
        time.sleep(self.GATHER_S)
        while True:
            with self._lock:
                batch, self._queue = self._queue, []
                if not batch:
                    self._thread = None
                    return
            try:
                jobs = [(k.dispatcher.py_func, k.dispatcher.targetoptions, s) for k, s in batch]
                error = _compile_elsewhere(jobs, batch[0][0].folder)
            except Exception as exc:  # never leave a kernel pending: it would run interpreted for ever
                error = f"{type(exc).__name__}: {exc}"
            if error:
                warnings.warn(
                    f"dopcbf_gym: the background compile failed ({error}); compiling in the caller instead",
                    RuntimeWarning,
                    stacklevel=1,
                )
            for kernel, sig in batch:
                kernel._jobs[sig] = "failed" if error else "done"


_BACKGROUND = _Background()


def wait_for_compiles(timeout: float | None = None) -> bool:
    """Wait until every background compile this process asked for has finished (True), or ``timeout`` [s]."""
    return _BACKGROUND.wait(timeout)


def _compile_elsewhere(jobs: list[tuple[Any, dict[str, Any], tuple[Any, ...]]], folder: Path | None) -> str | None:
    """Compile ``jobs`` (function, numba options, signature) into the disk cache ``folder`` in a new process
    (:mod:`dopcbf_gym._compile_worker`); None, or why not. The process runs in its own session: if this one
    exits first, it still finishes and saves the code."""
    if folder is None:
        return "no disk cache"
    _BACKGROUND.processes += 1
    spec = [
        (fn.__module__, os.path.abspath(fn.__code__.co_filename), fn.__qualname__, bool(opts.get("parallel")), sig)
        for fn, opts, sig in jobs
    ]
    try:
        with tempfile.NamedTemporaryFile("wb", dir=folder, prefix="jobs-", suffix=".pkl", delete=False) as fh:
            pickle.dump(spec, fh)
        env = {**os.environ, "DOPCBF_JIT": "eager", "DOPCBF_CACHE_DIR": str(folder.parent)}  # this process's cache
        done = subprocess.run(
            [sys.executable, "-m", "dopcbf_gym._compile_worker", fh.name],
            env=env,
            capture_output=True,
            text=True,
            start_new_session=True,
            check=False,
        )
    except OSError as exc:
        return f"{type(exc).__name__}: {exc}"
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or [f"exit status {done.returncode}"]
        return tail[0]
    return None


__all__ = ["MODES", "Kernel", "eager", "interpreted", "mode", "wait_for_compiles"]
