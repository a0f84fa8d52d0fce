"""How ``dopcbf perf`` times: medians of repeats, ratios paired per repeat, step loops, fresh interpreters."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

#: the reference every ratio is taken to (a Gymnasium classic-control env, through ``gym.make``)
REFERENCE_ENV = "CartPole-v1"


def summary(samples: Sequence[float]) -> dict[str, Any]:
    """``{"median", "min", "max", "n", "samples"}`` of a list of measurements."""
    xs = [float(x) for x in samples]
    if not xs:
        raise ValueError("summary() needs at least one sample")
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs), "samples": xs}


def paired_ratio(num: Sequence[float], den: Sequence[float]) -> dict[str, Any]:
    """Summary of ``num[r] / den[r]`` over repeats ``r`` (both measured in the same repeat)."""
    if len(num) != len(den):
        raise ValueError("paired ratios need the same number of samples")
    return summary([a / b for a, b in zip(num, den, strict=True)])


def per_step(env: Any, steps: int, action: Any) -> float:
    """Mean wall time [s] of ``env.step(action)`` over ``steps`` steps of a scalar env (resets excluded)."""
    total, done = 0.0, 0
    env.reset(seed=0)
    while done < steps:
        k = 0
        te = tr = False
        t0 = time.perf_counter()
        while k < steps - done:
            _, _, te, tr, _ = env.step(action)
            k += 1
            if te or tr:
                break
        total += time.perf_counter() - t0
        done += k
        if te or tr:
            env.reset()
    return total / steps


def reference_step_us(steps: int) -> float:
    """Mean ``gym.make("CartPole-v1")`` step [us] by :func:`per_step` (action 0; resets excluded)."""
    import gymnasium as gym

    return per_step(gym.make(REFERENCE_ENV), steps, 0) * 1e6


def load_avg() -> list[float] | None:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


# --- a fresh interpreter -------------------------------------------------------------------------
#: run in a fresh interpreter: times ``import <module>`` (+ ``<module>.<call>()``) from inside, the call part
#: by part if the module names its parts (``WARMUP_PARTS`` for ``warmup``: ``warmup((part,))`` each); or, with
#: a module of "-", runs the setup code, then times the timed code. A module counts as absent unless it is a
#: file of its own package's directory: setuptools' editable finder would otherwise find a submodule missing
#: here in the installed checkout (a git worktree would time another tree's kernel). The check imports nothing.
_CHILD = """
import importlib, importlib.util, json, sys, time
from importlib.machinery import PathFinder

def located(name):
    parts = name.split(".")
    spec = importlib.util.find_spec(parts[0])
    for i in range(1, len(parts)):
        if spec is None or spec.submodule_search_locations is None:
            return False
        spec = PathFinder.find_spec(".".join(parts[: i + 1]), list(spec.submodule_search_locations))
    return spec is not None

name, call = sys.argv[1], sys.argv[2]
if name == "-":
    setup, timed = call.split("\\n#--timed--\\n")
    scope = {}
    exec(setup, scope)
    t0 = time.perf_counter()
    exec(timed, scope)
    t2 = time.perf_counter()
    from dopcbf_gym._compiling import wait_for_compiles
    wait_for_compiles()  # not timed: the background compile must not run into the next figure
    print(json.dumps({"absent": False, "seconds": t2 - t0, "call_seconds": t2 - t0}))
    sys.exit(0)
if not located(name):
    print(json.dumps({"absent": True}))
    sys.exit(0)
t0 = time.perf_counter()
mod = importlib.import_module(name)
t1 = time.perf_counter()
parts = {}
if call:
    fn = getattr(mod, call)
    names = getattr(mod, call.upper() + "_PARTS", None)
    if names:  # one call a part, in order, each timed (the same work as one call of every part)
        for part in names:
            tp = time.perf_counter()
            fn((part,))
            parts[part] = time.perf_counter() - tp
    else:
        fn()
t2 = time.perf_counter()
print(json.dumps({"absent": False, "seconds": t2 - t0, "call_seconds": t2 - t1, "parts": parts}))
"""


class ChildTimes(NamedTuple):
    """What a timing child measured [s]: ``import module`` + the call, the call alone, and the call's parts
    (``{part: s}``, in order; empty unless the module names them as ``<CALL>_PARTS``)."""

    seconds: float
    call_seconds: float
    parts: dict[str, float]


def child_env(cache_dir: str) -> dict[str, str]:
    """The environment of a timing child: this ``dopcbf_gym`` first on the path, the cache in
    ``cache_dir`` (``DOPCBF_CACHE_DIR``, and ``NUMBA_CACHE_DIR`` so no other numba cache is used), the default
    compile mode (the ``dopcbf`` command's own ``DOPCBF_JIT=eager`` is not passed on)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    env = {k: v for k, v in os.environ.items() if k != "DOPCBF_JIT"}  # a new user's default compile mode
    return dict(env, PYTHONPATH=path, DOPCBF_CACHE_DIR=cache_dir, NUMBA_CACHE_DIR=cache_dir)


def child_times(module: str, call: str, cache_dir: str, timeout: float = 600.0) -> ChildTimes | None:
    """Seconds a fresh interpreter spends in ``import module`` (then ``module.call()`` if ``call``), measured
    inside the child (no interpreter start-up), of it the seconds in ``module.call()`` alone, and in each of
    its parts (:class:`ChildTimes`); ``None`` if ``module`` does not exist."""
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, module, call],
        env=child_env(cache_dir),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"timing {module}.{call or '<import>'} failed: {tail}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if out["absent"]:
        return None
    parts = {str(k): float(v) for k, v in out.get("parts", {}).items()}
    return ChildTimes(float(out["seconds"]), float(out["call_seconds"]), parts)


def child_seconds(module: str, call: str, cache_dir: str, timeout: float = 600.0) -> float | None:
    """:func:`child_times`' first figure: ``import module`` (+ ``module.call()``) [s]."""
    times = child_times(module, call, cache_dir, timeout)
    return None if times is None else times[0]


def child_code_seconds(setup: str, timed: str, cache_dir: str, timeout: float = 600.0) -> float:
    """Seconds a fresh interpreter spends running ``timed`` after ``setup`` (both Python source)."""
    times = child_times("-", f"{setup}\n#--timed--\n{timed}", cache_dir, timeout)
    assert times is not None
    return times[0]


__all__ = [
    "REFERENCE_ENV",
    "ChildTimes",
    "child_code_seconds",
    "child_env",
    "child_seconds",
    "child_times",
    "load_avg",
    "paired_ratio",
    "per_step",
    "reference_step_us",
    "summary",
]
