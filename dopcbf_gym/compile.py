"""A declared system's generated module: shipped with the package, or generated once into the cache.

:func:`load` returns the module :mod:`dopcbf_gym.codegen` writes for a system class. The systems
the package declares (:data:`SHIPPED`) have theirs in ``dopcbf_gym/systems/_generated/``, so that
nothing is derived at run time (``tests/test_codegen.py`` checks they are fresh); any other system's
module is generated on first use into ``<cache>/systems/<name>_<digest>.py`` (the cache folder of
:func:`dopcbf_gym._jit.cache_dir`'s parent) and imported from there afterwards, so sympy runs once
per declaration. The digest (:func:`~dopcbf_gym.codegen.source_digest`) covers the declaration's
source and the generator's, so an edited declaration is never served a stale module.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
import weakref
from pathlib import Path
from types import ModuleType

from dopcbf_gym.codegen import generate, source_digest
from dopcbf_gym.io import atomic_write_text
from dopcbf_gym.system import DisturbedSystem

#: the package's own systems: their class's import path -> the shipped generated module
SHIPPED = {
    "dopcbf_gym.systems.acc:ACCSystem": "dopcbf_gym.systems._generated.acc",
    "dopcbf_gym.systems.quadrotor:PlanarQuadrotor": "dopcbf_gym.systems._generated.quadrotor",
}

_lock = threading.Lock()
_loaded: dict[tuple[type[DisturbedSystem], str], ModuleType] = {}
#: each class's digest, made once (reading and hashing the sources was 5.8 of a Filter's 6.1 ms): the sources a
#: loaded class was made from do not change under it (an edited declaration, run again, is a new class)
_digests: weakref.WeakKeyDictionary[type[DisturbedSystem], str] = weakref.WeakKeyDictionary()


def _key(cls: type[DisturbedSystem]) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def generated_dir() -> Path:
    """Where the modules of user-declared systems are written (beside the compiled-code cache)."""
    from dopcbf_gym._jit import cache_dir

    return cache_dir().parent / "systems"


def load(cls: type[DisturbedSystem]) -> ModuleType:
    """The generated module of the declared system ``cls`` (shipped, cached, or generated now)."""
    digest = _digests.get(cls)
    if digest is None:
        digest = _digests[cls] = source_digest(cls)
    with _lock:
        hit = _loaded.get((cls, digest))
        if hit is not None:
            return hit
        module = _shipped(cls, digest) or _from_cache(cls, digest)
        _loaded[(cls, digest)] = module
        return module


def _shipped(cls: type[DisturbedSystem], digest: str) -> ModuleType | None:
    name = SHIPPED.get(_key(cls))
    if name is None:
        return None
    try:
        module = importlib.import_module(name)
    except ImportError:
        return None
    return module if getattr(module, "DIGEST", None) == digest else None


def _from_cache(cls: type[DisturbedSystem], digest: str) -> ModuleType:
    path = generated_dir() / f"{cls.name}_{digest}.py"
    if not path.exists() or not _readable_module(path, digest):
        atomic_write_text(path, generate(cls))
    modname = f"dopcbf_gym_generated_{cls.name}_{digest}"
    if modname in sys.modules:
        return sys.modules[modname]
    spec = importlib.util.spec_from_file_location(modname, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import the generated module {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[modname]
        raise
    return module


def _readable_module(path: Path, digest: str) -> bool:
    """A generated file that is whole (its digest line is there): a truncated one is regenerated."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    return f"DIGEST = {digest!r}" in text and text.rstrip().endswith("# end of the generated module")


def regenerate_shipped(check: bool = False) -> list[str]:
    """Write (or, ``check=True``, only compare) the package's shipped generated modules. Returns the stale ones."""
    stale = []
    root = Path(__file__).resolve().parent
    for key, modname in SHIPPED.items():
        mod_path, qual = key.split(":")
        cls = getattr(importlib.import_module(mod_path), qual)
        target = root.parent / (modname.replace(".", "/") + ".py")
        text = generate(cls)
        if not target.exists() or target.read_text(encoding="utf-8") != text:
            stale.append(modname)
            if not check:
                atomic_write_text(target, text)
    return stale


__all__ = ["SHIPPED", "generated_dir", "load", "regenerate_shipped"]
