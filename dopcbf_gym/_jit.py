"""Float-or-array primitives that numba also compiles: how each formula is written once.

The bottom-layer formulas (:mod:`~dopcbf_gym.model`, :mod:`~dopcbf_gym.roads`,
:mod:`~dopcbf_gym.qp`, the reward, the leader and the action map) are plain Python
functions decorated with :func:`jitable`. Called from Python they run as written, on floats or
on numpy arrays with a leading batch axis. Called from a compiled kernel
(:mod:`dopcbf_gym.kernel`) numba compiles the same source for floats. They branch only through
the primitives below (``where``, ``maximum``, ...): in Python each picks numpy or ``math`` by the
argument's type; numba gets a scalar overload of each. There is no second copy of a formula.

Rules for a :func:`jitable` formula: arithmetic, the primitives, other jitable functions and
module-level float constants only; every branch value computed for both cases must be defined
for both (``where(ok, a / where(ok, b, 1.0), 0.0)``, never ``a / b`` that may divide by zero); a square
is a product (``x * x``, never ``x ** 2``: numba compiles ``x ** 2`` as ``x * x``, Python calls C's
``pow``, and the two differ in the last bit for about 1 double in 1,000), so that a formula gives the
same floats interpreted and compiled.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import inspect
import math
import os
import pickle
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numba import njit, types
from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    IndexDataCacheFile,
    _CacheLocator,
    _SourceFileBackedLocatorMixin,
)
from numba.core.dispatcher import Dispatcher
from numba.core.serialize import dumps
from numba.extending import overload, register_jitable

from dopcbf_gym._compiling import Kernel

#: a formula that runs in Python (floats or arrays) and compiles inside the kernel
jitable = register_jitable

#: what a :func:`jitable` formula takes and returns: a float (the scalar path, and the kernel's) or a
#: numpy array of them with a leading batch axis (annotation only: numba ignores it)
FloatOrArray = float | np.ndarray


def _arr(*xs) -> bool:
    for x in xs:  # noqa: SIM110 (a loop: faster than any() on the scalar path)
        if isinstance(x, np.ndarray):
            return True
    return False


def _scalar(*ts) -> bool:
    return all(isinstance(t, (types.Number, types.Boolean)) for t in ts)


def where(c, a, b):
    """``a`` where ``c`` else ``b`` (``np.where`` on arrays)."""
    if _arr(c, a, b):
        return np.where(c, a, b)
    return a if c else b


def maximum(a, b):
    if _arr(a, b):
        return np.maximum(a, b)
    return a if a >= b else b


def minimum(a, b):
    if _arr(a, b):
        return np.minimum(a, b)
    return a if a <= b else b


def clip(x, lo, hi):
    if _arr(x, lo, hi):
        return np.minimum(np.maximum(x, lo), hi)
    return min(max(x, lo), hi)


def absolute(x):
    return np.abs(x) if isinstance(x, np.ndarray) else abs(x)


def sin(x):
    if type(x) is float:  # the scalar hot path
        return math.sin(x)
    return np.sin(x) if isinstance(x, np.ndarray) else math.sin(x)


def exp(x):
    return np.exp(x) if isinstance(x, np.ndarray) else math.exp(x)


def log(x):
    return np.log(x) if isinstance(x, np.ndarray) else math.log(x)


def isfinite(x):
    return np.isfinite(x) if isinstance(x, np.ndarray) else math.isfinite(x)


def logical_not(x):
    return np.logical_not(x) if isinstance(x, np.ndarray) else not x


def zeros_like(x):
    """``0.0`` for a float, zeros for an array (a formula's constant of the right shape)."""
    return np.zeros(np.shape(x)) if isinstance(x, np.ndarray) else 0.0


# --- the scalar overloads numba compiles ---------------------------------------------------------
@overload(where)
def _where(c, a, b):
    if _scalar(c, a, b):
        return lambda c, a, b: a if c else b
    return None


@overload(maximum)
def _maximum(a, b):
    if _scalar(a, b):
        return lambda a, b: a if a >= b else b
    return None


@overload(minimum)
def _minimum(a, b):
    if _scalar(a, b):
        return lambda a, b: a if a <= b else b
    return None


@overload(clip)
def _clip(x, lo, hi):
    if _scalar(x, lo, hi):
        return lambda x, lo, hi: min(max(x, lo), hi)
    return None


@overload(absolute)
def _absolute(x):
    if _scalar(x):
        return lambda x: abs(x)
    return None


@overload(sin)
def _sin(x):
    if _scalar(x):
        return lambda x: math.sin(x)
    return None


@overload(exp)
def _exp(x):
    if _scalar(x):
        return lambda x: math.exp(x)
    return None


@overload(log)
def _log(x):
    if _scalar(x):
        return lambda x: math.log(x)
    return None


@overload(isfinite)
def _isfinite(x):
    if _scalar(x):
        return lambda x: math.isfinite(x)
    return None


@overload(logical_not)
def _logical_not(x):
    if _scalar(x):
        return lambda x: not x
    return None


@overload(zeros_like)
def _zeros_like(x):
    if _scalar(x):
        return lambda x: 0.0
    return None


# --- compilation, cached on disk ----------------------------------------------------------------
#: every source the kernels are compiled from (a change to any of them is a new cache folder)
_SOURCES = ("_jit", "model", "roads", "qp", "interface", "kernel", "clf", "task", "layers",
            "systems/_generated/acc")  # fmt: skip


class CacheWarning(UserWarning):
    """The disk cache of compiled code was not used as it is: an entry discarded, a folder read-only or missing."""


_warned: set[str] = set()


def _warn_once(kind: str, message: str) -> None:
    """One warning of each ``kind`` per process (a kernel has several dispatchers; the user needs one line)."""
    if kind not in _warned:
        _warned.add(kind)
        warnings.warn(message, CacheWarning, stacklevel=3)


@functools.lru_cache(maxsize=1)
def cache_dir() -> Path:
    """Where the compiled code is cached: ``$DOPCBF_CACHE_DIR`` (default ``~/.cache/dopcbf_gym``)
    / ``numba-<digest of numba's version and every source compiled>``."""
    base = os.environ.get("DOPCBF_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "dopcbf_gym"
    )
    return Path(base) / f"numba-{source_digest(Path(__file__).resolve().parent)}"


def source_digest(root: Path) -> str:
    """A digest of numba's version and the package's compiled sources under ``root``."""
    h = hashlib.sha256(numba.__version__.encode())
    for name in _SOURCES:
        h.update((root / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def _make_private_dirs(path: Path) -> None:
    """Create ``path`` and its missing parents, each one made here readable and writable by the user only (0o700)."""
    missing = [p for p in (path, *path.parents) if not p.exists()]
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:  # made by another process meanwhile: its mode is its creator's
            continue
        os.chmod(p, 0o700)  # the umask may have taken bits away: exactly user-only


@functools.lru_cache(maxsize=1)
def _cache_state() -> tuple[Path, str]:
    """:func:`cache_dir` and what can be done there: ``"write"`` (load and save), ``"read"`` (it exists but
    cannot be written: load what it holds, save nothing) or ``"none"`` (it cannot be created). Checked once per
    process; a folder that is not writable is said once."""
    directory = cache_dir()
    try:
        _make_private_dirs(directory)
        if not directory.is_dir():
            raise NotADirectoryError(f"{directory} is not a directory")
    except OSError as exc:
        _warn_once("none", f"dopcbf_gym: no disk cache for compiled code ({exc}); compiling in memory")
        return directory, "none"
    try:
        tempfile.TemporaryFile(dir=directory).close()
    except OSError as exc:
        _warn_once(
            "read",
            f"dopcbf_gym: the compile cache {directory} is not writable ({exc.strerror or exc}): loading what it "
            "holds, saving nothing; code it lacks is compiled again in every process",
        )
        return directory, "read"
    return directory, "write"


class _FolderLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
    """numba's cache locator restricted to one folder: ``<folder>/<source folder>_<its hash>``.

    Unlike numba's own locators it has no fallback (``~/.cache/numba``, ``__pycache__``): the code of a
    function is cached in the configured folder or nowhere. The entry is keyed, as numba's are, by the
    source file's content hash and the function's first line."""

    def __init__(self, py_func: Any, py_file: str, folder: Path) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(folder / self.get_suitable_cache_subpath(py_file))

    def get_cache_path(self) -> str:
        return self._cache_path


class _FolderCacheImpl(CompileResultCacheImpl):
    """numba's ``CompileResultCacheImpl`` with the :class:`_FolderLocator` (not numba's search over locators)."""

    def __init__(self, py_func: Any, folder: Path) -> None:
        self._lineno = py_func.__code__.co_firstlineno
        py_file = inspect.getfile(py_func)
        self._locator = _FolderLocator(py_func, py_file, folder)
        modname = os.path.splitext(os.path.basename(py_file))[0]
        self._filename_base = self.get_filename_base(f"{modname}.{py_func.__qualname__}", getattr(sys, "abiflags", ""))


class _DamagedCacheError(ValueError):
    """A cache file whose checksum does not match its content (truncated, emptied or overwritten)."""


#: the first bytes of every file of a :class:`FolderCache`; then the sha256 of the rest, then numba's pickle
_SEAL = b"dopcbf_gym compiled code 1\n"


def _seal(payload: bytes) -> bytes:
    return _SEAL + hashlib.sha256(payload).digest() + payload


def _unseal(blob: bytes, path: str) -> bytes:
    """The payload of a sealed file; :class:`_DamagedCacheError` unless it is whole. Checked before anything is
    unpickled or handed to LLVM (damaged object code aborts the process in LLVM, past any ``except``)."""
    head, digest, payload = blob[: len(_SEAL)], blob[len(_SEAL) : len(_SEAL) + 32], blob[len(_SEAL) + 32 :]
    if head != _SEAL or hashlib.sha256(payload).digest() != digest:
        raise _DamagedCacheError(
            f"{os.path.basename(path)}: not a whole cache file ({len(blob)} bytes, checksum does not match)"
        )
    return payload


class _SealedCacheFile(IndexDataCacheFile):
    """numba's index and data files, each sealed (:func:`_seal`): damage is found before anything is loaded.

    The checksum catches damage, not tampering: like numba's own cache files, these are pickles, and
    loading one runs code stored in it (the folder is the user's own, 0o700)."""

    def _load_index(self) -> dict[Any, Any]:
        try:
            blob = Path(self._index_path).read_bytes()
        except FileNotFoundError:
            return {}
        version, stamp, overloads = pickle.loads(_unseal(blob, self._index_path))  # noqa: S301 - see the class
        if version != self._version or stamp != self._source_stamp:  # another numba, or an edited source
            return {}
        return dict(overloads)

    def _save_index(self, overloads: dict[Any, Any]) -> None:
        with self._open_for_write(self._index_path) as f:
            f.write(_seal(dumps((self._version, self._source_stamp, overloads))))

    def _load_data(self, name: str) -> Any:
        path = self._data_path(name)
        return pickle.loads(_unseal(Path(path).read_bytes(), path))  # noqa: S301 - see the class

    def _save_data(self, name: str, data: Any) -> None:
        with self._open_for_write(self._data_path(name)) as f:
            f.write(_seal(dumps(data)))


class FolderCache(FunctionCache):
    """The disk cache of one dispatcher made by :func:`compiled`: numba's ``FunctionCache`` in one folder that
    survives bad entries.

    Its files are sealed with a checksum (:class:`_SealedCacheFile`). An entry that cannot be loaded for any
    reason (a truncated, empty or overwritten index or data file: a checksum that does not match, pickle
    errors, ``EOFError``, code numba rejects) is a cache miss: its files are removed, one warning per
    process names the folder, and the function is compiled and saved again. ``writable=False``: entries are
    loaded, nothing is saved or removed. A parallel variant has files of its own (numba keys an entry by the
    function and its signature only: the parallel code of a function compiled both ways would load serial)."""

    def __init__(self, py_func: Any, folder: Path, writable: bool = True, parallel: bool = False) -> None:
        # numba's Cache.__init__ with this cache's implementation (its locator) and sealed files
        self._folder, self._writable = Path(folder), writable
        self._name = repr(py_func)
        self._py_func = py_func
        self._impl = _FolderCacheImpl(py_func, self._folder)
        self._cache_path = self._impl.locator.get_cache_path()
        self._base = self._impl.filename_base + ("-parallel" if parallel else "")
        stamp = self._impl.locator.get_source_stamp()
        self._cache_file = _SealedCacheFile(self._cache_path, self._base, stamp)
        self.enable()

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        try:
            return super().load_overload(sig, target_context)
        except Exception as exc:  # any unloadable entry is a miss, never a crash (it would recur in every run)
            removed = self._discard() if self._writable else "kept (the folder is read-only)"
            _warn_once(
                "bad",
                f"dopcbf_gym: the compile cache {self._folder} held an entry that cannot be loaded "
                f"({type(exc).__name__}: {exc}): {removed}; compiling again (said once per process)",
            )
            return None

    def has(self, sig: Any, codegen: Any) -> bool:
        """Does the index hold an entry for ``sig``? (Nothing is loaded; the entry may still fail to load.)"""
        return self._index_key(sig, codegen) in self._cache_file._load_index()

    def save_overload(self, sig: Any, data: Any) -> None:
        if not self._writable:
            return
        try:
            super().save_overload(sig, data)
        except Exception as exc:  # a cache that cannot be written costs time, never the run
            _warn_once("save", f"dopcbf_gym: cannot save compiled code to {self._folder} ({type(exc).__name__}: {exc})")

    def _discard(self) -> str:
        """Remove this function's index and data files; say what was done."""
        base = self._base
        try:
            names = os.listdir(self._cache_path)
        except OSError:
            return "nothing to remove"
        bad = [n for n in names if n == f"{base}.nbi" or (n.startswith(f"{base}.") and n.endswith(".nbc"))]
        for n in bad:
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(self._cache_path, n))
        return f"removed its {len(bad)} file(s)"


def compiled(fn, parallel: bool = False, background: bool = True):
    """``fn`` compiled by numba with the project's options, cached in :func:`cache_dir` (a :class:`FolderCache`):
    a :class:`~dopcbf_gym._compiling.Kernel`, which (``background=True``) runs ``fn`` interpreted while a
    background process compiles it, instead of making its first caller wait (:mod:`dopcbf_gym._compiling`).

    Works for any function defined in a file (its entry is keyed by the file's content); a function
    without one (``exec``, the REPL) is compiled in memory, in the caller. The folder is created user-only
    (0o700). A folder that is not writable is loaded from and not saved to; one that cannot be created means
    compiling in memory; nothing is ever cached elsewhere. Each says so once per process
    (:class:`CacheWarning`). With ``NUMBA_DISABLE_JIT`` it is ``fn`` itself.
    """
    dispatcher = njit(error_model="numpy", parallel=parallel, nogil=True)(fn)
    if not isinstance(dispatcher, Dispatcher):  # NUMBA_DISABLE_JIT: the Python function itself
        return dispatcher
    directory, state = _cache_state()
    cached = state != "none" and os.path.isfile(inspect.getfile(fn))
    if cached:
        dispatcher._cache = FolderCache(fn, directory, state == "write", parallel)  # type: ignore[attr-defined]
    return Kernel(dispatcher, background=background and state == "write", folder=directory if cached else None)


__all__ = [
    "CacheWarning", "FloatOrArray", "FolderCache", "cache_dir", "compiled", "source_digest", "absolute", "clip", "exp",
    "isfinite", "jitable", "log", "logical_not", "maximum", "minimum", "sin", "where", "zeros_like",
]  # fmt: skip
