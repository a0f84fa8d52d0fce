"""Speed benchmarks of the scalar env, the safety-filter wrapper, the batched engine, PPO and a many-road study.

Every figure is measured ``repeats`` times and reported as median, min and max; every
speed-up is a ratio of two figures measured side by side in the same repeat (paired), then
summarised the same way. :func:`run_benchmarks` returns a JSON-ready dict;
:func:`format_table` prints it; ``dopcbf perf`` is the command. (Not to be confused with the RL
benchmark ``dopcbf benchmark``, :mod:`dopcbf_gym.rl_benchmark`: this module measures speed only.)
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from dopcbf_gym.io import atomic_save_figure, atomic_write_json, atomic_write_text

BATCH_SIZES = (1, 16, 256, 1024, 4096)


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


# --- (a), (b): scalar env and wrapper ---------------------------------------------------------
def scalar_envs() -> dict[str, Callable[[], Any]]:
    """The scalar envs timed side by side (fresh instances per repeat)."""
    import gymnasium as gym

    import dopcbf_gym  # noqa: F401
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    return {
        "env_raw": lambda: GradedACCEnv(),
        "env_make": lambda: gym.make("dopcbf_gym/GradedACC-v0"),
        "wrapped_osqp": lambda: SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="osqp"),
        "wrapped_closed_form": lambda: SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="closed_form"),
    }


def bench_scalar(repeats: int, steps: int) -> dict[str, Any]:
    """(a) env step [us], raw and through ``gym.make``; (b) wrapper added time per step [us]."""
    makers = scalar_envs()
    action = np.array([0.1], dtype=np.float32)
    samples: dict[str, list[float]] = {k: [] for k in makers}
    for _ in range(repeats):
        for name, make in makers.items():  # interleaved, so that load changes hit all alike
            samples[name].append(_per_step(make(), steps, action) * 1e6)
    raw = samples["env_raw"]
    out = {f"{k}_us": summary(v) for k, v in samples.items()}
    for solver in ("osqp", "closed_form"):
        out[f"wrapper_overhead_{solver}_us"] = summary(
            [w - r for w, r in zip(samples[f"wrapped_{solver}"], raw, strict=True)]
        )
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


def bench_batched(repeats: int, sizes: Sequence[int], work: int, scalar_steps: int) -> dict[str, Any]:
    """(c) batched VectorEnv with DOp-CBF (closed form) per env-step [us] at each ``N``, and the
    speed-up over the scalar env + OSQP wrapper measured in the same repeat."""
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    action = np.array([0.1], dtype=np.float32)
    ref: list[float] = []
    venv: dict[int, list[float]] = {n: [] for n in sizes}
    eng: dict[int, list[float]] = {n: [] for n in sizes}
    for _ in range(repeats):
        ref.append(_per_step(SafetyFilter(GradedACCEnv(), layer="dopcbf", solver="osqp"), scalar_steps, action) * 1e6)
        for n in sizes:
            steps = max(10, min(2000, work // n))
            venv[n].append(_batched_step_time(n, steps) * 1e6)
            eng[n].append(_batched_step_time(n, steps, engine_only=True) * 1e6)
    out: dict[str, Any] = {"scalar_osqp_wrapped_us": summary(ref), "per_env_step_us": {}, "engine_only_us": {}}
    out["speedup_vs_scalar_osqp"] = {}
    for n in sizes:
        out["per_env_step_us"][str(n)] = summary(venv[n])
        out["engine_only_us"][str(n)] = summary(eng[n])
        out["speedup_vs_scalar_osqp"][str(n)] = paired_ratio(ref, venv[n])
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


def bench_ppo(repeats: int, total_steps: int, env_counts: Sequence[int] = (8, 64)) -> dict[str, Any]:
    """(d) PPO env steps per second, scalar (DummyVecEnv, OSQP filter) vs batched (closed form),
    for each number of parallel envs (the batched engine pays off when the env, not the policy,
    dominates: many envs)."""
    from dopcbf_gym.vector import make_sb3_vecenv

    out: dict[str, Any] = {}
    for num_envs in env_counts:
        n_steps = max(16, total_steps // num_envs // 2)
        cases = {
            "scalar_nofilter": lambda n=num_envs: scalar_sb3_vecenv(n, None, 0),
            "scalar_dopcbf_osqp": lambda n=num_envs: scalar_sb3_vecenv(n, "dopcbf", 0, solver="osqp"),
            "batched_nofilter": lambda n=num_envs: make_sb3_vecenv(n, None, 0),
            "batched_dopcbf": lambda n=num_envs: make_sb3_vecenv(n, "dopcbf", 0),
        }
        samples: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(repeats):
            for name, make in cases.items():
                model = _ppo(make(), 0, n_steps)
                t0 = time.perf_counter()
                model.learn(total_steps)
                samples[name].append(model.num_timesteps / (time.perf_counter() - t0))
        o: dict[str, Any] = {f"{k}_steps_per_s": summary(v) for k, v in samples.items()}
        o["speedup_batched_vs_scalar_nofilter"] = paired_ratio(samples["batched_nofilter"], samples["scalar_nofilter"])
        o["speedup_batched_vs_scalar_dopcbf"] = paired_ratio(samples["batched_dopcbf"], samples["scalar_dopcbf_osqp"])
        o["config"] = {"total_steps": total_steps, "num_envs": num_envs, "n_steps": n_steps, "n_epochs": 4}
        out[str(num_envs)] = o
    return out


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


# --- everything -----------------------------------------------------------------------------------
FIGURES = ("scalar", "batched", "ppo", "study", "curves")


def run_benchmarks(
    figures: Sequence[str] = ("scalar", "batched", "ppo", "study"),
    repeats: int = 5,
    quick: bool = False,
    out_dir: str = "results/perf",
    progress: bool = True,
    study: Callable[..., Any] | None = None,
    study_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run the chosen figures; ``quick`` shrinks every size (for a smoke run, not for the figures)."""
    from tqdm import tqdm

    if bad := [f for f in figures if f not in FIGURES]:
        raise ValueError(f"unknown figure {bad[0]!r}; choose from {FIGURES}")
    if not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats must be an int >= 1, got {repeats!r}")
    res: dict[str, Any] = {
        "meta": {
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "machine": platform.machine(),
            "cpu_count": os.cpu_count(),
            "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "repeats": repeats,
            "quick": quick,
        }
    }
    jobs = {
        "scalar": lambda: bench_scalar(repeats, 300 if quick else 3000),
        "batched": lambda: bench_batched(
            repeats, (1, 16, 256) if quick else BATCH_SIZES, 20_000 if quick else 400_000, 300 if quick else 2000
        ),
        "ppo": lambda: bench_ppo(
            1 if quick else max(1, min(repeats, 2)), 1024 if quick else 8192, (8,) if quick else (8, 64)
        ),
        "study": lambda: bench_study(
            1 if quick else max(1, min(repeats, 3)),
            100 if quick else 1000,
            200 if quick else 10_000,
            study=study,
            study_kwargs=study_kwargs,
        ),
        "curves": lambda: ppo_curves(out_dir, total_steps=2048 if quick else 40_000),
    }
    for f in tqdm(list(figures), desc="perf", disable=not progress):
        res[f] = jobs[f]()
    return res


def _fmt(s: dict[str, Any], unit: str = "", digits: int = 2) -> str:
    return f"{s['median']:.{digits}f}{unit} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def format_table(res: dict[str, Any]) -> str:
    """Markdown table of the figures: median [min, max] over repeats."""
    rows = [("figure", "median [min, max]")]
    if "scalar" in res:
        s = res["scalar"]
        rows += [
            ("(a) env step, raw [us]", _fmt(s["env_raw_us"])),
            ("(a) env step, gym.make [us]", _fmt(s["env_make_us"])),
            ("(b) wrapper added time, OSQP [us]", _fmt(s["wrapper_overhead_osqp_us"])),
            ("(b) wrapper added time, closed form [us]", _fmt(s["wrapper_overhead_closed_form_us"])),
            ("    env + OSQP wrapper step [us]", _fmt(s["wrapped_osqp_us"])),
        ]
    if "batched" in res:
        b = res["batched"]
        rows.append(("(c) scalar env + OSQP wrapper (same run) [us]", _fmt(b["scalar_osqp_wrapped_us"])))
        for n, st in b["per_env_step_us"].items():
            rows.append((f"(c) batched DOp-CBF VectorEnv, N={n} [us/env-step]", _fmt(st, digits=3)))
            rows.append((f"    engine only, N={n} [us/env-step]", _fmt(b["engine_only_us"][n], digits=3)))
            rows.append((f"    speed-up vs scalar+OSQP, N={n} [x]", _fmt(b["speedup_vs_scalar_osqp"][n], digits=1)))
    if "ppo" in res:
        for ne, p in res["ppo"].items():
            for k in ("scalar_nofilter", "scalar_dopcbf_osqp", "batched_nofilter", "batched_dopcbf"):
                rows.append((f"(d) PPO {k}, {ne} envs [env steps/s]", _fmt(p[f"{k}_steps_per_s"], digits=0)))
            for key, label in (("nofilter", "no filter"), ("dopcbf", "DOp-CBF")):
                rows.append(
                    (
                        f"(d) speed-up batched/scalar, {label}, {ne} envs [x]",
                        _fmt(p[f"speedup_batched_vs_scalar_{key}"]),
                    )
                )
    if "study" in res:
        st = res["study"]
        c = st["config"]
        if "study" in c:
            rows.append((f"(e) study {c['study']} {c['kwargs']} [s]", _fmt(st)))
        else:
            rows.append((f"(e) study {c['n_roads']} roads x {c['steps']} steps x 2 layers [s]", _fmt(st)))
            rows.append(("    per env-step [us]", f"{st['us_per_env_step']:.3f}"))
    if "curves" in res:
        cu = res["curves"]
        for name in ("scalar", "batched"):
            fr = cu[name]["final_ep_rew_mean"]
            rows.append((f"PPO curve {name}: final ep_rew_mean", "n/a" if fr is None else f"{fr:.2f}"))
        rows.append(("PPO curve speed-up batched/scalar [x]", f"{cu['speedup_batched_vs_scalar']:.2f}"))
    w = max(len(r[0]) for r in rows)
    lines = []
    meta = res.get("meta")
    if meta:
        load = meta.get("load_avg")
        lines += [
            f"Measured {meta.get('time_utc')} on {meta.get('cpu_count')} cores (load average "
            f"{'n/a' if not load else ', '.join(f'{x:.1f}' for x in load)} at the start), "
            f"{meta.get('repeats')} repeats{' (quick sizes)' if meta.get('quick') else ''}; "
            "generated by `dopcbf perf`.",
            "",
        ]
    lines += [f"| {rows[0][0]:<{w}} | {rows[0][1]} |", f"| {'-' * w} | --- |"]
    lines += [f"| {a:<{w}} | {b} |" for a, b in rows[1:]]
    return "\n".join(lines)
