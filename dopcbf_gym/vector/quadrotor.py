"""The batched quadrotor: ``N`` drones, wind fields and safety filters stepped as arrays.

One :meth:`BatchedQuadrotor.step` does for every row what ``SafetyFilter(QuadrotorWindEnv).step`` does for
one env, from the same functions: the action map, the filter's decision (the generated module's compiled
loop, :class:`~dopcbf_gym.filter.FilterRows`), the plant (:func:`~dopcbf_gym.envs.quadrotor.plant_step`),
the reward, the goals, the observer and monitor, and ``h_true`` with the true wind. The studies and the
vector env run it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.envs.quadrotor import (
    QuadrotorConfig,
    action_to_input,
    distances,
    draw_goal,
    input_to_action,
    observation,
    plant_step,
    wind_violations,
)
from dopcbf_gym.envs.wind import WindBatch
from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.vector.engine import filter_config


@dataclass
class QuadrotorStep:
    """Per-row results of one batched step (arrays of shape ``(N,)`` unless noted; SI units)."""

    reward: np.ndarray
    collided: np.ndarray
    reached: np.ndarray  # a goal was reached in this step
    h_true: np.ndarray  # the tightest barrier with the true wind [m]
    barrier: np.ndarray  # its index (the system's BARRIERS)
    u: np.ndarray  # (N, 2) the applied accelerations [m/s^2]
    jerk: np.ndarray  # |du / dt| [m/s^3]
    action_applied: np.ndarray  # (N, 2) normalised
    intervened: np.ndarray | None  # filter only
    feasible: np.ndarray | None
    fallback_active: np.ndarray | None
    h: np.ndarray | None  # the layer's tightest barrier at the decision [m]
    iota: np.ndarray | None
    terms: dict[str, np.ndarray]  # the reward's parts


class BatchedQuadrotor:
    """``N`` copies of :class:`~dopcbf_gym.envs.quadrotor.QuadrotorWindEnv`, optionally behind the filter.

    ``config``: a :class:`QuadrotorConfig` (or dict) shared by the rows; ``safety``: the filter (a
    :class:`~dopcbf_gym.filter.FilterConfig`, dict or layer name; ``None``: no filter), with keyword overrides
    of its fields. Rows are (re)started with :meth:`set_rows`, each from its own generator.
    """

    def __init__(
        self,
        n: int,
        config: QuadrotorConfig | dict | None = None,
        safety: Any = None,
        declared_wind: bool = True,
        **filter_overrides: Any,
    ) -> None:
        self.n = V.positive_int("n", n)
        self.config = V.from_mapping(QuadrotorConfig, config, "QuadrotorConfig")
        cfg = self.config
        self.k = cfg.params
        self.system = cfg.system
        self.safety = filter_config(safety, filter_overrides)
        self.filter = None if self.safety is None else Filter(self.system, self.safety, cfg.dt)
        self.rows = None if self.filter is None else self.filter.new_rows(n)
        self._truth = Filter(self.system, FilterConfig(fallback=None), cfg.dt)
        self.declared_wind = bool(declared_wind)
        self.wind = WindBatch(n, cfg.wind)
        self.p = np.zeros((n, 2))
        self.v = np.zeros((n, 2))
        self.t = np.zeros(n)
        self.goal = np.zeros((n, 2))
        self.goals = np.zeros(n, dtype=np.int64)
        self.u_prev = np.zeros((n, 2))
        self._rngs: list[np.random.Generator | None] = [None] * n

    @property
    def x(self) -> np.ndarray:
        """The rows' states ``[px, pz, vx, vz]`` (N, 4)."""
        return np.concatenate([self.p, self.v], axis=1)

    def set_rows(
        self,
        index: Any,
        rngs: list[np.random.Generator],
        starts: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> None:
        """Restart the rows ``index`` (one generator each: the wind, start and goals are drawn from it)."""
        idx = np.atleast_1d(np.arange(self.n)[index])
        if len(rngs) != len(idx):
            raise ValueError(f"need one generator per row: {len(idx)} rows, {len(rngs)} generators")
        k, cfg = self.k, self.config
        for j, i in enumerate(idx):
            rng = rngs[j]
            self._rngs[i] = rng
            self.wind.set_rows(i, rng, (k["z_lo"], k["z_hi"]))
            self.p[i] = draw_goal(rng, 0, k, cfg.start_margin) if starts is None else starts[j]
            self.goal[i] = draw_goal(rng, 1, k, cfg.start_margin) if goals is None else goals[j]
        self.v[idx] = 0.0
        self.t[idx] = 0.0
        self.goals[idx] = 0
        self.u_prev[idx] = 0.0
        if self.rows is not None:
            values = self.filter.setup.monitor_values  # type: ignore[union-attr]
            ok = [not wind_violations(self.wind, int(i), values) if self.declared_wind else True for i in idx]
            self.rows.reset(idx, self.x[idx], np.array(ok))

    def observation(self) -> np.ndarray:
        return observation(self.p, self.v, self.goal, self.k)

    def true_barrier(self) -> tuple[np.ndarray, np.ndarray]:
        """``h_true`` [m] (N,) with the true wind now and the index of the tightest barrier."""
        d = self.wind(self.t, self.p[:, 1])
        t = self._truth.terms("dopcbf", self.x, d)
        h = np.stack([v["h"] for v in t.values()], axis=1)
        return h.min(axis=1), h.argmin(axis=1)

    def step(self, action: np.ndarray, active: np.ndarray | None = None) -> QuadrotorStep:
        """Step every row with normalised actions ``action`` (N, 2), clipped to ``[-1, 1]``; only the ``active``
        rows (default all) draw their next goal (the others are about to be restarted: their generators keep
        the scalar env's sequence)."""
        k, cfg = self.k, self.config
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.n, 2), -1.0, 1.0)
        u_ref = action_to_input(a, k)
        intervened = feasible = fb = h = iota = None
        if self.rows is not None:
            r = self.rows
            r.decide(self.x, u_ref)
            intervened = r.out[:, 1].astype(bool)
            feasible, fb = r.out[:, 0].astype(bool), r.out[:, 5].astype(bool)
            h, iota = r.out[:, 2].copy(), r.out[:, 3].copy()
            smoothed = self.safety.smoothing > 0.0 and self.safety.layer != "none"  # type: ignore[union-attr]
            applied = input_to_action(r.u, k) if smoothed else np.where(intervened[:, None], input_to_action(r.u, k), a)
            u_filter = r.u.copy()
        else:
            applied = a
        u = action_to_input(applied, k)
        if self.rows is not None:
            self.rows.u_prev[:] = u  # the smoothing's u_prev: the input applied
        dist0 = np.linalg.norm(self.goal - self.p, axis=1)
        self.p, self.v = plant_step(self.p, self.v, self.t, u, self.wind, slice(None), cfg.dt, cfg.substeps, k["drag"])
        self.t = self.t + cfg.dt
        if self.rows is not None:
            self.rows.observe(self.x, u_filter)
        collided = distances(self.p, k).min(axis=1) <= 0.0
        dist1 = np.linalg.norm(self.goal - self.p, axis=1)
        reached = dist1 <= cfg.goal_radius
        w = cfg.reward
        du = u - self.u_prev
        jerk_term = w.jerk * ((du[:, 0] / (2 * k["a_x"])) ** 2 + (du[:, 1] / (k["a_up"] + k["a_down"])) ** 2)
        terms = {
            "alive": np.full(self.n, w.alive),
            "progress": w.progress * (dist0 - dist1),
            "goal": w.goal * reached,
            "jerk": -jerk_term,
            "collision": -w.collision * collided,
        }
        reward: np.ndarray = sum(terms.values())  # type: ignore[assignment]  # (arrays: sum() starts at 0)
        penalty = 0.0 if self.safety is None else self.safety.intervention_penalty
        if penalty > 0.0 and intervened is not None:  # as SafetyFilter: per unit of the filter's change
            reward = reward - penalty * intervened * np.abs(applied - a).sum(axis=1)
        for i in np.flatnonzero(reached if active is None else reached & active):
            self.goals[i] += 1
            self.goal[i] = draw_goal(self._rngs[i], int(self.goals[i] % 2 == 0), k, cfg.start_margin)  # type: ignore[arg-type]
        jerk = np.linalg.norm(du, axis=1) / cfg.dt
        self.u_prev = u
        h_true, bar = self.true_barrier()
        return QuadrotorStep(
            reward, collided, reached, h_true, bar, u, jerk, applied, intervened, feasible, fb, h, iota, terms
        )


__all__ = ["BatchedQuadrotor", "QuadrotorStep"]
