"""(f) How long a user waits for compiled code: a new user's first filtered step (empty cache), compiling
every kernel, a cached load, ``import dopcbf_gym``; each in a fresh interpreter, timed from inside it."""

from __future__ import annotations

import subprocess
import tempfile
from typing import Any

from dopcbf_gym.perf import timing as T

#: the compiled kernel whose compile and cached-load times are measured (``warmup()`` compiles)
KERNEL_MODULE = "dopcbf_gym.kernel"
NO_KERNEL = "n/a (no kernel)"

_IMPORTS = "import numpy as np, gymnasium as gym, dopcbf_gym"
#: a new user's first filtered step, after the imports: making the env, its reset and its first step
FIRST_STEPS = {
    "first_step_scalar_s": (
        _IMPORTS,
        "env = gym.make('dopcbf_gym/GradedACCShielded-v0'); env.reset(seed=0); env.step(np.zeros(1, np.float32))",
    ),
    "first_step_vector_s": (
        _IMPORTS,
        "env = gym.make_vec('dopcbf_gym/GradedACC-v0', num_envs=16, vectorization_mode='vector_entry_point', "
        "layer='dopcbf'); env.reset(seed=0); env.step(np.zeros((16, 1), np.float32))",
    ),
}


def _kernel_times(cache_dir: str, module: str) -> dict[str, Any]:
    """The kernel's first import + ``warmup()`` in the empty ``cache_dir`` (compiles), then the
    same again (loads the cache) [s], each part of ``warmup()`` apart where the module names them
    (``WARMUP_PARTS``); or ``{"status": why not}``."""
    try:
        first = T.child_times(module, "warmup", cache_dir)
        if first is None:
            return {"status": NO_KERNEL}
        cached = T.child_times(module, "warmup", cache_dir)
        assert cached is not None
        out: dict[str, Any] = {
            "first_s": first.seconds,
            "cached_s": cached.seconds,
            "compile_s": first.call_seconds,
            "load_s": cached.call_seconds,
        }
        if first.parts:
            out["compile_parts_s"], out["load_parts_s"] = first.parts, cached.parts
        return out
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        return {"status": f"failed: {exc}"}


def _compile_repeat(module: str, first_steps: bool) -> dict[str, Any]:
    """One repeat of (f): in fresh empty cache directories, each first step (compiles what it needs), then the
    kernel's times, then a plain ``import dopcbf_gym`` (with the cache the kernel left, as a user's second
    session has)."""
    row: dict[str, Any] = {}
    if first_steps:
        for key, (setup, timed) in FIRST_STEPS.items():
            with tempfile.TemporaryDirectory(prefix="dopcbf-cache-") as cache:
                try:
                    row[key] = T.child_code_seconds(setup, timed, cache)
                except (RuntimeError, subprocess.TimeoutExpired) as exc:
                    row["status"] = f"failed: {exc}"
    with tempfile.TemporaryDirectory(prefix="dopcbf-cache-") as cache:
        row.update(_kernel_times(cache, module))
        row["import_s"] = T.child_seconds("dopcbf_gym", "", cache)
    return row


def bench_compile(repeats: int, module: str = KERNEL_MODULE, first_steps: bool = True) -> dict[str, Any]:
    """(f) a new user's first filtered step with an empty cache (the scalar shielded env; the vector env of 16),
    compile time (first import + ``warmup()`` with an empty cache), cached-load time (the same with that cache)
    of ``module``, and ``import dopcbf_gym`` [s]; ``status`` is :data:`NO_KERNEL` when the module does not
    exist, or why the timing failed."""
    rows = [_compile_repeat(module, first_steps) for _ in range(repeats)]
    out: dict[str, Any] = {"module": module, "import_s": T.summary([r["import_s"] for r in rows])}
    for key in FIRST_STEPS:
        if all(key in r for r in rows):
            out[key] = T.summary([r[key] for r in rows])
    if bad := next((r["status"] for r in rows if "status" in r), None):
        return {**out, "status": bad}
    out.update({k: T.summary([r[k] for r in rows]) for k in ("first_s", "cached_s", "compile_s", "load_s")})
    for key in ("compile_parts_s", "load_parts_s"):  # each part of warmup(), in order (diagnostics)
        if all(key in r for r in rows):
            out[key] = {part: T.summary([r[key][part] for r in rows]) for part in rows[0][key]}
    return {**out, "status": "measured"}


__all__ = ["FIRST_STEPS", "KERNEL_MODULE", "NO_KERNEL", "bench_compile"]
