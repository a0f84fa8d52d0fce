"""The state of ``N`` filters of one :class:`~dopcbf_gym.filter.core.Filter` as arrays, and their compiled
decision and observer loops (:class:`FilterRows`)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.filter.core import Filter

#: rows from which the loops run in parallel over the cores
PARALLEL_MIN_ROWS = 512


class FilterRows:
    """The state of ``n`` filters of one :class:`Filter` (one env: ``n = 1``), as arrays.

    | array | shape | meaning |
    | --- | --- | --- |
    | `z`, `d_hat` | (n, l) | the observer's state and estimate |
    | `error_bound` | (n,) | the observer's bound on `abs(d - d_hat)` |
    | `x_obs` | (n, n_x) | the state the observer last saw |
    | `mon_d`, `mon_excess`, `mon_rate` | (n, l), (n,), (n,) | the monitor's memory (NaN: none yet) |
    | `hold`, `declared_ok` | (n,) bool | the assumptions hold; the env declares its disturbance inside the envelope |

    :meth:`decide` writes the decision into `u` (n, m) and `out` (n, 6: feasible, intervened, h,
    iota, barrier, fallback_active).
    """

    def __init__(self, flt: Filter, n: int) -> None:
        self.filter = flt
        self.n = V.positive_int("n", n)
        nx, m, l, R = flt.n, flt.m, flt.l, flt.rows_max
        self.z = np.zeros((n, l))
        self.d_hat = np.zeros((n, l))
        self.error_bound = np.full(n, flt.e0_bound)
        self.x_obs = np.zeros((n, nx))
        self.mon_d = np.full((n, l), np.nan)
        self.mon_excess = np.zeros(n)
        self.mon_rate = np.full(n, np.nan)
        self.hold = np.ones(n, dtype=bool)
        self.declared_ok = np.ones(n, dtype=bool)
        self.u = np.zeros((n, m))
        self.u_prev = np.zeros((n, m))  # the input the filter applied a period before (smoothing)
        self.out = np.zeros((n, 6))
        self._A = np.zeros((n, max(R, 1), m))
        self._B = np.zeros((n, max(R, 1)))
        self._W = np.zeros((n, 4, m))
        self.solve_time = 0.0
        self._osqp: list[Any] | None = None
        parallel = n >= PARALLEL_MIN_ROWS
        F = flt.module
        # the compiled loops of this filter's layer (dopcbf_gym._compiling.Kernel: called by their one signature)
        self._decide_fn = F.decide_loop(flt.layer, flt.fallback, parallel)
        self._observe_fn = F.observe_rows if parallel else F.observe_rows_serial

    def reset(self, index: Any, x0: np.ndarray, declared_ok: Any = True, d_hat0: Any = 0.0) -> None:
        """Start the rows ``index`` at states ``x0`` (k, n_x) with estimate ``d_hat0`` (default 0)."""
        F, flt = self.filter.module, self.filter
        idx = np.atleast_1d(np.arange(self.n)[index])
        x0 = np.asarray(x0, dtype=float).reshape(len(idx), flt.n)
        dh = np.broadcast_to(np.asarray(d_hat0, dtype=float), (len(idx), flt.l))
        for k, i in enumerate(idx):
            p = F.observer_p(*x0[k], flt.P)
            self.d_hat[i] = dh[k]
            self.z[i] = dh[k] - np.asarray(p)
            self.hold[i] = bool(
                np.all(declared_ok if np.ndim(declared_ok) == 0 else np.asarray(declared_ok)[k])
            ) and bool(F.in_state_bounds(*x0[k], flt.PM))
        self.x_obs[idx] = x0
        self.error_bound[idx] = flt.e0_bound
        self.mon_d[idx] = np.nan
        self.mon_excess[idx] = 0.0
        self.mon_rate[idx] = np.nan
        self.declared_ok[idx] = declared_ok
        self.u_prev[idx] = 0.0
        if self._osqp is not None:
            for q in self._osqp:
                q.reset()

    def decide(self, x: np.ndarray, u_ref: np.ndarray) -> None:
        """The decision of every row at measured states ``x`` (n, n_x) for the agents' inputs ``u_ref`` (n, m).

        With ``smoothing = lambda > 0`` the projected point is ``(u_ref + lambda u_prev) / (1 + lambda)``, the
        minimiser of ``|u - u_ref|^2 + lambda |u - u_prev|^2`` before the rows: the same safe set, a smoother
        input. The decision is then applied on every step, and an intervention (``out[:, 1]``) is a step on
        which the safety rows moved it off that point: what the filter did for safety, not the smoothing.
        """
        flt = self.filter
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(self.n, flt.n)
        u_ref = np.ascontiguousarray(u_ref, dtype=np.float64).reshape(self.n, flt.m)
        lam = flt.config.smoothing
        target = u_ref if lam == 0.0 or flt.layer == "none" else (u_ref + lam * self.u_prev) / (1.0 + lam)
        if flt.config.solver == "osqp":
            self.decide_reference(x, target)
        else:
            self._decide_fn(self.hold, x, self.d_hat, target, flt.P, self._A, self._B, self._W, self.u, self.out)
        self.u_prev[:] = self.u

    def observe(self, x_new: np.ndarray, u: np.ndarray | None = None, check: bool = True) -> None:
        """After the plant moved: the observers with the applied inputs ``u`` (default: the last decision) and
        the measured states ``x_new``, then (``check``) the envelope monitors."""
        flt = self.filter
        u = self.u if u is None else np.ascontiguousarray(u, dtype=np.float64).reshape(self.n, flt.m)
        x_new = np.ascontiguousarray(x_new, dtype=np.float64).reshape(self.n, flt.n)
        self._observe_fn(
            self.x_obs,
            x_new,
            u,
            self.z,
            self.d_hat,
            self.error_bound,
            self.mon_d,
            self.mon_excess,
            self.mon_rate,
            self.hold,
            self.declared_ok,
            check,
            flt.P,
            flt.PM,
        )
        self.x_obs[:] = x_new

    def decide_reference(self, x: np.ndarray, u_ref: np.ndarray, active: np.ndarray | None = None) -> None:
        """The OSQP reference: the generated rows, OSQP, then the same settlement as the compiled decision
        (only the ``active`` rows: the others are about to be reset)."""
        from dopcbf_gym.qp import OSQPProjector

        flt = self.filter
        m, K = flt.m, flt.k
        lo, hi = np.array(flt.bounds.u_lo), np.array(flt.bounds.u_hi)
        if self._osqp is None:
            self._osqp = [OSQPProjector(lo, hi, n_rows=2 * K) for _ in range(self.n)]
        t0 = time.perf_counter()
        for i in range(self.n):
            if active is not None and not active[i]:
                continue
            rows = flt.rows(flt.layer, x[i], self.d_hat[i])
            fb = flt.fb_kind >= 0 and not self.hold[i]
            project = flt.layer != "none"
            A = np.zeros((2 * K, m))
            b = np.full(2 * K, -1.0)  # an empty row: 0 u >= -1
            if project or fb:
                for j, r in enumerate(rows):
                    A[j], b[j] = r["a"], r["b"]
            if fb:
                for j, r in enumerate(flt.rows(flt.fallback, x[i], self.d_hat[i])):  # type: ignore[arg-type]
                    A[K + j], b[K + j] = r["a"], r["b"]
            ur = np.asarray(u_ref[i], float).reshape(m)
            if project or fb:
                res = self._osqp[i].solve(ur, A, b)
                u, feasible = np.asarray(res.u, float).reshape(m), bool(res.feasible)
                if not feasible:
                    u = self._emergency(x[i], A, b, ur)
            else:
                u = ur.copy()
                feasible = all(float(r["a"] @ ur) >= r["b"] for r in rows)
            imin = int(np.argmin([r["h"] for r in rows]))
            self.u[i] = u
            self.out[i] = (
                feasible,
                bool(np.any(np.abs(u - ur) > flt.config.intervention_tol)),
                rows[imin]["h"],
                rows[imin]["iota"],
                imin,
                fb,
            )
        self.solve_time = time.perf_counter() - t0

    def _emergency(self, x: np.ndarray, A: np.ndarray, b: np.ndarray, ur: np.ndarray) -> np.ndarray:
        flt, F = self.filter, self.filter.module
        if F.HAS_EMERGENCY:
            return np.asarray(F.emergency(*x, flt.P), dtype=float)
        from dopcbf_gym.qp import least_violation

        W = np.array([ur, flt.bounds.u_lo, flt.bounds.u_hi, ur], dtype=float)
        least_violation(A, b, len(b), W)
        return W[3].copy()


__all__ = ["PARALLEL_MIN_ROWS", "FilterRows"]
