"""``info["safety_filter"]``: its one builder (:func:`filter_info`), for one row or all rows."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from dopcbf_gym.filter.core import Filter


class RowReport(NamedTuple):
    """One row's filter state and decision as Python values: what :func:`row_info` reads (from
    :class:`FilterRows`' arrays, or from a kernel that runs the filter inside an env's step)."""

    feasible: bool
    intervened: bool
    h: float  # the tightest barrier at the decision [its units]
    iota: float
    barrier: int  # its index in the module's BARRIERS
    fallback_active: bool
    disturbance_rate: float  # NaN: unknown
    d_hat: np.ndarray  # (l,)
    hold: bool
    declared_ok: bool
    error_bound: float
    u: Any  # the decision: a float (m = 1) or (m,)


def row_info(
    flt: Filter,
    rep: RowReport,
    action_agent: Any,
    action_applied: Any,
    u_agent: Any,
    fresh: bool = False,
    solve_time: float | None = None,
) -> dict[str, Any]:
    """``info["safety_filter"]`` of one row (Python scalars; see :func:`filter_info`)."""
    fb = not fresh and rep.fallback_active
    d_hat, rate = rep.d_hat, rep.disturbance_rate
    info: dict[str, Any] = {
        "layer": flt.layer,
        "active_layer": flt.fallback if fb else flt.layer,
        "assumptions_hold": rep.hold,
        "declared_in_envelope": rep.declared_ok,
        "disturbance_rate": None if math.isnan(rate) else rate,
        "certified": flt.certified,
        "action_agent": action_agent,
        "action_applied": action_applied,
        "u_agent": u_agent,
        "u_applied": (0.0 if flt.m == 1 else np.zeros(flt.m)) if fresh else rep.u,
        "intervened": False if fresh else rep.intervened,
        "feasible": True if fresh else rep.feasible,
        "h": math.nan if fresh else rep.h,
        "iota": math.nan if fresh else rep.iota,
        "barrier": None if fresh else flt.module.BARRIERS[rep.barrier],
        "d_hat": float(d_hat[0]) if flt.l == 1 else d_hat.copy(),
        "error_bound": rep.error_bound,
        "solve_time": solve_time if flt.config.timing else None,
    }
    info.update(flt.system.info_extras(d_hat, flt.setup))
    return info


def filter_info(
    flt: Filter,
    src: Any,
    i: int | None,
    action_agent: Any,
    action_applied: Any,
    u_agent: Any,
    fresh: Any = False,
    solve_time: float | None = None,
) -> dict[str, Any]:
    """``info["safety_filter"]``: the one builder, for one row (``i``: Python scalars) or all rows
    (``i=None``: arrays, Gymnasium's vector convention), from ``src``'s per-row arrays.

    ``src`` has ``hold``, ``declared_ok``, ``mon_rate`` (N), ``d_hat`` (N, l), ``error_bound`` (N),
    ``u`` (N, m) and ``out`` (N, 6: feasible, intervened, h, iota, barrier, fallback_active), as
    :class:`FilterRows` does. ``fresh`` (bool, or a bool array with ``i=None``): rows just reset (no
    decision: ``h``, ``iota`` NaN, nothing intervened). The system may add its own keys
    (:meth:`~dopcbf_gym.system.DisturbedSystem.info_extras`, e.g. the ACC's ``theta_hat``).
    """
    out, m, l = src.out, flt.m, flt.l
    names = flt.module.BARRIERS
    if i is not None:
        feasible, intervened, h, iota, barrier, fb = out[i].tolist()
        u = float(src.u[i, 0]) if m == 1 else src.u[i].copy()
        report = RowReport(
            bool(feasible), bool(intervened), h, iota, int(barrier), bool(fb), float(src.mon_rate[i]),
            src.d_hat[i], bool(src.hold[i]), bool(src.declared_ok[i]), float(src.error_bound[i]), u,
        )  # fmt: skip
        return row_info(flt, report, action_agent, action_applied, u_agent, fresh, solve_time)
    n = len(src.hold)
    fresh = np.broadcast_to(np.asarray(fresh, dtype=bool), (n,))
    fb = out[:, 5].astype(bool) & ~fresh
    layer = np.full(n, flt.layer, dtype=object)
    info = {
        "layer": layer,
        "active_layer": np.where(fb, flt.fallback, layer) if flt.fallback is not None else layer,
        "assumptions_hold": src.hold.copy(),
        "declared_in_envelope": src.declared_ok.copy(),
        "disturbance_rate": src.mon_rate.copy(),
        "certified": np.full(n, flt.certified),
        "action_agent": action_agent,
        "action_applied": action_applied,
        "u_agent": u_agent,
        "u_applied": np.where(fresh[:, None], 0.0, src.u) if m > 1 else np.where(fresh, 0.0, src.u[:, 0]),
        "intervened": out[:, 1].astype(bool) & ~fresh,
        "feasible": out[:, 0].astype(bool) | fresh,
        "h": np.where(fresh, np.nan, out[:, 2]),
        "iota": np.where(fresh, np.nan, out[:, 3]),
        "barrier": np.where(fresh, None, np.asarray(names, dtype=object)[out[:, 4].astype(np.intp)]),
        "d_hat": src.d_hat[:, 0].copy() if l == 1 else src.d_hat.copy(),
        "error_bound": src.error_bound.copy(),
        "solve_time": np.full(n, np.nan),
    }
    info.update(flt.system.info_extras(src.d_hat, flt.setup))
    return info


__all__ = ["RowReport", "filter_info", "row_info"]
