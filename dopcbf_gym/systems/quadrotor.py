"""The paper's motivating case: a quadrotor whose safe flight corridor is reshaped by the wind.

A planar (x-z) quadrotor flown by its outer loop: the inputs are the commanded accelerations
(the inner attitude and thrust loop realises them; the input box is inside the thrust and tilt
limits, see :func:`input_box_is_flyable`), the wind is an unknown force per unit mass::

    p' = v,   v' = -c v + u + d,        x = [px, pz, vx, vz],  u = [ax, az],  d = [wx, wz]

``az`` is the vertical acceleration relative to hover (thrust already carries gravity), ``c`` a
linear drag [1/s]. The observer is ``p(x) = [l_x vx, l_z vz]``, so ``l g2 = diag(l_x, l_z)``.

The corridor ``[x_lo, x_hi] x [z_lo, z_hi]`` (floor, ceiling, the two end walls) holds one round
obstacle (centre ``(ox, oz)``, radius ``r_obs``); the drone keeps ``radius`` from every surface. Each
surface has the braking barrier of the distance ``dist`` along its normal ``n`` (pointing into the free
space) and the velocity ``w = n . v`` along it::

    h = dist + T w,   delta = w |w| / (2 (a_b + n . d_hat))

When the drone approaches (``w < 0``) the safe margin is the reaction distance plus the stopping
distance ``w^2 / (2 (a_b + n . d))``: a wind towards the surface (``n . d < 0``) lengthens it, a wind
away from it shortens it. That is the corridor reshaped by the wind's magnitude and direction.
``w |w|`` keeps ``h`` continuously differentiable. DO-CBF and the robust layer plan for the worst
wind towards each surface (along the axis for the walls; ``-|d_bound| n`` for the obstacle).
The wind's rate bound is ``|d'| <= omega_t + k_s |v|`` (gusts in time, shear in space), the
quadrotor analogue of the ACC's ``g kappa_max v``.

| parameter | unit | meaning |
| --- | --- | --- |
| `drag` | 1/s | linear drag `c` |
| `a_x`, `a_up`, `a_down` | m/s^2 | input box: horizontal, up and down (relative to hover) |
| `T` | s | reaction time in the margin |
| `brake_x`, `brake_up`, `brake_down`, `brake_obs` | m/s^2 | the braking deceleration each barrier plans with (below the box's) |
| `x_lo`, `x_hi`, `z_lo`, `z_hi` | m | the corridor |
| `ox`, `oz`, `r_obs` | m | the obstacle |
| `radius` | m | the drone's keep-out radius |
| `wx_max`, `wz_max` | m/s^2 | the wind bound (per component) |
| `l_x`, `l_z` | 1/s | observer gains |
| `omega_t`, `k_s` | m/s^3, 1/s | the wind's rate bound `omega_t + k_s abs(v)` |
| `v_max` | m/s | the speeds the guarantee is claimed for (the monitor flags above) |
| `tau_brake` | s | the emergency input when no input meets every row: `u = -v / tau_brake` |
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from dopcbf_gym.system import Barrier, DisturbedSystem, Gains

G = 9.81


def _sqrt(e: Any) -> Any:
    import sympy as sp

    return sp.sqrt(e)


def _abs(e: Any) -> Any:
    import sympy as sp

    return sp.Abs(e)


class PlanarQuadrotor(DisturbedSystem):
    """A planar quadrotor in a corridor under an unknown wind (see the module docstring)."""

    name = "quadrotor"
    states = ("px", "pz", "vx", "vz")
    inputs = ("ax", "az")
    disturbances = ("wx", "wz")
    params = {
        "drag": 0.3,
        "a_x": 4.0,
        "a_up": 4.0,
        "a_down": 4.0,
        "T": 0.3,
        "brake_x": 3.0,
        "brake_up": 3.0,
        "brake_down": 3.0,
        "brake_obs": 2.5,
        "x_lo": 0.0,
        "x_hi": 40.0,
        "z_lo": 0.0,
        "z_hi": 8.0,
        "ox": 20.0,
        "oz": 4.0,
        "r_obs": 1.5,
        "radius": 0.3,
        "wx_max": 1.5,
        "wz_max": 1.0,
        "l_x": 3.0,
        "l_z": 3.0,
        "omega_t": 0.5,
        "k_s": 0.2,
        "v_max": 10.0,
        "tau_brake": 0.5,
    }

    default_gains = Gains(alpha=1.0, sigma=1.0, nu=1.0)

    def f(self, x, k):
        return [x.vx, x.vz, -k.drag * x.vx, -k.drag * x.vz]

    def g1(self, x, k):
        return [[0, 0], [0, 0], [1, 0], [0, 1]]

    def g2(self, x, k):
        return [[0, 0], [0, 0], [1, 0], [0, 1]]

    def observer(self, x, k):
        return [k.l_x * x.vx, k.l_z * x.vz]

    def barriers(self, x, d, k):
        def braking(name, dist, nx, nz, a_b, worst):
            w = nx * x.vx + nz * x.vz  # velocity along the normal (negative: approaching)
            return Barrier(
                name, h=dist + k.T * w, delta=w * _abs(w) / (2 * (a_b + nx * d.wx + nz * d.wz)), d_worst=worst
            )

        dx, dz = x.px - k.ox, x.pz - k.oz
        rho = _sqrt(dx * dx + dz * dz)
        wind = _sqrt(k.wx_max**2 + k.wz_max**2)
        return [
            braking("floor", x.pz - k.z_lo - k.radius, 0, 1, k.brake_up, [0, -k.wz_max]),
            braking("ceiling", k.z_hi - x.pz - k.radius, 0, -1, k.brake_down, [0, k.wz_max]),
            braking("wall_lo", x.px - k.x_lo - k.radius, 1, 0, k.brake_x, [-k.wx_max, 0]),
            braking("wall_hi", k.x_hi - x.px - k.radius, -1, 0, k.brake_x, [k.wx_max, 0]),
            braking(
                "obstacle",
                rho - k.r_obs - k.radius,
                dx / rho,
                dz / rho,
                k.brake_obs,
                [-wind * dx / rho, -wind * dz / rho],
            ),
        ]

    def omega(self, x, k):
        return k.omega_t + k.k_s * _sqrt(x.vx**2 + x.vz**2)

    def emergency(self, x, k):
        return [-x.vx / k.tau_brake, -x.vz / k.tau_brake]

    def input_bounds(self, k):
        return [-k.a_x, -k.a_down], [k.a_x, k.a_up]

    def disturbance_bound(self, k):
        return [k.wx_max, k.wz_max]

    def state_bounds(self, k):
        v = k.v_max
        return [k.x_lo, k.z_lo, -v, -v], [k.x_hi, k.z_hi, v, v]

    def info_extras(self, d_hat: Any, setup: Any) -> dict[str, Any]:
        return {}


def input_box_is_flyable(
    values: Mapping[str, float], thrust_to_weight: float = 2.0, tilt_max: float = 0.7
) -> list[str]:
    """Why the input box needs more than a quadrotor of ``thrust_to_weight`` and ``tilt_max`` [rad] has
    (empty: every input in the box is flyable). The thrust is ``sqrt(ax^2 + (g + az)^2)`` per unit mass,
    the tilt ``atan(|ax| / (g + az))``; both are largest at the box's corners."""
    out = []
    ax, up, down = values["a_x"], values["a_up"], values["a_down"]
    if G - down <= 0.0:
        out.append(f"a_down = {down} m/s^2 needs negative thrust (>= g)")
        return out
    thrust = math.hypot(ax, G + up) / G
    tilt = math.atan2(ax, G - down)
    if thrust > thrust_to_weight:
        out.append(f"thrust {thrust:.2f} g > {thrust_to_weight} g at the box's corner (a_x={ax}, a_up={up})")
    if tilt > tilt_max:
        out.append(f"tilt {tilt:.3f} rad > {tilt_max} rad at the box's corner (a_x={ax}, a_down={down})")
    return out


__all__ = ["PlanarQuadrotor", "input_box_is_flyable"]
