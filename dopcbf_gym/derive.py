"""Everything the DOp-CBF theorem needs, derived exactly (sympy) from a declared system.

For ``x' = f(x) + g1(x) u + g2(x) d`` with the observer ``d_hat = z + p(x)``,
``z' = -l(x) (f + g1 u + g2 d_hat)``, ``l = dp/dx`` (the paper's ``eq:DOB``), the estimate obeys
``d_hat' = l g2 (d - d_hat)``. With ``V_e = |e|^2 / 2`` and ``|d'| <= omega``,
``V_e' <= -2 alpha_d V_e + omega^2 / (2 nu)`` where ``alpha_d = lambda_min(sym(l g2)) - nu/2``
(Young's inequality; the paper's ``nu/4`` is corrected, see docs/model.md). A barrier
``h_dhat(x, d_hat) = h(x) + delta(x, d_hat)`` is kept forward invariant by every input with::

    Lf h_dhat + Lg1 h_dhat u + Lg2 h_dhat d_hat >= -alpha h_dhat + iota
    iota = |Lg2 h_dhat + (d delta / d d_hat) l g2|^2 / (4 sigma (alpha_d - alpha/2)) + sigma omega^2 / (2 nu)

This module builds, per layer of :data:`~dopcbf_gym.layers.LAYER_SPECS` and per barrier, the
expressions of that row, and the observer's and the envelope monitor's updates, as sympy
expressions of named symbols; :mod:`dopcbf_gym.codegen` prints them. It validates the declaration
(shapes, symbols, finiteness, the rank of ``g1``, relative degree one, ``l g2`` positive definite)
and names what is wrong. sympy is imported here only (never at ``import dopcbf_gym``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dopcbf_gym.layers import LAYER_SPECS, LayerSpec
from dopcbf_gym.system import Barrier, DisturbedSystem, Symbols

#: the runtime constants every generated module reads from its parameter vector (after the system's own)
RUNTIME_PARAMS = ("alpha", "sigma", "nu", "dt")


class DeclarationError(ValueError):
    """A system declaration that the theorem cannot be applied to (the message names what and where)."""


@dataclass(frozen=True)
class Row:
    """One barrier's row in one layer: ``a u >= b`` with the quantities reported beside it (sympy)."""

    barrier: str
    h: Any  # the layer's barrier value
    a: tuple[Any, ...]  # Lg1 h (m)
    drift: Any  # Lf h
    disturbance: Any  # the disturbance term Lg2 h d in the row (estimate, worst case or 0)
    lg2: tuple[Any, ...]  # Lg2 h (l): in iota
    c: tuple[Any, ...] | None  # d delta / d d at the clipped estimate (l); None without the delta rate


@dataclass(frozen=True)
class Derivation:
    """A declaration, differentiated (sympy expressions of the symbols below)."""

    cls: type[DisturbedSystem]
    x: tuple[Any, ...]  # states
    u: tuple[Any, ...]  # inputs
    d: tuple[Any, ...]  # the estimate d_hat, as the rows read it
    ds: tuple[Any, ...]  # the estimate clipped to the disturbance bound (where delta is evaluated)
    db: tuple[Any, ...]  # the disturbance bound (numbers at run time)
    k: tuple[Any, ...]  # the system's parameters
    runtime: dict[str, Any]  # alpha, sigma, nu, dt
    F: Any  # f(x) (n x 1)
    G1: Any  # (n x m)
    G2: Any  # (n x l)
    p: Any  # the observer's p(x) (l x 1)
    L: Any  # l(x) = dp/dx (l x n)
    LG: Any  # l(x) g2(x) (l x l)
    lg_constant: bool  # l g2 does not depend on the state
    omega: Any
    at_rest: Any
    emergency: tuple[Any, ...] | None
    barrier_names: tuple[str, ...]
    rows: dict[str, tuple[Row, ...]]  # layer -> one row per barrier

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def m(self) -> int:
        return len(self.u)

    @property
    def l(self) -> int:  # noqa: E743
        return len(self.d)


def _sp():
    import sympy

    return sympy


def _matrix(value: Any, shape: tuple[int, int], what: str, cls: type) -> Any:
    sp = _sp()
    try:
        M = sp.Matrix(value) if not isinstance(value, sp.MatrixBase) else value
    except (TypeError, ValueError) as exc:
        raise DeclarationError(f"{cls.__name__}.{what} is not a matrix of expressions: {exc}") from None
    if shape[1] == 1 and M.shape == (1, shape[0]):
        M = M.T
    if M.shape != shape:
        raise DeclarationError(f"{cls.__name__}.{what} must have shape {shape}, got {M.shape}")
    return M


def _check_symbols(expr: Any, allowed: set, what: str, cls: type) -> None:
    sp = _sp()
    e = sp.sympify(expr)
    if getattr(e, "has", None) is not None and e.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise DeclarationError(f"{cls.__name__}.{what} is not finite: it simplifies to {e}")
    free: set[Any] = getattr(e, "free_symbols", set()) - allowed
    if free:
        raise DeclarationError(
            f"{cls.__name__}.{what} uses {sorted(str(s) for s in free)}, which the declaration does not name "
            "(use the x, d and k it receives)"
        )


_derived: dict[type[DisturbedSystem], Derivation] = {}


def derive(cls: type[DisturbedSystem]) -> Derivation:
    """Differentiate and validate the declaration ``cls`` (cached per class)."""
    if not (isinstance(cls, type) and issubclass(cls, DisturbedSystem)):
        raise TypeError(f"derive needs a DisturbedSystem subclass, got {cls!r}")
    if cls not in _derived:
        _derived[cls] = _derive(cls)
    return _derived[cls]


def _derive(cls: type[DisturbedSystem]) -> Derivation:
    sp = _sp()
    system = cls()  # the default parameter values (validates the names)
    n, m, l = system.n, system.m, system.l
    x = tuple(sp.Symbol(nm, real=True) for nm in cls.states)
    u = tuple(sp.Symbol(f"u_{nm}", real=True) for nm in cls.inputs)
    d = tuple(sp.Symbol(f"dh_{nm}", real=True) for nm in cls.disturbances)
    ds = tuple(sp.Symbol(f"ds_{nm}", real=True) for nm in cls.disturbances)
    db = tuple(sp.Symbol(f"db_{nm}", positive=True) for nm in cls.disturbances)
    k = tuple(sp.Symbol(nm, real=True) for nm in cls.params)
    runtime = {nm: sp.Symbol(f"_{nm}", positive=True) for nm in RUNTIME_PARAMS}
    X, K = Symbols(cls.states, x), Symbols(tuple(cls.params), k)
    allowed = set(x) | set(k)

    F = _matrix(system.f(X, K), (n, 1), "f(x, k)", cls)
    G1 = _matrix(system.g1(X, K), (n, m), "g1(x, k)", cls)
    G2 = _matrix(system.g2(X, K), (n, l), "g2(x, k)", cls)
    p = _matrix(system.observer(X, K), (l, 1), "observer(x, k)", cls)
    for M, what in ((F, "f"), (G1, "g1"), (G2, "g2"), (p, "observer")):
        _check_symbols(M, allowed, what, cls)
    L = p.jacobian(sp.Matrix(x))
    if L.is_zero_matrix:
        raise DeclarationError(f"{cls.__name__}.observer: p(x) does not depend on the state, so l = dp/dx = 0")
    LG = sp.simplify(L * G2)
    omega = sp.sympify(system.omega(X, K))
    _check_symbols(omega, allowed, "omega", cls)
    at_rest = sp.sympify(system.at_rest(X, K))
    _check_symbols(at_rest, allowed, "at_rest", cls)
    emergency = system.emergency(X, K)
    if emergency is not None:
        E = _matrix(emergency, (m, 1), "emergency(x, k)", cls)
        _check_symbols(E, allowed, "emergency", cls)
        emergency = tuple(E)

    declared = system.barriers(X, Symbols(cls.disturbances, d), K)
    if not isinstance(declared, (list, tuple)) or not declared:
        raise DeclarationError(f"{cls.__name__}.barriers must return a non-empty list of Barrier")
    names: list[str] = []
    barriers: list[tuple[str, Any, Any, tuple[Any, ...] | None]] = []
    for b in declared:
        if not isinstance(b, Barrier):
            raise DeclarationError(f"{cls.__name__}.barriers must return Barrier records, got {type(b).__name__}")
        if b.name in names:
            raise DeclarationError(f"{cls.__name__}: two barriers are named {b.name!r}")
        names.append(b.name)
        h, delta = sp.sympify(b.h), sp.sympify(b.delta)
        _check_symbols(h, allowed, f"barrier {b.name!r} h", cls)
        _check_symbols(delta, allowed | set(d), f"barrier {b.name!r} delta", cls)
        worst = None
        if b.d_worst is not None:
            worst = tuple(sp.sympify(w) for w in b.d_worst)
            if len(worst) != l:
                raise DeclarationError(f"{cls.__name__}: barrier {b.name!r} d_worst needs {l} values, got {len(worst)}")
            for w in worst:  # a constant, or a function of the state (the worst case for this barrier there)
                _check_symbols(w, allowed, f"barrier {b.name!r} d_worst", cls)
        elif delta.free_symbols & set(d):
            raise DeclarationError(
                f"{cls.__name__}: barrier {b.name!r} has a delta that depends on the disturbance but no d_worst "
                "(the disturbance DO-CBF's and the robust layer's fixed safe sets plan for)"
            )
        barriers.append((b.name, h, delta, worst))

    rows = {spec.name: tuple(_row(spec, bar, x, d, ds, db, F, G1, G2, LG) for bar in barriers) for spec in LAYER_SPECS}
    der = Derivation(
        cls,
        x,
        u,
        d,
        ds,
        db,
        k,
        runtime,
        F,
        G1,
        G2,
        p,
        L,
        LG,
        not (LG.free_symbols & set(x)),
        omega,
        at_rest,
        emergency,
        tuple(names),
        rows,
    )
    _validate_numerically(der, system)
    return der


def _row(spec: LayerSpec, barrier, x, d, ds, db, F, G1, G2, LG) -> Row:
    sp = _sp()
    name, h, delta, worst = barrier
    if spec.delta == "estimate":
        at = dict(zip(d, ds, strict=True))
    elif spec.delta == "worst":
        at = dict(zip(d, worst, strict=True)) if worst is not None else {}
    else:
        at = {di: 0 for di in d}
    H = h + delta.subs(at)
    grad = sp.Matrix([[sp.diff(H, xi) for xi in x]])
    lf = (grad * F)[0]
    lg1 = tuple(grad * G1)
    lg2 = tuple(grad * G2)
    if spec.disturbance == "estimate":
        dist = sum((g * di for g, di in zip(lg2, d, strict=True)), sp.Integer(0))
    elif spec.disturbance == "worst":  # the worst d in the box for this row: -sum |Lg2 h_i| bound_i
        dist = -sum((sp.Abs(g) * b for g, b in zip(lg2, db, strict=True)), sp.Integer(0))
    else:
        dist = sp.Integer(0)
    c = None
    if spec.delta_rate:
        c = tuple(sp.diff(delta, di).subs(at) for di in d)
    return Row(name, H, lg1, lf, dist, lg2, c)


def lambda_min_expr(LG: Any) -> Any:
    """``lambda_min(sym(LG))`` as an expression (l = 1 or 2), or a number when ``LG`` is constant."""
    sp = _sp()
    S = (LG + LG.T) / 2
    if S.shape == (1, 1):
        return S[0, 0]
    if S.shape == (2, 2):
        a, b, c = S[0, 0], S[0, 1], S[1, 1]
        return (a + c) / 2 - sp.sqrt(((a - c) / 2) ** 2 + b**2)
    raise DeclarationError(f"a state-dependent l g2 needs l <= 2 disturbances, got l = {S.shape[0]}")


def _validate_numerically(der: Derivation, system: DisturbedSystem, samples: int = 64) -> None:
    """Finite values, ``rank g1 = m``, ``Lg1 h != 0`` (relative degree one), ``l g2`` positive definite,
    at sample states (uniform in the declared state bounds where finite, normal elsewhere) and, for the
    barriers, with the clipped estimate at every corner of the disturbance box (vectorised over samples)."""
    sp = _sp()
    cls = der.cls
    values = system.values
    bounds = system.bounds()
    rng = np.random.default_rng(0)
    lo, hi = np.array(bounds.x_lo), np.array(bounds.x_hi)
    finite = np.isfinite(lo) & np.isfinite(hi)
    pts = rng.normal(0.0, 3.0, (samples, der.n))
    pts[:, finite] = rng.uniform(lo[finite], hi[finite], (samples, int(finite.sum())))
    db = np.array(bounds.d_bound)
    corners = np.array(np.meshgrid(*[[-b, b] for b in db])).reshape(der.l, -1).T
    args = [*der.x, *der.k, *der.d, *der.ds, *der.db]
    kvals = [values[str(s)] for s in der.k]

    def evaluator(exprs):
        """``exprs`` at every sample (samples x len(exprs)), the estimate at half the bound (or ``d_sat`` clipped)."""
        f = sp.lambdify(args, list(exprs), modules="numpy", cse=True)

        def at(d_sat=None):
            ds = 0.5 * db if d_sat is None else d_sat
            out = f(*pts.T, *kvals, *(0.5 * db), *ds, *db)
            return np.stack([np.broadcast_to(np.asarray(o, dtype=float), (samples,)) for o in out], axis=1)

        return at

    def evaluate(exprs, d_sat=None):
        return evaluator(exprs)(d_sat)

    with np.errstate(all="ignore"):
        parts = {
            "f": list(der.F),
            "g1": list(der.G1),
            "g2": list(der.G2),
            "observer": list(der.p),
            "omega": [der.omega],
        }
        for what, exprs in parts.items():
            val = evaluate(exprs)
            bad = ~np.all(np.isfinite(val), axis=1)
            if bad.any():
                raise DeclarationError(f"{cls.__name__}.{what} is not finite at x = {pts[bad][0].round(3).tolist()}")
        for layer in ("dopcbf", "docbf"):
            rows = der.rows[layer]
            sizes = [3 + len(r.a) + len(r.c or ()) for r in rows]
            at = evaluator([e for r in rows for e in (r.h, r.drift, r.disturbance, *r.a, *(r.c or ()))])
            for c in corners if layer == "dopcbf" else [None]:
                val = at(c)
                start = 0
                for r, size in zip(rows, sizes, strict=True):
                    bad = ~np.all(np.isfinite(val[:, start : start + size]), axis=1)
                    start += size
                    if bad.any():
                        raise DeclarationError(
                            f"{cls.__name__}: barrier {r.barrier!r} ({layer}) or its row is not finite at x = "
                            f"{pts[bad][0].round(3).tolist()} (with the estimate anywhere in the disturbance bound)"
                        )
        G1v = evaluate(list(der.G1)).reshape(samples, der.n, der.m)
        LGv = evaluate(list(der.LG)).reshape(samples, der.l, der.l)
        a_all = evaluate([a for r in der.rows["dopcbf"] for a in r.a])
        lg1 = {r.barrier: a_all[:, i * der.m : (i + 1) * der.m] for i, r in enumerate(der.rows["dopcbf"])}
    ranks = np.linalg.matrix_rank(G1v)
    if np.any(ranks < der.m):
        first = pts[np.flatnonzero(ranks < der.m)[0]]
        raise DeclarationError(
            f"{cls.__name__}: g1 is not of full rank {der.m} at {int(np.sum(ranks < der.m))} of {samples} sample "
            f"states (e.g. x = {first.round(3).tolist()}): some input direction does nothing there"
        )
    lam = np.linalg.eigvalsh(0.5 * (LGv + np.swapaxes(LGv, 1, 2))).min(axis=1)
    if not np.all(lam > 0.0):
        i = int(np.argmin(lam))
        raise DeclarationError(
            f"{cls.__name__}: l g2 is not positive definite at x = {pts[i].round(3).tolist()} "
            f"(smallest eigenvalue of its symmetric part {lam[i]:.4g}): the observer would not converge"
        )
    for name, a in lg1.items():
        if np.allclose(a, 0.0, atol=1e-12):
            raise DeclarationError(
                f"{cls.__name__}: barrier {name!r} has Lg1 h = 0 everywhere sampled: its relative degree is "
                "higher than one; declare a barrier the input acts on directly (e.g. a braking-distance barrier)"
            )
    if not der.lg_constant and der.l > 2:
        lambda_min_expr(der.LG)  # raises


__all__ = ["RUNTIME_PARAMS", "DeclarationError", "Derivation", "Row", "derive", "lambda_min_expr"]
