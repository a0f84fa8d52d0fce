"""The batched core: ``N`` graded-road ACC plants, observers and safety filters stepped as numpy arrays.

Nothing here re-implements a formula: the plant is :meth:`ACCModel.step`, the roads a
:class:`~dopcbf_gym.roads.RoadBatch`, the observer :func:`road_grade_observer_step` and
:func:`error_bound_step`, the barrier :meth:`ACCBarrier.terms`, the projection
:func:`project_1d` (or a loop over :class:`~dopcbf_gym.qp.ScalarFilterQP` with OSQP, the
reference), the reward :func:`reward_terms`, the leader :func:`leader_speed_limit` and the
action map :mod:`dopcbf_gym.interface` -- all of which accept a leading batch axis.

One :meth:`BatchedACC.step` does, for every row, exactly what
``SafetyFilter(GradedACCEnv).step`` does for one env (same order of operations, so that the
two agree to round-off): map the action to ``u_ref``, evaluate the barrier with the current
``d_hat``, project, re-map the applied action for the plant, integrate RK4, advance the
observer, compute reward, cost and ``h_true``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.barriers import CBFGains, true_barrier
from dopcbf_gym.envelope import DesignEnvelope
from dopcbf_gym.envs.graded_acc import GradedACCConfig, acc_observation
from dopcbf_gym.envs.leaders import SWITCH_TOL_S, LeaderPlan, leader_speed_limit
from dopcbf_gym.envs.rewards import reward_terms
from dopcbf_gym.filter_step import build_filter, decide, initial_hold, observe
from dopcbf_gym.interface import piecewise_accel_to_action, piecewise_action_to_accel
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.model import ACCModel
from dopcbf_gym.qp import SOLVERS, ScalarFilterQP, project_1d
from dopcbf_gym.roads import RoadBatch, RoadProfile

FILTERS = LAYERS  # the one vocabulary: dopcbf_gym.layers


class StepResult(NamedTuple):
    """Per-row results of one batched step (arrays of shape ``(N,)`` unless noted)."""

    reward: np.ndarray
    collided: np.ndarray  # bool
    u: np.ndarray  # acceleration the plant received [m/s^2]
    jerk: np.ndarray  # [m/s^3]
    efficiency_term: np.ndarray
    jerk_term: np.ndarray
    collision_term: np.ndarray
    alive_term: np.ndarray
    theta: np.ndarray  # true grade at the new position [rad]
    h_true: np.ndarray  # [m]
    # the safety filter (None when the engine has no filter)
    action_agent: np.ndarray | None  # (N,) normalised
    action_applied: np.ndarray | None  # (N,) normalised
    u_agent: np.ndarray | None  # [m/s^2]
    u_filter: np.ndarray | None  # the filter's solution [m/s^2] (what the observer is told)
    intervened: np.ndarray | None
    feasible: np.ndarray | None
    h: np.ndarray | None  # the layer's barrier at the decision [m]
    iota: np.ndarray | None
    assumptions_hold: np.ndarray | None = None  # bool: the envelope's assumptions hold (after the step)
    fallback_active: np.ndarray | None = None  # bool: the fallback layer made this step's decision


class BatchedACC:
    """``N`` copies of the graded-road ACC env, optionally behind the safety filter, as arrays.

    ## Parameters
    `n`: number of rows; `config`: a :class:`GradedACCConfig` (or dict) shared by all rows;
    `layer`: `None` (no filter, no observer) or one of :data:`FILTERS` (as
    :class:`~dopcbf_gym.wrappers.SafetyFilter`); `gains` (:class:`CBFGains` or dict);
    `solver`: `"closed_form"` (vectorised) or `"osqp"` (a loop over per-row OSQP
    projectors: the reference); `model`: the :class:`ACCModel` the filter believes (default:
    the plant's); `intervention_penalty`, `intervention_tol` [m/s^2], `envelope` and
    `fallback` as in the wrapper (the same defaults: gains certified for the envelope);
    `declared_roads=False` hides the roads' bounds from the monitor (as an env that cannot
    declare its road), so that only the online checks flag.

    ## State (arrays of shape `(N,)`, SI units)
    `D` [m], `v` [m/s], `s` [m], `v_lead` [m/s], `t` [s], `u_prev` [m/s^2]; with a filter also
    the observer's `z`, `d_hat` [m/s^2], `v_obs` [m/s] and `error_bound` [m/s^2].
    Rows are (re)initialised with :meth:`set_rows`; state arrays are replaced (never written in
    place) by :meth:`step`, so arrays handed out stay valid.
    """

    def __init__(
        self,
        n: int,
        config: GradedACCConfig | dict | None = None,
        layer: str | None = None,
        gains: CBFGains | dict | str | None = None,
        solver: str = "closed_form",
        model: ACCModel | None = None,
        intervention_penalty: float = 0.0,
        intervention_tol: float = 1e-6,
        observer_discretization: str = "exact",
        envelope: DesignEnvelope | dict | None = None,
        fallback: str | None = None,
        declared_roads: bool = True,
    ) -> None:
        self.n = V.positive_int("n", n)
        self.config = V.from_mapping(GradedACCConfig, config, "GradedACCConfig")
        cfg = self.config
        self.plant = ACCModel(cfg.params)
        self._u_min, self._u_max = float(cfg.params.u_min), float(cfg.params.u_max)
        self.reward_config = cfg.reward.resolve(self._u_min, self._u_max, cfg.dt)
        self.layer = None if layer is None else V.choice("layer", layer, FILTERS)
        self.solver = V.choice("solver", solver, SOLVERS)
        parts = build_filter(
            "dopcbf" if layer is None else self.layer, self.plant if model is None else model, gains, envelope,
            fallback, cfg.dt, observer_discretization, "BatchedACC", warn=layer is not None,
        )  # fmt: skip
        self.envelope, self.filter_model, self.gains, self.certified = parts[:4]
        self.barrier, self.fallback, self.fallback_barrier, self.observer, self.monitor = parts[4:]
        self.declared_roads = bool(declared_roads)
        self.intervention_penalty = V.nonnegative("intervention_penalty", intervention_penalty)
        self.intervention_tol = V.nonnegative("intervention_tol", intervention_tol)
        self._leader = cfg.leader
        z = np.zeros(self.n)
        self.D, self.v, self.s, self.v_lead, self.t, self.u_prev = (z.copy() for _ in range(6))
        self.roads: RoadBatch | None = None
        self._lead_times = self._lead_acc = None
        self._lead_len = self._lead_idx = None
        self._lead_min = np.zeros(self.n)
        self._lead_max = np.full(self.n, np.inf)
        self._rows = np.arange(self.n)
        if self.layer is not None:
            self.mon = self.monitor.initial(self.n)
            self.road_ok = np.ones(self.n, dtype=bool)
            self.hold = np.ones(self.n, dtype=bool)
            self.observer.reset(z.copy())
            self._qps = (
                [ScalarFilterQP(self._u_min, self._u_max, solver="osqp") for _ in range(self.n)]
                if self.solver == "osqp" and self.layer != "none"
                else None
            )

    # --- rows ---------------------------------------------------------------------------
    def set_rows(
        self,
        index: np.ndarray,
        D: np.ndarray,
        v: np.ndarray,
        v_lead: np.ndarray,
        roads: list[RoadProfile],
        lead_plans: list[LeaderPlan] | None = None,
    ) -> None:
        """(Re)start the rows ``index`` at ``s = t = 0`` with the given initial state and roads.

        ``lead_plans[k]``: the :class:`~dopcbf_gym.envs.leaders.LeaderPlan` of row ``index[k]``
        (needed unless the leader is constant).
        Starts the observers as :meth:`RoadGradeObserver.reset` does (``d_hat = 0``).
        """
        index = np.asarray(index, dtype=np.intp).reshape(-1)
        if len(roads) != len(index):
            raise ValueError(f"need one road per row: {len(index)} rows, {len(roads)} roads")
        if self.roads is None:
            if len(index) != self.n or not np.array_equal(np.sort(index), self._rows):
                raise ValueError("the first set_rows() call must set every row")
            order = np.argsort(index)
            self.roads = RoadBatch([roads[k] for k in order])
        else:
            for k, i in enumerate(index):
                self.roads.replace(int(i), roads[k])
        for name, val in (("D", D), ("v", v), ("v_lead", v_lead), ("s", 0.0), ("t", 0.0), ("u_prev", 0.0)):
            arr = getattr(self, name).copy()  # never write into an array handed out
            arr[index] = val
            setattr(self, name, arr)
        if self._leader.kind != "constant":
            if lead_plans is None or len(lead_plans) != len(index):
                raise ValueError(f"a {self._leader.kind!r} leader needs one LeaderPlan per row")
            self._set_schedules(index, [(p.times, p.acc) for p in lead_plans])
            self._lead_min = self._lead_min.copy()
            self._lead_max = self._lead_max.copy()
            self._lead_min[index] = [p.min_speed for p in lead_plans]
            self._lead_max[index] = [p.max_speed for p in lead_plans]
        if self.layer is not None:
            self.observer.reset_rows(index, self.v[index])
            init = self.monitor.initial(len(index))
            self.mon = type(self.mon)(*(np.array(a, copy=True) for a in self.mon))
            for a, b in zip(self.mon, init, strict=True):
                a[index] = b
            self.road_ok = self.road_ok.copy()
            if self.declared_roads:
                self.road_ok[index] = [not self.envelope.road_violations(*r.bounds()) for r in roads]
            self.hold = self.hold.copy()
            self.hold[index] = initial_hold(self.envelope, self.road_ok[index], self.v[index])
            if self._qps is not None:
                for i in index:
                    self._qps[i].reset()

    def _set_schedules(self, index, schedules) -> None:
        k_max = max(len(t) for t, _ in schedules)
        if self._lead_times is None or self._lead_times.shape[1] < k_max:
            width = max(k_max, 0 if self._lead_times is None else self._lead_times.shape[1])
            times = np.full((self.n, width), np.inf)
            acc = np.zeros((self.n, width))
            if self._lead_times is not None:
                w = self._lead_times.shape[1]
                times[:, :w], acc[:, :w] = self._lead_times, self._lead_acc
            self._lead_times, self._lead_acc = times, acc
            if self._lead_len is None:
                self._lead_len = np.ones(self.n, dtype=np.intp)
                self._lead_idx = np.zeros(self.n, dtype=np.intp)
        for i, (t, a) in zip(index, schedules, strict=True):
            self._lead_times[i] = np.inf
            self._lead_acc[i] = 0.0
            self._lead_times[i, : len(t)] = t
            self._lead_acc[i, : len(a)] = a
            self._lead_len[i] = len(t)
            self._lead_idx[i] = 0

    def _leader_accel(self):
        if self._leader.kind == "constant":
            return 0.0
        idx, rows, times = self._lead_idx, self._rows, self._lead_times
        last = self._lead_len - 1
        while True:  # the scalar env's "advance while t >= next switch time", row by row
            adv = (idx < last) & (self.t >= times[rows, idx] - SWITCH_TOL_S)
            if not adv.any():
                break
            idx = idx + adv
        self._lead_idx = idx
        return leader_speed_limit(
            self._lead_acc[rows, idx], self.v_lead, self.config.dt, self._lead_min, self._lead_max
        )

    # --- the filter ----------------------------------------------------------------------
    @property
    def d_hat(self) -> np.ndarray:
        """The observers' estimates [m/s^2], one per row."""
        return np.asarray(self.observer.d_hat)  # the rows' array itself (no copy)

    @property
    def error_bound(self) -> np.ndarray:
        """The observers' error bounds [m/s^2]."""
        return np.asarray(self.observer.error_bound)  # the rows' array itself (no copy)

    @property
    def theta_hat(self) -> np.ndarray:
        return np.asarray(self.observer.theta_hat)

    def _project(self, u_ref, a, b, active):
        if self._qps is None:
            return project_1d(u_ref, a, b, self._u_min, self._u_max)
        u = np.empty(self.n)
        feasible = np.ones(self.n, dtype=bool)
        for i in np.flatnonzero(active):
            res = self._qps[i].solve(float(u_ref[i]), float(a[i]), float(b[i]))
            u[i], feasible[i] = res.u, res.feasible
        u[~active] = u_ref[~active]
        return u, feasible

    # --- one step -------------------------------------------------------------------------
    def step(self, action: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """Step every row with normalised actions ``action`` (N,) already clipped to ``[-1, 1]``.

        ``active`` (bool (N,)) marks the rows whose result is used; with OSQP only those are
        solved (the others are about to be reset). The state of every row advances.
        """
        cfg = self.config
        u_min, u_max = self._u_min, self._u_max
        f = None
        if self.layer is None:
            u = piecewise_action_to_accel(action, u_min, u_max)
        else:
            u_ref = piecewise_action_to_accel(action, u_min, u_max)
            act = np.ones(self.n, dtype=bool) if active is None else active
            dec = decide(self.layer, self.barrier, self.fallback_barrier, self.D, self.v, self.v_lead, self.d_hat,
                         u_ref, self.hold, lambda ur, a, b: (*self._project(ur, a, b, act), 0.0),
                         self.intervention_tol)  # fmt: skip
            applied = np.where(dec.intervened, piecewise_accel_to_action(dec.u, u_min, u_max), action)
            u = piecewise_action_to_accel(applied, u_min, u_max)  # what the env makes of the applied action
            f = (action, applied, u_ref, dec.u, dec.intervened, dec.feasible, dec.terms.h, dec.terms.iota)
        a_lead = self._leader_accel()
        self.D, self.v, self.s, self.v_lead = self.plant.step(
            self.D, self.v, self.s, self.v_lead, u, cfg.dt, self.roads.grade, cfg.substeps, a_lead
        )
        self.t = self.t + cfg.dt
        collided = self.D <= 0.0
        reward, eff_t, jerk_t, coll_t, alive_t = reward_terms(
            self.D, self.v, u, self.u_prev, cfg.dt, collided.astype(float), cfg.v_ref, self.reward_config
        )
        jerk = (u - self.u_prev) / cfg.dt
        self.u_prev = u
        if f is not None:
            self.mon, self.hold = observe(self.observer, self.monitor, self.mon, dec.u, self.v, self.road_ok)
            if self.intervention_penalty > 0.0:
                reward = reward - self.intervention_penalty * np.where(
                    f[4], np.abs(f[1] - np.clip(action, -1.0, 1.0)), 0.0
                )
        theta, h_true = self.measure()
        if f is None:
            return StepResult(reward, collided, u, jerk, eff_t, jerk_t, coll_t, alive_t, theta, h_true, *(None,) * 8)
        return StepResult(
            reward, collided, u, jerk, eff_t, jerk_t, coll_t, alive_t, theta, h_true, *f, self.hold,
            dec.fallback_active,
        )  # fmt: skip

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """True grade [rad] at the current positions and the true barrier ``h_true`` [m]."""
        theta = self.roads.grade(self.s)
        return theta, np.asarray(true_barrier(self.D, self.v, theta, self.plant))

    def observation(self) -> np.ndarray:
        """The env's observation (:func:`~dopcbf_gym.envs.graded_acc.acc_observation`), float32, shape ``(N, 5)``."""
        return acc_observation(self.D, self.v, self.v_lead)
