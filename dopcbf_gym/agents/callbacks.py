"""Training callbacks, built on stable-baselines3's ``BaseCallback`` and ``CheckpointCallback``.

- :class:`SafetyLogCallback`: per rollout, violation rate, collisions, intervention rate and
  jerk, to TensorBoard and the run's ``training_log.csv``;
- :class:`RolloutCheckpointCallback`: SB3's ``CheckpointCallback`` (its file names), saving at
  rollout boundaries, each checkpoint complete or absent, keeping the newest three;
- :class:`ProgressCallback`: a tqdm bar that starts at the resumed step count.

Combine them with SB3's ``CallbackList``. Importing this module imports stable-baselines3.
"""

from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

from dopcbf_gym import metrics
from dopcbf_gym.io import atomic_write_text

LOG_COLUMNS = (
    "timesteps",
    "rollout",
    "episodes",
    "ep_return_mean",
    "ep_len_mean",
    "violation_rate",
    "violation_episode_rate",
    "violation_episodes",
    "collisions",
    "collisions_total",
    "violation_steps_total",
    "intervention_rate",
    "mean_abs_jerk",
    "rms_jerk",
    "fps",
    "time_s",
    "ep_cost_mean",
    "lagrangian_multiplier",
)


class SafetyLogCallback(BaseCallback):
    """Per rollout: violation rate, collisions, intervention rate and jerk, to TensorBoard and CSV.

    TensorBoard (``safety/*``, beside SB3's ``rollout/``, ``train/`` and ``time/``): ``violation_rate`` (the
    mean step cost: the share of steps with ``h_true < 0``), ``ep_cost_mean`` (the mean episode cost of the
    episodes that ended in the rollout), ``violation_episode_rate``, ``collisions``, ``intervention_rate``,
    ``mean_abs_jerk``, and the run totals ``collisions_total`` and ``violation_steps_total``.

    Reads each step's ``info`` (``cost``, ``collision``, ``jerk``,
    ``safety_filter.intervened``) and the ``Monitor`` episode records. Statistics come from
    :func:`dopcbf_gym.metrics.training_stats`. The CSV (``LOG_COLUMNS``) gets one row per
    rollout; on resume, rows after the checkpoint are dropped first. ``collisions_total`` and
    ``violation_steps_total`` count over the whole run; ``ep_cost_mean`` is the mean summed
    ``info["cost"]`` of the episodes that ended in the rollout (NaN if none did) and
    ``lagrangian_multiplier`` the model's multiplier during the rollout (NaN for unconstrained PPO).
    """

    def __init__(self, csv_path: str | os.PathLike, resume_from: int | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.csv_path = Path(csv_path)
        self.resume_from = resume_from
        self._reset_buffers()
        self.rollout = 0
        self.collisions_total: float = 0
        self.violation_steps_total = 0
        self._ep_viol = np.zeros(0, dtype=bool)
        self._ep_cost = np.zeros(0)
        self._t0 = time.perf_counter()
        self._steps0 = 0

    def _reset_buffers(self) -> None:
        self._cost: list[float] = []
        self._coll: list[Any] = []
        self._interv: list[Any] = []
        self._jerk: list[Any] = []
        self._ep_flags: list[bool] = []
        self._ep_costs: list[float] = []
        self._ep_returns: list[float] = []
        self._ep_lens: list[int] = []

    def _on_training_start(self) -> None:
        self._ep_viol = np.zeros(self.training_env.num_envs, dtype=bool)
        self._ep_cost = np.zeros(self.training_env.num_envs)
        self._t0 = time.perf_counter()
        self._steps0 = self.num_timesteps
        rows = []
        if self.csv_path.exists() and self.resume_from is not None:
            with open(self.csv_path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if int(r["timesteps"]) <= self.resume_from]
        if rows:
            last = rows[-1]
            self.rollout = int(last["rollout"])
            total = float(last["collisions_total"])
            self.collisions_total = int(total) if math.isfinite(total) else math.nan
            self.violation_steps_total = int(last["violation_steps_total"])
        # rows of a log written before a column existed get "nan" there
        text = (
            ",".join(LOG_COLUMNS)
            + "\n"
            + "".join(",".join(r.get(c) or "nan" for c in LOG_COLUMNS) + "\n" for r in rows)
        )
        atomic_write_text(self.csv_path, text)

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
            self._ep_cost[i] += cost
            if dones[i]:
                self._ep_flags.append(bool(self._ep_viol[i]))
                self._ep_costs.append(float(self._ep_cost[i]))
                self._ep_viol[i], self._ep_cost[i] = False, 0.0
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
            "ep_cost_mean": float(np.mean(self._ep_costs)) if self._ep_costs else math.nan,
            "lagrangian_multiplier": float(getattr(self.model, "lagrangian_multiplier", math.nan)),
        }
        for k in ("violation_rate", "violation_episode_rate", "collisions", "intervention_rate", "mean_abs_jerk"):
            self.logger.record(f"safety/{k}", row[k])
        # the episode cost (violating steps per episode: what PPO-Lagrangian's cost limit bounds), of the
        # episodes that ended in this rollout
        self.logger.record("safety/ep_cost_mean", float(np.mean(self._ep_costs)) if self._ep_costs else math.nan)
        self.logger.record("safety/collisions_total", self.collisions_total)
        self.logger.record("safety/violation_steps_total", self.violation_steps_total)
        with open(self.csv_path, "a") as fh:  # an append of one line: the header was written atomically
            fh.write(",".join(_fmt(row[c]) for c in LOG_COLUMNS) + "\n")


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return "nan" if math.isnan(x) else repr(x)
    return str(x)


class RolloutCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that saves every ``save_freq`` *env steps*, at rollout boundaries.

    A checkpoint is taken after the previous rollout's update, where model and normalisation
    statistics are consistent, through :func:`dopcbf_gym.agents.runs.save_checkpoint`
    (``checkpoints/model_<steps>_steps.zip`` and ``vecnormalize_<steps>_steps.pkl``, then their
    manifest: complete or absent; the newest ``keep`` kept). The interrupt handler of :func:`~dopcbf_gym.agents.training.train`
    saves one too.
    """

    def __init__(self, run_dir: str | os.PathLike, save_freq: int, vecnorm: Any = None, keep: int = 3):
        super().__init__(save_freq, str(Path(run_dir) / "checkpoints"), name_prefix="model")
        self.run_dir = Path(run_dir)
        self.vecnorm = vecnorm
        self.keep = keep
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps - self.num_timesteps % self.save_freq

    def _on_rollout_start(self) -> None:
        from dopcbf_gym.agents.runs import save_checkpoint

        if self.num_timesteps - self._last >= self.save_freq:
            save_checkpoint(self.model, self.run_dir, self.vecnorm, keep=self.keep)
            self._last = self.num_timesteps - self.num_timesteps % self.save_freq

    def _on_step(self) -> bool:  # SB3 saves here every save_freq calls; this callback saves per rollout
        return True


class ProgressCallback(BaseCallback):
    """A tqdm progress bar over the run's env steps, starting at the (resumed) step count."""

    def __init__(self, total: int, desc: str = "PPO"):
        super().__init__(0)
        self.total = total
        self.desc = desc
        self._bar: Any = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self._bar = tqdm(total=self.total, initial=self.num_timesteps, unit="step", desc=self.desc, smoothing=0.1)

    def _on_step(self) -> bool:
        if self._bar is not None:
            self._bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()


__all__ = ["LOG_COLUMNS", "ProgressCallback", "RolloutCheckpointCallback", "SafetyLogCallback"]
