"""The ACC's compiled kernel: the filtered step over rows, from the formulas below it.

numba compiles, for floats, the ACC plant and task (:func:`~dopcbf_gym.model.rk4_step`,
:func:`~dopcbf_gym.roads.knot_grade`, the reward, the leader and the action map) and the ACC's
*derived* filter (:mod:`dopcbf_gym.systems._generated.acc`: its ``decide``, ``observe`` and
``monitor``, generated from :class:`~dopcbf_gym.systems.acc.ACCSystem`) into loops over rows.
Nothing here is a formula: this module fixes the order of one step (:func:`engine_row`, the
batched engine's step, the same order as ``SafetyFilter(GradedACCEnv).step``; :func:`study_row`,
the road study's run) and lays the state out: ``rows`` (:data:`ROW`: one env's plant, observer,
monitor, leader), ``params`` (:data:`PARAMS`, one record: what every row shares), ``FPP`` (the
filter's and the monitor's constants stacked), ``pool`` (the roads' knots and leaders' schedules,
:class:`~dopcbf_gym.pool.Pool`) and what a step reports, written in place (:func:`buffers`).

Batches run in parallel over the cores from :data:`PARALLEL_MIN_ROWS` rows; smaller
ones on one core, where thread start-up would cost more than it saves. The compiled code is cached
on disk, under ``$DOPCBF_CACHE_DIR`` (default ``~/.cache/dopcbf_gym``), in a folder named by a
digest of every source file it is compiled from, so that an edited formula is never served from
a stale cache; a damaged entry is discarded and compiled again, a read-only folder only read
(:func:`~dopcbf_gym._jit.compiled`). :func:`warmup` compiles (or loads) everything.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import prange

from dopcbf_gym import _jit as J
from dopcbf_gym import _validate as V
from dopcbf_gym._compiling import eager
from dopcbf_gym.clf import clf_minimiser
from dopcbf_gym.interface import piecewise_accel_to_action, piecewise_action_to_accel
from dopcbf_gym.layers import LAYER_SPECS
from dopcbf_gym.model import rk4_step
from dopcbf_gym.roads import grade_at, grade_rows, knot_grade_many
from dopcbf_gym.systems._generated import acc as F  # the ACC's derived filter (dopcbf_gym.codegen)
from dopcbf_gym.task import SWITCH_TOL_S, leader_speed_limit, reward_value, reward_weights, true_barrier_value

f8, i8, b1 = np.float64, np.int64, np.bool_

#: one row's state (SI units; see :class:`~dopcbf_gym.vector.engine.BatchedACC`); the road's knots and the
#: leader's schedule are segments of one float pool (:class:`~dopcbf_gym.vector.pool.Pool`): ``s`` at
#: ``pool[knot_lo : knot_lo + knot_n]``, ``theta`` right after; the schedule's times, then its accelerations
ROW = np.dtype(
    [
        ("D", f8), ("v", f8), ("s", f8), ("v_lead", f8), ("t", f8), ("u_prev", f8),  # plant [m, m/s, m, m/s, s, m/s^2]
        ("z", f8), ("d_hat", f8), ("v_obs", f8), ("error_bound", f8),  # observer [-, m/s^2, m/s, m/s^2]
        ("mon_d", f8), ("mon_excess", f8), ("mon_rate", f8),  # envelope monitor [m/s^2, m/s^2, m/s^3]
        ("hold", b1), ("road_ok", b1),  # the envelope's assumptions hold; the declared road is inside it
        ("lead_idx", i8), ("lead_lo", i8), ("lead_n", i8), ("lead_min", f8), ("lead_max", f8),  # leader schedule
        ("knot_lo", i8), ("knot_n", i8), ("smooth", b1),  # the road's knot table in the pool
        ("elapsed", i8), ("pending", b1),  # steps since the reset; done, to be reset (not stepped)
    ]
)  # fmt: skip

#: the constants all rows share (one record); the filter's are the generated module's vectors FP, FPM
PARAMS = np.dtype(
    [
        ("dt", f8), ("substeps", i8), ("u_min", f8), ("u_max", f8),  # control period [s], input bounds [m/s^2]
        ("drag", f8), ("g", f8), ("T", f8), ("mu", f8),  # the plant: c/M [1/m], g [m/s^2], T [s], mu [-]
        ("filtered", b1), ("kind", i8), ("fallback", i8), ("monitor", b1), ("penalty", f8), ("smooth", f8),  # filter
        ("e0", f8),  # the observer's initial error bound [m/s^2]
        ("v_ref", f8), ("w_eff", f8), ("speed_scale", f8), ("hw_mode", f8), ("hw_sigma", f8), ("hw_free", f8),
        ("w_jerk", f8), ("jerk_scale", f8), ("w_coll", f8), ("alive", f8),  # the reward (reward_value)
        ("schedule", b1),  # the leader follows a schedule (else constant speed)
        ("max_steps", i8),  # a row is truncated after this many steps (0: never)
        ("clf_drag", f8), ("clf_v_ref", f8), ("clf_gamma", f8), ("clf_p", f8), ("informed", b1),  # the study's nominal
    ]
)  # fmt: skip

#: what a step reports, one row of a preallocated array per name (a column per env): floats ``F`` (N_FLOAT, N),
#: flags ``B`` (N_BOOL, N) and codes ``C`` (N_CODE, N; ``barrier``: the tightest barrier's index, -1 none;
#: ``leader``: the episode's leader kind, set at a reset); the observation ``OB`` (N, 5) float32
FLOATS = ("reward", "cost", "h_true", "theta", "D", "v", "v_lead", "s", "t", "u", "jerk", "headway", "efficiency",
          "jerk_term", "collision_term", "alive_term", "action_agent", "action_applied", "u_agent", "u_filter", "h",
          "iota", "d_hat", "error_bound", "disturbance_rate")  # fmt: skip
(REWARD, COST, H_TRUE, THETA, D_, V_, V_LEAD, S_, T_, U_, JERK, HEADWAY, EFFICIENCY, JERK_TERM, COLLISION_TERM,
 ALIVE_TERM, ACTION_AGENT, ACTION_APPLIED, U_AGENT, U_FILTER, H_, IOTA, D_HAT, ERROR_BOUND, RATE) = range(len(FLOATS))  # fmt: skip
BOOLS = ("terminated", "truncated", "collision", "intervened", "feasible", "fallback_active", "assumptions_hold",
         "declared_in_envelope")  # fmt: skip
TERMINATED, TRUNCATED, COLLISION, INTERVENED, FEASIBLE, FALLBACK_ACTIVE, HOLD, DECLARED = range(len(BOOLS))
CODES = ("barrier", "leader")
BARRIER, LEADER = range(len(CODES))
#: the observation's cap on the time headway [s] (a far leader, or standstill)
HEADWAY_OBS_CAP_S = 10.0


def buffers(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed ``(F, B, C, OB)`` for ``n`` rows (what a step writes)."""
    return (
        np.zeros((len(FLOATS), n)),
        np.zeros((len(BOOLS), n), b1),
        np.zeros((len(CODES), n), i8),
        np.zeros((n, 5), np.float32),
    )


#: rows from which a step runs in parallel (2 cores, us a row-step: serial 0.51; parallel 0.69/0.48/0.37 at 64/128/256)
PARALLEL_MIN_ROWS = 128


# --- one row ------------------------------------------------------------------------------------
@J.jitable
def _road(knot_s, knot_th, knot_lo, knot_n, knot_smooth, i):
    lo = knot_lo[i]
    return knot_s[lo : lo + knot_n[i]], knot_th[lo : lo + knot_n[i]], knot_smooth[i]


@J.jitable
def _pool_road(pool, r):
    """Row ``r``'s knot table ``(s, theta, smooth)``: two segments of the pool."""
    lo, n = r["knot_lo"], r["knot_n"]
    return pool[lo : lo + n], pool[lo + n : lo + 2 * n], r["smooth"]


@J.jitable
def _decide(r, P, FP, S, u_ref):
    """The generated decision (:func:`dopcbf_gym.systems._generated.acc.decide`) at the row's state;
    ``S`` the generated module's scratch (untouched: the ACC has one input and an emergency input).
    Returns ``(u, feasible, intervened, h, iota, barrier, fallback_active)``."""
    res = F.decide(P["kind"], P["fallback"], r["hold"], r["D"], r["v"], r["v_lead"], r["d_hat"], u_ref, FP, S[0],
                   S[1], S[2])  # fmt: skip
    return res[0], res[1], res[2], res[3], res[4], res[5], res[6]


@J.jitable
def _observe(r, P, FP, FPM, v_prev, u):
    """The generated observer and (``P["monitor"]``) envelope monitor after the plant moved; the observer
    is told the filter's input ``u`` [m/s^2] and the speed measured now (``v_prev`` at the period's start)."""
    o = F.observe(r["D"], v_prev, r["v_lead"], r["D"], r["v"], r["v_lead"], u, r["z"], r["error_bound"], FP)
    r["z"], r["d_hat"], r["error_bound"], r["v_obs"] = o[0], o[1], o[2], r["v"]
    if P["monitor"]:
        q = F.monitor(r["D"], v_prev, r["v_lead"], r["D"], r["v"], r["v_lead"], u, r["mon_d"], r["mon_excess"], FPM)
        r["mon_d"], r["mon_excess"], r["mon_rate"], r["hold"] = q[0], q[1], q[2], q[3] and r["road_ok"]
    else:
        r["hold"] = r["road_ok"]


@J.jitable
def _leader_accel(r, P, pool):
    if not P["schedule"]:
        return 0.0
    idx, n, lo = r["lead_idx"], r["lead_n"], r["lead_lo"]
    while idx < n - 1 and r["t"] >= pool[lo + idx] - SWITCH_TOL_S:
        idx += 1
    r["lead_idx"] = idx
    return leader_speed_limit(pool[lo + n + idx], r["v_lead"], P["dt"], r["lead_min"], r["lead_max"])


@J.jitable
def _move(r, P, u, a_lead, road):
    D, v, s, v_lead = rk4_step(r["D"], r["v"], r["s"], r["v_lead"], u, a_lead, P["dt"], P["substeps"], P["drag"],
                               P["g"], road)  # fmt: skip
    r["D"], r["v"], r["s"], r["v_lead"] = D, v, s, v_lead
    r["t"] = r["t"] + P["dt"]


@J.jitable
def observation_terms(D, v, v_lead):
    """The observation's derived terms: ``min(D / v, 10)`` [s] (10 at standstill) and ``(v - v_lead) / max(D, 1)``
    [1/s] (floats or arrays; the one formula of :func:`~dopcbf_gym.envs.graded_acc.acc_observation`)."""
    moving = v > 0.0
    tau = J.where(moving, J.minimum(D / J.where(moving, v, 1.0), HEADWAY_OBS_CAP_S), HEADWAY_OBS_CAP_S)
    return tau, (v - v_lead) / J.maximum(D, 1.0)


@J.jitable
def _report(r, P, theta, Fo, Bo, OB, i):
    """What a step or a reset reports of row ``r``'s state (column ``i``): the true grade ``theta`` [rad], the
    true barrier and cost, the state, the filter's state and the observation."""
    D, v, v_lead = r["D"], r["v"], r["v_lead"]
    h_true = true_barrier_value(D, v, theta, P["T"], P["mu"], P["g"])
    Fo[H_TRUE, i], Fo[COST, i], Fo[THETA, i] = h_true, 1.0 if h_true < 0.0 else 0.0, theta
    Fo[D_, i], Fo[V_, i], Fo[V_LEAD, i], Fo[S_, i], Fo[T_, i] = D, v, v_lead, r["s"], r["t"]
    Fo[HEADWAY, i] = D / v if v > 0.0 else math.inf
    Fo[D_HAT, i], Fo[ERROR_BOUND, i], Fo[RATE, i] = r["d_hat"], r["error_bound"], r["mon_rate"]
    Bo[HOLD, i], Bo[DECLARED, i] = r["hold"], r["road_ok"]
    tau, rate = observation_terms(D, v, v_lead)
    OB[i, 0], OB[i, 1], OB[i, 2], OB[i, 3], OB[i, 4] = D, v, v_lead - v, tau, rate


@J.jitable
def engine_row(r, P, FP, FPM, S, road, pool, action, given, Fo, Bo, Co, OB, i):
    """One period of one env behind the filter (``P["filtered"]``) or not, in the wrapper's order; what it
    reports goes to column ``i`` of ``Fo``, ``Bo``, ``Co``, ``OB`` (:data:`FLOATS`, :data:`BOOLS`, :data:`CODES`).

    ``action`` is the agent's normalised action in ``[-1, 1]``; ``FP``, ``FPM`` the filter's and the
    monitor's parameter vectors (:class:`~dopcbf_gym.filter.Filter`), ``S`` the generated module's
    scratch; ``road`` a knot table (compiled) or, called from Python, any road
    :func:`~dopcbf_gym.roads.grade_at` evaluates (the scalar env on a road that has no knot table);
    ``pool`` holds the leader's schedule. ``given``: the filter's decision is already in the
    ``u_filter``, ``feasible``, ``h``, ``iota``, ``fallback_active`` and ``barrier`` entries (the OSQP
    reference path); otherwise the generated closed form.
    """
    u_min, u_max = P["u_min"], P["u_max"]
    u_ref = piecewise_action_to_accel(action, u_min, u_max)
    u_f, applied, intervened = u_ref, action, False
    if P["filtered"]:
        lam = P["smooth"]  # the projection's target: the minimiser of |u - u_ref|^2 + lam |u - u_prev|^2
        u_t = u_ref if lam == 0.0 else (u_ref + lam * r["u_prev"]) / (1.0 + lam)
        if given:
            u_f, feasible = Fo[U_FILTER, i], Bo[FEASIBLE, i]
            intervened = abs(u_f - u_t) > FP[TOL]
            h, iota, bar, fb = Fo[H_, i], Fo[IOTA, i], Co[BARRIER, i], Bo[FALLBACK_ACTIVE, i]
        else:  # intervened: the safety rows moved the decision off the target
            u_f, feasible, intervened, h, iota, bar, fb = _decide(r, P, FP, S, u_t)
        if intervened or lam != 0.0:
            applied = piecewise_accel_to_action(u_f, u_min, u_max)
        Fo[U_FILTER, i], Bo[FEASIBLE, i], Bo[INTERVENED, i], Fo[H_, i], Fo[IOTA, i] = u_f, feasible, intervened, h, iota
        Bo[FALLBACK_ACTIVE, i], Co[BARRIER, i] = fb, bar
    u = piecewise_action_to_accel(applied, u_min, u_max)  # what the env makes of the applied action
    a_lead = _leader_accel(r, P, pool)
    v_prev = r["v_obs"]
    _move(r, P, u, a_lead, road)
    collided = r["D"] <= 0.0
    rt = reward_value(r["D"], r["v"], u, r["u_prev"], P["dt"], collided, P["v_ref"], P["w_eff"], P["speed_scale"],
                      P["hw_mode"], P["hw_sigma"], P["hw_free"], P["w_jerk"], P["jerk_scale"], P["w_coll"],
                      P["alive"])  # fmt: skip
    reward = rt.reward
    Fo[JERK, i] = (u - r["u_prev"]) / P["dt"]
    r["u_prev"] = u
    if P["filtered"]:
        _observe(r, P, FP, FPM, v_prev, u_f)
        if P["penalty"] > 0.0 and intervened:
            reward = reward - P["penalty"] * abs(applied - action)  # action is already in [-1, 1]
    r["elapsed"] += 1
    Fo[REWARD, i], Fo[EFFICIENCY, i], Fo[JERK_TERM, i], Fo[COLLISION_TERM, i], Fo[ALIVE_TERM, i] = (
        reward, rt.efficiency, rt.jerk, rt.collision, rt.alive
    )  # fmt: skip
    Fo[U_, i], Fo[ACTION_AGENT, i], Fo[ACTION_APPLIED, i], Fo[U_AGENT, i] = u, action, applied, u_ref
    Bo[COLLISION, i] = Bo[TERMINATED, i] = collided
    Bo[TRUNCATED, i] = P["max_steps"] > 0 and r["elapsed"] >= P["max_steps"]
    _report(r, P, grade_at(road, r["s"]), Fo, Bo, OB, i)


@J.jitable
def fresh_row(r, P, FP, FPM, road, Fo, Bo, Co, OB, i):
    """Row ``r`` just (re)started (its plant state, road and schedule set): ``s = t = 0``, the filter's state
    at ``d_hat = 0`` (``z = -p_d(x)``, the initial error bound, the monitor empty, ``assumptions_hold`` if the
    declared road is inside the envelope and the state in its bounds), and what a reset reports: reward 0, no
    decision (``h``, ``iota`` and the actions NaN, nothing intervened, feasible), the state measured."""
    r["s"], r["t"], r["u_prev"], r["lead_idx"], r["elapsed"], r["pending"] = 0.0, 0.0, 0.0, 0, 0, False
    if P["filtered"]:
        v = r["v"]
        r["v_obs"], r["d_hat"], r["z"] = v, 0.0, -F.observer_p(0.0, v, 0.0, FP)[0]
        r["error_bound"], r["mon_d"], r["mon_excess"], r["mon_rate"] = P["e0"], math.nan, 0.0, math.nan
        r["hold"] = r["road_ok"] and F.in_state_bounds(0.0, v, 0.0, FPM)
    for k in (REWARD, U_, JERK, EFFICIENCY, JERK_TERM, COLLISION_TERM, ALIVE_TERM, U_AGENT, U_FILTER):
        Fo[k, i] = 0.0
    for k in (ACTION_AGENT, ACTION_APPLIED, H_, IOTA):
        Fo[k, i] = math.nan
    Bo[TERMINATED, i] = Bo[TRUNCATED, i] = Bo[COLLISION, i] = Bo[INTERVENED, i] = Bo[FALLBACK_ACTIVE, i] = False
    Bo[FEASIBLE, i], Co[BARRIER, i] = True, -1
    _report(r, P, grade_at(road, 0.0), Fo, Bo, OB, i)


@J.jitable
def study_row(r, P, FP, FPM, S, road, steps, rec, rec_b, extra, full):
    """The road study on one road: ``steps`` periods of the paper's nominal controller (bounded CLF
    minimiser) behind the filter, recorded after each step: ``rec[k] = (D, v, u, h_true)``,
    ``rec_b[k] = (intervened, feasible)``, with ``full`` also ``extra[k] = (s, u_agent, theta, d_hat, h, iota)``."""
    u_min, u_max = P["u_min"], P["u_max"]
    for k in range(steps):
        d_in = r["d_hat"] if P["informed"] else 0.0
        u_nom = min(max(clf_minimiser(r["v"], d_in, P["clf_drag"], P["clf_v_ref"], P["clf_gamma"], P["clf_p"]),
                        u_min), u_max)  # fmt: skip
        u, feasible, intervened, h, iota, bar, fb = _decide(r, P, FP, S, u_nom)
        v_prev = r["v_obs"]
        _move(r, P, u, 0.0, road)
        _observe(r, P, FP, FPM, v_prev, u)
        theta = grade_at(road, r["s"])
        rec[k, 0], rec[k, 1], rec[k, 2] = r["D"], r["v"], u
        rec[k, 3] = true_barrier_value(r["D"], r["v"], theta, P["T"], P["mu"], P["g"])
        rec_b[k, 0], rec_b[k, 1] = intervened, feasible
        if full:
            extra[k, 0], extra[k, 1], extra[k, 2] = r["s"], u_nom, theta
            extra[k, 3], extra[k, 4], extra[k, 5] = r["d_hat"], h, iota


#: the decision tolerance's place in the filter's parameter vector
TOL = F.PARAMS.index("tol")


# --- loops over rows ----------------------------------------------------------------------------
def _step_rows(rows, params, FPP, pool, action, given, Fo, Bo, Co, OB):
    """:func:`engine_row` on every row that is not ``pending``, with ``action`` (N,) clipped to ``[-1, 1]``
    here; ``FPP`` is ``(FP, FPM)`` stacked. Returns the number of rows done (terminated or truncated), or -1
    (nothing stepped) if an action is not finite."""
    n = rows.shape[0]
    for i in range(n):
        if not math.isfinite(action[i]):
            return -1
    S = (np.zeros((1, 1)), np.zeros(1), np.zeros((4, 1)))  # the generated module's scratch (never written here)
    done = 0
    for i in prange(n):  # params[0] is taken per row: a record captured by a parallel loop fails cached
        r = rows[i]
        if not r["pending"]:
            a = min(max(action[i], -1.0), 1.0)
            engine_row(r, params[0], FPP[0], FPP[1], S, _pool_road(pool, r), pool, a, given, Fo, Bo, Co, OB, i)
            if Bo[TERMINATED, i] or Bo[TRUNCATED, i]:
                done += 1
    return done


def _fresh_rows(rows, params, FPP, pool, index, Fo, Bo, Co, OB):
    for i in index:
        r = rows[i]
        fresh_row(r, params[0], FPP[0], FPP[1], _pool_road(pool, r), Fo, Bo, Co, OB, i)


def _study_rows(rows, params, FP, FPM, SA, SB, SW, knot_s, knot_th, knot_lo, knot_n, knot_smooth, steps, rec, rec_b,
                extra, full):  # fmt: skip
    for i in prange(rows.shape[0]):
        road = _road(knot_s, knot_th, knot_lo, knot_n, knot_smooth, i)
        study_row(rows[i], params[0], FP, FPM, (SA, SB, SW), road, steps, rec[i], rec_b[i], extra[i], full)


def kernel_params(cfg: Any, flt: Any = None, penalty: float = 0.0, clf: Any = None, schedule: bool | None = None,
                  monitor: bool = True, max_steps: int | None = None) -> np.ndarray:  # fmt: skip
    """The kernel's shared constants (:data:`PARAMS`) for the plant and reward of ``cfg`` (a
    :class:`~dopcbf_gym.envs.graded_acc.GradedACCConfig`) and the filter ``flt`` (a
    :class:`~dopcbf_gym.filter.Filter` of the ACC, ``None``: no filter), with ``clf`` (a ``CLFParams``)
    the study's controller. ``schedule``: the leader follows a schedule (default: unless ``cfg``'s
    leader is constant); ``monitor``: run the envelope monitor (the study does not report it);
    ``max_steps``: the rows' time limit (``None``: none)."""
    P = np.zeros(1, PARAMS)
    p, pm = P[0], cfg.params
    p["dt"], p["substeps"], p["u_min"], p["u_max"] = cfg.dt, cfg.substeps, pm.u_min, pm.u_max
    p["drag"], p["g"], p["T"], p["mu"] = pm.drag / pm.mass, pm.g, pm.reaction_time, pm.mu
    p["filtered"] = flt is not None
    p["v_ref"] = cfg.v_ref
    p["max_steps"] = 0 if max_steps is None else max_steps
    r = cfg.reward.resolve(float(pm.u_min), float(pm.u_max), cfg.dt)
    for name, value in zip(("w_eff", "speed_scale", "hw_mode", "hw_sigma", "hw_free", "w_jerk", "jerk_scale",
                            "w_coll", "alive"), reward_weights(r), strict=True):  # fmt: skip
        p[name] = value
    p["schedule"] = cfg.leader.kind != "constant" if schedule is None else schedule
    if clf is not None:
        p["clf_v_ref"], p["clf_gamma"], p["clf_p"] = clf.v_ref, clf.gamma, clf.p
    if flt is not None:
        p["kind"], p["fallback"], p["penalty"] = flt.kind, flt.fb_kind, penalty
        p["smooth"] = flt.config.smoothing if LAYER_SPECS[flt.kind].projects else 0.0
        p["monitor"] = monitor
        p["informed"] = LAYER_SPECS[flt.kind].observer_term
        p["clf_drag"] = flt.setup.values["drag"]
        p["e0"] = flt.e0_bound
    return P


#: placeholders: the filter's vectors without a filter; the generated module's scratch (never written for the ACC)
NO_FILTER = np.zeros(len(F.PARAMS))
NO_FILTERS = np.zeros((2, len(F.PARAMS)))
SCRATCH = (np.zeros((1, 1)), np.zeros(1), np.zeros((4, 1)))


def start_filter(rows: np.ndarray, index: Any, flt: Any, v0: Any, declared_ok: Any = True) -> None:
    """Start the filter of ``rows[index]`` at speeds ``v0`` [m/s], ``d_hat = 0`` (:func:`fresh_row`'s, in Python)."""
    n = rows["v"][index].size
    v0 = np.broadcast_to(np.asarray(v0, dtype=float), (n,))
    rows["v_obs"][index], rows["d_hat"][index] = v0, 0.0
    rows["z"][index] = [-F.observer_p(0.0, float(v), 0.0, flt.P)[0] for v in v0]
    rows["error_bound"][index] = flt.e0_bound
    rows["mon_d"][index], rows["mon_excess"][index], rows["mon_rate"][index] = np.nan, 0.0, np.nan
    ok = np.broadcast_to(np.asarray(declared_ok, dtype=bool), (n,))
    rows["road_ok"][index] = ok
    rows["hold"][index] = [
        bool(k) and F.in_state_bounds(0.0, float(v), 0.0, flt.PM) for k, v in zip(ok, v0, strict=True)
    ]


# --- compiled entry points (cached on disk: dopcbf_gym._jit.compiled; called by their one signature) ----------
step_rows_serial = J.compiled(_step_rows)
step_rows_parallel = J.compiled(_step_rows, parallel=True)
fresh_rows = J.compiled(_fresh_rows)
# the road study is one long call: compiled in the caller (interpreted, it would take hours); one variant,
# parallel, for any number of roads (a thread start per call costs nothing beside it)
study_rows_parallel = J.compiled(_study_rows, parallel=True, background=False)
_STEP = (step_rows_serial, step_rows_parallel)
restart_rows = fresh_rows  # (rows, params, FPP, pool, index, Fo, Bo, Co, OB): fresh_row on the rows index (int64)


def step_rows(rows, params, FPP, pool, action, Fo, Bo, Co, OB, given: bool = False) -> int:
    """One period of every row that is not pending (in place; see :func:`_step_rows`): parallel over the
    cores from :data:`PARALLEL_MIN_ROWS` rows. Returns the number of rows done, -1 for a non-finite action."""
    return _STEP[len(rows) >= PARALLEL_MIN_ROWS](rows, params, FPP, pool, action, given, Fo, Bo, Co, OB)


def study_rows(rows, params, FP, FPM, tables, steps: int, rec, rec_b, extra, full: bool) -> None:
    """:func:`study_row` on every row (in place), in parallel over the cores."""
    study_rows_parallel(rows, params, FP, FPM, *SCRATCH, *tables, steps, rec, rec_b, extra, full)


#: the kernels each path runs (what :func:`warmup` compiles or loads)
WARMUP_PARTS = ("scalar", "filter", "batched", "study")


@eager()
def warmup(parts: tuple[str, ...] = WARMUP_PARTS) -> None:
    """Compile (or load from the disk cache) the kernels of ``parts``, on a one-row problem:
    ``"scalar"`` the env's step (the serial step), its filtered reset and the road lookups, ``"filter"`` the wrapper's
    filter loops (:class:`~dopcbf_gym.filter.FilterRows`, the default layer), ``"batched"`` the batched
    engine's step (serial and parallel) and restart, ``"study"`` the road study. Compiles in the caller
    (:func:`dopcbf_gym._compiling.eager`): after it, every kernel of ``parts`` runs compiled."""
    for part in parts:
        V.choice("warmup part", part, WARMUP_PARTS)
    from dopcbf_gym.filter import Filter, FilterConfig
    from dopcbf_gym.systems.acc import ACCSystem

    flt = Filter(ACCSystem(), FilterConfig(), 0.1)
    rows = np.zeros(1, ROW)
    rows["v"], rows["v_obs"], rows["D"], rows["lead_n"], rows["knot_n"], rows["lead_max"] = 10, 10, 50, 1, 1, math.inf
    start_filter(rows, slice(None), flt, 10.0)
    params = np.zeros(1, PARAMS)
    p = params[0]
    p["dt"], p["substeps"], p["u_min"], p["u_max"], p["g"], p["mu"], p["filtered"], p["monitor"] = (
        0.1, 1, -1, 1, 9.8, 1, 1, 1
    )  # fmt: skip
    p["speed_scale"] = p["jerk_scale"] = 1.0
    p["hw_mode"] = math.nan
    tables = (np.zeros(1), np.zeros(1), np.zeros(1, i8), np.ones(1, i8), np.zeros(1, b1))
    pool, FPP, bufs = np.zeros(4), np.stack([flt.P, flt.PM]), buffers(1)
    if "scalar" in parts:
        step_rows_serial(rows, params, FPP, pool, np.zeros(1), False, *bufs)
        fresh_rows(rows, params, FPP, pool, np.zeros(1, i8), *bufs)  # the shielded env's reset
        grade_rows(*tables, np.zeros(1), np.zeros(1))
        knot_grade_many(np.array([0.0, 1.0]), np.zeros(2), True, np.zeros(1), np.zeros(1))
    if "filter" in parts:
        fr = flt.new_rows(1)
        x = np.array([[50.0, 10.0, 10.0]])
        fr.reset(slice(None), x)
        fr.decide(x, np.zeros((1, 1)))
        fr.observe(x)
    if "batched" in parts:
        for fn in (step_rows_serial, step_rows_parallel):
            fn(rows, params, FPP, pool, np.zeros(1), False, *bufs)
        fresh_rows(rows, params, FPP, pool, np.zeros(1, i8), *bufs)
    if "study" in parts:
        rec, rec_b, extra = np.zeros((1, 1, 4)), np.zeros((1, 1, 2), b1), np.zeros((1, 1, 6))
        study_rows_parallel(rows, params, flt.P, flt.PM, *SCRATCH, *tables, 1, rec, rec_b, extra, True)


__all__ = [
    "BOOLS", "CODES", "FLOATS", "HEADWAY_OBS_CAP_S", "NO_FILTER", "NO_FILTERS", "PARALLEL_MIN_ROWS", "PARAMS",
    "ROW", "SCRATCH", "WARMUP_PARTS", "buffers", "engine_row", "fresh_row", "grade_rows", "kernel_params",
    "knot_grade_many", "observation_terms", "restart_rows", "start_filter", "step_rows", "study_row", "study_rows",
    "warmup",
]  # fmt: skip
