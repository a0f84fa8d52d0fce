"""The batched core: ``N`` graded-road ACC plants, observers and safety filters stepped as numpy arrays.

Nothing here is a formula, nor the order of a step: one :meth:`BatchedACC.step` is one call of
the compiled kernel (:func:`dopcbf_gym.kernel.step_rows`), which does, for every row, what
``SafetyFilter(GradedACCEnv).step`` does for one env, from the same formulas: map the action to
``u_ref``, the barrier with the current ``d_hat``, the projection, the applied action re-mapped
for the plant, RK4 on the row's road, the observer, the envelope monitor, reward, cost and
``h_true``, written straight into preallocated arrays (:func:`~dopcbf_gym.kernel.buffers`: one row
per reported name, a column per env). The state lives in one structured array (:data:`~dopcbf_gym.kernel.ROW`),
the roads' knots and the leaders' schedules in one :class:`~dopcbf_gym.pool.Pool`, so that restarting
rows costs time in the rows restarted only. The filter is the ACC's derived one
(:class:`~dopcbf_gym.filter.Filter` of :class:`~dopcbf_gym.systems.acc.ACCSystem`). With
``solver="osqp"`` the projection is one OSQP solve per row (the reference) on the generated
rows, before the kernel.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym import kernel as K
from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.leaders import LeaderPlan
from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.model import ACCModel
from dopcbf_gym.pool import Pool, knot_table
from dopcbf_gym.roads import RoadProfile
from dopcbf_gym.systems.acc import ACCSystem, theta_from_disturbance

#: StepResult's names -> the kernel's float and flag entries (the filter's: ``None`` without a filter)
_FLOATS = {
    "reward": K.REWARD,
    "u": K.U_,
    "jerk": K.JERK,
    "efficiency_term": K.EFFICIENCY,
    "jerk_term": K.JERK_TERM,
    "collision_term": K.COLLISION_TERM,
    "alive_term": K.ALIVE_TERM,
    "theta": K.THETA,
    "h_true": K.H_TRUE,
}
_FILTER_FLOATS = {
    "action_agent": K.ACTION_AGENT,
    "action_applied": K.ACTION_APPLIED,
    "u_agent": K.U_AGENT,
    "u_filter": K.U_FILTER,
    "h": K.H_,
    "iota": K.IOTA,
}
_FILTER_BOOLS = {
    "intervened": K.INTERVENED,
    "feasible": K.FEASIBLE,
    "fallback_active": K.FALLBACK_ACTIVE,
    "assumptions_hold": K.HOLD,
}


class StepResult:
    """Per-row results of one batched step (arrays of shape ``(N,)``), read by name from a copy of the
    kernel's output (valid after later steps).

    | name | unit | meaning |
    | --- | --- | --- |
    | `reward`, `efficiency_term`, `jerk_term`, `collision_term`, `alive_term` | - | the reward and its parts |
    | `collided` | bool | `D <= 0` after the step |
    | `u` | m/s^2 | acceleration the plant received |
    | `jerk` | m/s^3 | `(u - u_prev) / dt` |
    | `theta`, `h_true` | rad, m | true grade at the new position, true barrier |
    | `action_agent`, `action_applied` | - | normalised actions (filter only; `None` without) |
    | `u_agent`, `u_filter` | m/s^2 | the agent's acceleration, the filter's solution (what the observer is told) |
    | `intervened`, `feasible`, `fallback_active`, `assumptions_hold` | bool | the filter's decision, the envelope after the step |
    | `h`, `iota` | m, m/s | the layer's barrier at the decision and its observer-error term |
    """

    __slots__ = ("_F", "_B", "_filtered")

    def __init__(self, F: np.ndarray, B: np.ndarray, filtered: bool) -> None:
        self._F, self._B, self._filtered = F, B, filtered

    @property
    def collided(self) -> np.ndarray:
        return self._B[K.COLLISION]

    def __getattr__(self, name: str):
        if name in _FLOATS:
            return self._F[_FLOATS[name]]
        if name in _FILTER_FLOATS:
            return self._F[_FILTER_FLOATS[name]] if self._filtered else None
        if name in _FILTER_BOOLS:
            return self._B[_FILTER_BOOLS[name]] if self._filtered else None
        raise AttributeError(f"StepResult has no field {name!r}")


class RowRoads:
    """The rows' roads (``roads[i]``: row ``i``'s :class:`~dopcbf_gym.roads.RoadProfile`); ``grade(s)`` takes
    positions of shape ``(N,)`` (row ``i``: road ``i`` at ``s[i]``)."""

    def __init__(self, n: int) -> None:
        self.roads: list[RoadProfile | None] = [None] * n

    def grade(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        if s.shape != (len(self.roads),):
            raise ValueError(f"positions must have shape ({len(self.roads)},), got {s.shape}")
        return np.array([float(self._road(i).grade(float(x))) for i, x in enumerate(s)])

    def _road(self, i: int) -> RoadProfile:
        road = self.roads[i]
        if road is None:
            raise ValueError(f"row {i} has no road yet (BatchedACC.set_rows gives it one)")
        return road


class BatchedACC:
    """``N`` copies of the graded-road ACC env, optionally behind the safety filter, as arrays.

    ## Parameters
    `n`: number of rows; `config`: a :class:`GradedACCConfig` (or dict) shared by all rows;
    `safety`: the filter, a :class:`~dopcbf_gym.filter.FilterConfig` or dict (`None`: no filter, no
    observer), with keyword overrides of its fields (`layer=...`, `fallback=...`: as
    :class:`~dopcbf_gym.wrappers.SafetyFilter`; the same defaults); `declared_roads=False` hides the
    roads' bounds from the monitor (as an env that cannot declare its road), so that only the online
    checks flag; `max_steps`: a row reports `truncated` after this many steps since its restart (`None`:
    never). Roads must be :class:`~dopcbf_gym.roads.KnotRoad` or :class:`~dopcbf_gym.roads.ConstantGrade`
    (every road the package makes), which the kernel evaluates compiled.

    ## State (arrays of shape `(N,)`, SI units)
    `D` [m], `v` [m/s], `s` [m], `v_lead` [m/s], `t` [s], `u_prev` [m/s^2]; with a filter also
    the observer's `d_hat` [m/s^2] and `error_bound` [m/s^2], and `hold`, `road_ok`.
    All are read from :attr:`rows` (:data:`~dopcbf_gym.kernel.ROW`) as copies, so arrays handed
    out stay valid; rows are (re)started with :meth:`set_rows`. What the last step (or restart) reported
    is in :attr:`F`, :attr:`B`, :attr:`C` and :attr:`OB` (:func:`~dopcbf_gym.kernel.buffers`).
    """

    def __init__(
        self,
        n: int,
        config: GradedACCConfig | dict | None = None,
        safety: FilterConfig | dict | None = None,
        declared_roads: bool = True,
        max_steps: int | None = None,
        **filter_overrides: Any,
    ) -> None:
        self.n = V.positive_int("n", n)
        self.config = V.from_mapping(GradedACCConfig, config, "GradedACCConfig")
        cfg = self.config
        self.plant = ACCModel(cfg.params)
        self._u_min, self._u_max = cfg.params.accel_bounds
        self.reward_config = cfg.reward.resolve(self._u_min, self._u_max, cfg.dt)
        self.safety = filter_config(safety, filter_overrides)
        self.layer = None if self.safety is None else self.safety.layer
        self.filter = None if self.safety is None else Filter(ACCSystem.from_vehicle(cfg.params), self.safety, cfg.dt)
        flt = self.filter
        self.declared_roads = bool(declared_roads)
        penalty = 0.0 if self.safety is None else self.safety.intervention_penalty
        self.params = K.kernel_params(cfg, flt, penalty, max_steps=max_steps)
        self._fpp = K.NO_FILTERS if flt is None else np.stack([flt.P, flt.PM])
        self.rows = np.zeros(self.n, K.ROW)
        self.rows["hold"] = self.rows["road_ok"] = True
        self.rows["lead_n"] = self.rows["knot_n"] = 1  # a flat road and a constant leader until set
        self.rows["lead_max"] = np.inf
        self.F, self.B, self.C, self.OB = K.buffers(self.n)
        self.pool = Pool(64 * self.n)
        self._road_seg: list[tuple[int, int] | None] = [None] * self.n
        self._lead_seg: list[tuple[int, int] | None] = [None] * self.n
        self.roads = RowRoads(self.n)
        #: the leader kinds seen, in the order of their codes (``C[LEADER]``)
        self.leader_kinds: list[str] = []
        self._osqp: Any = None
        if flt is not None and self.safety is not None and self.safety.solver == "osqp":
            self._osqp = flt.new_rows(self.n)
        self._started = False

    @property
    def certified(self) -> bool:
        return True if self.filter is None else self.filter.certified

    @property
    def fallback(self) -> str | None:
        return None if self.filter is None else self.filter.fallback

    # --- state (copies of the rows' fields) -----------------------------------------------
    def _field(self, name: str) -> np.ndarray:
        return self.rows[name].copy()

    D = property(lambda self: self._field("D"), doc="gap to the leader [m]")
    v = property(lambda self: self._field("v"), doc="ego speed [m/s]")
    s = property(lambda self: self._field("s"), doc="position along the road [m]")
    v_lead = property(lambda self: self._field("v_lead"), doc="leader speed [m/s]")
    t = property(lambda self: self._field("t"), doc="time since the row's reset [s]")
    u_prev = property(lambda self: self._field("u_prev"), doc="last applied acceleration [m/s^2]")
    d_hat = property(lambda self: self._field("d_hat"), doc="the observers' estimates [m/s^2]")
    error_bound = property(lambda self: self._field("error_bound"), doc="the observers' error bounds [m/s^2]")
    hold = property(lambda self: self._field("hold"), doc="the envelope's assumptions hold (bool)")
    road_ok = property(lambda self: self._field("road_ok"), doc="the declared road is inside the envelope (bool)")

    @property
    def theta_hat(self) -> np.ndarray:
        if self.filter is None:
            raise AttributeError("theta_hat: no observer runs without a filter (safety=None)")
        v = self.filter.setup.values
        return np.asarray(theta_from_disturbance(self._field("d_hat"), v["g"], v["theta_max"]))

    # --- rows ---------------------------------------------------------------------------
    def set_rows(
        self,
        index: np.ndarray,
        D: np.ndarray,
        v: np.ndarray,
        v_lead: np.ndarray,
        roads: Sequence[RoadProfile],
        lead_plans: Sequence[LeaderPlan] | None = None,
    ) -> None:
        """(Re)start the rows ``index`` at ``s = t = 0`` with the given initial state and roads.

        ``lead_plans[k]``: the :class:`~dopcbf_gym.envs.leaders.LeaderPlan` of row ``index[k]``
        (needed unless the leader is constant). Starts the observers at ``d_hat = 0``. Costs time in
        the rows restarted only (their knots and schedules go into the pool in place or into reused space).
        """
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        if len(roads) != len(index):
            raise ValueError(f"need one road per row: {len(index)} rows, {len(roads)} roads")
        if not self._started:
            if len(index) != self.n or not np.array_equal(np.sort(index), np.arange(self.n)):
                raise ValueError("the first set_rows() call must set every row")
            self._started = True
        scheduled = self.config.leader.kind != "constant"
        if scheduled and (lead_plans is None or len(lead_plans) != len(index)):
            raise ValueError(f"a {self.config.leader.kind!r} leader needs one LeaderPlan per row")
        env = None if self.filter is None or not self.declared_roads else self.filter.setup.envelope
        rows, pool, kinds = self.rows, self.pool, self.leader_kinds
        k = len(index)
        D, v, v_lead = (np.asarray(a, dtype=float).reshape(k).tolist() for a in (D, v, v_lead))
        for j, i in enumerate(index.tolist()):  # one record at a time: a reset restarts a row or a few
            road = roads[j]
            table = knot_table(road)
            if table is None:
                raise TypeError("BatchedACC needs KnotRoad or ConstantGrade roads (the kernel's knot tables)")
            self._road_seg[i] = seg = pool.put(table[:2], self._road_seg[i])
            self.roads.roads[i] = road
            r = rows[i]
            r["knot_lo"], r["knot_n"], r["smooth"] = seg[0], len(table[0]), table[2]
            r["D"], r["v"], r["v_lead"] = D[j], v[j], v_lead[j]
            if lead_plans is not None:
                p = lead_plans[j]
                self._lead_seg[i] = seg = pool.put((p.times, p.acc), self._lead_seg[i])
                r["lead_lo"], r["lead_n"], r["lead_min"], r["lead_max"] = seg[0], len(p.times), p.min_speed, p.max_speed
                if p.kind not in kinds:
                    kinds.append(p.kind)
                self.C[K.LEADER, i] = kinds.index(p.kind)
            if env is not None:
                r["road_ok"] = not env.road_violations(*road.bounds())
            elif self.filter is not None:
                r["road_ok"] = True
        K.restart_rows(rows, self.params, self._fpp, pool.data, index, self.F, self.B, self.C, self.OB)
        if self._osqp is not None:
            self._osqp.reset(index, np.zeros((len(index), 3)))

    # --- one step -------------------------------------------------------------------------
    def advance(self, action: np.ndarray, active: np.ndarray | None = None) -> int:
        """Step every row that is not pending with normalised actions ``action`` (N,) (clipped to ``[-1, 1]``
        by the kernel); the results are in :attr:`F`, :attr:`B`, :attr:`OB`. Returns the number of rows done.

        ``active`` (bool (N,)) marks the rows whose result is used; with OSQP only those are
        solved (the others are about to be reset). The state of every row advances.
        """
        action = np.ascontiguousarray(action, dtype=np.float64).reshape(self.n)
        given = self._osqp is not None
        if given:
            self._osqp_decisions(np.clip(action, -1.0, 1.0), np.ones(self.n, dtype=bool) if active is None else active)
        done = K.step_rows(
            self.rows, self.params, self._fpp, self.pool.data, action, self.F, self.B, self.C, self.OB, given
        )
        if done < 0:
            raise ValueError(f"actions must be finite, got {action[~np.isfinite(action)][:3]!r}")
        return done

    def step(self, action: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """:meth:`advance`, then the rows' results as a :class:`StepResult` (a copy)."""
        self.advance(action, active)
        return StepResult(self.F.copy(), self.B.copy(), self.layer is not None)

    def _osqp_decisions(self, action: np.ndarray, active: np.ndarray) -> None:
        """The OSQP reference: one solve per active row on the generated rows (the filter's own reference path)."""
        r, q = self.rows, self._osqp
        u_ref = np.where(action < 0.0, action * -self._u_min, action * self._u_max)
        lam = float(self.params["smooth"][0])  # the projection's target, as the kernel's
        target = u_ref if lam == 0.0 else (u_ref + lam * r["u_prev"]) / (1.0 + lam)
        q.d_hat[:, 0], q.hold[:] = r["d_hat"], r["hold"]
        x = np.stack([r["D"], r["v"], r["v_lead"]], axis=1)
        q.decide_reference(x, target[:, None], active)
        self.F[K.U_FILTER], self.B[K.FEASIBLE] = q.u[:, 0], q.out[:, 0].astype(bool)
        self.F[K.H_], self.F[K.IOTA], self.B[K.FALLBACK_ACTIVE] = q.out[:, 2], q.out[:, 3], q.out[:, 5].astype(bool)
        self.C[K.BARRIER] = q.out[:, 4].astype(np.int64)

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """True grade [rad] at the current positions and the true barrier ``h_true`` [m] (the last report's)."""
        return self.F[K.THETA].copy(), self.F[K.H_TRUE].copy()

    def observation(self) -> np.ndarray:
        """The env's observation (:func:`~dopcbf_gym.envs.graded_acc.acc_observation`), float32, shape ``(N, 5)``."""
        return self.OB.copy()


def filter_config(safety: FilterConfig | dict | str | None, overrides: dict[str, Any]) -> FilterConfig | None:
    """The filter a batched constructor was given: ``safety`` (a config, a dict, or a layer name) with
    keyword overrides; ``None`` (or ``layer=None``, whatever the other filter options) is no filter."""
    if "layer" in overrides and overrides["layer"] is None:
        return None
    if isinstance(safety, str):
        safety = {"layer": safety}
    if safety is None and not overrides:
        return None
    return FilterConfig.build(safety, **overrides)


__all__ = ["BatchedACC", "RowRoads", "StepResult", "filter_config"]
