"""Nonlinear disturbance observer (the paper's ``eq:DOB``) in discrete time.

General form, for any control-affine system ``x_dot = f(x) + g1(x) u + g2(x) d``::

    z_dot = -l(x) (f(x) + g1(x) u + g2(x) d_hat),    d_hat = z + p(x),   l(x) = dp/dx

so that ``d_hat_dot = l g2 (d - d_hat)`` and ``e_d = d - d_hat`` obeys
``e_d_dot = d_dot - l g2 e_d``.

Discrete-time realisation (control period ``dt``): ``z`` is advanced once per period from the
measured states at both ends of the period and the applied input, with the drift averaged
over the period (trapezoid). For the road-grade observer the gain is discretised *exactly*:
the observer uses ``l_d = (1 - exp(-l dt)) / dt`` in both ``p(x) = l_d v`` and the
``z``-update, so that on a constant grade the sampled error decays as ``exp(-l t)`` exactly.

Error bound. With ``|d_dot| <= omega`` the sampled error obeys
``|e_{k+1}| <= rho |e_k| + (1 + rho) omega dt / 2`` with ``rho = exp(-l dt)``; the observer
propagates this bound from ``|e_0| <= e0_bound`` and reports it (``error_bound``). The paper's
Lyapunov comparison bound is :func:`lyapunov_error_bound`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import absolute, exp, jitable, maximum, where
from dopcbf_gym.model import ACCModel, ArrayLike, drag_accel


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


def road_grade_observer_step(z, v_prev, v_new, u, gain_d, dt, model: ACCModel):
    """:func:`observer_update` with the model's drag (scalar or batch). Returns ``(z, d_hat)``."""
    return observer_update(z, v_prev, v_new, u, gain_d, dt, model.drag_per_mass)


def theta_from_disturbance(d_hat: ArrayLike, g: float, theta_max: float) -> ArrayLike:
    """Grade estimate ``arcsin(clip(-d_hat/g, +-sin theta_max))`` [rad]."""
    lim = math.sin(theta_max)
    if isinstance(d_hat, np.ndarray):
        return np.arcsin(np.clip(-d_hat / g, -lim, lim))
    return math.asin(min(max(-d_hat / g, -lim), lim))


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
def observer_advance(z, e_bound, v_prev, v_new, u, dt: float, drag_per_mass: float, gain: float, gain_d: float,
                     omega: float, g_kappa: float):  # fmt: skip
    """One period of :class:`RoadGradeObserver`: the estimate (:func:`observer_update`) and its error
    bound (:func:`error_bound_step` with :func:`observer_omega`). Returns ``(z, d_hat, e_bound)``."""
    z_new, d_hat = observer_update(z, v_prev, v_new, u, gain_d, dt, drag_per_mass)
    return z_new, d_hat, error_bound_step(e_bound, gain, dt, observer_omega(omega, g_kappa, v_prev, v_new), v_new)


def lyapunov_error_bound(t: ArrayLike, v0: float, alpha_d: float, omega: float, nu: float) -> ArrayLike:
    """Solution of the comparison equation ``V_dot = -2 alpha_d V + omega^2/(2 nu)``, ``V(0) = v0``.

    Bounds ``V_e = e_d^2 / 2`` along trajectories when ``alpha_d = l - nu/2`` (see
    :mod:`dopcbf_gym.barriers` for why ``nu/2`` and not the paper's ``nu/4``).
    """
    decay = np.exp(-2.0 * alpha_d * np.asarray(t, dtype=float))
    return v0 * decay + omega**2 / (4.0 * alpha_d * nu) * (1.0 - decay)


class DisturbanceObserver:
    """General nonlinear DO for ``x_dot = f(x) + g1(x) u + g2(x) d`` (numpy arrays).

    Parameters: callables ``f(x)`` (n,), ``g1(x)`` (n, m), ``g2(x)`` (n, k), ``p(x)`` (k,) and
    ``l(x) = dp/dx`` (k, n); ``dt`` [s] the period. ``d_hat`` starts at ``d_hat0`` (zeros).
    """

    def __init__(
        self,
        f: Callable[[np.ndarray], np.ndarray],
        g1: Callable[[np.ndarray], np.ndarray],
        g2: Callable[[np.ndarray], np.ndarray],
        p: Callable[[np.ndarray], np.ndarray],
        l: Callable[[np.ndarray], np.ndarray],  # noqa: E741 (the paper's name)
        dt: float,
    ) -> None:
        self.f, self.g1, self.g2, self.p, self.l = f, g1, g2, p, l
        self.dt = V.positive("dt", dt)
        self.z: np.ndarray | None = None
        self._x: np.ndarray | None = None

    def reset(self, x0: np.ndarray, d_hat0: np.ndarray | float = 0.0) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float)
        p0 = np.atleast_1d(self.p(x0))
        self.z = np.broadcast_to(np.asarray(d_hat0, dtype=float), p0.shape) - p0
        self._x = x0
        return self.d_hat

    @property
    def d_hat(self) -> np.ndarray:
        if self.z is None:
            raise RuntimeError("observer used before reset()")
        return self.z + np.atleast_1d(self.p(self._x))

    def update(self, u: np.ndarray, x_new: np.ndarray) -> np.ndarray:
        """Advance one period: ``u`` applied over it, ``x_new`` measured at its end."""
        if self.z is None:
            raise RuntimeError("observer used before reset()")
        x_prev, x_new = self._x, np.asarray(x_new, dtype=float)
        d_hat = self.d_hat
        f_mean = 0.5 * (self.f(x_prev) + self.f(x_new))
        rhs = f_mean + self.g1(x_prev) @ np.atleast_1d(u) + self.g2(x_prev) @ d_hat
        self.z = self.z - self.dt * (self.l(x_prev) @ rhs)
        self._x = x_new
        return self.d_hat


class RoadGradeObserver:
    """The ACC instance: estimates ``d = -g sin(theta)`` [m/s^2] from speed and applied input.

    ``p(x) = l_d v``, ``l(x) = [0, l_d]`` (the D-component cancels because ``g2 = [0, 1]``),
    with ``l_d`` the exact discretisation of ``gain`` (:func:`discrete_gain`) or, with
    ``discretization="euler"``, ``gain`` itself.

    | attribute | unit | meaning |
    | --- | --- | --- |
    | `d_hat` | m/s^2 | disturbance estimate |
    | `theta_hat` | rad | grade estimate (clipped to `+-theta_max`) |
    | `error_bound` | m/s^2 | current bound on `abs(d - d_hat)` given `omega` and `e0_bound` |
    """

    def __init__(
        self,
        model: ACCModel,
        gain: float = 3.0,
        dt: float = 0.1,
        omega: float = 0.0,
        e0_bound: float | None = None,
        discretization: str = "exact",
        kappa_max: float = 0.0,
    ) -> None:
        self.model = model
        self.gain = V.positive("observer gain", gain)
        self.dt = V.positive("dt", dt)
        self.omega = V.nonnegative("omega", omega)
        self.kappa_max = V.nonnegative("kappa_max", kappa_max)  # adds g kappa_max v to omega [rad/m]
        V.choice("discretization", discretization, ("exact", "euler"))
        self.gain_d = discrete_gain(self.gain, self.dt) if discretization == "exact" else self.gain
        if self.gain_d * self.dt >= 2.0:
            raise ValueError(f"observer gain {gain!r} 1/s is unstable at dt={dt!r} s (l dt must be < 2)")
        self.e0_bound = 2.0 * model.params.d_max if e0_bound is None else V.nonnegative("e0_bound", e0_bound)
        self.z: float | None = None
        self.v: float = 0.0
        self.d_hat: float = 0.0
        self.error_bound: float = self.e0_bound

    def initial(self, v0: ArrayLike, d_hat0: float = 0.0) -> tuple[ArrayLike, ArrayLike, ArrayLike]:
        """``(z, d_hat, error_bound)`` of an observer started at speed ``v0`` [m/s] with estimate ``d_hat0`` (pure)."""
        if isinstance(v0, np.ndarray):
            d_hat = np.full(v0.shape, float(d_hat0))
            return d_hat - self.gain_d * v0, d_hat, np.full(v0.shape, self.e0_bound)
        return float(d_hat0) - self.gain_d * float(v0), float(d_hat0), self.e0_bound

    def reset(self, v0: ArrayLike, d_hat0: float = 0.0) -> ArrayLike:
        """Start at speed ``v0`` [m/s] with estimate ``d_hat0``; an array ``v0`` starts one observer per row."""
        self.v = np.array(v0, dtype=float) if isinstance(v0, np.ndarray) else float(v0)
        self.z, self.d_hat, self.error_bound = self.initial(self.v, d_hat0)
        return self.d_hat

    def update(self, u: ArrayLike, v_new: ArrayLike) -> ArrayLike:
        """Advance one period with applied acceleration ``u`` and the speed measured at its end (floats or rows)."""
        if self.z is None:
            raise RuntimeError("observer used before reset()")
        self.z, self.d_hat, self.error_bound = observer_advance(
            self.z, self.error_bound, self.v, v_new, u, self.dt, *self.constants
        )
        self.v = v_new
        return self.d_hat

    @property
    def constants(self) -> tuple[float, float, float, float, float]:
        """:func:`observer_advance`'s parameters after ``dt``: ``(c/M, l, l_d, omega, g kappa_max)``."""
        return (self.model.drag_per_mass, self.gain, self.gain_d, self.omega, self.model.params.g * self.kappa_max)

    @property
    def theta_hat(self) -> ArrayLike:
        p = self.model.params
        return theta_from_disturbance(self.d_hat, p.g, p.theta_max)

    def as_general(self) -> DisturbanceObserver:
        """The same observer in the general ``(p, l)`` form (for cross-checks)."""
        m, k = self.model, self.gain_d
        return DisturbanceObserver(
            f=lambda x: np.array([0.0, m.f_v(float(x[1]))]),  # D-row is multiplied by l=0
            g1=lambda x: np.array([[0.0], [1.0]]),
            g2=lambda x: np.array([[0.0], [1.0]]),
            p=lambda x: np.array([k * x[1]]),
            l=lambda x: np.array([[0.0, k]]),
            dt=self.dt,
        )
