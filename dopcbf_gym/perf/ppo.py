"""(g) PPO's training throughput with the shipped hyperparameters (``dopcbf_gym/hyperparams/ppo.yml``: the
batched engine, 64 envs, rollouts of 128 steps, minibatches of 1024, 5 epochs, observations normalised) in env
steps/s, with and without the filter, and the share of ``learn()`` spent in the env; and the learning curves."""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dopcbf_gym.io import atomic_save_figure, atomic_write_text
from dopcbf_gym.perf import timing as T

#: the cases timed: the filter (DOp-CBF, closed form) or none, on the shipped configuration
PPO_CASES = {"batched_dopcbf": "dopcbf", "batched_nofilter": None}


def shipped_config() -> dict[str, Any]:
    """The shipped PPO hyperparameters of the ACC env (the file the shipped policies were trained with)."""
    from dopcbf_gym.agents.config import load_hyperparams

    return load_hyperparams()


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


def train_once(layer: str | None, rollouts: int, hp: dict[str, Any] | None = None) -> dict[str, float]:
    """PPO ``learn()`` for ``rollouts`` rollouts of the shipped configuration ``hp`` (default
    :func:`shipped_config`) behind ``layer`` (``None``: no filter): env steps/s and the share of the
    ``learn()`` wall time spent inside the env (+filter), as ``dopcbf train`` runs it (``configure_torch``,
    observations normalised). The env is stepped once before, so that a first-call cost is not counted."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from dopcbf_gym.agents.training import configure_torch
    from dopcbf_gym.vector import make_sb3_vecenv

    hp = dict(shipped_config() if hp is None else hp)
    n_envs = int(hp.pop("n_envs"))
    for key in ("n_timesteps", "engine", "checkpoint_freq", "env_kwargs"):
        hp.pop(key, None)
    policy = hp.pop("policy", "MlpPolicy")
    normalize, norm_kwargs = bool(hp.pop("normalize", False)), dict(hp.pop("normalize_kwargs", None) or {})
    configure_torch()
    vec = timed_vecenv(make_sb3_vecenv(n_envs, layer, 0))
    vec.reset()
    vec.step(np.stack([vec.action_space.sample() for _ in range(vec.num_envs)]))
    vec.env_seconds = 0.0
    venv = VecNormalize(vec, **norm_kwargs) if normalize else vec
    model = PPO(policy, venv, device="cpu", verbose=0, seed=0, **hp)
    total = rollouts * n_envs * int(hp["n_steps"])
    t0 = time.perf_counter()
    model.learn(total)
    wall = time.perf_counter() - t0
    return {"steps_per_s": model.num_timesteps / wall, "env_share": vec.env_seconds / wall}


def bench_ppo(repeats: int, rollouts: int) -> dict[str, Any]:
    """(g) env steps/s and the env's share of ``learn()`` on each of :data:`PPO_CASES` (interleaved repeats)."""
    hp = shipped_config()
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in PPO_CASES}
    for _ in range(repeats):
        for name, layer in PPO_CASES.items():
            runs[name].append(train_once(layer, rollouts, hp))
    out: dict[str, Any] = {}
    for name, rs in runs.items():
        out[f"{name}_steps_per_s"] = T.summary([r["steps_per_s"] for r in rs])
        out[f"{name}_env_share"] = T.summary([r["env_share"] for r in rs])
    keys = ("n_envs", "n_steps", "batch_size", "n_epochs")
    out["config"] = {
        **{k: hp[k] for k in keys},
        "rollouts": rollouts,
        "total_steps": rollouts * hp["n_envs"] * hp["n_steps"],
    }
    return out


# --- PPO learning curves: batched vs scalar -------------------------------------------------------
def scalar_sb3_vecenv(num_envs: int, layer: str | None, seed: int, solver: str = "closed_form") -> Any:
    """The scalar baseline: ``DummyVecEnv`` of ``Monitor(SafetyFilter(gym.make(...)))`` (``layer=None``: no filter)."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    import dopcbf_gym  # noqa: F401
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    def make() -> Any:
        env = gym.make("dopcbf_gym/GradedACC-v0")
        return Monitor(env if layer is None else SafetyFilter(env, layer=layer, solver=solver))

    vec = DummyVecEnv([make for _ in range(num_envs)])
    vec.seed(seed)
    return vec


def ppo_curves(
    out_dir: str, total_steps: int = 40_000, num_envs: int = 8, seed: int = 0, layer: str = "dopcbf"
) -> dict[str, Any]:
    """Train PPO on the scalar baseline and on the batched engine (same seeds); save CSV + PNG curves."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from dopcbf_gym.agents.training import configure_torch
    from dopcbf_gym.vector import make_sb3_vecenv

    class Curve(BaseCallback):
        rows: list[tuple[int, float]]

        def _init_callback(self) -> None:
            self.rows = []

        def _on_rollout_end(self) -> None:
            buf = self.model.ep_info_buffer
            if buf:
                self.rows.append((self.num_timesteps, float(np.mean([e["r"] for e in buf]))))

        def _on_step(self) -> bool:
            return True

    configure_torch()
    makers = {  # closed form in both: the same solution as OSQP (tests), so only the engine differs
        "scalar": lambda: scalar_sb3_vecenv(num_envs, layer, seed),
        "batched": lambda: make_sb3_vecenv(num_envs, layer, seed),
    }
    result: dict[str, Any] = {}
    curves = {}
    for name, make in makers.items():
        model = PPO("MlpPolicy", make(), n_steps=256, batch_size=64, n_epochs=4, seed=seed, device="cpu", verbose=0)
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
    lines = [f"{name},{ts},{r:.6f}\n" for name, rows in curves.items() for ts, r in rows]
    atomic_write_text(csv_path, "engine,timesteps,ep_rew_mean\n" + "".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, rows in curves.items():
        if rows:
            ax.plot(
                [r[0] for r in rows], [r[1] for r in rows], label=f"{name} ({result[name]['steps_per_s']:.0f} steps/s)"
            )
    ax.set_xlabel("env steps")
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


__all__ = ["PPO_CASES", "bench_ppo", "ppo_curves", "scalar_sb3_vecenv", "shipped_config", "timed_vecenv", "train_once"]
