"""Barrier functions of the ACC problem and the DOp-CBF safety condition.

General form (the paper's ``eq:dop-cbf-condition``): a DO-parameterised barrier
``h_dhat(x, d_hat) = h(x) + delta(x, d_hat)`` is kept forward invariant by inputs with::

    Lf h + Lg1 h u + Lg2 h d_hat >= -alpha h + iota
    iota = |Lg2 h + (d delta / d d_hat) l g2|^2 / (4 sigma (alpha_d - alpha/2)) + sigma omega^2 / (2 nu)

with ``2 alpha_d > alpha > 0``, ``sigma > 0``, ``|d_dot| <= omega``.

**Where this differs from the paper.** The paper's Young step in
``eq:observer_error_convergence`` writes ``|e| omega <= (nu/2) e^2 + omega^2/(2 nu)`` and then
``(nu/2) e^T e = (nu/4) 2 V_e``; but ``(nu/2) e^T e = nu V_e``, so the provable rate is
``alpha_d = l - nu/2`` (not ``l - nu/4``), valid for ``0 < nu < 2 l``. The constant in
``iota`` (``4 sigma (alpha_d - alpha/2)``) is right once ``alpha_d`` is; this module uses the
corrected ``alpha_d`` and the tests check ``V_e`` against its comparison solution.

ACC barriers (``x = [D, v]``; all share ``h = D - T v - v^2 / (2 (mu g - d_par))``):

| kind | `d_par` (in the safe distance) | disturbance in the constraint | `iota` |
| --- | --- | --- | --- |
| `cbf` (regular) | 0 | 0 | 0 |
| `docbf` | `g sin(theta_max)` (worst decline) | `d_hat` | with `d delta/d d_hat = 0` |
| `dopcbf` | `clip(d_hat, +-g sin theta_max)` | `d_hat` | full |
| `robust` | `g sin(theta_max)` | worst case `+-g sin(theta_max)` | 0 (no observer) |

Every function works on floats or on numpy arrays with a leading batch axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import absolute, clip, jitable, sin, where
from dopcbf_gym.model import ACCModel, ArrayLike, drag_accel

BARRIER_KINDS = ("cbf", "docbf", "dopcbf", "robust")
#: the largest grade rate [rad/m] of the road generators the package ships (the three-section road)
KAPPA_MAX_SHIPPED_ROADS = 0.0045


@dataclass(frozen=True)
class CBFGains:
    """Design parameters of the (DO/DOp-)CBF condition.

    | field | unit | meaning |
    | --- | --- | --- |
    | `alpha` | 1/s | class-K gain: `h_dot >= -alpha h + iota` |
    | `sigma` | m s^4/m^2 | weight of the observer-error term `sigma V_e` in `h - sigma V_e` |
    | `nu` | 1/s | Young's-inequality weight, `0 < nu < 2 l` |
    | `omega` | m/s^3 | constant part of the bound on `abs(d_dot)` (the paper: 0) |
    | `observer_gain` | 1/s | observer gain `l` (the paper's `L = [3, 3]`) |
    | `kappa_max` | rad/m | road-grade rate `abs(dtheta/ds)` the bound covers: adds the state-dependent `g kappa_max v` |

    The defaults are certified for every road generator the package ships (`kappa_max` =
    :data:`KAPPA_MAX_SHIPPED_ROADS`); :meth:`paper` is the paper's `omega = 0` design, exact only
    on constant grades. See :mod:`dopcbf_gym.envelope` for the envelope these gains certify.

    Derived: `alpha_d = l - nu/2` [1/s]; needs `2 alpha_d > alpha`. The disturbance-rate bound
    used at speed `v` is :meth:`omega_at` `= omega + g kappa_max v`: with `d = -g sin(theta(s))`,
    `d_dot = -g cos(theta) theta'(s) v`, so `abs(d_dot) <= g kappa_max v` holds pointwise in time
    on any road whose grade rate stays within `kappa_max`, and the theorem's inequality holds
    with the bound evaluated at the current speed.
    """

    alpha: float = 1.0
    sigma: float = 5.0
    nu: float = 1.0
    omega: float = 0.0
    observer_gain: float = 3.0
    kappa_max: float = KAPPA_MAX_SHIPPED_ROADS

    def __post_init__(self) -> None:
        for name in ("alpha", "sigma", "nu", "observer_gain"):
            object.__setattr__(self, name, V.positive(name, getattr(self, name)))
        object.__setattr__(self, "omega", V.nonnegative("omega", self.omega))
        object.__setattr__(self, "kappa_max", V.nonnegative("kappa_max", self.kappa_max))
        if self.nu >= 2.0 * self.observer_gain:
            raise ValueError(
                f"nu={self.nu!r} must be < 2 * observer_gain = {2 * self.observer_gain!r} (so that alpha_d > 0)"
            )
        if not 2.0 * self.alpha_d > self.alpha:
            raise ValueError(
                f"need 2 alpha_d > alpha > 0 with alpha_d = l - nu/2 = {self.alpha_d!r}; got alpha={self.alpha!r}"
            )

    @property
    def alpha_d(self) -> float:
        """Provable observer-error decay rate ``l - nu/2`` [1/s] of ``V_e``'s comparison equation."""
        return self.observer_gain - 0.5 * self.nu

    @classmethod
    def certified(cls, kappa_max: float = KAPPA_MAX_SHIPPED_ROADS, **changes) -> CBFGains:
        """Gains certified for roads whose grade rate stays within ``kappa_max`` [rad/m].

        The default covers every road generator the package ships (random roads: 0.004 rad/m;
        the three-section road: 0.0045 rad/m).
        """
        return cls(kappa_max=kappa_max, **changes)

    @classmethod
    def paper(cls, **changes) -> CBFGains:
        """The paper's design: ``omega = 0`` (the grade assumed constant), no state-dependent bound."""
        return cls(**{"omega": 0.0, "kappa_max": 0.0, **changes})

    def omega_at(self, v: ArrayLike, g: float = 9.81) -> ArrayLike:
        """The disturbance-rate bound ``omega + g kappa_max |v|`` [m/s^3] at speed ``v`` [m/s]."""
        return self.omega + g * self.kappa_max * absolute(v)

    def replace(self, **changes) -> CBFGains:
        from dataclasses import replace

        return replace(self, **changes)


@jitable
def iota_value(b_err, sigma: float, alpha_d: float, alpha: float, nu: float, omega):
    """``b^2 / (4 sigma (alpha_d - alpha/2)) + sigma omega^2 / (2 nu)`` (the formula of :func:`iota_term`)."""
    return b_err * b_err / (4.0 * sigma * (alpha_d - 0.5 * alpha)) + sigma * omega * omega / (2.0 * nu)


def iota_term(b_err: ArrayLike, gains: CBFGains, omega: ArrayLike | None = None) -> ArrayLike:
    """Observer-error mitigation ``b^2 / (4 sigma (alpha_d - alpha/2)) + sigma omega^2/(2 nu)``.

    ``b_err = Lg2 h + (d delta / d d_hat) l g2`` (scalar disturbance; square-sum it first for
    a vector one); ``omega`` [m/s^3]: the disturbance-rate bound now (default ``gains.omega``).
    """
    g = gains
    return iota_value(b_err, g.sigma, g.alpha_d, g.alpha, g.nu, g.omega if omega is None else omega)


@jitable
def dop_cbf_constraint(h, lf_h, lg1_h, lg2_h, d_hat, iota, alpha):
    """The condition as ``A u >= b``: returns ``(A, b)`` with ``A = Lg1 h``.

    ``b = -alpha h + iota - Lf h - Lg2 h d_hat``. General: any relative-degree-1 barrier.
    """
    return lg1_h, -alpha * h + iota - lf_h - lg2_h * d_hat


class BarrierTerms(NamedTuple):
    """Everything one evaluation of an ACC barrier gives (floats or arrays)."""

    h: ArrayLike  # barrier value [m]
    dh_dD: ArrayLike  # [-]
    dh_dv: ArrayLike  # [s]
    delta: ArrayLike  # disturbance-dependent term -v^2/(2(mu g - d_par)) [m]
    ddelta_dd: ArrayLike  # d delta / d d_hat [s^2]
    iota: ArrayLike  # observer-error mitigation [m/s]
    d_used: ArrayLike  # disturbance assumed in the constraint [m/s^2]
    a: ArrayLike  # constraint  a u >= b : a = Lg1 h [s]
    b: ArrayLike  # [m/s]


@jitable
def more_restrictive(t1: BarrierTerms, t2: BarrierTerms) -> BarrierTerms:
    """Of two ACC barriers' rows ``a u >= b``, the one whose half-line lies inside the other's.

    Every ACC barrier has ``a = dh/dv = -T - v/(mu g - d_par) < 0``, so its row reads
    ``u <= b / a``; the intersection of two such rows is the one with the smaller ``b / a``.
    Floats or arrays (row by row). A fallback layer is applied this way, on top of the
    layer, so that switching to it never allows what the layer forbids.
    """
    return select_terms(t1.b / t1.a <= t2.b / t2.a, t1, t2)


@jitable
def select_terms(c, t1: BarrierTerms, t2: BarrierTerms) -> BarrierTerms:
    """``t1`` where ``c`` else ``t2``, field by field."""
    return BarrierTerms(
        where(c, t1.h, t2.h), where(c, t1.dh_dD, t2.dh_dD), where(c, t1.dh_dv, t2.dh_dv),
        where(c, t1.delta, t2.delta), where(c, t1.ddelta_dd, t2.ddelta_dd), where(c, t1.iota, t2.iota),
        where(c, t1.d_used, t2.d_used), where(c, t1.a, t2.a), where(c, t1.b, t2.b),
    )  # fmt: skip


@jitable
def true_barrier_value(D, v, theta, reaction_time: float, mu: float, g: float):
    """``h = D - T v - v^2 / (2 g (mu + sin theta))`` [m] (the formula of :func:`true_barrier`)."""
    return D - reaction_time * v - v * v / (2.0 * (mu * g + g * sin(theta)))


def true_barrier(D: ArrayLike, v: ArrayLike, theta: ArrayLike, model: ACCModel) -> ArrayLike:
    """Ground truth ``h = D - T v - v^2 / (2 g (mu + sin theta))`` [m] with the true grade."""
    p = model.params
    return true_barrier_value(D, v, theta, p.reaction_time, p.mu, p.g)


#: the layers' codes in the compiled kernel (:func:`barrier_row`'s ``kind``)
KIND_CODES = {"cbf": 0, "docbf": 1, "dopcbf": 2, "robust": 3}
_CBF, _DOCBF, _DOPCBF, _ROBUST = 0, 1, 2, 3


@jitable
def barrier_row(kind: int, D, v, v_lead, d_hat, reaction_time: float, mu_g: float, d_max: float,
                drag_per_mass: float, alpha: float, sigma: float, nu: float, alpha_d: float, omega: float,
                g_kappa: float, observer_gain: float) -> BarrierTerms:  # fmt: skip
    """One ACC barrier's terms (``kind``: :data:`KIND_CODES`) at ``(D, v, v_lead)`` and ``d_hat``.

    ``mu_g = mu g``, ``d_max = g sin(theta_max)`` [m/s^2], ``drag_per_mass = c / M``; the gains as
    :class:`CBFGains` with ``g_kappa = g kappa_max`` [m/s^3 per m/s]. :meth:`ACCBarrier.terms` is
    this formula with the barrier's parameters.
    """
    if kind == _DOPCBF:
        d_par = clip(d_hat, -d_max, d_max)
    elif kind == _CBF:
        d_par = 0.0 * d_hat
    else:
        d_par = d_max + 0.0 * d_hat
    denom = mu_g - d_par
    delta = -v * v / (2.0 * denom)
    h = D - reaction_time * v + delta
    dh_dv = -reaction_time - v / denom
    dh_dD = 1.0
    if kind == _DOPCBF:
        ddelta_dd = -v * v / (2.0 * denom * denom)
    else:
        ddelta_dd = 0.0 * v
    if kind == _CBF:
        d_used, iota = 0.0 * v, 0.0 * v
    elif kind == _ROBUST:
        d_used, iota = d_max + 0.0 * v, 0.0 * v  # dh/dv < 0: the worst d is +d_max
    else:
        d_used = d_hat + 0.0 * v
        iota = iota_value(dh_dv + ddelta_dd * observer_gain, sigma, alpha_d, alpha, nu, omega + g_kappa * absolute(v))
    lf_h = dh_dD * (v_lead - v) + dh_dv * drag_accel(v, drag_per_mass)
    a, b = dop_cbf_constraint(h, lf_h, dh_dv, dh_dv, d_used, iota, alpha)
    return BarrierTerms(h, dh_dD, dh_dv, delta, ddelta_dd, iota, d_used, a, b)


class ACCBarrier:
    """One of the ACC safety layers (``kind`` in :data:`BARRIER_KINDS`) over a model.

    :meth:`terms` gives ``h``, its gradient, ``delta``, ``d delta/d d_hat``, ``iota`` and the
    linear constraint ``a u >= b`` on the commanded acceleration ``u`` [m/s^2].
    """

    def __init__(self, kind: str, model: ACCModel, gains: CBFGains | None = None) -> None:
        self.kind = V.choice("safety layer", kind, BARRIER_KINDS)
        if not isinstance(model, ACCModel):
            raise TypeError(f"model must be an ACCModel, got {type(model).__name__}")
        self.model = model
        self.gains = CBFGains() if gains is None else gains
        if not isinstance(self.gains, CBFGains):
            raise TypeError(f"gains must be CBFGains, got {type(self.gains).__name__}")
        p = model.params
        self._d_max = p.d_max
        self.uses_observer = self.kind in ("docbf", "dopcbf")
        self.code = KIND_CODES[self.kind]

    def terms(self, D: ArrayLike, v: ArrayLike, v_lead: ArrayLike, d_hat: ArrayLike) -> BarrierTerms:
        return barrier_row(self.code, D, v, v_lead, d_hat, *self.constants)

    @property
    def constants(self) -> tuple[float, ...]:
        """:func:`barrier_row`'s parameters after ``d_hat``, from the model and the gains."""
        p, g = self.model.params, self.gains
        return (p.reaction_time, p.mu * p.g, self._d_max, p.drag / p.mass, g.alpha, g.sigma, g.nu, g.alpha_d,
                g.omega, p.g * g.kappa_max, g.observer_gain)  # fmt: skip

    def __repr__(self) -> str:
        return f"ACCBarrier(kind={self.kind!r}, gains={self.gains})"
