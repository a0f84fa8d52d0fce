"""Vehicle model of adaptive cruise control on a graded road: the one source of truth.

The env integrates the true plant with :meth:`ACCModel.step`; the disturbance observer and
the safety filter read ``f``, ``g1``, ``g2`` and the parameters from the same object (a
filter may be handed a deliberately mismatched :class:`ACCModel` for robustness studies).

Units are SI throughout (see ``docs/model.md``)::

    x = [D, v]                      gap to the leader [m], ego speed [m/s]
    D_dot = v_l - v
    v_dot = -c v^2 / M + u + d      u: commanded acceleration [m/s^2]
    s_dot = v                       ego position along the road [m]
    d = -g sin(theta(s))            along-road gravity [m/s^2] (unknown to the controller)

The paper writes ``g1 = g2 = [0, 1/M]`` with ``d = g sin(theta)``; with ``u`` an acceleration
that makes gravity ``M`` times too weak. Here ``u`` and ``d`` are accelerations and
``g1 = g2 = [0, 1]``.

Every formula is written with arithmetic that works on Python floats (the fast scalar path)
and on numpy arrays with a leading batch axis (the batched engine) alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import FloatOrArray, jitable, maximum, minimum, sin, where
from dopcbf_gym.roads import grade_at


@jitable
def drag_accel(v: FloatOrArray, drag_per_mass: float) -> FloatOrArray:
    """Drag deceleration ``-(c / M) v^2`` [m/s^2]."""
    return -drag_per_mass * v * v


#: a deceleration below this [m/s^2] is taken as none when a stop time is computed (no division by zero)
_MIN_DECEL = 1e-12


@jitable
def rk4_step(D, v, s, v_lead, u, a_lead, dt: float, substeps: int, drag_per_mass: float, g: float, road):
    """The true plant over ``dt`` [s]: RK4 in ``substeps`` steps, ``u`` and ``a_lead`` held.

    ``road`` is anything :func:`~dopcbf_gym.roads.grade_at` evaluates: a callable ``theta(s)`` [rad]
    (Python), or a road's knot table (compiled). Returns ``(D, v, s, v_lead)``. The stages are
    ``dD = v_l - v``, ``dv = -(c/M) v^2 + u - g sin(theta(s))``, ``ds = v``, ``dv_l = a_lead``;
    the gap does not enter them, so its stage values are not formed.

    Neither car reverses: the brakes hold a stopped car against any net backward force. The
    speed's lower bound is part of the dynamics, inside the integrator: a sub-step in which the
    ego would reach standstill (its RK4 stage or end speed below zero) ends at ``v = 0``, after
    the distance ``v t_stop / 2`` of the stop time ``t_stop = v / (-a)`` (the sub-step's initial
    deceleration ``a``); a car at standstill with a net backward force stays where it is. So ``s``
    never decreases and, for a stopped ego, ``D`` changes only by the leader's motion.
    """
    h = dt / substeps
    hh = 0.5 * h
    c = h / 6.0
    for _ in range(substeps):
        a1 = drag_accel(v, drag_per_mass) + u - g * sin(grade_at(road, s))
        v2, s2 = v + hh * a1, s + hh * v
        a2 = drag_accel(v2, drag_per_mass) + u - g * sin(grade_at(road, s2))
        v3, s3 = v + hh * a2, s + hh * v2
        a3 = drag_accel(v3, drag_per_mass) + u - g * sin(grade_at(road, s3))
        v4, s4 = v + h * a3, s + h * v3
        a4 = drag_accel(v4, drag_per_mass) + u - g * sin(grade_at(road, s4))
        v_rk = v + c * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        stops = (v_rk < 0.0) | (v2 < 0.0) | (v3 < 0.0) | (v4 < 0.0)  # standstill is reached in this sub-step
        t_stop = minimum(v / maximum(-a1, _MIN_DECEL), h)
        ds = where(stops, 0.5 * v * t_stop, c * (v + 2.0 * v2 + 2.0 * v3 + v4))
        l_end = v_lead + h * a_lead
        D = D + 0.5 * h * (v_lead + l_end) - ds  # the leader's speed is linear over the sub-step
        s = s + ds
        v = where(stops, 0.0, v_rk)
        v_lead = maximum(l_end, 0.0)
    return D, v, s, v_lead


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the ego vehicle and its road contact (defaults: the paper).

    | field | unit | meaning |
    | --- | --- | --- |
    | `mass` | kg | vehicle mass `M` |
    | `g` | m/s^2 | gravitational acceleration |
    | `drag` | N s^2/m^2 | aerodynamic drag coefficient `c` (drag force `c v^2`) |
    | `mu` | - | tyre-road adhesion coefficient |
    | `reaction_time` | s | reaction time `T` of the safe distance `T v` |
    | `u_min` | m/s^2 | maximal braking (default `-mu g`) |
    | `u_max` | m/s^2 | maximal traction (default `0.3 g`) |
    | `theta_max` | rad | largest grade magnitude the designer plans for (worst decline `-theta_max`) |
    """

    mass: float = 1650.0
    g: float = 9.81
    drag: float = 0.99428
    mu: float = 0.8
    reaction_time: float = 2.0
    u_min: float | None = None
    u_max: float | None = None
    theta_max: float = 0.2

    def __post_init__(self) -> None:
        for name in ("mass", "g", "mu", "reaction_time", "theta_max"):
            object.__setattr__(self, name, V.positive(name, getattr(self, name)))
        object.__setattr__(self, "drag", V.nonnegative("drag", self.drag))
        if self.theta_max >= math.pi / 2:
            raise ValueError(f"theta_max must be < pi/2 rad, got {self.theta_max!r}")
        if self.mu + math.sin(-self.theta_max) <= 0.0:
            raise ValueError(
                f"theta_max={self.theta_max!r} rad is a decline the tyres cannot hold with "
                f"mu={self.mu!r} (mu + sin(-theta_max) <= 0)"
            )
        u_min = -self.mu * self.g if self.u_min is None else V.finite("u_min", self.u_min)
        u_max = 0.3 * self.g if self.u_max is None else V.finite("u_max", self.u_max)
        if not u_min < 0.0 < u_max:
            raise ValueError(f"need u_min < 0 < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        object.__setattr__(self, "u_min", u_min)
        object.__setattr__(self, "u_max", u_max)

    @property
    def accel_bounds(self) -> tuple[float, float]:
        """``(u_min, u_max)`` [m/s^2] as floats (the fields are ``None`` only until ``__post_init__`` fills the defaults)."""
        return cast(float, self.u_min), cast(float, self.u_max)  # set to floats by __post_init__

    @property
    def d_max(self) -> float:
        """Largest disturbance the designer plans for, ``g sin(theta_max)`` [m/s^2] (worst decline)."""
        return self.g * math.sin(self.theta_max)


@dataclass(frozen=True)
class ACCModel:
    """Control-affine ACC model ``x_dot = f(x) + g1(x) u + g2(x) d`` with ``x = [D, v]``.

    Pure: holds only its parameters. ``v_lead`` [m/s] is the leader's speed, measured each
    step (the paper's constant `v_l` is the default of the env, not of the model).
    """

    params: VehicleParams = field(default_factory=VehicleParams)

    # --- the control-affine pieces -------------------------------------------------------
    def f_v(self, v: FloatOrArray) -> FloatOrArray:
        """Drag deceleration ``-c v^2 / M`` [m/s^2]."""
        return drag_accel(v, self.drag_per_mass)

    @property
    def drag_per_mass(self) -> float:
        """``c / M`` [1/m]."""
        return self.params.drag / self.params.mass

    def f(self, x: np.ndarray, v_lead: FloatOrArray) -> np.ndarray:
        """Drift ``[v_l - v, -c v^2/M]``; ``x`` has shape ``(..., 2)``."""
        x = np.asarray(x, dtype=float)
        return np.stack([v_lead - x[..., 1], self.f_v(x[..., 1])], axis=-1)

    def g1(self, x: np.ndarray) -> np.ndarray:
        """Input direction ``[0, 1]`` (``u`` is an acceleration)."""
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(np.array([0.0, 1.0]), x.shape).copy()

    def g2(self, x: np.ndarray) -> np.ndarray:
        """Disturbance direction ``[0, 1]`` (``d`` is an acceleration)."""
        return self.g1(x)

    def disturbance(self, theta: FloatOrArray) -> FloatOrArray:
        """Along-road gravity ``d = -g sin(theta)`` [m/s^2] (theta > 0 uphill)."""
        return -self.params.g * sin(theta)

    def check_grade_range(self, theta_lo: float, theta_hi: float, what: str = "road") -> None:
        """Reject grades the tyres cannot hold (``mu + sin(theta) <= 0``) or that are vertical."""
        p = self.params
        for th in (theta_lo, theta_hi):
            if not math.isfinite(th) or abs(th) >= math.pi / 2:
                raise ValueError(f"{what} has grade {th!r} rad; grades must be finite and in (-pi/2, pi/2)")
        if p.mu + math.sin(theta_lo) <= 0.0:
            raise ValueError(
                f"{what} has a decline of {theta_lo!r} rad that the tyres cannot hold: "
                f"mu + sin(theta) = {p.mu + math.sin(theta_lo):.4f} <= 0 (mu={p.mu})"
            )

    # --- the true plant ------------------------------------------------------------------
    def acceleration(self, v, s, u, grade: Callable[[FloatOrArray], FloatOrArray]):
        """True ego acceleration ``-c v^2/M + u - g sin(theta(s))`` [m/s^2] (scalar or batch)."""
        return self.f_v(v) + u - self.params.g * sin(grade(s))

    def step(
        self,
        D: FloatOrArray,
        v: FloatOrArray,
        s: FloatOrArray,
        v_lead: FloatOrArray,
        u: FloatOrArray,
        dt: float,
        grade: Callable[[FloatOrArray], FloatOrArray],
        substeps: int = 1,
        a_lead: FloatOrArray = 0.0,
    ):
        """Integrate the true plant over ``dt`` [s] with RK4 (:func:`rk4_step`), ``u`` and ``a_lead`` held.

        ``grade(s)`` [rad] is evaluated at each RK stage's position. Vehicles do not reverse.
        Returns ``(D, v, s, v_lead)``.
        """
        p = self.params
        return rk4_step(D, v, s, v_lead, u, a_lead, dt, substeps, p.drag / p.mass, p.g, grade)
