"""The safety filter's quadratic program::

    minimise (u - u_ref)^T (u - u_ref)   s.t.   A u >= b,   u_min <= u <= u_max

:class:`OSQPProjector` builds it once with OSQP (any input dimension ``m``, any number of
barrier rows) and updates and warm-starts it each step; :func:`project_1d` is the closed
form for one input and one barrier row (works on floats and on batches). When the barrier
constraints cannot be met within the input bounds the filter applies the fallback input
(maximal braking: ``u_min``) and reports ``feasible=False``.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import FloatOrArray, jitable, maximum, minimum, where

OSQP_RHO0 = 0.1  # initial ADMM step size; restored at every reset so episodes are reproducible


def make_osqp(P, q, A, l, u, eps: float = 1e-10, max_iter: int = 4000):
    """An OSQP solver set up with the project's settings (tight, warm-started, silent).

    Tolerances ``eps`` (OSQP's defaults leave errors near 1e-3); polishing off (it gains
    nothing for these small problems and OSQP prints when it is skipped).
    """
    import osqp

    solver = osqp.OSQP()
    solver.setup(
        P,
        q,
        A,
        l,
        u,
        verbose=False,
        eps_abs=eps,
        eps_rel=eps,
        eps_prim_inf=1e-9,
        eps_dual_inf=1e-9,
        polishing=False,
        warm_starting=True,
        max_iter=max_iter,
        rho=OSQP_RHO0,
    )
    return solver


def reset_osqp(solver, n: int, m: int) -> None:
    """Forget the warm start (``n`` variables, ``m`` constraint rows) and the adapted step size."""
    solver.update_settings(rho=OSQP_RHO0)
    solver.warm_start(x=np.zeros(n), y=np.zeros(m))


class QPResult(NamedTuple):
    u: float | np.ndarray  # applied input
    feasible: bool | np.ndarray  # barrier constraint satisfiable within the bounds
    status: str  # solver status
    solve_time: float  # [s] wall time of update + solve
    iterations: int


@jitable
def project_1d(
    u_ref: FloatOrArray, a: FloatOrArray, b: FloatOrArray, u_min: float, u_max: float
) -> tuple[FloatOrArray, bool | np.ndarray]:
    """Closed-form solution of the one-input QP with one row ``a u >= b``.

    Returns ``(u, feasible)``; for infeasible rows ``u = u_min``. Floats or arrays.
    """
    nonzero = a != 0.0
    ratio = b / where(nonzero, a, 1.0)
    lo = where(a > 0.0, maximum(ratio, u_min), u_min)
    hi = where(a < 0.0, minimum(ratio, u_max), u_max)
    feasible = (lo <= hi) & (nonzero | (b <= 0.0))
    return where(feasible, minimum(maximum(u_ref, lo), hi), u_min), feasible


#: relative slack with which a candidate of :func:`project_rows` counts as meeting a row
FEASIBILITY_TOL = 1e-9


@jitable
def _meets(A: np.ndarray, B: np.ndarray, nrow: int, W: np.ndarray, u0: float, u1: float) -> bool:
    """Does ``(u0, u1)`` meet every row ``A[k] u >= B[k]`` and the box ``W[1] <= u <= W[2]`` (with slack)?"""
    for k in range(nrow):
        lhs = A[k, 0] * u0 + A[k, 1] * u1
        if lhs < B[k] - FEASIBILITY_TOL * (1.0 + abs(B[k]) + abs(A[k, 0] * u0) + abs(A[k, 1] * u1)):
            return False
    for j, uj in ((0, u0), (1, u1)):
        lo, hi = W[1, j], W[2, j]
        if uj < lo - FEASIBILITY_TOL * (1.0 + abs(lo)) or uj > hi + FEASIBILITY_TOL * (1.0 + abs(hi)):
            return False
    return True


@jitable
def _constraint(A: np.ndarray, B: np.ndarray, nrow: int, W: np.ndarray, c: int) -> tuple[float, float, float]:
    """Constraint ``c`` of the projection as ``(a0, a1, b)`` with ``a u >= b``: the rows, then the box."""
    if c < nrow:
        return A[c, 0], A[c, 1], B[c]
    j = (c - nrow) // 2
    if (c - nrow) % 2 == 0:  # u_j >= lo_j
        return (1.0, 0.0, W[1, 0]) if j == 0 else (0.0, 1.0, W[1, 1])
    return (-1.0, 0.0, -W[2, 0]) if j == 0 else (0.0, -1.0, -W[2, 1])


@jitable
def project_rows(A: np.ndarray, B: np.ndarray, nrow: int, W: np.ndarray) -> bool:
    """The exact projection of ``W[0]`` onto ``{u : A[k] u >= B[k], k < nrow} ∩ [W[1], W[2]]`` for two inputs.

    The projection lies in the relative interior of a face of the feasible polygon, whose affine hull is
    cut out by at most two of the constraints; it is therefore the nearest *feasible* point among the
    projections of ``W[0]`` onto every such set (none, one constraint, the intersection of two).
    Every candidate is enumerated (``O(C^2)`` for ``C`` constraints, a few dozen here) and the nearest
    feasible one is written to ``W[3]``. Returns whether there is one (False: the rows are infeasible).
    """
    r0, r1 = W[0, 0], W[0, 1]
    C = nrow + 4
    best = math.inf
    b0, b1 = 0.0, 0.0
    if _meets(A, B, nrow, W, r0, r1):
        best = 0.0
        b0, b1 = r0, r1
    for c in range(C):
        a0, a1, bc = _constraint(A, B, nrow, W, c)
        nn = a0 * a0 + a1 * a1
        if nn <= 0.0:
            continue
        t = (bc - a0 * r0 - a1 * r1) / nn
        u0, u1 = r0 + t * a0, r1 + t * a1
        dist = (u0 - r0) * (u0 - r0) + (u1 - r1) * (u1 - r1)  # products, not ** 2: _jit's rules
        if dist < best and _meets(A, B, nrow, W, u0, u1):
            best, b0, b1 = dist, u0, u1
        for e in range(c + 1, C):
            e0, e1, be = _constraint(A, B, nrow, W, e)
            det = a0 * e1 - a1 * e0
            if abs(det) <= 1e-12 * math.sqrt(nn * (e0 * e0 + e1 * e1)):
                continue
            u0, u1 = (bc * e1 - be * a1) / det, (a0 * be - e0 * bc) / det
            dist = (u0 - r0) * (u0 - r0) + (u1 - r1) * (u1 - r1)  # products, not ** 2: _jit's rules
            if dist < best and _meets(A, B, nrow, W, u0, u1):
                best, b0, b1 = dist, u0, u1
    if best == math.inf:
        return False
    W[3, 0] = min(max(b0, W[1, 0]), W[2, 0])
    W[3, 1] = min(max(b1, W[1, 1]), W[2, 1])
    return True


@jitable
def least_violation(A: np.ndarray, B: np.ndarray, nrow: int, W: np.ndarray) -> None:
    """Where no input meets every row: the input in the box ``[W[1], W[2]]`` that minimises the sum of the
    squared violations ``max(0, B[k] - A[k] u)^2`` (accelerated projected gradient, FISTA, from ``W[0]``
    clipped: 500 iterations, step ``1 / L`` with ``L = 2 sum |A[k]|^2``), written to ``W[3]``. Any number
    of inputs; deterministic. Runs only on infeasible steps."""
    m = W.shape[1]
    lip = 0.0
    for k in range(nrow):
        for j in range(m):
            lip += 2.0 * A[k, j] * A[k, j]
    x = np.empty(m)
    y = np.empty(m)
    g = np.empty(m)
    for j in range(m):
        x[j] = min(max(W[0, j], W[1, j]), W[2, j])
        y[j] = x[j]
    if lip > 0.0:
        t = 1.0
        for _ in range(500):
            for j in range(m):
                g[j] = 0.0
            for k in range(nrow):
                viol = B[k]
                for j in range(m):
                    viol -= A[k, j] * y[j]
                if viol > 0.0:
                    for j in range(m):
                        g[j] -= 2.0 * viol * A[k, j]
            t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
            for j in range(m):
                x_new = min(max(y[j] - g[j] / lip, W[1, j]), W[2, j])
                y[j] = x_new + (t - 1.0) / t_next * (x_new - x[j])
                x[j] = x_new
            t = t_next
    for j in range(m):
        W[3, j] = x[j]


class OSQPProjector:
    """OSQP realisation of the filter QP, set up once and updated/warm-started per call.

    ``m`` inputs, ``k`` barrier rows. Tolerances default to 1e-10 (measured: barrier rows hold
    to about 3e-9, the solution matches the closed form to 1e-9; OSQP's defaults leave errors
    near 1e-3). Polishing is off: it gains nothing here and OSQP prints when it is skipped.
    Rows are normalised to unit norm before they are handed to OSQP.
    """

    def __init__(
        self,
        u_min: np.ndarray | float,
        u_max: np.ndarray | float,
        n_rows: int = 1,
        eps: float = 1e-10,
        max_iter: int = 4000,
        fallback: np.ndarray | float | None = None,
    ) -> None:
        self.u_min = np.atleast_1d(np.asarray(u_min, dtype=float))
        self.u_max = np.atleast_1d(np.asarray(u_max, dtype=float))
        if self.u_min.shape != self.u_max.shape or np.any(self.u_min >= self.u_max):
            raise ValueError(f"need u_min < u_max elementwise, got {u_min!r} and {u_max!r}")
        self.m = len(self.u_min)
        self.k = V.positive_int("n_rows", n_rows)
        self.fallback = self.u_min.copy() if fallback is None else np.atleast_1d(np.asarray(fallback, float))
        m, k = self.m, self.k
        P = sp.identity(m, format="csc")
        A = sp.vstack([sp.csc_matrix(np.ones((k, m))), sp.identity(m)], format="csc")
        self._l = np.concatenate([np.zeros(k), self.u_min])
        self._u = np.concatenate([np.full(k, np.inf), self.u_max])
        self._solver = make_osqp(P, np.zeros(m), A, self._l.copy(), self._u.copy(), eps=eps, max_iter=max_iter)

        # the one-input, one-row fast path (the ACC filter): the same data handed to OSQP,
        # with Python floats instead of small arrays, and the matrix update skipped when the
        # normalised row is unchanged (it is sign(a) up to rounding, so a refactorisation
        # is needed only when the sign flips)
        self._scalar = m == 1 and k == 1
        self._row = 1.0  # the barrier entry of A at setup
        self._q1 = np.zeros(1)
        self._Ax1 = np.ones(2)
        self._lo0, self._hi0 = float(self.u_min[0]), float(self.u_max[0])

    def reset(self) -> None:
        """Forget the warm start and the adapted step size, so an episode is reproducible."""
        reset_osqp(self._solver, self.m, self.k + self.m)

    def solve(self, u_ref: FloatOrArray, A: FloatOrArray, b: FloatOrArray) -> QPResult:
        """Project ``u_ref`` (m,) onto ``{A u >= b} ∩ box``; ``A`` is (k, m) or (m,) for k=1."""
        t0 = time.perf_counter()
        if self._scalar and isinstance(A, float) and isinstance(b, float) and isinstance(u_ref, float):
            return self._solve_scalar(u_ref, A, b, t0)
        self._row = math.nan  # the general path always updates the matrix
        A = np.asarray(A, dtype=float).reshape(self.k, self.m)
        b = np.asarray(b, dtype=float).reshape(self.k)
        norms = np.sqrt((A * A).sum(axis=1))
        scale = np.where(norms > 0.0, norms, 1.0)
        A_n, b_n = A / scale[:, None], b / scale
        # CSC values of [A; I]: per column j, the k barrier entries A[:, j], then the 1
        cols = np.empty((self.m, self.k + 1))
        cols[:, : self.k] = A_n.T
        cols[:, self.k] = 1.0
        Ax = cols.reshape(-1)
        l = self._l
        l[: self.k] = b_n
        q = -np.atleast_1d(np.asarray(u_ref, dtype=float))
        s = self._solver
        s.update(q=q, l=l, Ax=Ax)
        res = s.solve(raise_error=False)
        status = res.info.status
        zero_rows = norms == 0.0
        if np.any(zero_rows & (b > 0.0)) or status in ("primal infeasible", "primal infeasible inaccurate"):
            return QPResult(self.fallback.copy(), False, "infeasible", time.perf_counter() - t0, res.info.iter)
        if status not in ("solved", "solved inaccurate"):
            raise RuntimeError(f"OSQP failed to solve the safety QP: status {status!r}")
        u = np.clip(res.x, self.u_min, self.u_max)
        return QPResult(u, True, status, time.perf_counter() - t0, res.info.iter)

    def _solve_scalar(self, u_ref: float, a: float, b: float, t0: float) -> QPResult:
        """:meth:`solve` for ``m = k = 1`` with float data: the same arithmetic, fewer array ops."""
        norm = math.sqrt(a * a)
        scale = norm if norm > 0.0 else 1.0
        a_n, b_n = a / scale, b / scale
        l = self._l
        l[0] = b_n
        q = self._q1
        q[0] = -u_ref
        s = self._solver
        if a_n != self._row:
            self._Ax1[0] = a_n
            s.update(q=q, l=l, Ax=self._Ax1)
            self._row = a_n
        else:
            s.update(q=q, l=l)
        res = s.solve(raise_error=False)
        status = res.info.status
        if (norm == 0.0 and b > 0.0) or status in ("primal infeasible", "primal infeasible inaccurate"):
            return QPResult(self.fallback.copy(), False, "infeasible", time.perf_counter() - t0, res.info.iter)
        if status not in ("solved", "solved inaccurate"):
            raise RuntimeError(f"OSQP failed to solve the safety QP: status {status!r}")
        u = np.array([min(max(float(res.x[0]), self._lo0), self._hi0)])
        return QPResult(u, True, status, time.perf_counter() - t0, res.info.iter)


__all__ = ["OSQPProjector", "QPResult", "least_violation", "project_1d", "project_rows"]
