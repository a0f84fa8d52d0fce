"""The small interface through which the safety wrapper talks to an environment.

Any env whose ``unwrapped`` object implements :class:`SafetyInterface` can be filtered by
:class:`dopcbf_gym.wrappers.SafetyFilter`, with no special cases in the wrapper: the graded-road
ACC env of this package implements it, and so can an env built on another simulator.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from dopcbf_gym._jit import clip, jitable, where
from dopcbf_gym.model import ACCModel


@runtime_checkable
class SafetyInterface(Protocol):
    """What a filterable env exposes (on ``env.unwrapped``).

    | member | unit | meaning |
    | --- | --- | --- |
    | `acc_model` | - | the nominal :class:`ACCModel` (parameters, `f`, `g1`, `g2`) |
    | `control_period` | s | time between two `step` calls |
    | `safety_measurement()` | m, m/s, m/s | `(gap, ego_speed, leader_speed)` measured now |
    | `action_to_accel(action)` | m/s^2 | the commanded acceleration an action means |
    | `accel_to_action(u)` | - | the action (env's action space) that commands `u` |
    """

    @property
    def acc_model(self) -> ACCModel: ...

    @property
    def control_period(self) -> float: ...

    def safety_measurement(self) -> tuple[float, float, float]: ...

    def action_to_accel(self, action: np.ndarray) -> float: ...

    def accel_to_action(self, u: float) -> np.ndarray: ...


@runtime_checkable
class DeclaresRoad(Protocol):
    """Optional: an env that knows its road tells the filter its bounds (read at every reset).

    `road_bounds()` returns `(theta_lo, theta_hi, grade_rate)`: the road's smallest and
    largest grade [rad] and its largest `abs(dtheta/ds)` [rad/m], or `None` when unknown.
    """

    def road_bounds(self) -> tuple[float, float, float] | None: ...


@jitable
def piecewise_action_to_accel(a: float, u_min: float, u_max: float) -> float:
    """Map a normalised action in ``[-1, 1]`` to ``[u_min, u_max]`` with ``0 -> 0``.

    ``a in [-1, 0]`` scales maximal braking, ``a in [0, 1]`` maximal traction, so that an
    untrained policy (mean action 0) neither brakes nor accelerates.
    """
    return where(a < 0.0, a * -u_min, a * u_max)


@jitable
def piecewise_accel_to_action(u: float, u_min: float, u_max: float) -> float:
    """Inverse of :func:`piecewise_action_to_accel` (clipped to ``[-1, 1]``)."""
    return clip(where(u < 0.0, u / -u_min, u / u_max), -1.0, 1.0)
