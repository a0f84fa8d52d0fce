"""The background compile's process (:mod:`dopcbf_gym._compiling`): ``python -m dopcbf_gym._compile_worker
JOBS``, where ``JOBS`` is a pickle of ``(module, file, qualname, parallel, signature)`` tuples: each function is
compiled by :func:`dopcbf_gym._jit.compiled` into the disk cache, then ``JOBS`` is removed."""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import pickle
import sys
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
    for module, path, qualname, parallel, sig in spec:
        kernel = compiled(_function(module, path, qualname), parallel=parallel)
        kernel.dispatcher.compile(sig)


if __name__ == "__main__":
    _main(sys.argv[1])
