"""What ``dopcbf perf`` times, as users run it: the scalar env and the wrapper through ``gym.make``, the
vector env through ``gym.make_vec`` stepping with the full info, steps in which sub-envs reset, a many-road
study; the engine alone beside them as a diagnostic. Every figure beside a CartPole step of the same repeat."""

from __future__ import annotations

import importlib
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from dopcbf_gym.perf import timing as T

ACC_ENV = "dopcbf_gym/GradedACC-v0"
BATCH_SIZES = (1, 16, 256, 1024, 4096)
#: the sizes the reset figures are taken at, and the leader they run (random braking events and traces)
RESET_SIZES = (16, 1024)
RESET_LEADER = "mixed"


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
        # the wrapper's own loops (what an env without a fused step gets), as a diagnostic
        "wrapped_generic": lambda: SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="closed_form", fused=False),
        "make_closed_form": lambda: SafetyFilter(gym.make(ACC_ENV), layer="dopcbf", solver="closed_form"),
    }


def bench_scalar(
    repeats: int,
    steps: int,
    makers: dict[str, Callable[[], Any]] | None = None,
    step_time: Callable[[Any, int, Any], float] = T.per_step,
) -> dict[str, Any]:
    """(a) env step [us], raw and through ``gym.make``; (b) wrapper added time per step [us]; every step time
    also as a paired ratio to the CartPole step of the same repeat. ``makers``/``step_time``: what is timed
    and how (default :func:`scalar_envs`, :func:`~dopcbf_gym.perf.timing.per_step`)."""
    import gymnasium as gym

    makers = scalar_envs() if makers is None else makers
    action = np.array([0.1], dtype=np.float32)
    samples: dict[str, list[float]] = {k: [] for k in ("cartpole", *makers)}
    for _ in range(repeats):
        samples["cartpole"].append(step_time(gym.make(T.REFERENCE_ENV), steps, 0) * 1e6)
        for name, make in makers.items():  # interleaved, so that load changes hit all alike
            samples[name].append(step_time(make(), steps, action) * 1e6)
    out: dict[str, Any] = {f"{k}_us": T.summary(v) for k, v in samples.items()}
    raw = samples.get("env_raw")
    for solver in ("osqp", "closed_form", "generic"):
        if raw is not None and f"wrapped_{solver}" in samples:
            out[f"wrapper_overhead_{solver}_us"] = T.summary(
                [w - r for w, r in zip(samples[f"wrapped_{solver}"], raw, strict=True)]
            )
    out["ratio_to_cartpole"] = {k: T.paired_ratio(samples[k], samples["cartpole"]) for k in makers}
    return out


# --- (c): the vector env, as users make and step it ------------------------------------------------
def make_vector_env(n: int, layer: str | None = "dopcbf", **kwargs: Any) -> Any:
    """``gym.make_vec("dopcbf_gym/GradedACC-v0", num_envs=n, vectorization_mode="vector_entry_point", ...)``."""
    import gymnasium as gym

    import dopcbf_gym  # noqa: F401

    return gym.make_vec(ACC_ENV, num_envs=n, vectorization_mode="vector_entry_point", layer=layer, **kwargs)


def vector_step_time(n: int, steps: int, part: str = "venv") -> float:
    """Mean wall time [s] per env-step of ``n`` sub-envs behind DOp-CBF: ``part="venv"`` ``env.step`` (the
    full info, not read), ``"venv_read"`` also reading every info entry, ``"engine"`` the engine alone."""
    env = make_vector_env(n)
    env.reset(seed=0)
    act = np.full((n, 1), 0.1, dtype=np.float32)
    eng = env.unwrapped.engine
    if part == "engine":
        a64 = act[:, 0].astype(np.float64)

        def step() -> Any:
            return eng.advance(a64)
    elif part == "venv_read":

        def step() -> Any:
            info = env.step(act)[4]
            return len(info) + len(info["safety_filter"]) + len(info["reward_terms"])
    else:

        def step() -> Any:
            return env.step(act)

    for _ in range(3):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return (time.perf_counter() - t0) / steps / n


def _batched_repeat(sizes: Sequence[int], work: int, scalar_steps: int) -> dict[str, float]:
    """One repeat of (c), in order: the CartPole reference, the scalar env + OSQP wrapper, then the
    VectorEnv (info not read, every entry read) and the engine alone at each ``N`` [us per env-step]."""
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    action = np.array([0.1], dtype=np.float32)
    osqp = SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="osqp")
    row = {"cartpole": T.reference_step_us(scalar_steps), "scalar_osqp": T.per_step(osqp, scalar_steps, action) * 1e6}
    for n in sizes:
        steps = max(10, min(2000, work // n))
        for part in ("venv", "venv_read", "engine"):
            row[f"{part}_{n}"] = vector_step_time(n, steps, part) * 1e6
    return row


def bench_batched(
    repeats: int,
    sizes: Sequence[int],
    work: int,
    scalar_steps: int,
    repeat: Callable[[Sequence[int], int, int], dict[str, float]] = _batched_repeat,
) -> dict[str, Any]:
    """(c) the vector env with DOp-CBF (closed form) per env-step [us] at each ``N`` (``env.step``, full info;
    also with every info entry read), the engine alone, the speed-up over the scalar env + OSQP wrapper and the
    ratio to the CartPole step, each paired with the reference measured in the same repeat."""
    rows = [repeat(sizes, work, scalar_steps) for _ in range(repeats)]
    col = {k: [r[k] for r in rows] for k in rows[0]}
    ref, cart = col["scalar_osqp"], col["cartpole"]
    out: dict[str, Any] = {"scalar_osqp_wrapped_us": T.summary(ref), "cartpole_us": T.summary(cart)}
    parts = [p for p in ("venv", "venv_read", "engine") if f"{p}_{sizes[0]}" in col]
    out["per_env_step_us"] = {p: {str(n): T.summary(col[f"{p}_{n}"]) for n in sizes} for p in parts}
    out["speedup_vs_scalar_osqp"] = {str(n): T.paired_ratio(ref, col[f"venv_{n}"]) for n in sizes}
    out["ratio_to_cartpole"] = {p: {str(n): T.paired_ratio(col[f"{p}_{n}"], cart) for n in sizes} for p in parts}
    return out


# --- (d): steps in which sub-envs reset ------------------------------------------------------------
def reset_step_times(n: int, episode: int, steps: int) -> tuple[list[float], list[float]]:
    """Wall times [s] of ``env.step`` in which a sub-env resets and in which none does: ``n`` sub-envs behind
    DOp-CBF, random roads and the mixed leader (constant, braking events, the HWFET trace), episodes of
    ``episode`` steps, the sub-envs' episodes staggered (sub-env ``i`` restarted at step ``i``) so that they
    reset one per step, ``n`` of every ``episode + 1`` steps (NextStep autoreset: the reset runs in the step)."""
    env = make_vector_env(n, max_episode_steps=episode, leader=RESET_LEADER)
    env.reset(seed=0)
    act = np.full((n, 1), 0.1, dtype=np.float32)
    for i in range(n):  # stagger the episodes
        env.step(act)
        mask = np.zeros(n, dtype=bool)
        mask[i] = True
        env.reset(options={"reset_mask": mask})
    with_reset: list[float] = []
    without: list[float] = []
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, _, _, info = env.step(act)
        dt = time.perf_counter() - t0
        (with_reset if bool((info["t"] == 0.0).any()) else without).append(dt)
    return with_reset, without


def bench_resets(repeats: int, sizes: Sequence[int] = RESET_SIZES, steps_per_size: int = 2) -> dict[str, Any]:
    """(d) the median step with a reset and without one [ms] at each ``N`` and their ratio, per repeat paired
    (episodes of ``2 N`` steps: about half the steps reset one sub-env; ``steps_per_size`` episodes timed)."""
    out: dict[str, Any] = {"config": {"leader": RESET_LEADER, "episode": "2 N steps", "layer": "dopcbf"}}
    for n in sizes:
        w_ms, wo_ms = [], []
        for _ in range(repeats):
            w, wo = reset_step_times(n, 2 * n, steps_per_size * 2 * n)
            w_ms.append(1e3 * statistics.median(w))
            wo_ms.append(1e3 * statistics.median(wo))
        out[str(n)] = {
            "with_reset_ms": T.summary(w_ms),
            "without_ms": T.summary(wo_ms),
            "ratio": T.paired_ratio(w_ms, wo_ms),
        }
    return out


# --- (e): many-road study ---------------------------------------------------------------------------
def time_study(study: Callable[..., Any], repeats: int, **kwargs: Any) -> dict[str, Any]:
    """Wall time [s] of ``study(**kwargs)`` over ``repeats`` runs (point it at any study function)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        study(**kwargs)
        times.append(time.perf_counter() - t0)
    return T.summary(times)


def two_layer_study(n_roads: int, steps: int, dt: float = 0.01, layers: Sequence[str] = ("docbf", "dopcbf")) -> dict:
    """The DO-CBF and DOp-CBF runs of the many-road study on the batched engine (P-controller)."""
    from dopcbf_gym.vector.study import batched_road_study

    return {layer: batched_road_study(n_roads, steps, layer=layer, dt=dt) for layer in layers}


def load_study(spec: str) -> Callable[..., Any]:
    """``"package.module:function"`` -> the function (for ``dopcbf perf --study-fn``)."""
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


__all__ = [
    "ACC_ENV",
    "BATCH_SIZES",
    "RESET_LEADER",
    "RESET_SIZES",
    "bench_batched",
    "bench_resets",
    "bench_scalar",
    "bench_study",
    "load_study",
    "make_vector_env",
    "reset_step_times",
    "scalar_envs",
    "time_study",
    "two_layer_study",
    "vector_step_time",
]
