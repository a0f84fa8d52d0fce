"""Evaluate a policy on many held-out episodes at once, on the batched engine.

:func:`evaluate_batched` runs one episode per seed as the rows of one
:class:`~dopcbf_gym.vector.GradedACCVectorEnv` (the same env, filter and formulas as the
scalar path, tested step by step against it) and summarises each with
:func:`dopcbf_gym.metrics.summarize`, so its numbers are the scalar
:func:`dopcbf_gym.agents.rl.evaluate`'s (a test checks that) at a fraction of the cost.

A policy is any callable ``obs (N, 5) -> actions (N, 1)`` in ``[-1, 1]``; one with a true
``uses_engine`` attribute is called as ``policy(obs, engine)`` and may read the engine's exact
state (the nominal controller reads the observer's ``d_hat``). Layer ``"none"`` runs the
observer without projecting (as :class:`~dopcbf_gym.wrappers.SafetyFilter` does), so such a
policy works unfiltered too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.simple import FullThrottle  # re-exported: its home is agents.simple
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.metrics import summarize
from dopcbf_gym.rollout import FIELDS, Trajectory

#: layers a batched evaluation can deploy (``"none"``: observer only, nothing projected)


class StackedPolicy:
    """Several policies side by side on one batch: rows ``[k n, (k + 1) n)`` go to ``policies[k]``.

    Lets one :func:`evaluate_batched` call run, say, the five training seeds of an agent on the
    same held-out seeds (``seeds * 5``), which costs far less than five calls.
    """

    def __init__(self, policies: Sequence[Callable[..., np.ndarray]], rows_each: int) -> None:
        self.policies = list(policies)
        if not self.policies:
            raise ValueError("StackedPolicy needs at least one policy")
        self.rows_each = V.positive_int("rows_each", rows_each)
        self.uses_engine = False
        if any(getattr(p, "uses_engine", False) for p in self.policies):
            raise TypeError("StackedPolicy stacks observation-only policies")

    def reset(self) -> None:
        for p in self.policies:
            if hasattr(p, "reset"):
                p.reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        n = self.rows_each
        if obs.shape[0] != n * len(self.policies):
            raise ValueError(f"expected {n * len(self.policies)} rows, got {obs.shape[0]}")
        return np.concatenate(
            [
                np.asarray(p(obs[k * n : (k + 1) * n]), dtype=np.float64).reshape(n, -1)
                for k, p in enumerate(self.policies)
            ]
        )


def _check_eval_args(policy: Any, seeds: Sequence[int], layer: str, max_steps: int) -> list[int]:
    """The checks every batched evaluation makes before its first step; the seeds as ints."""
    out = [int(s) for s in seeds]
    if not out:
        raise ValueError("seeds must not be empty")
    V.choice("layer", layer, LAYERS)
    V.positive_int("max_steps", max_steps)
    if not callable(policy):
        raise TypeError(f"policy must be callable obs -> action, got {type(policy).__name__}")
    return out


def evaluate_batched(
    policy: Callable[..., np.ndarray],
    seeds: Sequence[int],
    layer: str = "none",
    *,
    env_kwargs: Mapping[str, Any] | None = None,
    gains: Any = None,
    intervention_penalty: float = 0.0,
    max_steps: int = 1000,
    warmup_s: float = 5.0,
    options: Mapping[str, Any] | None = None,
    sections: Mapping[str, tuple[float, float]] | None = None,
) -> list[dict[str, Any]]:
    """One episode per seed (``reset(seed=seed)``, as the scalar env) -> one summary each.

    ``layer``: the deployed safety layer (:data:`~dopcbf_gym.layers.LAYERS`); ``env_kwargs``: the env's
    config keys (``env_preset``, ``leader``, ``road``, ...); ``gains``: :class:`~dopcbf_gym.barriers.CBFGains`
    or dict; ``options``: reset options for every row (e.g. ``{"road": "three_section"}``);
    ``max_steps``: the time limit (1000 = 100 s, as registered). Returns summaries in seed
    order, each with its ``episode_seed`` and the episode's ``leader`` kind.
    """
    from dopcbf_gym.vector.vector_env import GradedACCVectorEnv

    seeds = _check_eval_args(policy, seeds, layer, max_steps)
    n = len(seeds)
    uses_engine = bool(getattr(policy, "uses_engine", False))
    # without a filter the observer is only needed by a policy that reads it (it never acts on the plant)
    filt = layer if (layer != "none" or uses_engine) else None
    venv = GradedACCVectorEnv(
        num_envs=n,
        layer=filt,
        gains=gains,
        intervention_penalty=intervention_penalty,
        max_episode_steps=None,
        autoreset_mode="Disabled",
        **dict(env_kwargs or {}),
    )
    if hasattr(policy, "reset"):
        policy.reset()
    obs, _ = venv.reset(seed=seeds, options=dict(options) if options else None)
    eng = venv.engine
    cols: dict[str, list[np.ndarray]] = {k: [] for k in _RECORDED}
    alive = np.ones(n, dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    collided = np.zeros(n, dtype=bool)
    for _ in range(max_steps):
        act = policy(obs, eng) if uses_engine else policy(obs)
        act = np.asarray(act, dtype=np.float64).reshape(n)
        if not np.all(np.isfinite(act[alive])):
            raise ValueError("the policy returned a non-finite action")
        # rows that have ended brake to a stop (their steps are not recorded)
        act = np.where(alive, np.clip(act, -1.0, 1.0), -1.0)
        res = eng.step(act)
        _record(cols, eng, res, filt is not None)
        length += alive
        collided |= alive & res.collided
        alive &= ~res.collided
        obs = eng.observation()
        if not alive.any():
            break
    venv.close()
    truncated_rows = ~collided
    data = {k: np.stack(v, axis=1) for k, v in cols.items()}  # (n, steps)
    dt = float(venv.config.dt)
    v_ref = float(venv.config.v_ref)
    out = []
    for i, seed in enumerate(seeds):
        L = int(length[i])
        d = {
            k: (a[i, :L].astype(bool) if k in ("intervened", "feasible") else a[i, :L].astype(float))
            for k, a in data.items()
        }
        if layer == "none":
            d["intervened"] = np.zeros(L, dtype=bool)
            d["feasible"] = np.ones(L, dtype=bool)
        d["solve_time"] = np.full(L, math.nan)
        traj = Trajectory(
            dt, v_ref, d, collided=bool(collided[i]), terminated=bool(collided[i]), truncated=bool(truncated_rows[i])
        )
        s = summarize(traj, warmup_s=warmup_s, sections=sections)
        s["episode_seed"] = seed
        s["leader"] = venv._envs[i].plan.kind
        out.append(s)
    return out


_RECORDED = tuple(f for f in FIELDS if f != "solve_time")  # the columns of a Trajectory (not timed here)


def _record(cols: dict[str, list[np.ndarray]], eng, res, filtered: bool) -> None:
    """Append one engine step (the quantities :class:`~dopcbf_gym.rollout.Trajectory` holds)."""
    n = eng.n
    nan = np.full(n, math.nan)
    for k, x in (
        ("t", eng.t),
        ("s", eng.s),
        ("D", eng.D),
        ("v", eng.v),
        ("v_lead", eng.v_lead),
        ("u", res.u),
        ("theta", res.theta),
        ("d", eng.plant.disturbance(res.theta)),
        ("h_true", res.h_true),
        ("reward", res.reward),
        ("cost", (res.h_true < 0.0).astype(float)),
    ):
        cols[k].append(x)
    if filtered:
        cols["u_agent"].append(res.u_agent)
        cols["u"][-1] = res.u_filter  # the filter's solution, as info["safety_filter"]["u_applied"]
        for k, x in (
            ("theta_hat", eng.theta_hat),
            ("d_hat", eng.d_hat),
            ("h", res.h),
            ("iota", res.iota),
            ("intervened", res.intervened),
            ("feasible", res.feasible),
        ):
            cols[k].append(x)
    else:
        cols["u_agent"].append(res.u)
        for k in ("theta_hat", "d_hat", "h", "iota"):
            cols[k].append(nan)
        cols["intervened"].append(np.zeros(n, dtype=bool))
        cols["feasible"].append(np.ones(n, dtype=bool))


def evaluate_quadrotor(
    policy: Callable[..., np.ndarray],
    seeds: Sequence[int],
    layer: str = "none",
    *,
    env_kwargs: Mapping[str, Any] | None = None,
    safety: Mapping[str, Any] | None = None,
    max_steps: int = 600,
) -> list[dict[str, Any]]:
    """The quadrotor in wind: one episode per seed (as ``gym.make("dopcbf_gym/QuadrotorWind-v0")`` with
    ``reset(seed=seed)``, behind :class:`~dopcbf_gym.wrappers.SafetyFilter` unless ``layer`` is ``"none"``),
    all flown at once on :class:`~dopcbf_gym.vector.quadrotor.BatchedQuadrotor` -> one summary each.

    An episode ends at a collision or after ``max_steps`` (600 = 30 s, as registered). A summary has the
    keys :func:`dopcbf_gym.metrics.aggregate` reads: ``steps``, ``return``, ``violation_steps`` (the true
    barrier with the true wind below 0), ``any_violation``, ``collision``, ``min_h_true`` [m], ``rms_jerk``
    [m/s^3] (of the applied input), ``interventions``, ``infeasible_steps``, ``goals`` (reached),
    ``time_to_goal_s`` (to the first; NaN if none), and ``episode_seed``. ``env_kwargs``: the env's
    :class:`~dopcbf_gym.envs.quadrotor.QuadrotorConfig` keys (``wind``, ...); ``safety``: further filter keys.
    """
    from gymnasium.utils import seeding

    from dopcbf_gym.vector.quadrotor import BatchedQuadrotor

    seeds = _check_eval_args(policy, seeds, layer, max_steps)
    n = len(seeds)
    flt = None if layer == "none" else {"layer": layer, **dict(safety or {})}
    eng = BatchedQuadrotor(n, dict(env_kwargs or {}), flt)
    eng.set_rows(slice(None), [seeding.np_random(s)[0] for s in seeds])
    if hasattr(policy, "reset"):
        policy.reset()
    dt = eng.config.dt
    alive = np.ones(n, dtype=bool)
    steps, ret, viol, jerk2 = np.zeros(n, np.int64), np.zeros(n), np.zeros(n, np.int64), np.zeros(n)
    interventions, infeasible = np.zeros(n, np.int64), np.zeros(n, np.int64)
    min_h, first_goal = np.full(n, np.inf), np.full(n, np.nan)
    for k in range(max_steps):
        act = np.asarray(policy(eng.observation().astype(np.float32)), dtype=np.float64).reshape(n, 2)
        if not np.all(np.isfinite(act[alive])):
            raise ValueError("the policy returned a non-finite action")
        res = eng.step(np.where(alive[:, None], act, 0.0), active=alive)
        steps += alive
        ret += np.where(alive, res.reward, 0.0)
        viol += alive & (res.h_true < 0.0)
        min_h = np.where(alive, np.minimum(min_h, res.h_true), min_h)
        jerk2 += np.where(alive, res.jerk**2, 0.0)
        first_goal = np.where(np.isnan(first_goal) & alive & res.reached, (k + 1) * dt, first_goal)
        if res.intervened is not None:
            interventions += alive & res.intervened
            infeasible += alive & ~np.asarray(res.feasible, dtype=bool)
        alive = alive & ~res.collided
        if not alive.any():
            break
    goals = eng.goals.copy()  # counted for the rows still flying only (``active``)
    out = []
    for i, seed in enumerate(seeds):
        out.append(
            {
                "episode_seed": seed,
                "steps": int(steps[i]),
                "return": float(ret[i]),
                "violation_steps": int(viol[i]),
                "any_violation": bool(viol[i] > 0),
                "collision": bool(not alive[i]),
                "min_h_true": float(min_h[i]),
                "rms_jerk": float(np.sqrt(jerk2[i] / steps[i])) if steps[i] else math.nan,
                "interventions": int(interventions[i]),
                "infeasible_steps": int(infeasible[i]),
                "goals": int(goals[i]),
                "time_to_goal_s": float(first_goal[i]),
            }
        )
    return out


__all__ = ["FullThrottle", "StackedPolicy", "evaluate_batched", "evaluate_quadrotor"]
