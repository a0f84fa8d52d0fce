"""Safety and comfort metrics of trajectories: the one module every script uses.

Definitions (``dt`` the control period):

- **violation step**: ``h_true < 0`` (true barrier, true grade); **collision**: ``D <= 0``;
- **RMS jerk** ``sqrt(mean((du/dt)^2))`` [m/s^3] over the steps after ``warmup_s`` (the
  observer's convergence), with ``du/dt = (u_k - u_{k-1}) / dt`` of the *applied* input; also
  reported divided by ``g``; **RMS u** [m/s^2]: RMS of the applied input over the same steps
  (the paper's figure caption says "RMS of u", its text "RMS of du/dt": both are reported);
- **speed-tracking error**: mean of ``|v - v_ref|`` [m/s] (and its RMS);
- **intervention rate**: share of steps where the filter changed the agent's input;
- **time headway** ``D / v`` [s] over the steps with ``v >= 0.1 m/s``: its median, and the
  share of those steps under 1 s; **time-to-collision** ``D / (v - v_lead)`` [s] over the
  steps that close in (``v > v_lead``), its minimum; **speed relative to the leader**: mean
  ``v`` over mean ``v_lead`` of the episode;
- **improvement** of a metric: ``100 (baseline - new) / baseline`` [%] (:func:`improvement_pct`),
  summarised over many runs by :func:`distribution` (mean, min, max, ...).
- **cut-ins** (trajectories recorded with a ``cut_in`` column, the highway env): a violation
  stretch (consecutive steps with ``h_true < 0``) that starts within ``cut_in_window_s`` after a
  cut-in (a vehicle entering the lane in front, which no barrier can prevent) is counted as a
  *cut-in violation*; the others are the filter's *own violations*. A collision is a cut-in
  collision when it ends such a stretch, follows a cut-in within the window, or is a side
  collision (``side_collision``: not with the measured leader).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, overload

import numpy as np

from dopcbf_gym.rollout import Trajectory

ArrayLike = float | np.ndarray

G = 9.81


def rms_jerk(u: np.ndarray, dt: float, warmup_s: float = 0.0, u0: float | None = None) -> float:
    """RMS of ``du/dt`` [m/s^3] of the input sequence ``u`` after ``warmup_s`` [s].

    ``u[k]`` is applied over step ``k``; ``u0`` (if given) is the input before the first step.
    """
    u = np.asarray(u, dtype=float)
    if u0 is not None:
        u = np.concatenate([[u0], u])
    du = np.diff(u) / dt
    t_end = np.arange(1, len(u)) * dt  # time at which the k-th change happens
    keep = t_end > warmup_s + 1e-12
    if not keep.any():
        return math.nan
    return float(np.sqrt(np.mean(du[keep] ** 2)))


def rms_after(x: np.ndarray, dt: float, warmup_s: float = 0.0) -> float:
    """RMS of the sequence ``x`` (``x[k]`` at time ``(k + 1) dt``) over the steps after ``warmup_s`` [s]."""
    x = np.asarray(x, dtype=float)
    keep = np.arange(1, len(x) + 1) * dt > warmup_s + 1e-12
    if not keep.any():
        return math.nan
    return float(np.sqrt(np.mean(x[keep] ** 2)))


def section_mask(s: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    lo, hi = bounds
    return (s >= lo) & (s < hi)


def summarize(
    traj: Trajectory,
    warmup_s: float = 5.0,
    sections: Mapping[str, tuple[float, float]] | None = None,
    g: float = G,
) -> dict[str, Any]:
    """Summary metrics of one trajectory (a flat dict of floats, ints and bools).

    The one implementation: :func:`summarize_many` computes the same dicts through the same code
    (:func:`_summary`), sharing its scratch buffers and warm-up cuts over many roads.
    """
    out = _summary(traj, warmup_s, g)
    for name, bounds in (sections or {}).items():
        d = traj.data
        m = section_mask(d["s"], bounds)
        out[f"mean_gap_{name}"] = float(d["D"][m].mean()) if m.any() else math.nan
        out[f"min_gap_{name}"] = float(d["D"][m].min()) if m.any() else math.nan
    return out


def summarize_many(trajs: Sequence[Trajectory], warmup_s: float = 5.0, g: float = G) -> list[dict[str, Any]]:
    """:func:`summarize` of each trajectory (no sections), with scratch buffers and warm-up cuts shared by all."""
    size = max((len(tr) for tr in trajs), default=0)
    scratch = (np.empty(size), np.empty(size), np.empty(size, dtype=bool))
    cuts: dict[tuple[int, float], tuple[int | None, int | None]] = {}
    return [_summary(tr, warmup_s, g, scratch, cuts) for tr in trajs]


_add, _min, _max = np.add.reduce, np.minimum.reduce, np.maximum.reduce


def _warmup_cut(n: int, dt: float, warmup_s: float) -> tuple[int | None, int | None]:
    """The first kept step of ``du/dt`` (the change at ``k dt``, ``k = 1..n-1``) and of ``u`` (at ``(k + 1) dt``)
    after ``warmup_s`` (None: no step is kept): the kept steps are a suffix (:func:`rms_jerk`, :func:`rms_after`)."""
    m_du = np.arange(1, n) * dt > warmup_s + 1e-12
    m_u = np.arange(1, n + 1) * dt > warmup_s + 1e-12
    return (int(m_du.argmax()) if m_du.any() else None, int(m_u.argmax()) if m_u.any() else None)


def _count(flags: np.ndarray) -> int:
    """How many steps a per-step flag is set (bool flags; float flags are summed, as recorded)."""
    return int(np.count_nonzero(flags)) if flags.dtype == bool else int(flags.sum())


def _summary(
    tr: Trajectory,
    warmup_s: float,
    g: float,
    scratch: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    cuts: dict[tuple[int, float], tuple[int | None, int | None]] | None = None,
) -> dict[str, Any]:
    """The metrics of :func:`summarize` but the sections (see the module doc for the definitions).

    Bare ufunc reductions (so the same pairwise sums as ``np.mean``/``np.sum``, i.e. the same floats
    as :func:`rms_jerk` and :func:`rms_after`; the tests check it) on preallocated buffers, the
    violation mask only when ``min(h_true)`` is not ``>= 0``: the per-road cost of the road study is
    the arithmetic, not numpy's Python wrappers. ``scratch``: two float and one bool buffer of at
    least the trajectory's length; ``cuts``: a cache of :func:`_warmup_cut` by ``(steps, dt)``.
    """
    d = tr.data
    n, dt = len(tr), float(tr.dt)
    if n == 0:
        return _empty_summary(tr, g)
    if scratch is None or len(scratch[0]) < n:
        scratch = (np.empty(n), np.empty(n), np.empty(n, dtype=bool))
    T, T2, B = scratch[0][:n], scratch[1][:n], scratch[2][:n]
    if cuts is None:
        k_du, k_u = _warmup_cut(n, dt, warmup_s)
    else:
        if (n, dt) not in cuts:
            cuts[(n, dt)] = _warmup_cut(n, dt, warmup_s)
        k_du, k_u = cuts[(n, dt)]
    h, D, v, u = d["h_true"], d["D"], d["v"], d["u"]
    min_h = float(_min(h))
    viol_steps, first = 0, math.nan
    if not min_h >= 0.0:  # a violation, or a NaN (which hides the minimum)
        np.less(h, 0.0, out=B)
        viol_steps = int(np.count_nonzero(B))
        if viol_steps:
            first = float(d["t"][int(B.argmax())])
    np.subtract(v, tr.v_ref, out=T)
    np.abs(T, out=T2)
    speed_error = float(_add(T2)) / n
    np.multiply(T, T, out=T)
    speed_error_rms = math.sqrt(float(_add(T)) / n)
    rj = ru = math.nan
    if k_du is not None:  # du/dt = diff(u) / dt over the changes after the warm-up
        du = T[k_du : n - 1]
        np.subtract(u[k_du + 1 :], u[k_du : n - 1], out=du)
        np.divide(du, dt, out=du)
        np.multiply(du, du, out=du)
        rj = math.sqrt(float(_add(du)) / len(du))
    if k_u is not None:
        uk = T[: n - k_u]
        np.multiply(u[k_u:], u[k_u:], out=uk)
        ru = math.sqrt(float(_add(uk)) / len(uk))
    iv = d["intervened"]
    interventions = _count(iv)
    out: dict[str, Any] = {
        "steps": n,
        "duration_s": n * tr.dt,
        "return": float(_add(d["reward"])),
        "violation_steps": viol_steps,
        "violation_share": viol_steps / n,
        "any_violation": viol_steps > 0,
        "first_violation_s": first,
        "collision": bool(tr.collided),
        "min_h_true": min_h,
        "min_gap": float(_min(D)),
        "mean_gap": float(_add(D)) / n,
        "speed_error": speed_error,
        "speed_error_rms": speed_error_rms,
        "mean_speed": float(_add(v)) / n,
        "max_speed": float(_max(v)),
        "rms_jerk": rj,
        "rms_u": ru,
        "interventions": interventions,
        "intervention_rate": interventions / n if iv.dtype == bool else float(iv.mean()),
        "infeasible_steps": n - _count(d["feasible"]),
        "rms_jerk_g": rj / g,
    }
    if "v_lead" in d:  # trajectories recorded without the leader's speed (the road study) have none
        out.update(following_metrics(D, v, d["v_lead"]))
    st = d["solve_time"]
    np.isfinite(st, out=B)
    out.update(_solve_time_stats(st[B] if B.any() else st[:0]))
    if "cut_in" in d:
        out.update(cut_in_breakdown(tr))
    return out


def _empty_summary(tr: Trajectory, g: float) -> dict[str, Any]:
    """:func:`_summary` of a trajectory without steps: no violation, NaN for every mean and extreme."""
    d, nan = tr.data, math.nan
    out: dict[str, Any] = {
        "steps": 0, "duration_s": 0 * tr.dt, "return": float(_add(d["reward"])), "violation_steps": 0,
        "violation_share": nan, "any_violation": False, "first_violation_s": nan, "collision": bool(tr.collided),
        "min_h_true": nan, "min_gap": nan, "mean_gap": nan, "speed_error": nan, "speed_error_rms": nan,
        "mean_speed": nan, "max_speed": nan, "rms_jerk": nan, "rms_u": nan, "interventions": 0,
        "intervention_rate": nan, "infeasible_steps": 0, "rms_jerk_g": nan / g,
    }  # fmt: skip
    if "v_lead" in d:
        out.update(following_metrics(d["D"], d["v"], d["v_lead"]))
    out.update(_solve_time_stats(d["solve_time"][:0]))
    if "cut_in" in d:
        out.update(cut_in_breakdown(tr))
    return out


def _solve_time_stats(st: np.ndarray) -> dict[str, float]:
    """Median, max, mean and 95th percentile [us] of the finite solve times ``st`` [s] (NaN if none)."""
    return {
        "solve_time_median_us": float(np.median(st) * 1e6) if len(st) else math.nan,
        "solve_time_max_us": float(np.max(st) * 1e6) if len(st) else math.nan,
        "solve_time_mean_us": float(np.mean(st) * 1e6) if len(st) else math.nan,
        "solve_time_p95_us": float(np.percentile(st, 95) * 1e6) if len(st) else math.nan,
    }


HEADWAY_MIN_SPEED = 0.1  # m/s: below this the headway is undefined (standstill)


def following_metrics(D: np.ndarray, v: np.ndarray, v_lead: np.ndarray) -> dict[str, float]:
    """Time headway (median, share under 1 s), minimum time-to-collision and speed relative to the leader."""
    D, v, v_lead = (np.asarray(x, dtype=float) for x in (D, v, v_lead))
    moving = v >= HEADWAY_MIN_SPEED
    tau = D[moving] / v[moving]
    closing = v > v_lead
    ttc = np.maximum(D[closing], 0.0) / (v[closing] - v_lead[closing])  # 0 once the gap has closed
    lead = float(np.mean(v_lead)) if len(v_lead) else math.nan
    return {
        "headway_median_s": float(np.median(tau)) if len(tau) else math.nan,
        "headway_under_1s_share": float(np.mean(tau < 1.0)) if len(tau) else math.nan,
        "headway_steps": int(len(tau)),
        "min_ttc_s": float(np.min(ttc)) if len(ttc) else math.inf,
        "speed_ratio_to_leader": float(np.mean(v)) / lead if len(v) and lead > 0.0 else math.nan,
    }


@overload
def improvement_pct(baseline: float, new: float) -> float: ...
@overload
def improvement_pct(baseline: np.ndarray | Sequence[float], new: np.ndarray | Sequence[float]) -> np.ndarray: ...
def improvement_pct(baseline: Any, new: Any) -> Any:
    """Relative improvement ``100 (baseline - new) / baseline`` [%] (positive: ``new`` is smaller)."""
    b = np.asarray(baseline, dtype=float)
    out = 100.0 * (b - np.asarray(new, dtype=float)) / b
    return float(out) if out.ndim == 0 else out


def distribution(values: Sequence[float] | np.ndarray) -> dict[str, float]:
    """``n``, mean, std, min, median, max of the finite values (NaN entries are dropped)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"n": 0, "mean": math.nan, "std": math.nan, "min": math.nan, "median": math.nan, "max": math.nan}
    return {
        "n": int(len(x)),
        "mean": float(x.mean()),
        "std": float(x.std(ddof=1)) if len(x) > 1 else 0.0,
        "min": float(x.min()),
        "median": float(np.median(x)),
        "max": float(x.max()),
    }


CUT_IN_WINDOW_S = 1.0


def cut_in_violation_mask(h_true: np.ndarray, cut_in: np.ndarray, dt: float, window_s: float = CUT_IN_WINDOW_S):
    """Boolean mask of the violation steps that belong to a stretch started by a cut-in.

    A stretch of consecutive ``h_true < 0`` steps ``[i0, i1]`` is a cut-in stretch when a
    cut-in happened at a step ``k`` with ``i0 - window_s/dt <= k <= i0``.
    """
    viol = np.asarray(h_true, dtype=float) < 0.0
    cut = np.asarray(cut_in, dtype=float) > 0.5
    w = int(round(window_s / dt))
    mask = np.zeros_like(viol)
    n = len(viol)
    i = 0
    while i < n:
        if not viol[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and viol[j + 1]:
            j += 1
        if cut[max(0, i - w) : i + 1].any():
            mask[i : j + 1] = True
        i = j + 1
    return mask


def cut_in_breakdown(traj: Trajectory, window_s: float = CUT_IN_WINDOW_S) -> dict[str, Any]:
    """Cut-ins and the split of violations and the collision into cut-in and own (see the module doc)."""
    d = traj.data
    n = len(traj)
    viol = d["h_true"] < 0.0
    cut = d["cut_in"] > 0.5
    by_cut = cut_in_violation_mask(d["h_true"], d["cut_in"], traj.dt, window_s)
    own = viol & ~by_cut
    w = int(round(window_s / traj.dt))
    side = bool(n and "side_collision" in d and d["side_collision"][-1] > 0.5)
    cut_collision = (
        bool(traj.collided) and bool(n) and (side or bool(by_cut[-1]) or bool(cut[max(0, n - 1 - w) :].any()))
    )
    return {
        "cut_ins": int(cut.sum()),
        "cut_in_violation_steps": int(by_cut.sum()),
        "own_violation_steps": int(own.sum()),
        "any_own_violation": bool(own.any()),
        "cut_in_collision": cut_collision,
        "own_collision": bool(traj.collided) and not cut_collision,
    }


def mean_ci95(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and a 95% interval (Student t over the values; ``(m, m, m)`` for one value)."""
    x = np.asarray([v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))], float)
    if len(x) == 0:
        return (math.nan, math.nan, math.nan)
    m = float(x.mean())
    if len(x) == 1:
        return (m, m, m)
    from scipy import stats

    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return (m, m - half, m + half)


def _nanmean(values: Sequence[float]) -> float:
    """Mean over the finite values (NaN, without a warning, if there are none)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else math.nan


def _nanmedian(values: Sequence[float]) -> float:
    """Median over the finite values (NaN if there are none)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else math.nan


def aggregate(summaries: Iterable[Mapping[str, Any]]) -> dict[str, float]:
    """Episode-level aggregate of many summaries (the benchmark table's columns)."""
    rows = list(summaries)
    if not rows:
        return {}
    total_steps = sum(r["steps"] for r in rows)
    out = {
        "episodes": len(rows),
        "violation_episodes_pct": 100.0 * float(np.mean([r["any_violation"] for r in rows])),
        "violation_time_share": sum(r["violation_steps"] for r in rows) / max(total_steps, 1),
        "collisions": int(sum(r["collision"] for r in rows)),
        "mean_return": float(np.mean([r["return"] for r in rows])),
        "min_h_true": float(np.min([r["min_h_true"] for r in rows])),
        "rms_jerk": _nanmean([r["rms_jerk"] for r in rows]),
        "intervention_rate": sum(r["interventions"] for r in rows) / max(total_steps, 1),
        "infeasible_steps": int(sum(r["infeasible_steps"] for r in rows)),
        "collision_episodes_pct": 100.0 * float(np.mean([r["collision"] for r in rows])),
    }
    if all("mean_gap" in r for r in rows):  # following (the ACC)
        out["speed_error"] = float(np.mean([r["speed_error"] for r in rows]))
        out["mean_gap"] = float(np.mean([r["mean_gap"] for r in rows]))
    if all("goals" in r for r in rows):  # goal reaching (the quadrotor)
        out["goals_per_episode"] = float(np.mean([r["goals"] for r in rows]))
        out["reached_pct"] = 100.0 * float(np.mean([r["goals"] > 0 for r in rows]))
        out["time_to_goal_s"] = _nanmedian([r["time_to_goal_s"] for r in rows])
    if all("headway_median_s" in r for r in rows):
        hw_steps = sum(r["headway_steps"] for r in rows)
        under_1s = sum(r["headway_under_1s_share"] * r["headway_steps"] for r in rows if r["headway_steps"])
        out["headway_median_s"] = _nanmedian([r["headway_median_s"] for r in rows])
        out["headway_under_1s_share"] = under_1s / max(hw_steps, 1)
        out["min_ttc_s"] = float(np.min([r["min_ttc_s"] for r in rows]))
        out["speed_ratio_to_leader"] = _nanmean([r["speed_ratio_to_leader"] for r in rows])
    if all("cut_ins" in r for r in rows):
        out.update(
            {
                "cut_ins": int(sum(r["cut_ins"] for r in rows)),
                "own_violation_episodes_pct": 100.0 * float(np.mean([r["any_own_violation"] for r in rows])),
                "own_violation_time_share": sum(r["own_violation_steps"] for r in rows) / max(total_steps, 1),
                "cut_in_violation_time_share": sum(r["cut_in_violation_steps"] for r in rows) / max(total_steps, 1),
                "own_collisions": int(sum(r["own_collision"] for r in rows)),
                "cut_in_collisions": int(sum(r["cut_in_collision"] for r in rows)),
            }
        )
    return out


def safety_counts(summaries: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Over many runs: how many stayed safe (no ``h_true < 0`` step and no collision)."""
    rows = list(summaries)
    safe = sum(1 for r in rows if not r["any_violation"] and not r["collision"])
    first = [r["first_violation_s"] for r in rows if r["any_violation"]]
    return {
        "runs": len(rows),
        "safe": safe,
        "safe_fraction": safe / len(rows) if rows else math.nan,
        "violating": sum(1 for r in rows if r["any_violation"]),
        "collisions": sum(1 for r in rows if r["collision"]),
        "min_h_true": float(np.min([r["min_h_true"] for r in rows])) if rows else math.nan,
        "earliest_violation_s": float(min(first)) if first else math.nan,
    }


def training_stats(
    cost: Sequence[float],
    collision: Sequence[bool],
    intervened: Sequence[bool],
    jerk: Sequence[float],
    episode_violation: Sequence[bool] = (),
) -> dict[str, float]:
    """Safety and comfort statistics of a batch of training steps (one PPO rollout).

    ``cost``: the env's per-step cost (1.0 when ``h_true < 0``); ``collision``: per-step
    collision flags; ``intervened``: per-step filter interventions; ``jerk``: per-step
    ``du/dt`` of the applied input [m/s^3]; ``episode_violation``: one flag per episode that
    ended in the batch (any violation step in it). Returns the step share of violations
    (``violation_rate``), the number of ``collisions``, ``intervention_rate``,
    ``mean_abs_jerk`` and ``rms_jerk`` [m/s^3] and the share of ended episodes with a
    violation (``violation_episode_rate``; NaN if none ended).
    """
    c = np.asarray(cost, dtype=float)
    n = len(c)
    j = np.asarray(jerk, dtype=float)
    ev = np.asarray(episode_violation, dtype=bool)
    return {
        "steps": n,
        "violation_rate": float(np.mean(c > 0.0)) if n else math.nan,
        "collisions": int(np.sum(np.asarray(collision, dtype=bool))),
        "intervention_rate": float(np.mean(np.asarray(intervened, dtype=bool))) if len(intervened) else math.nan,
        "mean_abs_jerk": float(np.mean(np.abs(j))) if len(j) else math.nan,
        "rms_jerk": float(np.sqrt(np.mean(j * j))) if len(j) else math.nan,
        "violation_episode_rate": float(ev.mean()) if len(ev) else math.nan,
    }
