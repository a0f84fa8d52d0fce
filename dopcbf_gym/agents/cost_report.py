"""How well a constrained run meets its cost limit, from its ``training_log.csv``: final cost and oscillation.

The per-rollout episode cost is the rollout's cost rate scaled to an episode,
``violation_rate * episode_steps`` (the cost is 1 per violating step; episodes are the run's env's
registered length: 1000 steps on the ACC, 600 on the quadrotor): it exists for every rollout, also
for the many rollouts in which no episode ends. Over the logged rollouts of a run:

- **final cost**: its mean over the last ``final_share`` (10 %) of the rollouts, i.e. the
  violating steps per 1000 steps at the end of training, and that over the limit;
- **oscillation**: its standard deviation over the last half of the rollouts, over the limit;
- **slow oscillation**: the same of its running mean over ``block`` rollouts (in a run, as many as
  make one episode per env: 8 of 128 steps), over the windows inside the last half: it leaves out the rollout-to-rollout sampling noise (which env is on which stretch of its road)
  and keeps the swings of the multiplier's loop.

:func:`lagrangian_table` prints one row per run and one per configuration (mean over seeds).

"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.envs_factory import MAX_EPISODE_STEPS
from dopcbf_gym.agents.lagrangian import PIDMultiplier
from dopcbf_gym.agents.runs import read_config, read_training_log
from dopcbf_gym.io import markdown_table


def constraint_summary(
    violation_rate: Iterable[float],
    cost_limit: float,
    episode_steps: int = MAX_EPISODE_STEPS,
    final_share: float = 0.1,
    block: int = 1,
) -> dict[str, float]:
    """``final_cost``, ``final_over_limit``, ``oscillation`` (std over the last half / limit),
    ``slow_oscillation`` (the same of the running mean over ``block`` rollouts), ``rollouts``.

    A cost limit of 0 gives ``inf`` ratios (or ``nan`` for 0 / 0) rather than an error.
    """
    cost = np.asarray(list(violation_rate), dtype=np.float64) * V.positive_int("episode_steps", episode_steps)
    limit = V.nonnegative("cost_limit", cost_limit)
    share = V.in_range("final_share", final_share, 0.0, 1.0, lo_open=True)
    n = len(cost)
    if n == 0 or not np.all(np.isfinite(cost)):
        raise ValueError(f"need one finite violation rate per rollout, got {n} values with NaN/inf in them")
    final = float(cost[-max(1, math.ceil(share * n)) :].mean())
    half = cost[n // 2 :]
    b = V.positive_int("block", block)
    running = np.convolve(cost, np.ones(b) / b, mode="valid")  # running[i]: mean of rollouts i .. i + b - 1
    slow = running[n // 2 :]  # the windows inside the last half
    return {
        "rollouts": float(n),
        "final_cost": final,
        "final_over_limit": _ratio(final, limit),
        "oscillation": _ratio(float(half.std()), limit),
        "slow_oscillation": _ratio(float(slow.std()), limit) if len(slow) else math.nan,
    }


def _ratio(x: float, limit: float) -> float:
    if limit > 0:
        return x / limit
    return math.nan if x == 0 else math.inf


def episode_steps(env_id: str | None) -> int:
    """The registered episode length of ``env_id`` (the ACC's when unknown: runs from before ``env_id``)."""
    import gymnasium as gym

    import dopcbf_gym  # noqa: F401  (registers the ids)

    spec = gym.spec(env_id) if env_id else None
    return int(spec.max_episode_steps) if spec is not None and spec.max_episode_steps else MAX_EPISODE_STEPS


def run_summary(run_dir: str | os.PathLike) -> dict[str, Any]:
    """:func:`constraint_summary` of a run directory, with its algo, seed, steps and multiplier settings."""
    d = Path(run_dir)
    cfg = read_config(d)
    if cfg.get("cost_limit") is None:
        raise ValueError(f"{d}: config.yaml has no cost_limit (not a constrained run)")
    log = read_training_log(d / "training_log.csv")
    n_steps = (cfg.get("hyperparams") or {}).get("n_steps", 2048)  # PPO's default when the file had none
    steps = episode_steps(cfg.get("env_id"))
    return {
        "run": d.name,
        "algo": cfg.get("algo"),
        "seed": cfg.get("seed"),
        "timesteps": int(log["timesteps"][-1]) if len(log["timesteps"]) else 0,
        "cost_limit": float(cfg["cost_limit"]),
        "settings": law_settings(d),
        **constraint_summary(
            log["violation_rate"], float(cfg["cost_limit"]), episode_steps=steps, block=max(1, steps // int(n_steps))
        ),
    }


def describe_law(law: Any, estimate: str = "episodes") -> str:
    """A multiplier law and its settings in one line (what ``train_info.json``'s ``multiplier`` records)."""
    if isinstance(law, PIDMultiplier):
        return (
            f"pid: Kp={law.kp:g}, Ki={law.ki:g}, Kd={law.kd:g}, delay={law.d_delay}, "
            f"alpha_p={law.p_ema_alpha:g}, alpha_d={law.d_ema_alpha:g}, estimate={estimate}"
        )
    return f"gradient: lambda_lr={law.lr:g}, {law.optimizer}, estimate={estimate}"


def law_settings(run_dir: str | os.PathLike) -> str:
    """The multiplier law and its settings of a run: ``train_info.json``'s ``multiplier`` (plain JSON, written
    at the end of training). A run from before that record falls back to its ``model.zip``, whose law is a
    pickle: **that unpickles code stored in the file**, so it is done only for runs you made or trust."""
    import base64
    import json
    import pickle
    import zipfile

    d = Path(run_dir)
    info = d / "train_info.json"
    if info.exists():
        rec = json.loads(info.read_text()).get("multiplier")
        if rec:
            return str(rec)
    if not (d / "model.zip").exists():
        return "unknown (no train_info.json record, no model.zip)"
    with zipfile.ZipFile(d / "model.zip") as zf:
        data = json.loads(zf.read("data"))
    law = data.get("lagrange")
    if law is None:  # a model of the earlier PPOLag: the gradient law's settings are plain entries
        return f"gradient: lambda_lr={data.get('lambda_lr')}, {data.get('lambda_optimizer')}, estimate=episodes"
    obj = pickle.loads(base64.b64decode(law[":serialized:"]))  # noqa: S301 - see the docstring
    return describe_law(obj, data.get("cost_estimate", "episodes"))


def lagrangian_table(run_dirs: Iterable[str | os.PathLike], group: Mapping[str, str] | None = None) -> str:
    """Markdown: one row per run, then one per configuration (``group``: run name -> configuration; default:
    the run name without its ``_s<seed>`` suffix) with the mean over its seeds."""
    rows = [run_summary(d) for d in run_dirs]
    head = [
        "run",
        "algo",
        "settings",
        "seed",
        "env steps",
        "final cost",
        "final / limit",
        "oscillation",
        "slow oscillation",
    ]
    right = [j >= 3 for j in range(len(head))]
    per_run = []
    by_cfg: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        name = (group or {}).get(r["run"], r["run"].rsplit("_s", 1)[0])
        by_cfg[name].append(r)
        per_run.append(
            [
                r["run"],
                r["algo"],
                r["settings"],
                r["seed"],
                r["timesteps"],
                f"{r['final_cost']:.1f}",
                f"{r['final_over_limit']:.2f}",
                f"{r['oscillation']:.2f}",
                f"{r['slow_oscillation']:.2f}",
            ]
        )
    per_cfg = []
    for name, rs in by_cfg.items():
        seeds = ", ".join(str(r["seed"]) for r in rs)
        keys = ("final_cost", "final_over_limit", "oscillation", "slow_oscillation")
        mean = {k: float(np.mean([r[k] for r in rs])) for k in keys}
        per_cfg.append(
            [
                name,
                rs[0]["algo"],
                rs[0]["settings"],
                seeds,
                rs[0]["timesteps"],
                f"{mean['final_cost']:.1f}",
                f"{mean['final_over_limit']:.2f}",
                f"{mean['oscillation']:.2f}",
                f"{mean['slow_oscillation']:.2f}",
            ]
        )
    cfg_head = ["configuration", *head[1:3], "seeds", *head[4:]]
    return markdown_table(head, per_run, right) + "\n\n" + markdown_table(cfg_head, per_cfg, right)


__all__ = ["constraint_summary", "describe_law", "episode_steps", "lagrangian_table", "law_settings", "run_summary"]
