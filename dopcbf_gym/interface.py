"""The interface through which the safety filter talks to an environment, for any declared system.

Any env whose ``unwrapped`` object implements :class:`SafetyInterface` can be filtered by
:class:`dopcbf_gym.wrappers.SafetyFilter`, with no special case in the wrapper: it says which
declared system it is (:class:`~dopcbf_gym.system.DisturbedSystem`, with the env's nominal
parameter values), how to read the state ``x`` and how its actions map to the input ``u``. The
graded-road ACC env, the highway env and the quadrotor env implement it; an env that does not can be
given one from outside with :class:`EnvInterface`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from dopcbf_gym._jit import FloatOrArray, clip, jitable, where


@runtime_checkable
class SafetyInterface(Protocol):
    """What a filterable env exposes (on ``env.unwrapped``).

    | member | meaning |
    | --- | --- |
    | `safety_system` | the declared system with the env's nominal parameters (:class:`~dopcbf_gym.system.DisturbedSystem`) |
    | `control_period` | time between two `step` calls [s] |
    | `safety_state()` | the state `x` (n,) measured now, in the system's order and units |
    | `action_to_input(action)` | the input `u` (m,) an action commands (validates the action) |
    | `input_to_action(u)` | the action (in the env's action space) that commands `u` |
    """

    @property
    def safety_system(self) -> Any: ...

    @property
    def control_period(self) -> float: ...

    def safety_state(self) -> np.ndarray: ...

    def action_to_input(self, action: Any) -> np.ndarray: ...

    def input_to_action(self, u: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class DeclaresDisturbance(Protocol):
    """Optional: an env that knows its disturbance tells the filter whether it lies inside the envelope.

    `disturbance_violations(setup)` (read at every reset) returns why the episode's disturbance is
    outside the filter's envelope (``setup``: the filter's :class:`~dopcbf_gym.filter.FilterSetup`, with
    the system's envelope object and the monitor's bounds; an empty list: inside), or `None` when it
    cannot tell.
    """

    def disturbance_violations(self, setup: Any) -> list[str] | None: ...


class EnvInterface:
    """A :class:`SafetyInterface` for an env that does not implement it, given from outside.

    ``system``: the declared system; ``control_period`` [s]; ``state(env)`` -> ``x``;
    ``action_to_input(action)`` -> ``u`` and ``input_to_action(u)`` -> action (default: the identity,
    for an env whose action is the input). Pass it as ``SafetyFilter(env, interface=...)``.
    """

    def __init__(
        self,
        system: Any,
        control_period: float,
        state: Callable[[Any], Any],
        action_to_input: Callable[[Any], Any] | None = None,
        input_to_action: Callable[[Any], Any] | None = None,
    ) -> None:
        from dopcbf_gym import _validate as V
        from dopcbf_gym.system import DisturbedSystem

        if not isinstance(system, DisturbedSystem):
            raise TypeError(f"system must be a DisturbedSystem, got {type(system).__name__}")
        for name, fn in (("state", state), ("action_to_input", action_to_input), ("input_to_action", input_to_action)):
            if fn is not None and not callable(fn):
                raise TypeError(f"{name} must be callable")
        self._system = system
        self._dt = V.positive("control_period", control_period)
        self._state, self._to_u, self._to_a = state, action_to_input, input_to_action
        self.env: Any = None

    def bind(self, env: Any) -> EnvInterface:
        self.env = env
        return self

    @property
    def safety_system(self) -> Any:
        return self._system

    @property
    def control_period(self) -> float:
        return self._dt

    def safety_state(self) -> np.ndarray:
        return np.asarray(self._state(self.env), dtype=np.float64).reshape(self._system.n)

    def action_to_input(self, action: Any) -> np.ndarray:
        u = action if self._to_u is None else self._to_u(action)
        u = np.asarray(u, dtype=np.float64).reshape(self._system.m)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action must be finite, got {action!r}")
        return u

    def input_to_action(self, u: np.ndarray) -> np.ndarray:
        return np.asarray(u if self._to_a is None else self._to_a(u))


@jitable
def piecewise_action_to_accel(a: FloatOrArray, u_min: float, u_max: float) -> FloatOrArray:
    """Map a normalised action in ``[-1, 1]`` to ``[u_min, u_max]`` with ``0 -> 0``.

    ``a in [-1, 0]`` scales maximal braking, ``a in [0, 1]`` maximal traction, so that an
    untrained policy (mean action 0) neither brakes nor accelerates.
    """
    return where(a < 0.0, a * -u_min, a * u_max)


@jitable
def piecewise_accel_to_action(u: FloatOrArray, u_min: float, u_max: float) -> FloatOrArray:
    """Inverse of :func:`piecewise_action_to_accel` (clipped to ``[-1, 1]``)."""
    return clip(where(u < 0.0, u / -u_min, u / u_max), -1.0, 1.0)
