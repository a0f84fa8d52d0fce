"""Speed benchmarks of the scalar env, the safety-filter wrapper, the batched engine, PPO, the
compiled kernel's compile/cache time and a many-road study.

Every figure is measured ``repeats`` times and reported as median, min and max; every
speed-up or ratio is a ratio of two figures measured side by side in the same repeat (paired),
then summarised the same way. The reference is a Gymnasium ``CartPole-v1`` step, timed by the
same loop in every repeat; :data:`TARGETS` are the issue's targets, checked against the
measured medians by :func:`target_rows`. :func:`run_benchmarks` returns a JSON-ready dict;
:func:`format_table` prints it; ``dopcbf perf`` is the command. (Not to be confused with the RL
benchmark ``dopcbf benchmark``, :mod:`dopcbf_gym.rl_benchmark`: this module measures speed only.)
"""

from __future__ import annotations

import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dopcbf_gym.io import atomic_save_figure, atomic_write_json, atomic_write_text

BATCH_SIZES = (1, 16, 256, 1024, 4096)
#: the reference every ratio is taken to (a Gymnasium classic-control env, through ``gym.make``)
REFERENCE_ENV = "CartPole-v1"
ACC_ENV = "dopcbf_gym/GradedACC-v0"
#: the compiled kernel whose compile and cached-load times are measured (``warmup()`` compiles)
KERNEL_MODULE = "dopcbf_gym.kernel"
NO_KERNEL = "n/a (no kernel)"


# --- helpers ------------------------------------------------------------------------------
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


#: the benchmark's JSON writer is the project's one (kept under its old name)
write_json_atomic = atomic_write_json


def _per_step(env, steps: int, action) -> float:
    """Mean wall time [s] of ``env.step(action)`` over ``steps`` steps (resets excluded)."""
    total, done = 0.0, 0
    env.reset(seed=0)
    while done < steps:
        k = 0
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
    """Mean ``gym.make("CartPole-v1")`` step [us] by :func:`_per_step` (action 0; resets excluded)."""
    import gymnasium as gym

    return _per_step(gym.make(REFERENCE_ENV), steps, 0) * 1e6


# --- (a), (b): scalar env and wrapper ---------------------------------------------------------
def scalar_envs() -> dict[str, Callable[[], Any]]:
    """The scalar ACC envs timed side by side with the reference (fresh instances per repeat)."""
    import gymnasium as gym

    import dopcbf_gym  # noqa: F401
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    return {
        "env_raw": lambda: GradedACCEnv(),
        "env_make": lambda: gym.make(ACC_ENV),
        "wrapped_osqp": lambda: SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="osqp"),
        "wrapped_closed_form": lambda: SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="closed_form"),
        "make_closed_form": lambda: SafetyFilter(gym.make(ACC_ENV), layer="dopcbf", solver="closed_form"),
    }


def bench_scalar(repeats: int, steps: int) -> dict[str, Any]:
    """(a) env step [us], raw and through ``gym.make``; (b) wrapper added time per step [us];
    every step time also as a paired ratio to the CartPole step of the same repeat."""
    makers = scalar_envs()
    action = np.array([0.1], dtype=np.float32)
    samples: dict[str, list[float]] = {k: [] for k in ("cartpole", *makers)}
    for _ in range(repeats):
        samples["cartpole"].append(reference_step_us(steps))
        for name, make in makers.items():  # interleaved, so that load changes hit all alike
            samples[name].append(_per_step(make(), steps, action) * 1e6)
    raw = samples["env_raw"]
    out = {f"{k}_us": summary(v) for k, v in samples.items()}
    for solver in ("osqp", "closed_form"):
        out[f"wrapper_overhead_{solver}_us"] = summary(
            [w - r for w, r in zip(samples[f"wrapped_{solver}"], raw, strict=True)]
        )
    out["ratio_to_cartpole"] = {k: paired_ratio(samples[k], samples["cartpole"]) for k in makers}
    out["_samples_us"] = samples
    return out


# --- (c): batched engine ----------------------------------------------------------------------
def _batched_step_time(n: int, steps: int, filt: str | None = "dopcbf", engine_only: bool = False) -> float:
    from dopcbf_gym.vector import GradedACCVectorEnv

    env = GradedACCVectorEnv(n, layer=filt)
    env.reset(seed=0)
    act = np.full((n, 1), 0.1, dtype=np.float32)
    step = (lambda: env.engine.step(act[:, 0].astype(np.float64))) if engine_only else (lambda: env.step(act))
    for _ in range(3):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - t0) / steps / n


def _batched_repeat(sizes: Sequence[int], work: int, scalar_steps: int) -> dict[str, float]:
    """One repeat of (c), in order: the CartPole reference, the scalar env + OSQP wrapper, then
    the VectorEnv and the engine alone at each ``N`` [us per env-step]."""
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    action = np.array([0.1], dtype=np.float32)
    osqp = SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="osqp")
    row = {"cartpole": reference_step_us(scalar_steps), "scalar_osqp": _per_step(osqp, scalar_steps, action) * 1e6}
    for n in sizes:
        steps = max(10, min(2000, work // n))
        row[f"venv_{n}"] = _batched_step_time(n, steps) * 1e6
        row[f"engine_{n}"] = _batched_step_time(n, steps, engine_only=True) * 1e6
    return row


def bench_batched(repeats: int, sizes: Sequence[int], work: int, scalar_steps: int) -> dict[str, Any]:
    """(c) batched VectorEnv with DOp-CBF (closed form) per env-step [us] at each ``N``, the
    engine alone, the speed-up over the scalar env + OSQP wrapper and the ratio to the CartPole
    step (VectorEnv and engine), each paired with the reference measured in the same repeat."""
    rows = [_batched_repeat(sizes, work, scalar_steps) for _ in range(repeats)]
    col = {k: [r[k] for r in rows] for k in rows[0]}
    ref, cart = col["scalar_osqp"], col["cartpole"]
    out: dict[str, Any] = {"scalar_osqp_wrapped_us": summary(ref), "cartpole_us": summary(cart)}
    out["per_env_step_us"] = {str(n): summary(col[f"venv_{n}"]) for n in sizes}
    out["engine_only_us"] = {str(n): summary(col[f"engine_{n}"]) for n in sizes}
    out["speedup_vs_scalar_osqp"] = {str(n): paired_ratio(ref, col[f"venv_{n}"]) for n in sizes}
    out["ratio_to_cartpole"] = {
        part: {str(n): paired_ratio(col[f"{part}_{n}"], cart) for n in sizes} for part in ("venv", "engine")
    }
    return out


# --- (d): PPO throughput ------------------------------------------------------------------------
def scalar_sb3_vecenv(
    num_envs: int, layer: str | None, seed: int, env_kwargs: dict | None = None, solver: str = "osqp"
) -> Any:
    """The scalar baseline: ``DummyVecEnv`` of ``Monitor(SafetyFilter(gym.make(...)))`` (``layer=None``: no filter)."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    import dopcbf_gym  # noqa: F401
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    def make() -> Any:
        env = gym.make("dopcbf_gym/GradedACC-v0", **dict(env_kwargs or {}))
        return Monitor(env if layer is None else SafetyFilter(env, layer=layer, solver=solver))

    vec = DummyVecEnv([make for _ in range(num_envs)])
    vec.seed(seed)
    return vec


def _ppo(vec, seed: int, n_steps: int):
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    return PPO("MlpPolicy", vec, n_steps=n_steps, batch_size=64, n_epochs=4, seed=seed, device="cpu", verbose=0)


def train_vecenvs(num_envs: int) -> dict[str, Callable[[], Any]]:
    """The SB3 VecEnvs PPO is timed on: the batched engine and a ``DummyVecEnv`` of scalar envs,
    with and without the DOp-CBF filter (batched: closed form; scalar: closed form and OSQP)."""
    from dopcbf_gym.vector import make_sb3_vecenv

    return {
        "batched_dopcbf": lambda: make_sb3_vecenv(num_envs, "dopcbf", 0),
        "batched_nofilter": lambda: make_sb3_vecenv(num_envs, None, 0),
        "scalar_dopcbf_closed_form": lambda: scalar_sb3_vecenv(num_envs, "dopcbf", 0, solver="closed_form"),
        "scalar_dopcbf_osqp": lambda: scalar_sb3_vecenv(num_envs, "dopcbf", 0, solver="osqp"),
        "scalar_nofilter": lambda: scalar_sb3_vecenv(num_envs, None, 0),
    }


@functools.cache
def _timed_vecenv_class() -> type:
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class TimedVecEnv(VecEnvWrapper):
        """Passes everything through; ``env_seconds`` sums the wall time of ``reset``,
        ``step_async`` and ``step_wait`` (the env and its filter, autoresets included)."""

        env_seconds = 0.0

        def _timed(self, fn: Callable[..., Any], *args: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                self.env_seconds += time.perf_counter() - t0

        def reset(self) -> Any:
            return self._timed(self.venv.reset)

        def step_async(self, actions: Any) -> None:
            self._timed(self.venv.step_async, actions)

        def step_wait(self) -> Any:
            return self._timed(self.venv.step_wait)

    return TimedVecEnv


def timed_vecenv(venv: Any) -> Any:
    """``venv`` in an SB3 ``VecEnvWrapper`` whose ``env_seconds`` is the time spent inside it."""
    return _timed_vecenv_class()(venv)


def train_once(make: Callable[[], Any], total_steps: int, n_steps: int) -> dict[str, float]:
    """One PPO ``learn(total_steps)`` on ``make()``: env steps/s and the share of the
    ``learn()`` wall time spent inside the env (+filter). The env is stepped once before, so
    that a first-call cost (a JIT compile) is not counted as training time."""
    vec = timed_vecenv(make())
    vec.reset()
    vec.step(np.stack([vec.action_space.sample() for _ in range(vec.num_envs)]))
    vec.env_seconds = 0.0
    model = _ppo(vec, 0, n_steps)
    t0 = time.perf_counter()
    model.learn(total_steps)
    wall = time.perf_counter() - t0
    return {"steps_per_s": model.num_timesteps / wall, "env_share": vec.env_seconds / wall}


def _bench_ppo_size(repeats: int, total_steps: int, num_envs: int) -> dict[str, Any]:
    n_steps = max(16, total_steps // num_envs // 2)
    cases = train_vecenvs(num_envs)
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in cases}
    for _ in range(repeats):
        for name, make in cases.items():  # interleaved, so that load changes hit all alike
            runs[name].append(train_once(make, total_steps, n_steps))
    out: dict[str, Any] = {}
    for name, rs in runs.items():
        out[f"{name}_steps_per_s"] = summary([r["steps_per_s"] for r in rs])
        out[f"{name}_env_share"] = summary([r["env_share"] for r in rs])
    rate = {k: [r["steps_per_s"] for r in rs] for k, rs in runs.items()}
    out["speedup_batched_vs_scalar_nofilter"] = paired_ratio(rate["batched_nofilter"], rate["scalar_nofilter"])
    out["speedup_batched_vs_scalar_dopcbf"] = paired_ratio(rate["batched_dopcbf"], rate["scalar_dopcbf_osqp"])
    out["config"] = {"total_steps": total_steps, "num_envs": num_envs, "n_steps": n_steps, "n_epochs": 4}
    return out


def bench_ppo(repeats: int, total_steps: int, env_counts: Sequence[int] = (16,)) -> dict[str, Any]:
    """(d) PPO env steps per second and the share of training time inside the env (+filter) on
    each of :func:`train_vecenvs`, for each number of parallel envs."""
    return {str(n): _bench_ppo_size(repeats, total_steps, n) for n in env_counts}


# --- (e): many-road study -----------------------------------------------------------------------
def time_study(study: Callable[..., Any], repeats: int, **kwargs: Any) -> dict[str, Any]:
    """Wall time [s] of ``study(**kwargs)`` over ``repeats`` runs (point it at any study function)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        study(**kwargs)
        times.append(time.perf_counter() - t0)
    return summary(times)


def two_layer_study(n_roads: int, steps: int, dt: float = 0.01, layers: Sequence[str] = ("docbf", "dopcbf")) -> dict:
    """The DO-CBF and DOp-CBF runs of the many-road study on the batched engine (P-controller)."""
    from dopcbf_gym.vector.study import batched_road_study

    return {layer: batched_road_study(n_roads, steps, layer=layer, dt=dt) for layer in layers}


def load_study(spec: str) -> Callable[..., Any]:
    """``"package.module:function"`` -> the function (for ``dopcbf perf --study-fn``)."""
    import importlib

    if not isinstance(spec, str) or ":" not in spec:
        raise ValueError(f"study function must be given as 'module:function', got {spec!r}")
    mod, _, name = spec.partition(":")
    fn = getattr(importlib.import_module(mod), name, None)
    if not callable(fn):
        raise ValueError(f"{spec!r} is not a callable")
    return fn


def bench_study(
    repeats: int,
    n_roads: int,
    steps: int,
    study: Callable[..., Any] | None = None,
    study_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """(e) wall time of a many-road study (target: < 60 s at 1000 roads x 10,000 steps x 2 layers).

    Default: :func:`two_layer_study` on the batched engine with ``n_roads`` and ``steps``; pass
    ``study`` (and ``study_kwargs``, used instead of the sizes) to time another study function.
    """
    if study is None:
        out = time_study(two_layer_study, repeats, n_roads=n_roads, steps=steps)
        out["env_steps"] = 2 * n_roads * steps
        out["us_per_env_step"] = out["median"] / out["env_steps"] * 1e6
        out["config"] = {"n_roads": n_roads, "steps": steps, "dt": 0.01, "layers": ["docbf", "dopcbf"]}
        return out
    kw = dict(study_kwargs or {})
    out = time_study(study, repeats, **kw)
    out["config"] = {"study": f"{study.__module__}:{study.__qualname__}", "kwargs": kw}
    return out


# --- (f): compile and cached-load time of the compiled kernel, import time ----------------------
#: run in a fresh interpreter: times ``import <module>`` (+ ``<module>.<call>()``) from inside.
#: A module counts as absent unless it is a file of its own package's directory: setuptools'
#: editable finder would otherwise find a submodule missing here in the installed checkout
#: (a git worktree would time another tree's kernel). The check imports nothing.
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
if not located(name):
    print(json.dumps({"absent": True}))
    sys.exit(0)
t0 = time.perf_counter()
mod = importlib.import_module(name)
t1 = time.perf_counter()
if call:
    getattr(mod, call)()
t2 = time.perf_counter()
print(json.dumps({"absent": False, "seconds": t2 - t0, "call_seconds": t2 - t1}))
"""


def _child_env(cache_dir: str) -> dict[str, str]:
    """The environment of a timing child: this ``dopcbf_gym`` first on the path, the cache in
    ``cache_dir`` (``DOPCBF_CACHE_DIR``, and ``NUMBA_CACHE_DIR`` so no other numba cache is used)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, PYTHONPATH=path, DOPCBF_CACHE_DIR=cache_dir, NUMBA_CACHE_DIR=cache_dir)


def child_seconds(module: str, call: str, cache_dir: str, timeout: float = 600.0) -> float | None:
    """Seconds a fresh interpreter spends in ``import module`` (then ``module.call()`` if ``call``),
    measured inside the child (no interpreter start-up); ``None`` if ``module`` does not exist."""
    times = child_times(module, call, cache_dir, timeout)
    return None if times is None else times[0]


def child_times(module: str, call: str, cache_dir: str, timeout: float = 600.0) -> tuple[float, float] | None:
    """:func:`child_seconds` and, of it, the seconds in ``module.call()`` alone (after the import)."""
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, module, call],
        env=_child_env(cache_dir),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"timing {module}.{call or '<import>'} failed: {tail}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return None if out["absent"] else (float(out["seconds"]), float(out["call_seconds"]))


def _kernel_times(cache_dir: str) -> dict[str, Any]:
    """The kernel's first import + ``warmup()`` in the empty ``cache_dir`` (compiles), then the
    same again (loads the cache) [s]; or ``{"status": why not}``."""
    try:
        first = child_times(KERNEL_MODULE, "warmup", cache_dir)
        if first is None:
            return {"status": NO_KERNEL}
        cached = child_times(KERNEL_MODULE, "warmup", cache_dir)
        assert cached is not None
        return {"first_s": first[0], "cached_s": cached[0], "compile_s": first[1], "load_s": cached[1]}
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        return {"status": f"failed: {exc}"}


def _compile_repeat() -> dict[str, Any]:
    """One repeat of (f) in a fresh empty cache directory: the kernel's times, then a plain
    ``import dopcbf_gym`` (with the cache the kernel left, as a user's second session has)."""
    with tempfile.TemporaryDirectory(prefix="dopcbf-cache-") as cache:
        row = _kernel_times(cache)
        row["import_s"] = child_seconds("dopcbf_gym", "", cache)
        return row


def bench_compile(repeats: int) -> dict[str, Any]:
    """(f) compile time (first import + ``warmup()`` with an empty cache), cached-load time
    (the same with that cache) of :data:`KERNEL_MODULE`, and ``import dopcbf_gym`` [s];
    ``status`` is :data:`NO_KERNEL` when the module does not exist, or why the timing failed."""
    rows = [_compile_repeat() for _ in range(repeats)]
    out: dict[str, Any] = {"module": KERNEL_MODULE, "import_s": summary([r["import_s"] for r in rows])}
    if bad := next((r["status"] for r in rows if "status" in r), None):
        return {**out, "status": bad}
    out.update({k: summary([r[k] for r in rows]) for k in ("first_s", "cached_s", "compile_s", "load_s")})
    return {**out, "status": "measured"}


# --- PPO learning curves: batched vs scalar -------------------------------------------------------
def ppo_curves(
    out_dir: str, total_steps: int = 40_000, num_envs: int = 8, seed: int = 0, layer: str = "dopcbf"
) -> dict[str, Any]:
    """Train PPO on the scalar baseline and on the batched engine (same seeds); save CSV + PNG curves."""
    from stable_baselines3.common.callbacks import BaseCallback

    from dopcbf_gym.vector import make_sb3_vecenv

    class Curve(BaseCallback):
        rows: list[tuple[int, float, float]]

        def _init_callback(self) -> None:
            self.rows = []

        def _on_rollout_end(self) -> None:
            buf = self.model.ep_info_buffer
            if buf:
                self.rows.append((self.num_timesteps, float(np.mean([e["r"] for e in buf])), time.perf_counter()))

        def _on_step(self) -> bool:
            return True

    # closed form in both: the same solution as OSQP (tests), so only the engine differs
    makers = {
        "scalar": lambda: scalar_sb3_vecenv(num_envs, layer, seed, solver="closed_form"),
        "batched": lambda: make_sb3_vecenv(num_envs, layer, seed),
    }
    result: dict[str, Any] = {}
    curves = {}
    for name, make in makers.items():
        model = _ppo(make(), seed, 256)
        cb = Curve()
        t0 = time.perf_counter()
        model.learn(total_steps, callback=cb)
        wall = time.perf_counter() - t0
        curves[name] = cb.rows
        result[name] = {
            "final_ep_rew_mean": cb.rows[-1][1] if cb.rows else None,
            "wall_s": wall,
            "steps_per_s": model.num_timesteps / wall,
        }
    csv_path = os.path.join(out_dir, "ppo_curves.csv")
    lines = [f"{name},{ts},{r:.6f}\n" for name, rows in curves.items() for ts, r, _ in rows]
    atomic_write_text(csv_path, "engine,timesteps,ep_rew_mean\n" + "".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    styles: dict[str, dict[str, Any]] = {"scalar": {"lw": 3.0, "alpha": 0.6}, "batched": {"lw": 1.5, "ls": "--"}}
    for name, rows in curves.items():
        if rows:
            ax.plot(
                [r[0] for r in rows],
                [r[1] for r in rows],
                label=f"{name} ({result[name]['steps_per_s']:.0f} steps/s)",
                **styles[name],
            )
    ax.set_xlabel("env steps")
    if not any(curves.values()):
        ax.text(0.5, 0.5, "no finished episodes yet", ha="center", transform=ax.transAxes)
    ax.set_ylabel("ep_rew_mean")
    ax.set_title(f"PPO, {layer} filter, {num_envs} envs, seed {seed}")
    if any(curves.values()):
        ax.legend()
    fig.tight_layout()
    png = os.path.join(out_dir, "ppo_curves.png")
    atomic_save_figure(fig, png, dpi=120)
    plt.close(fig)
    result["csv"], result["png"] = csv_path, png
    a, b = result["scalar"]["final_ep_rew_mean"], result["batched"]["final_ep_rew_mean"]
    result["final_return_diff"] = None if a is None or b is None else b - a
    result["speedup_batched_vs_scalar"] = result["batched"]["steps_per_s"] / result["scalar"]["steps_per_s"]
    result["config"] = {"total_steps": total_steps, "num_envs": num_envs, "seed": seed, "layer": layer}
    return result


# --- the targets -------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """A target on the median of the summary at ``path`` in the results: ``<= bound``
    (``< bound`` if ``strict``); ``unit`` is how it prints ("x": a ratio, "s", "%": a share)."""

    figure: str
    path: tuple[str, ...]
    bound: float
    unit: str = "x"
    strict: bool = False

    def met(self, value: float) -> bool:
        return value < self.bound if self.strict else value <= self.bound

    def text(self) -> str:
        return f"{'<' if self.strict else '<='} {_fmt_value(self.bound, self.unit)}"


def _batched_targets() -> tuple[Target, ...]:
    bounds = {"1": 1.0, "16": 0.15, "1024": 0.04}
    parts = {"venv": "VectorEnv step / N", "engine": "engine only"}
    return tuple(
        Target(f"batched DOp-CBF, {label}, N={n} / CartPole step", ("batched", "ratio_to_cartpole", part, n), bound)
        for n, bound in bounds.items()
        for part, label in parts.items()
    )


TARGETS: tuple[Target, ...] = (
    Target(
        "scalar env + closed-form filter (gym.make) / CartPole step",
        ("scalar", "ratio_to_cartpole", "make_closed_form"),
        1.5,
    ),
    *_batched_targets(),
    Target("kernel compile: warmup() after its import, empty cache", ("compile", "compile_s"), 5.0, "s"),
    Target("kernel cached load: warmup() after its import, same cache", ("compile", "load_s"), 0.5, "s"),
    Target(
        "PPO, batched DOp-CBF, 16 envs: share of learn() time in env",
        ("ppo", "16", "batched_dopcbf_env_share"),
        0.05,
        "%",
        strict=True,
    ),
)


def _lookup(res: dict[str, Any], path: Sequence[str]) -> Any:
    node: Any = res
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def _fmt_value(x: float, unit: str) -> str:
    if unit == "%":
        return f"{100 * x:.1f} %"
    if unit == "s":
        return f"{x:.2f} s"
    return f"{x:.3f}x"


def _not_measured(res: dict[str, Any], path: Sequence[str]) -> str:
    """Why a target has no figure: its section's status (e.g. no kernel), or not measured."""
    status = _lookup(res, (path[0], "status"))
    return status if isinstance(status, str) and status != "measured" else "not measured"


def _measured(s: dict[str, Any], unit: str) -> str:
    lo, hi = (_fmt_value(s[k], unit) for k in ("min", "max"))
    return f"{_fmt_value(s['median'], unit)} [{lo}, {hi}]"


def target_rows(res: dict[str, Any], targets: Sequence[Target] = TARGETS) -> list[dict[str, str]]:
    """Each target with the measured median (and [min, max]) and whether the median meets it."""
    rows = []
    for t in targets:
        s = _lookup(res, t.path)
        row = {"figure": t.figure, "target": t.text()}
        if isinstance(s, dict) and "median" in s:
            row.update(measured=_measured(s, t.unit), met="yes" if t.met(s["median"]) else "no")
        else:
            row.update(measured=_not_measured(res, t.path), met="n/a")
        rows.append(row)
    return rows


# --- everything -----------------------------------------------------------------------------------
FIGURES = ("scalar", "batched", "ppo", "compile", "study", "curves")
DEFAULT_FIGURES = ("scalar", "batched", "ppo", "compile", "study")


def _meta(repeats: int, quick: bool) -> dict[str, Any]:
    import gymnasium

    return {
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_avg": _load_avg(),
        "repeats": repeats,
        "quick": quick,
    }


def _load_avg() -> list[float] | None:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def _jobs(
    repeats: int, quick: bool, out_dir: str, study: Callable[..., Any] | None, study_kwargs: dict[str, Any] | None
) -> dict[str, Callable[[], Any]]:
    """Each figure's measurement at the full or the ``quick`` sizes."""
    return {
        "scalar": lambda: bench_scalar(repeats, 300 if quick else 3000),
        "batched": lambda: bench_batched(
            repeats, (1, 16, 1024) if quick else BATCH_SIZES, 500 if quick else 400_000, 300 if quick else 2000
        ),
        "ppo": lambda: bench_ppo(1 if quick else max(1, min(repeats, 2)), 1024 if quick else 8192, (16,)),
        "compile": lambda: bench_compile(1 if quick else max(1, min(repeats, 3))),
        "study": lambda: bench_study(
            1 if quick else max(1, min(repeats, 3)),
            100 if quick else 1000,
            200 if quick else 10_000,
            study=study,
            study_kwargs=study_kwargs,
        ),
        "curves": lambda: ppo_curves(out_dir, total_steps=2048 if quick else 40_000),
    }


def run_benchmarks(
    figures: Sequence[str] = DEFAULT_FIGURES,
    repeats: int = 5,
    quick: bool = False,
    out_dir: str = "results/perf",
    progress: bool = True,
    study: Callable[..., Any] | None = None,
    study_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the chosen figures; ``quick`` shrinks every size and at most 2 repeats (a smoke run,
    not the figures)."""
    from tqdm import tqdm

    if bad := [f for f in figures if f not in FIGURES]:
        raise ValueError(f"unknown figure {bad[0]!r}; choose from {FIGURES}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    repeats = min(repeats, 2) if quick else repeats
    res: dict[str, Any] = {"meta": _meta(repeats, quick)}
    jobs = _jobs(repeats, quick, out_dir, study, study_kwargs)
    for f in tqdm(list(figures), desc="perf", disable=not progress):
        res[f] = jobs[f]()
    res["meta"]["load_avg_end"] = _load_avg()
    return res


# --- the tables -----------------------------------------------------------------------------------
def _fmt(s: dict[str, Any], unit: str = "", digits: int = 2) -> str:
    return f"{s['median']:.{digits}f}{unit} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def _md_table(rows: Sequence[Sequence[str]]) -> list[str]:
    """Markdown lines of ``rows`` (the first is the header), first column padded."""
    w = max(len(r[0]) for r in rows)
    head = rows[0]
    lines = ["| " + " | ".join([f"{head[0]:<{w}}", *head[1:]]) + " |"]
    lines.append("| " + " | ".join(["-" * w, *(["---"] * (len(head) - 1))]) + " |")
    lines += ["| " + " | ".join([f"{r[0]:<{w}}", *r[1:]]) + " |" for r in rows[1:]]
    return lines


def _meta_lines(meta: dict[str, Any] | None) -> list[str]:
    if not meta:
        return []

    def load(xs: Any) -> str:
        return "n/a" if not xs else ", ".join(f"{x:.1f}" for x in xs)

    end = f", {load(meta['load_avg_end'])} at the end" if "load_avg_end" in meta else ""
    return [
        f"Measured {meta.get('time_utc')} on {meta.get('cpu_count')} cores (load average "
        f"{load(meta.get('load_avg'))} at the start{end}), {meta.get('repeats')} repeats"
        f"{' (quick sizes)' if meta.get('quick') else ''}; generated by `dopcbf perf`. Reference: a "
        f'`gym.make("{REFERENCE_ENV}")` step (gymnasium {meta.get("gymnasium", "n/a")}), timed by the same '
        "loop in every repeat; ratios are paired per repeat, median [min, max].",
        "",
    ]


def _targets_lines(res: dict[str, Any]) -> list[str]:
    rows = [("figure", "target", "measured median [min, max]", "met")]
    rows += [(r["figure"], r["target"], r["measured"], r["met"]) for r in target_rows(res)]
    return ["### Targets", "", *_md_table(rows), ""]


SCALAR_LABELS = {
    "env_raw": "env step, raw",
    "env_make": "env step, gym.make",
    "wrapped_osqp": "env + OSQP wrapper",
    "wrapped_closed_form": "env + closed-form wrapper",
    "make_closed_form": "gym.make env + closed-form filter",
}
TRAIN_LABELS = {
    "batched_dopcbf": "batched engine, DOp-CBF (closed form)",
    "batched_nofilter": "batched engine, no filter",
    "scalar_dopcbf_closed_form": "DummyVecEnv of scalar envs, DOp-CBF (closed form)",
    "scalar_dopcbf_osqp": "DummyVecEnv of scalar envs, DOp-CBF (OSQP)",
    "scalar_nofilter": "DummyVecEnv of scalar envs, no filter",
}


def _scalar_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    rows = []
    if "cartpole_us" in s:
        rows.append((f"(a) reference: {REFERENCE_ENV} step, gym.make [us]", _fmt(s["cartpole_us"])))
    rows += [
        ("(a) env step, raw [us]", _fmt(s["env_raw_us"])),
        ("(a) env step, gym.make [us]", _fmt(s["env_make_us"])),
        ("(b) wrapper added time, OSQP [us]", _fmt(s["wrapper_overhead_osqp_us"])),
        ("(b) wrapper added time, closed form [us]", _fmt(s["wrapper_overhead_closed_form_us"])),
        ("    env + OSQP wrapper step [us]", _fmt(s["wrapped_osqp_us"])),
    ]
    if "make_closed_form_us" in s:
        rows.append(("    gym.make env + closed-form filter step [us]", _fmt(s["make_closed_form_us"])))
    for name, r in s.get("ratio_to_cartpole", {}).items():
        rows.append((f"    {SCALAR_LABELS.get(name, name)} / CartPole step [x]", _fmt(r, digits=3)))
    return rows


def _batched_rows(b: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [("(c) scalar env + OSQP wrapper (same run) [us]", _fmt(b["scalar_osqp_wrapped_us"]))]
    if "cartpole_us" in b:
        rows.append((f"(c) reference: {REFERENCE_ENV} step (same run) [us]", _fmt(b["cartpole_us"])))
    ratio = b.get("ratio_to_cartpole", {})
    for n, st in b["per_env_step_us"].items():
        rows.append((f"(c) batched DOp-CBF VectorEnv, N={n} [us/env-step]", _fmt(st, digits=3)))
        rows.append((f"    engine only, N={n} [us/env-step]", _fmt(b["engine_only_us"][n], digits=3)))
        rows.append((f"    speed-up vs scalar+OSQP, N={n} [x]", _fmt(b["speedup_vs_scalar_osqp"][n], digits=1)))
        for part, label in (("venv", "VectorEnv"), ("engine", "engine")):
            if n in ratio.get(part, {}):
                rows.append((f"    {label} / CartPole step, N={n} [x]", _fmt(ratio[part][n], digits=3)))
    return rows


def _study_rows(st: dict[str, Any]) -> list[tuple[str, str]]:
    c = st["config"]
    if "study" in c:
        return [(f"(e) study {c['study']} {c['kwargs']} [s]", _fmt(st))]
    return [
        (f"(e) study {c['n_roads']} roads x {c['steps']} steps x 2 layers [s]", _fmt(st)),
        ("    per env-step [us]", f"{st['us_per_env_step']:.3f}"),
    ]


def _curves_rows(cu: dict[str, Any]) -> list[tuple[str, str]]:
    rows = []
    for name in ("scalar", "batched"):
        fr = cu[name]["final_ep_rew_mean"]
        rows.append((f"PPO curve {name}: final ep_rew_mean", "n/a" if fr is None else f"{fr:.2f}"))
    rows.append(("PPO curve speed-up batched/scalar [x]", f"{cu['speedup_batched_vs_scalar']:.2f}"))
    return rows


def _figures_lines(res: dict[str, Any]) -> list[str]:
    makers = {"scalar": _scalar_rows, "batched": _batched_rows, "study": _study_rows, "curves": _curves_rows}
    rows: list[tuple[str, str]] = [r for key, rows_of in makers.items() if key in res for r in rows_of(res[key])]
    return ["### Figures", "", *_md_table([("figure", "median [min, max]"), *rows]), ""] if rows else []


def _training_lines(ppo: dict[str, Any]) -> list[str]:
    """One row per VecEnv and size: env steps/s and the share of ``learn()`` time in the env."""
    rows = [("PPO on", "n_envs", "env steps/s", "share of learn() time in env (+filter)")]
    notes = []
    for ne, p in ppo.items():
        for key in (k.removesuffix("_steps_per_s") for k in p if k.endswith("_steps_per_s")):
            share = p.get(f"{key}_env_share")
            shown = "n/a" if share is None else _measured(share, "%")
            rows.append((TRAIN_LABELS.get(key, key), ne, _fmt(p[f"{key}_steps_per_s"], digits=0), shown))
        cfg = p.get("config", {})
        notes.append(
            f"{ne} envs: PPO n_steps={cfg.get('n_steps')}, batch 64, n_epochs={cfg.get('n_epochs')}, "
            f"{cfg.get('total_steps')} env steps per run; share: time in the VecEnv's reset/step_async/step_wait "
            "over learn()'s wall time."
        )
    return ["### Training throughput", "", *_md_table(rows), "", " ".join(notes), ""]


def _compile_lines(c: dict[str, Any]) -> list[str]:
    """Compile and cached-load time of the kernel, and ``import dopcbf_gym`` [s]."""
    status = c.get("status", "not measured")
    labels = {
        "first_s": f"`import {c.get('module')}; warmup()`, empty cache (compiles) [s]",
        "cached_s": f"`import {c.get('module')}; warmup()`, same cache (cached load) [s]",
        "compile_s": "of which `warmup()`, empty cache: compiling every kernel [s]",
        "load_s": "of which `warmup()`, same cache: loading every kernel [s]",
        "import_s": "`import dopcbf_gym` [s]",
    }
    rows = [(label, _fmt(c[k], digits=3) if k in c else status) for k, label in labels.items()]
    head = "### Compile and import time (fresh interpreter per figure, timed from inside it)"
    return [head, "", *_md_table([("figure", "median [min, max]"), *rows]), ""]


def format_table(res: dict[str, Any]) -> str:
    """Markdown of the figures (median [min, max] over repeats): the targets, every figure, the
    training throughput and the compile times, under a line with the date, load and repeats."""
    lines = _meta_lines(res.get("meta")) + _targets_lines(res) + _figures_lines(res)
    if "ppo" in res:
        lines += _training_lines(res["ppo"])
    if "compile" in res:
        lines += _compile_lines(res["compile"])
    return "\n".join(lines).rstrip("\n")
