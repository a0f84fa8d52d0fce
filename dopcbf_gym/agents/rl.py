"""Reinforcement-learning baselines: envs, PPO training, policies and evaluation.

The small API the ``dopcbf train`` and ``dopcbf benchmark`` commands are built on, and that
benchmarks a user's own agent with the same code::

    from dopcbf_gym.agents import rl

    result = rl.train(filter="dopcbf", seed=0, timesteps=100_000, run_dir="runs/ppo_dopcbf_s0")
    policy = rl.load_policy("runs/ppo_dopcbf_s0")          # or any SB3 model, or obs -> action
    report = rl.evaluate(policy, lambda: rl.make_env("dopcbf"), rl.heldout_roads(200))
    print(report.aggregate["violation_episodes_pct"], report.aggregate["speed_error"])

- :func:`make_env`: the graded-road ACC env, the safety filter (``filter=``), the time limit
  and SB3's ``Monitor``, in that order (the filter sits *inside* the Monitor, so episode
  statistics see the applied actions and the shaped reward).
- :func:`train`: PPO with the hyperparameters of ``dopcbf_gym/hyperparams/ppo.yml``, safety
  logging (:class:`SafetyLogCallback`), checkpoints and ``resume``.
- :func:`evaluate`: :func:`dopcbf_gym.rollout.rollout` on each road and
  :mod:`dopcbf_gym.metrics` for every number.

**Security**: a saved SB3 model (``model.zip``) and VecNormalize statistics (``*.pkl``) are
pickles; loading one executes code stored in it. Load only files you made or trust (the
shipped policies are the project's own). :func:`load_policy` reads the observation
normalisation from ``obs_norm.json`` (plain numbers) when it exists.

Importing this module imports torch and stable-baselines3 (``import dopcbf_gym`` does not).
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import json
import math
import os
import platform
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym import metrics
from dopcbf_gym.rollout import as_policy, rollout

ENV_ID = "dopcbf_gym/GradedACC-v0"
FILTERS = ("none", "cbf", "docbf", "dopcbf", "robust")
ENGINES = ("scalar", "batched")
ALGOS = ("ppo", "ppo_lag")  # PPO, and PPO-Lagrangian (constrained RL, dopcbf_gym.agents.ppo_lag)
MAX_EPISODE_STEPS = 1000  # 100 s at the default control period (as registered)
# Seeds: training env i of run seed k starts from TRAIN_SEED_STRIDE * k + i (then its own RNG
# stream); held-out evaluation roads use EVAL_SEED_BASE + j. The ranges never meet.
TRAIN_SEED_STRIDE = 1000
EVAL_SEED_BASE = 1_000_000
MAX_TRAIN_SEED = EVAL_SEED_BASE // TRAIN_SEED_STRIDE - 1
# keys of the hyperparameter file that are not PPO arguments
SPECIAL_KEYS = (
    "n_timesteps", "n_envs", "engine", "policy", "normalize", "normalize_kwargs", "env_kwargs", "checkpoint_freq",
)  # fmt: skip
RUN_FILES = ("config.yaml", "versions.json", "model.zip", "training_log.csv", "obs_norm.json", "train_info.json")


# ---------------------------------------------------------------------------------------
# envs
# ---------------------------------------------------------------------------------------
def make_env(
    filter: str = "none",
    seed: int | None = None,
    *,
    gains: Any = None,
    solver: str = "closed_form",
    intervention_penalty: float = 0.0,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    monitor: bool = True,
    **env_kwargs: Any,
) -> gym.Env:
    """The graded-road ACC env behind the safety filter, a time limit and (optionally) ``Monitor``.

    ``filter``: one of :data:`FILTERS` (``"none"`` still runs the observer and reports
    ``info["safety_filter"]`` but passes actions unchanged). ``seed``: seeds the env's RNG
    once (a first ``reset(seed=seed)``); later resets continue that stream unless given a
    seed. ``intervention_penalty`` >= 0: optional reward penalty per unit of the filter's
    change of the action (normalised units; default 0 = off). ``solver``:
    ``"closed_form"`` (default: fast, the same solution as OSQP) or ``"osqp"``.
    Other keyword arguments go to :class:`~dopcbf_gym.envs.graded_acc.GradedACCEnv`.
    """
    from dopcbf_gym.envs.graded_acc import GradedACCEnv
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    V.choice("filter", filter, FILTERS)
    V.positive_int("max_episode_steps", max_episode_steps)
    env: gym.Env = GradedACCEnv(**env_kwargs)
    env = SafetyFilter(env, layer=filter, gains=gains, solver=solver, intervention_penalty=intervention_penalty)
    env = gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be an int or None, got {seed!r}")
        env.reset(seed=int(seed))
        env.action_space.seed(int(seed))
    return env


def make_vec_env(
    filter: str = "none",
    n_envs: int = 4,
    seed: int = 0,
    *,
    engine: str = "scalar",
    gains: Any = None,
    intervention_penalty: float = 0.0,
    env_kwargs: Mapping[str, Any] | None = None,
):
    """An SB3 ``VecEnv`` of ``n_envs`` envs: ``DummyVecEnv`` of :func:`make_env` (``engine="scalar"``)
    or the native batched engine ``dopcbf_gym.vector.make_sb3_vecenv`` (``engine="batched"``)."""
    V.choice("filter", filter, FILTERS)
    V.choice("engine", engine, ENGINES)
    V.positive_int("n_envs", n_envs)
    env_kwargs = dict(env_kwargs or {})
    if engine == "batched":
        try:
            from dopcbf_gym.vector import make_sb3_vecenv
        except ImportError as exc:
            raise RuntimeError(
                "engine='batched' needs dopcbf_gym.vector.make_sb3_vecenv (the native batched engine), "
                f"which is not available in this installation ({exc}); use engine='scalar'"
            ) from exc
        if intervention_penalty:  # the batched engine applies it exactly as the wrapper does
            env_kwargs["intervention_penalty"] = float(intervention_penalty)
        return make_sb3_vecenv(
            n_envs,
            layer=filter,
            seed=TRAIN_SEED_STRIDE * seed,
            env_kwargs=env_kwargs,
            gains=gains,
            solver="closed_form",
        )
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory(i: int) -> Callable[[], gym.Env]:
        def _f() -> gym.Env:
            return make_env(
                filter,
                seed=TRAIN_SEED_STRIDE * seed + i,
                gains=gains,
                intervention_penalty=intervention_penalty,
                **env_kwargs,
            )

        return _f

    return DummyVecEnv([factory(i) for i in range(n_envs)])


# ---------------------------------------------------------------------------------------
# hyperparameters and run configuration
# ---------------------------------------------------------------------------------------
def default_hyperparams_path() -> Path:
    return Path(str(resources.files("dopcbf_gym") / "hyperparams" / "ppo.yml"))


def load_hyperparams(env_id: str = ENV_ID, path: str | os.PathLike | None = None) -> dict[str, Any]:
    """The hyperparameters of ``env_id`` from a YAML file keyed by env id (rl-baselines3-zoo style)."""
    import yaml

    p = Path(path) if path is not None else default_hyperparams_path()
    with open(p) as fh:
        table = yaml.safe_load(fh) or {}
    if env_id not in table:
        raise ValueError(f"no hyperparameters for env id {env_id!r} in {p}; ids there: {sorted(table)}")
    hp = dict(table[env_id])

    check_hyperparam_keys(hp, "ppo", f" for {env_id!r} in {p}")
    return hp


def check_hyperparam_keys(keys: Iterable[str], algo: str = "ppo", where: str = "") -> None:
    """Raise ``ValueError`` naming every key that is neither an argument of ``algo`` nor a special key."""
    import inspect

    valid = (set(inspect.signature(algo_class(algo).__init__).parameters) - {"self", "env", "policy"}) | set(
        SPECIAL_KEYS
    )
    unknown = sorted(set(keys) - valid)
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, sorted(valid), n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ValueError(f"unknown hyperparameter(s) {', '.join(hints)}{where}")


@dataclass
class TrainConfig:
    """The resolved configuration of one training run (written to ``config.yaml``)."""

    filter: str = "dopcbf"
    seed: int = 0
    timesteps: int = 100_000
    algo: str = "ppo"
    cost_limit: float | None = None
    n_envs: int = 4
    engine: str = "scalar"
    intervention_penalty: float = 0.0
    checkpoint_freq: int = 20_000
    env_id: str = ENV_ID
    hyperparams_file: str = ""
    hyperparams: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    gains: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        V.choice("filter", self.filter, FILTERS)
        V.choice("engine", self.engine, ENGINES)
        V.choice("algo", self.algo, ALGOS)
        if self.algo == "ppo_lag":
            if self.cost_limit is None:
                raise ValueError("algo='ppo_lag' needs a cost_limit (episode cost, >= 0)")
            self.cost_limit = V.nonnegative("cost_limit", self.cost_limit)
        elif self.cost_limit is not None:
            raise ValueError(f"cost_limit is only for algo='ppo_lag', got algo={self.algo!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= MAX_TRAIN_SEED:
            raise ValueError(f"seed must be an int in [0, {MAX_TRAIN_SEED}], got {self.seed!r}")
        V.positive_int("timesteps", self.timesteps)
        V.positive_int("n_envs", self.n_envs)
        V.nonnegative("intervention_penalty", self.intervention_penalty)
        V.positive_int("checkpoint_freq", self.checkpoint_freq)


def package_versions() -> dict[str, str]:
    """Versions of the packages a run depends on (written to ``versions.json``)."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("dopcbf_gym", "stable_baselines3", "torch", "gymnasium", "numpy", "scipy", "osqp"):
        try:
            mod = __import__(name)
            out[name] = str(getattr(mod, "__version__", "?"))
        except ImportError:
            out[name] = "not installed"
    return out


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _atomic_save(save: Callable[[str], None], path: Path, suffix: str) -> None:
    """Save through ``save(tmp)`` then rename (SB3 appends ``.zip`` to names without it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    save(tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------
# callbacks
# ---------------------------------------------------------------------------------------
LOG_COLUMNS = (
    "timesteps", "rollout", "episodes", "ep_return_mean", "ep_len_mean", "violation_rate",
    "violation_episode_rate", "violation_episodes", "collisions", "collisions_total",
    "violation_steps_total", "intervention_rate", "mean_abs_jerk", "rms_jerk", "fps", "time_s",
)  # fmt: skip


def _base_callback():
    from stable_baselines3.common.callbacks import BaseCallback

    return BaseCallback


class SafetyLogCallback(_base_callback()):
    """Per rollout: violation rate, collisions, intervention rate and jerk, to TensorBoard and CSV.

    Reads each step's ``info`` (``cost``, ``collision``, ``jerk``,
    ``safety_filter.intervened``) and the ``Monitor`` episode records. Statistics come from
    :func:`dopcbf_gym.metrics.training_stats`. The CSV (``LOG_COLUMNS``) gets one row per
    rollout; on resume, rows after the checkpoint are dropped first. ``collisions_total`` and
    ``violation_steps_total`` count over the whole run.
    """

    def __init__(self, csv_path: str | os.PathLike, resume_from: int | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.csv_path = Path(csv_path)
        self.resume_from = resume_from
        self._reset_buffers()
        self.rollout = 0
        self.collisions_total = 0
        self.violation_steps_total = 0
        self._ep_viol: np.ndarray | None = None
        self._t0 = time.perf_counter()
        self._steps0 = 0

    def _reset_buffers(self) -> None:
        self._cost: list[float] = []
        self._coll: list[bool] = []
        self._interv: list[bool] = []
        self._jerk: list[float] = []
        self._ep_flags: list[bool] = []
        self._ep_returns: list[float] = []
        self._ep_lens: list[int] = []

    def _on_training_start(self) -> None:
        self._ep_viol = np.zeros(self.training_env.num_envs, dtype=bool)
        self._t0 = time.perf_counter()
        self._steps0 = self.num_timesteps
        rows = []
        if self.csv_path.exists() and self.resume_from is not None:
            with open(self.csv_path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if int(r["timesteps"]) <= self.resume_from]
        if rows:
            last = rows[-1]
            self.rollout = int(last["rollout"])
            self.collisions_total = float(last["collisions_total"])
            self.collisions_total = int(self.collisions_total) if math.isfinite(self.collisions_total) else math.nan
            self.violation_steps_total = int(last["violation_steps_total"])
        text = ",".join(LOG_COLUMNS) + "\n" + "".join(",".join(r[c] for c in LOG_COLUMNS) + "\n" for r in rows)
        _atomic_write_text(self.csv_path, text)

    def _on_rollout_start(self) -> None:
        self._reset_buffers()

    def _on_step(self) -> bool:
        infos = self.locals.get("infos", ())
        dones = self.locals.get("dones", np.zeros(len(infos), bool))
        for i, info in enumerate(infos):
            cost = float(info.get("cost", 0.0))
            self._cost.append(cost)
            # keys an env does not report (e.g. a batched engine without "collision" or
            # "jerk") are logged as NaN, never as zero
            self._coll.append(info.get("collision"))
            sf = info.get("safety_filter")
            if sf is not None:
                self._interv.append(bool(sf.get("intervened", False)) and sf.get("layer") != "none")
            else:
                self._interv.append(info.get("intervened"))
            self._jerk.append(info.get("jerk"))
            self._ep_viol[i] |= cost > 0.0
            if dones[i]:
                self._ep_flags.append(bool(self._ep_viol[i]))
                self._ep_viol[i] = False
                ep = info.get("episode")
                if ep is not None:
                    self._ep_returns.append(float(ep["r"]))
                    self._ep_lens.append(int(ep["l"]))
        return True

    def _on_rollout_end(self) -> None:
        known = {
            name: all(x is not None for x in seq)
            for name, seq in (("coll", self._coll), ("interv", self._interv), ("jerk", self._jerk))
        }
        st = metrics.training_stats(
            self._cost,
            self._coll if known["coll"] else [],
            self._interv if known["interv"] else [],
            self._jerk if known["jerk"] else [],
            self._ep_flags,
        )
        if not known["coll"]:
            st["collisions"] = math.nan
        if not known["interv"]:
            st["intervention_rate"] = math.nan
        self.rollout += 1
        self.collisions_total += st["collisions"]
        self.violation_steps_total += int(round(st["violation_rate"] * st["steps"])) if st["steps"] else 0
        elapsed = time.perf_counter() - self._t0
        row = {
            "timesteps": self.num_timesteps,
            "rollout": self.rollout,
            "episodes": len(self._ep_flags),
            "ep_return_mean": float(np.mean(self._ep_returns)) if self._ep_returns else math.nan,
            "ep_len_mean": float(np.mean(self._ep_lens)) if self._ep_lens else math.nan,
            "violation_rate": st["violation_rate"],
            "violation_episode_rate": st["violation_episode_rate"],
            "violation_episodes": int(sum(self._ep_flags)),
            "collisions": st["collisions"],
            "collisions_total": self.collisions_total,
            "violation_steps_total": self.violation_steps_total,
            "intervention_rate": st["intervention_rate"],
            "mean_abs_jerk": st["mean_abs_jerk"],
            "rms_jerk": st["rms_jerk"],
            "fps": (self.num_timesteps - self._steps0) / elapsed if elapsed > 0 else math.nan,
            "time_s": elapsed,
        }
        for k in ("violation_rate", "violation_episode_rate", "collisions", "intervention_rate", "mean_abs_jerk"):
            self.logger.record(f"safety/{k}", row[k])
        self.logger.record("safety/collisions_total", self.collisions_total)
        self.logger.record("safety/violation_steps_total", self.violation_steps_total)
        with open(self.csv_path, "a") as fh:
            fh.write(",".join(_fmt(row[c]) for c in LOG_COLUMNS) + "\n")


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return "nan" if math.isnan(x) else repr(x)
    return str(x)


class CheckpointAndProgressCallback(_base_callback()):
    """Checkpoints every ``freq`` env steps (at rollout boundaries, after the update) and a tqdm bar."""

    def __init__(self, run_dir: Path, freq: int, total: int, progress_bar: bool = True, vecnorm=None):
        super().__init__(0)
        self.run_dir = Path(run_dir)
        self.freq = freq
        self.total = total
        self.progress_bar = progress_bar
        self.vecnorm = vecnorm
        self._last = 0
        self._bar = None

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps - self.num_timesteps % self.freq
        if self.progress_bar:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.total, initial=self.num_timesteps, unit="step", desc="PPO", smoothing=0.1)

    def _on_rollout_start(self) -> None:
        # called after the previous rollout's update: model and statistics are consistent here
        if self.num_timesteps - self._last >= self.freq:
            save_checkpoint(self.model, self.run_dir, self.vecnorm)
            self._last = self.num_timesteps - self.num_timesteps % self.freq

    def _on_step(self) -> bool:
        if self._bar is not None:
            self._bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()


_CKPT = re.compile(r"model_(\d+)_steps\.zip")


def save_checkpoint(model, run_dir: Path, vecnorm=None, keep: int = 3) -> Path:
    """``checkpoints/model_<steps>_steps.zip`` (+ VecNormalize stats), written atomically."""
    ck = Path(run_dir) / "checkpoints"
    n = int(model.num_timesteps)
    path = ck / f"model_{n}_steps.zip"
    _atomic_save(model.save, path, ".zip")
    if vecnorm is not None:
        _atomic_save(vecnorm.save, ck / f"vecnormalize_{n}_steps.pkl", ".pkl")
    found = sorted((int(m.group(1)), p) for p in ck.glob("model_*_steps.zip") if (m := _CKPT.fullmatch(p.name)))
    for steps, old in found[:-keep]:  # keep the newest `keep` checkpoints
        old.unlink(missing_ok=True)
        (ck / f"vecnormalize_{steps}_steps.pkl").unlink(missing_ok=True)
    return path


def latest_checkpoint(run_dir: str | os.PathLike) -> tuple[Path, int] | None:
    """The newest checkpoint of a run directory and its step count (None if there is none)."""
    ck = Path(run_dir) / "checkpoints"
    found = []
    for p in ck.glob("model_*_steps.zip"):
        m = _CKPT.fullmatch(p.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        return None
    n, p = max(found)
    return p, n


# ---------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    run_dir: Path
    model: Any
    config: TrainConfig
    steps_per_s: float
    wall_s: float
    resumed_from: int | None


def resolve_config(
    filter: str = "dopcbf",
    seed: int = 0,
    timesteps: int | None = None,
    n_envs: int | None = None,
    engine: str | None = None,
    intervention_penalty: float = 0.0,
    hyperparams_file: str | os.PathLike | None = None,
    env_id: str = ENV_ID,
    env_kwargs: Mapping[str, Any] | None = None,
    gains: Mapping[str, Any] | None = None,
    checkpoint_freq: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    algo: str = "ppo",
    cost_limit: float | None = None,
) -> TrainConfig:
    """Merge the hyperparameter file, the arguments and ``overrides`` (PPO keys) into a :class:`TrainConfig`."""
    path = Path(hyperparams_file) if hyperparams_file is not None else default_hyperparams_path()
    hp = load_hyperparams(env_id, path)
    overrides = dict(overrides or {})
    check_hyperparam_keys(overrides, algo)
    hp.update(overrides)
    n_timesteps = int(hp.pop("n_timesteps", 100_000))
    hp_n_envs = int(hp.pop("n_envs", 4))
    hp_engine = hp.pop("engine", "scalar")
    ck = int(hp.pop("checkpoint_freq", 20_000))
    ekw = dict(hp.pop("env_kwargs", None) or {})
    ekw.update(dict(env_kwargs or {}))
    return TrainConfig(
        filter=filter,
        seed=seed,
        algo=algo,
        cost_limit=None if cost_limit is None else float(cost_limit),
        timesteps=int(timesteps) if timesteps is not None else n_timesteps,
        n_envs=int(n_envs) if n_envs is not None else hp_n_envs,
        engine=engine if engine is not None else hp_engine,
        intervention_penalty=float(intervention_penalty),
        checkpoint_freq=int(checkpoint_freq) if checkpoint_freq is not None else ck,
        env_id=env_id,
        hyperparams_file=str(path),
        hyperparams=hp,
        env_kwargs=ekw,
        gains=dict(gains) if gains is not None else None,
    )


def algo_class(algo: str):
    """The SB3 algorithm class of ``algo`` (:data:`ALGOS`)."""
    V.choice("algo", algo, ALGOS)
    if algo == "ppo_lag":
        from dopcbf_gym.agents.ppo_lag import PPOLag

        return PPOLag
    from stable_baselines3 import PPO

    return PPO


def run_algo(run_dir: str | os.PathLike) -> str:
    """The algorithm a run directory was trained with (``config.yaml``'s ``algo``; ``"ppo"`` if absent)."""
    p = Path(run_dir) / "config.yaml"
    if not p.exists():
        return "ppo"
    import yaml

    with open(p) as fh:
        return str((yaml.safe_load(fh) or {}).get("algo", "ppo"))


def _build_venv(cfg: TrainConfig):
    venv = make_vec_env(
        cfg.filter,
        cfg.n_envs,
        cfg.seed,
        engine=cfg.engine,
        gains=cfg.gains,
        intervention_penalty=cfg.intervention_penalty,
        env_kwargs=cfg.env_kwargs,
    )
    return venv


def train(
    filter: str = "dopcbf",
    seed: int = 0,
    timesteps: int | None = None,
    n_envs: int | None = None,
    run_dir: str | os.PathLike | None = None,
    *,
    engine: str | None = None,
    intervention_penalty: float = 0.0,
    hyperparams_file: str | os.PathLike | None = None,
    env_id: str = ENV_ID,
    env_kwargs: Mapping[str, Any] | None = None,
    gains: Mapping[str, Any] | None = None,
    checkpoint_freq: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    algo: str = "ppo",
    cost_limit: float | None = None,
    resume: bool = False,
    progress_bar: bool = True,
    tensorboard: bool = True,
    verbose: int = 0,
) -> TrainResult:
    """Train PPO on the graded-road ACC env with (or without) a safety filter.

    Writes into ``run_dir`` (default ``runs/ppo_<filter>_s<seed>``): ``config.yaml`` (the
    resolved configuration), ``versions.json``, ``training_log.csv`` (safety log, one row per
    rollout), ``tb/`` (TensorBoard), ``checkpoints/``, and at the end ``model.zip``,
    ``vecnormalize.pkl`` and ``obs_norm.json`` (if observations are normalised) and
    ``train_info.json`` (wall time, env steps/s). ``resume=True`` continues from the newest
    checkpoint of ``run_dir`` up to the configured total (the new segment is not bit-identical
    to an uninterrupted run: env RNG streams restart from their seeds).
    """
    import torch
    import yaml
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / f"ppo_{filter}_s{seed}"
    cfg = resolve_config(
        filter, seed, timesteps, n_envs, engine, intervention_penalty, hyperparams_file, env_id,
        env_kwargs=env_kwargs, gains=gains, checkpoint_freq=checkpoint_freq, overrides=overrides,
        algo=algo, cost_limit=cost_limit,
    )  # fmt: skip
    algo_cls = algo_class(cfg.algo)
    algo_kwargs = {"cost_limit": cfg.cost_limit} if cfg.algo == "ppo_lag" else {}
    hp = dict(cfg.hyperparams)
    policy_name = hp.pop("policy", "MlpPolicy")
    normalize = bool(hp.pop("normalize", False))
    norm_kwargs = dict(hp.pop("normalize_kwargs", None) or {})
    cfg_dict = dataclasses.asdict(cfg)

    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume:
        old = run_dir / "config.yaml"
        if not old.exists():
            raise FileNotFoundError(f"--resume: {run_dir} has no config.yaml (not a run directory)")
        with open(old) as fh:
            prev = yaml.safe_load(fh)
        # the hyperparameter values are compared; the file's location and the total may change
        diff = {
            k: (prev.get(k), v)
            for k, v in cfg_dict.items()
            if k not in ("timesteps", "hyperparams_file") and prev.get(k) != v
        }
        if diff:
            raise ValueError(f"--resume: configuration differs from {old}: {diff}")
    elif run_dir.exists() and any((run_dir / f).exists() for f in ("config.yaml", "model.zip", "checkpoints")):
        raise FileExistsError(f"{run_dir} already holds a run; pass resume=True (--resume) or another run_dir")
    venv = _build_venv(cfg)  # first: a configuration that cannot build its envs or model leaves no run behind
    vecnorm = None
    if ckpt is not None:
        path, steps = ckpt
        if normalize:
            vecnorm = VecNormalize.load(str(run_dir / "checkpoints" / f"vecnormalize_{steps}_steps.pkl"), venv)
            vecnorm.training = True
            venv = vecnorm
        model = algo_cls.load(str(path), env=venv, device="cpu")
        resumed_from = steps
    else:
        if normalize:
            vecnorm = VecNormalize(venv, **norm_kwargs)
            venv = vecnorm
        # seed torch/numpy here rather than through PPO(seed=): that would re-seed env i with
        # seed + i and make the road streams of runs with neighbouring seeds overlap
        set_random_seed(cfg.seed)
        try:
            model = algo_cls(policy_name, venv, device="cpu", verbose=verbose, **algo_kwargs, **hp)
        except AssertionError as exc:  # SB3 checks hyperparameter values with assert
            venv.close()
            raise ValueError(f"invalid hyperparameters for {cfg.algo}: {exc}") from exc
        model.action_space.seed(cfg.seed)
        resumed_from = 0 if resume else None
    run_dir.mkdir(parents=True, exist_ok=True)
    _atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(cfg_dict, sort_keys=False))
    _atomic_write_text(run_dir / "versions.json", json.dumps(package_versions(), indent=2) + "\n")
    formats = ["tensorboard"] if tensorboard else []
    if verbose:
        formats.append("stdout")
    model.set_logger(configure(str(run_dir / "tb"), formats))
    remaining = cfg.timesteps - int(model.num_timesteps)
    total = rounded_total(int(model.num_timesteps), remaining, model.n_steps, model.n_envs)
    if progress_bar and total != cfg.timesteps:
        print(
            f"training {total:,} steps: {cfg.timesteps:,} rounded up to whole rollouts of "
            f"{model.n_envs}x{model.n_steps}",
            file=sys.stderr,
        )
    safety_cb = SafetyLogCallback(run_dir / "training_log.csv", resume_from=int(model.num_timesteps))
    ck_cb = CheckpointAndProgressCallback(run_dir, cfg.checkpoint_freq, total, progress_bar, vecnorm)
    t0 = time.perf_counter()
    steps0 = int(model.num_timesteps)
    if remaining > 0:
        try:
            model.learn(remaining, callback=CallbackList([safety_cb, ck_cb]), reset_num_timesteps=False)
        except KeyboardInterrupt:
            save_checkpoint(model, run_dir, vecnorm)
            venv.close()
            raise TrainingInterrupted(run_dir, int(model.num_timesteps)) from None
    wall = time.perf_counter() - t0
    done = int(model.num_timesteps) - steps0
    save_checkpoint(model, run_dir, vecnorm)
    _atomic_save(model.save, run_dir / "model.zip", ".zip")
    if vecnorm is not None:
        _atomic_save(vecnorm.save, run_dir / "vecnormalize.pkl", ".pkl")
        _atomic_write_text(run_dir / "obs_norm.json", json.dumps(_obs_norm_dict(vecnorm), indent=1) + "\n")
    info = {
        "num_timesteps": int(model.num_timesteps),
        "steps_this_segment": done,
        "wall_s": wall,
        "steps_per_s": done / wall if wall > 0 else math.nan,
        "resumed_from": resumed_from,
    }
    _atomic_write_text(run_dir / "train_info.json", json.dumps(info, indent=2) + "\n")
    venv.close()
    return TrainResult(run_dir, model, cfg, info["steps_per_s"], wall, resumed_from)


def rounded_total(done: int, remaining: int, n_steps: int, n_envs: int) -> int:
    """The env steps PPO ends at: it learns in whole rollouts of ``n_envs * n_steps`` transitions."""
    if remaining <= 0:
        return done
    rollout = n_steps * n_envs
    return done + -(-remaining // rollout) * rollout


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`: a checkpoint was saved; ``resume=True`` continues from it."""

    def __init__(self, run_dir: Path, steps: int) -> None:
        self.run_dir, self.steps = Path(run_dir), steps
        super().__init__(f"saved a checkpoint at {steps} env steps in {run_dir}; continue with --resume")


def run_complete(run_dir: str | os.PathLike, timesteps: int | None = None) -> bool:
    """Whether ``run_dir`` holds a finished run (``model.zip`` and ``train_info.json``, enough steps)."""
    d = Path(run_dir)
    if not (d / "model.zip").exists() or not (d / "train_info.json").exists():
        return False
    if timesteps is None:
        return True
    with open(d / "train_info.json") as fh:
        return int(json.load(fh)["num_timesteps"]) >= timesteps


def _train_job(job: dict[str, Any]) -> dict[str, Any]:
    d = Path(job["run_dir"])
    if run_complete(d, job.get("timesteps")):
        return {"run_dir": str(d), "skipped": True}
    resume = (d / "config.yaml").exists()
    res = train(resume=resume, **job)
    return {"run_dir": str(d), "skipped": False, "steps_per_s": res.steps_per_s, "resumed_from": res.resumed_from}


def train_many(jobs: Sequence[Mapping[str, Any]], workers: int = 1) -> list[dict[str, Any]]:
    """Run :func:`train` for each job (keyword dicts with ``run_dir``) in ``workers`` processes.

    A finished run is skipped; an interrupted one (a ``config.yaml`` without a final model)
    is resumed from its newest checkpoint. With ``workers > 1`` each process has no progress bar.
    """
    V.positive_int("workers", workers)
    jobs = [dict(j) for j in jobs]
    for j in jobs:
        if "run_dir" not in j:
            raise ValueError(f"every job needs a run_dir, got {j}")
        j.setdefault("progress_bar", workers == 1)
    if workers == 1:
        return [_train_job(j) for j in jobs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        return list(ex.map(_train_job, jobs))


def _obs_norm_dict(vecnorm) -> dict[str, Any]:
    rms = vecnorm.obs_rms
    return {
        "mean": np.asarray(rms.mean, float).tolist(),
        "var": np.asarray(rms.var, float).tolist(),
        "clip_obs": float(vecnorm.clip_obs),
        "epsilon": float(vecnorm.epsilon),
        "norm_obs": bool(vecnorm.norm_obs),
    }


# ---------------------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------------------
class ObsNormalizer:
    """``VecNormalize``'s observation transform from plain numbers: ``clip((o - mean)/sqrt(var + eps))``."""

    def __init__(self, mean, var, clip_obs: float = 10.0, epsilon: float = 1e-8, norm_obs: bool = True):
        self.mean = np.asarray(mean, dtype=np.float64)
        self.var = np.asarray(var, dtype=np.float64)
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.norm_obs = bool(norm_obs)
        self._inv_std = 1.0 / np.sqrt(self.var + self.epsilon)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> ObsNormalizer:
        with open(path) as fh:
            return cls(**json.load(fh))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if not self.norm_obs:
            return obs
        o = (np.asarray(obs, np.float64) - self.mean) * self._inv_std
        # np.minimum/np.maximum: same as np.clip, several times faster on tiny arrays
        return np.minimum(np.maximum(o, -self.clip_obs), self.clip_obs).astype(np.float32)


class SB3Policy:
    """A deterministic SB3 policy as ``obs -> action``, with the run's observation normalisation.

    ``fast=True`` evaluates an ``MlpPolicy`` actor (Tanh or ReLU layers, Box actions) in
    numpy, which is several times faster than ``model.predict`` for one observation and gives
    the same action up to float rounding; other policies fall back to ``model.predict``.
    """

    def __init__(self, model, normalizer: ObsNormalizer | None = None, fast: bool = True, name: str = ""):
        self.model = model
        self.normalizer = normalizer
        self.name = name
        self._layers = _numpy_actor(model) if fast else None
        space = model.action_space
        self._low, self._high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = self.normalizer(obs) if self.normalizer is not None else np.asarray(obs, np.float32)
        if self._layers is None:
            return self.model.predict(o, deterministic=True)[0]
        x = np.asarray(o, np.float64)
        if x.ndim != 2:  # one observation (obs_dim,); a batch (N, obs_dim) keeps its rows
            x = x.reshape(-1)
        for W, b, act in self._layers:
            x = x @ W.T + b
            if act is not None:
                x = act(x)
        return np.minimum(np.maximum(x, self._low), self._high).astype(np.float32)


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def _numpy_actor(model) -> list | None:
    """The deterministic actor of an SB3 ``ActorCriticPolicy`` MLP as numpy layers (None if not one)."""
    try:
        import torch.nn as nn
        from gymnasium import spaces
        from stable_baselines3.common.policies import ActorCriticPolicy
        from stable_baselines3.common.torch_layers import FlattenExtractor

        pol = model.policy
        if not isinstance(pol, ActorCriticPolicy) or not isinstance(model.action_space, spaces.Box):
            return None
        if pol.squash_output or not isinstance(pol.pi_features_extractor, FlattenExtractor):
            return None
        acts = {nn.Tanh: np.tanh, nn.ReLU: _relu}
        layers, pending = [], None
        for mod in pol.mlp_extractor.policy_net:
            if isinstance(mod, nn.Linear):
                if pending is not None:
                    layers.append((*pending, None))
                pending = (mod.weight.detach().double().numpy().copy(), mod.bias.detach().double().numpy().copy())
            elif type(mod) in acts and pending is not None:
                layers.append((*pending, acts[type(mod)]))
                pending = None
            else:
                return None
        if pending is not None:
            layers.append((*pending, None))
        an = pol.action_net
        if not isinstance(an, nn.Linear):
            return None
        layers.append((an.weight.detach().double().numpy().copy(), an.bias.detach().double().numpy().copy(), None))
        return layers
    except (ImportError, AttributeError, TypeError):
        return None


def load_policy(run_dir: str | os.PathLike, fast: bool = True, model_file: str = "model.zip") -> SB3Policy:
    """Load ``model.zip`` and the observation normalisation of a run directory as an :class:`SB3Policy`.

    ``run_dir`` may also be the path of the model file itself. PPO and PPO-Lagrangian runs
    (``config.yaml``'s ``algo``) both load. The policy maps one observation ``(5,)`` to an
    action ``(1,)``, or a batch ``(N, 5)`` to ``(N, 1)``.

    **This unpickles code stored in the model file**: load only runs you made or trust.
    """
    import torch

    torch.set_num_threads(1)
    d = Path(run_dir)
    if d.suffix == ".zip" and d.is_file():  # the model file itself: its directory is the run
        d, model_file = d.parent, d.name
    path = d / model_file
    if not path.exists():
        raise FileNotFoundError(f"no {model_file} in {d}")
    model = algo_class(run_algo(d)).load(str(path), device="cpu")
    norm = None
    if (d / "obs_norm.json").exists():
        norm = ObsNormalizer.from_json(d / "obs_norm.json")
    elif (d / "vecnormalize.pkl").exists():
        import pickle

        with open(d / "vecnormalize.pkl", "rb") as fh:
            vn = pickle.load(fh)  # noqa: S301 - the project's own file, see the docstring
        norm = ObsNormalizer(**_obs_norm_dict(vn))
    return SB3Policy(model, norm, fast=fast, name=d.name)


class RandomPolicy:
    """Uniform random actions in ``[-1, 1]`` from its own seeded generator (a baseline agent)."""

    def __init__(self, seed: int = 0, shape: tuple[int, ...] = (1,)):
        self.rng = np.random.default_rng(seed)
        self.shape = shape

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, self.shape).astype(np.float32)


def shipped_policies_dir() -> Path:
    """Where the project's own trained policies live (``dopcbf_gym/data/policies``)."""
    return Path(str(resources.files("dopcbf_gym") / "data" / "policies"))


def copy_run_for_shipping(run_dir: str | os.PathLike, dest: str | os.PathLike) -> Path:
    """Copy the small files of a run (no checkpoints, TensorBoard or pickled VecNormalize).

    The shipped ``model.zip`` holds the final policy with a fresh (empty) Adam state, which
    halves its size: it evaluates identically; to continue training use the run directory.
    """
    import torch

    torch.set_num_threads(1)
    src, dst = Path(run_dir), Path(dest)
    dst.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if name != "model.zip" and (src / name).exists():
            shutil.copy2(src / name, dst / name)
    model = algo_class(run_algo(src)).load(str(src / "model.zip"), device="cpu")
    pol = model.policy
    pol.optimizer = pol.optimizer_class(pol.parameters(), lr=model.lr_schedule(1.0), **pol.optimizer_kwargs)
    _atomic_save(lambda p: _save_deflated(model, p), dst / "model.zip", ".zip")
    return dst


def _save_deflated(model, path: str) -> None:
    """``model.save`` and then recompress the archive (SB3 stores it uncompressed)."""
    import io
    import zipfile

    buf = io.BytesIO()
    model.save(buf)
    with zipfile.ZipFile(io.BytesIO(buf.getvalue())) as zin, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item.filename, zin.read(item.filename))


# ---------------------------------------------------------------------------------------
# evaluation
# ---------------------------------------------------------------------------------------
def heldout_roads(n: int, start: int = 0) -> list[int]:
    """Seeds of ``n`` held-out random roads (disjoint from every training seed)."""
    V.positive_int("n", n)
    return [EVAL_SEED_BASE + start + j for j in range(n)]


@dataclass
class EvalReport:
    """Per-episode summaries (:func:`metrics.summarize`) and their aggregate (:func:`metrics.aggregate`)."""

    summaries: list[dict[str, Any]]
    aggregate: dict[str, float]
    roads: list[Any]


def evaluate(
    policy: Any,
    env_fn: Callable[[], gym.Env],
    roads: Iterable[Any],
    *,
    warmup_s: float = 5.0,
    sections: Mapping[str, tuple[float, float]] | None = None,
    max_steps: int | None = None,
) -> EvalReport:
    """Evaluate a policy on a list of roads with :func:`rollout` and :mod:`metrics`.

    ``policy``: an SB3 model, an :class:`SB3Policy`, an object with ``predict``/``act`` or any
    callable ``obs -> action``. ``env_fn()`` builds the env (e.g. ``lambda: make_env("dopcbf")``;
    called once, reused for every road). ``roads``: seeds (``int``: a random road drawn from
    that seed) or road specs (``"three_section"``, a dict or a ``RoadProfile``: reset with
    ``options={"road": spec}`` and seed 0). Same policy state, env and roads give the same numbers.
    """
    roads = list(roads)
    if not roads:
        raise ValueError("roads must not be empty")
    as_policy(policy)  # a clear TypeError now for something that is not a policy
    env = env_fn()
    summaries = []
    try:
        for road in roads:
            if isinstance(road, (int, np.integer)) and not isinstance(road, bool):
                traj = rollout(env, policy, seed=int(road), max_steps=max_steps)
            else:
                traj = rollout(env, policy, seed=0, options={"road": road}, max_steps=max_steps)
            s = metrics.summarize(traj, warmup_s=warmup_s, sections=sections)
            s["road"] = road if isinstance(road, (int, str)) else repr(road)
            summaries.append(s)
    finally:
        env.close()
    return EvalReport(summaries, metrics.aggregate(summaries), roads)


def read_training_log(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The columns of a ``training_log.csv`` as float arrays."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {c: np.array([float(r[c]) for r in rows]) for c in (rows[0].keys() if rows else LOG_COLUMNS)}


__all__ = [
    "ENV_ID",
    "EVAL_SEED_BASE",
    "FILTERS",
    "EvalReport",
    "ObsNormalizer",
    "RandomPolicy",
    "SB3Policy",
    "SafetyLogCallback",
    "TrainConfig",
    "TrainingInterrupted",
    "TrainResult",
    "evaluate",
    "heldout_roads",
    "latest_checkpoint",
    "load_hyperparams",
    "load_policy",
    "make_env",
    "make_vec_env",
    "package_versions",
    "read_training_log",
    "resolve_config",
    "shipped_policies_dir",
    "train",
]
