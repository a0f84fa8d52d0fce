"""The ACC's hand-written filter formulas, kept only as a test oracle.

Before the general method (dopcbf_gym.derive / codegen) the ACC's barrier rows, observer and
envelope monitor were written by hand for the one 2-state, 1-input, 1-disturbance system. The
package now derives them from :class:`dopcbf_gym.systems.acc.ACCSystem`; these copies of the old
formulas (as they were, floats or arrays) are what the derived ones are tested against.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from dopcbf_gym._jit import absolute, clip, exp, isfinite, jitable, logical_not, maximum, where
from dopcbf_gym.model import drag_accel

ArrayLike = float


@jitable
def iota_value(b_err, sigma: float, alpha_d: float, alpha: float, nu: float, omega):
    """``b^2 / (4 sigma (alpha_d - alpha/2)) + sigma omega^2 / (2 nu)`` (the formula of ``iota``, docs/safety.md)."""
    return b_err * b_err / (4.0 * sigma * (alpha_d - 0.5 * alpha)) + sigma * omega * omega / (2.0 * nu)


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
        where(c, t1.h, t2.h),
        where(c, t1.dh_dD, t2.dh_dD),
        where(c, t1.dh_dv, t2.dh_dv),
        where(c, t1.delta, t2.delta),
        where(c, t1.ddelta_dd, t2.ddelta_dd),
        where(c, t1.iota, t2.iota),
        where(c, t1.d_used, t2.d_used),
        where(c, t1.a, t2.a),
        where(c, t1.b, t2.b),
    )


#: the layers' codes in the compiled kernel (:func:`barrier_row`'s ``kind``)
KIND_CODES = {"cbf": 0, "docbf": 1, "dopcbf": 2, "robust": 3}
_CBF, _DOCBF, _DOPCBF, _ROBUST = 0, 1, 2, 3


@jitable
def barrier_row(
    kind: int,
    D,
    v,
    v_lead,
    d_hat,
    reaction_time: float,
    mu_g: float,
    d_max: float,
    drag_per_mass: float,
    alpha: float,
    sigma: float,
    nu: float,
    alpha_d: float,
    omega: float,
    g_kappa: float,
    observer_gain: float,
) -> BarrierTerms:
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


def discrete_gain(gain: float, dt: float) -> float:
    """Gain ``l_d = (1 - exp(-l dt)) / dt`` [1/s] whose sampled error decays as ``exp(-l t)``."""
    return -math.expm1(-gain * dt) / dt


@jitable
def observer_update(z, v_prev, v_new, u, gain_d: float, dt: float, drag_per_mass: float):
    """One period of the ACC road-grade observer (floats or rows). Returns ``(z, d_hat)``.

    ``z`` is the observer state, ``v_prev``/``v_new`` the measured speeds [m/s] at the start
    and end of the period, ``u`` the applied acceleration [m/s^2], ``gain_d`` [1/s] the
    discrete gain, ``drag_per_mass`` the model's ``c / M``. ``d_hat = z + gain_d v``.

    Standstill: a car that ends the period at ``v = 0`` is held by its brakes, so the speed
    carries no information on ``d`` (and, not moving, the car sees no change of grade); the
    estimate is then held.
    """
    d_hat_prev = z + gain_d * v_prev
    f_mean = 0.5 * (drag_accel(v_prev, drag_per_mass) + drag_accel(v_new, drag_per_mass))
    z_new = z - dt * gain_d * (f_mean + u + d_hat_prev)
    moving = v_new > 0.0
    return where(moving, z_new, d_hat_prev - gain_d * v_new), where(moving, z_new + gain_d * v_new, d_hat_prev)


@jitable
def error_bound_step(e_bound: ArrayLike, gain: float, dt: float, omega: ArrayLike, v_new: ArrayLike = 1.0) -> ArrayLike:
    """Propagate the sampled bound ``|e_{k+1}| <= rho |e_k| + (1 + rho) omega dt / 2``.

    At standstill (``v_new <= 0``) the estimate is held, and so is its error bound.
    """
    rho = exp(-gain * dt)
    return where(v_new > 0.0, rho * e_bound + 0.5 * (1.0 + rho) * omega * dt, e_bound)


@jitable
def observer_omega(omega: float, g_kappa: float, v_prev, v_new):
    """The rate bound [m/s^3] over a period: ``omega + g kappa_max max(abs(v_prev), abs(v_new))``."""
    return omega + g_kappa * maximum(absolute(v_prev), absolute(v_new))


@jitable
def observer_advance(
    z,
    e_bound,
    v_prev,
    v_new,
    u,
    dt: float,
    drag_per_mass: float,
    gain: float,
    gain_d: float,
    omega: float,
    g_kappa: float,
):
    """One period of :class:`RoadGradeObserver`: the estimate (:func:`observer_update`) and its error
    bound (:func:`error_bound_step` with :func:`observer_omega`). Returns ``(z, d_hat, e_bound)``."""
    z_new, d_hat = observer_update(z, v_prev, v_new, u, gain_d, dt, drag_per_mass)
    return z_new, d_hat, error_bound_step(e_bound, gain, dt, observer_omega(omega, g_kappa, v_prev, v_new), v_new)


class MonitorState(NamedTuple):
    """The monitor's memory (floats or arrays of shape ``(N,)``)."""

    d_meas: ArrayLike  # disturbance implied by the last period's measurements [m/s^2] (nan: none yet)
    excess: ArrayLike  # observer error [m/s^2] the envelope does not account for, decaying as exp(-l t)
    rate: ArrayLike  # the last measured |d_dot| [m/s^3] (nan: none yet)


class MonitorFlags(NamedTuple):
    """What one monitor step found (bools or bool arrays)."""

    hold: ArrayLike  # every assumption holds now
    rate_ok: ArrayLike
    speed_ok: ArrayLike
    grade_ok: ArrayLike


#: the monitor's tolerances: relative and absolute slack on the rate [m/s^3], the grade [m/s^2],
#: and the unaccounted observer error [m/s^2] below which the flag clears again
RATE_REL_TOL, RATE_ABS_TOL, GRADE_ABS_TOL, EXCESS_TOL = 0.05, 0.05, 0.02, 0.02


@jitable
def monitor_update(
    state: MonitorState,
    v_prev,
    v_new,
    u,
    dt: float,
    drag_per_mass: float,
    rho: float,
    d_max: float,
    g_kappa: float,
    v_min: float,
    v_max: float,
) -> tuple[MonitorState, MonitorFlags]:
    """One period of :class:`EnvelopeMonitor` (its formula; floats or rows): ``rho = exp(-l dt)``,
    ``d_max = g sin(theta_max)`` [m/s^2], ``g_kappa = g kappa_max`` and the envelope's speed range."""
    d_meas = (v_new - v_prev) / dt - u - 0.5 * (drag_accel(v_prev, drag_per_mass) + drag_accel(v_new, drag_per_mass))
    rate = absolute(d_meas - state.d_meas) / dt
    bound = g_kappa * maximum(absolute(v_prev), absolute(v_new))
    allowed = bound * (1.0 + RATE_REL_TOL) + RATE_ABS_TOL
    moving = (v_new > 0.0) & (v_prev > 0.0)
    known = moving & isfinite(rate)
    over = where(known, maximum(rate - allowed, 0.0), 0.0)
    excess = rho * state.excess + over * dt
    grade_ok = logical_not(moving) | (absolute(d_meas) <= d_max + GRADE_ABS_TOL)
    speed_ok = (v_new >= v_min) & (v_new <= v_max)
    rate_ok = excess <= EXCESS_TOL
    new = MonitorState(where(moving, d_meas, math.nan), excess, where(known, rate, math.nan))
    return new, MonitorFlags(rate_ok & speed_ok & grade_ok, rate_ok, speed_ok, grade_ok)


@jitable
def filter_terms(
    kind: int,
    fallback_kind: int,
    hold,
    D,
    v,
    v_lead,
    d_hat,
    reaction_time: float,
    mu_g: float,
    d_max: float,
    drag_per_mass: float,
    alpha: float,
    sigma: float,
    nu: float,
    alpha_d: float,
    omega: float,
    g_kappa: float,
    observer_gain: float,
):
    """The row the projection uses: the layer's barrier (``kind``: :data:`KIND_CODES`), and where
    ``hold`` is False and a fallback is set (``fallback_kind >= 0``), the tighter of it and the
    fallback's (:func:`more_restrictive`). Returns ``(terms, fallback_active)``."""
    t = barrier_row(
        kind,
        D,
        v,
        v_lead,
        d_hat,
        reaction_time,
        mu_g,
        d_max,
        drag_per_mass,
        alpha,
        sigma,
        nu,
        alpha_d,
        omega,
        g_kappa,
        observer_gain,
    )
    fb = (fallback_kind >= 0) & logical_not(hold)
    if fallback_kind >= 0:
        t2 = barrier_row(
            fallback_kind,
            D,
            v,
            v_lead,
            d_hat,
            reaction_time,
            mu_g,
            d_max,
            drag_per_mass,
            alpha,
            sigma,
            nu,
            alpha_d,
            omega,
            g_kappa,
            observer_gain,
        )
        t = select_terms(fb, more_restrictive(t, t2), t)
    return t, fb
