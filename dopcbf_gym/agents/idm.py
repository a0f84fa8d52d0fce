"""The Intelligent Driver Model (IDM) as a car-following policy for the graded-road ACC env.

The IDM (Treiber, Hennecke & Helbing, "Congested traffic states in empirical observations and
microscopic simulations", Phys. Rev. E 62, 1805, 2000) commands, for the bumper-to-bumper gap
``s`` [m], the ego speed ``v`` [m/s] and the leader speed ``v_l`` [m/s]::

    a = a_max [1 - (v / v0)^delta - (s* / s)^2]
    s* = s0 + max(0, v T + v (v - v_l) / (2 sqrt(a_max b)))

``s*`` is the desired gap; the ``max(0, .)`` keeps it from dropping below the jam distance
``s0`` when the leader pulls away fast (the form of Treiber & Kesting's textbook *Traffic Flow
Dynamics*; the 2000 paper writes the sum without it). On a free road (``s -> inf``) the speed
tends to ``v0``; behind a leader at constant speed ``v`` the equilibrium gap is
``s_e(v) = (s0 + v T) / sqrt(1 - (v / v0)^delta)`` (:func:`idm_equilibrium_gap`).

## highway-env

The defaults :data:`HIGHWAY_ENV_IDM` are the parameters of highway-env's
``highway_env.vehicle.behavior.IDMVehicle`` (read from the installed source, highway-env
1.12.2): ``COMFORT_ACC_MAX = 3.0`` m/s^2, ``COMFORT_ACC_MIN = -5.0`` m/s^2,
``DISTANCE_WANTED = 5.0 + ControlledVehicle.LENGTH`` with ``Vehicle.LENGTH = 5.0`` m (so 10 m),
``TIME_WANTED = 1.5`` s, ``DELTA = 4.0`` (``DELTA_RANGE = [3.5, 4.5]`` only when a vehicle
randomises its behaviour). ``ACC_MAX = 6.0`` m/s^2 is not an IDM parameter: ``IDMVehicle.act``
saturates the IDM output to ``[-ACC_MAX, ACC_MAX]``; here :class:`IDMPolicy` saturates to the
plant's ``[u_min, u_max]`` instead.

**The jam distance and the vehicle length.** highway-env measures the distance to the front
vehicle with ``lane_distance_to``, the difference of the two vehicles' *centre* positions along
the lane, i.e. the bumper gap plus one vehicle length (5 m) for two cars of the default length.
Its ``DISTANCE_WANTED = 5 m + LENGTH`` is therefore a centre-to-centre jam distance whose
bumper-to-bumper part is 5 m. This env's gap ``D`` is bumper to bumper (as the IDM's net
distance ``s`` is), so :data:`HIGHWAY_ENV_IDM` has ``s0 = 10 - 5 = 5`` m. The two forms agree
at standstill (jam gap 5 m in both) but are not the same function elsewhere: highway-env
computes, up to the two differences below, ``idm_acceleration(D + LENGTH, v, dv,
replace(HIGHWAY_ENV_IDM, s0=10))`` (the IDM of the centre distance), whose equilibrium gap ``(10 + v T)/sqrt(1 - (v/v0)^delta) - 5`` is longer
than the textbook ``s_e``. This module implements the textbook (net-gap) form; call it with the
centre distance and ``s0 = 10`` to reproduce highway-env exactly (the tests do).

Two more differences from ``IDMVehicle.desired_gap``/``acceleration``: highway-env does not clip
the dynamic part of ``s*`` (a fast leader can make its ``s*`` negative and *increase* the
braking), and it guards the division by ``utils.not_zero(d)`` (``|d| <= 0.01`` m -> 0.01 m,
but a deeper overlap ``d < -0.01`` m is used as is, which brakes less the deeper it is). Here
every gap ``<= 0.01`` m is read as 0.01 m, so the command keeps decreasing as the gap closes
and a closed gap (``D <= 0``) commands at most ``-a_max (s0 / 0.01)^2`` (-750,000 m/s^2 with the
defaults), i.e. maximal braking once saturated.

## On the env

:class:`IDMPolicy` reads ``[D, v, v_l - v]`` from the observation, commands the IDM
acceleration clipped to ``[u_min, u_max]`` and maps it to the normalised action with the env's
piecewise map. The IDM knows nothing of the plant's drag ``c v^2 / M`` or of the grade: they act
on top of its command, so on the env the steady following gap is that of
``a_IDM = c v^2 / M - d`` (slightly longer than ``s_e`` on a flat road).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import FloatOrArray
from dopcbf_gym.interface import piecewise_accel_to_action
from dopcbf_gym.model import ACCModel, VehicleParams

GAP_FLOOR = 0.01
"""Smallest gap [m] the IDM divides by (highway-env's ``utils.not_zero`` epsilon)."""

DEFAULT_V_REF = 25.0
"""Desired speed [m/s] when neither the params nor the caller give one (the env's default ``v_ref``)."""


@dataclass(frozen=True)
class IDMParams:
    """Parameters of the Intelligent Driver Model (defaults: highway-env's ``IDMVehicle``).

    | field | unit | meaning | highway-env |
    | --- | --- | --- | --- |
    | `a_max` | m/s^2 | maximal (comfortable) acceleration `a` | `COMFORT_ACC_MAX = 3.0` |
    | `b_comfort` | m/s^2 | comfortable deceleration `b` (positive) | `-COMFORT_ACC_MIN = 5.0` |
    | `s0` | m | jam distance, bumper to bumper | `DISTANCE_WANTED - LENGTH = 10 - 5` |
    | `time_headway` | s | desired time gap `T` | `TIME_WANTED = 1.5` |
    | `delta` | - | free-road acceleration exponent | `DELTA = 4.0` |
    | `v0` | m/s | desired speed; `None`: the env's `v_ref` | the vehicle's `target_speed` |

    highway-env's ``ACC_MAX = 6.0`` m/s^2 is the saturation of its IDM output, not a parameter
    of the model (see the module docstring, also for the reading of ``s0``). Every value must
    be finite and > 0 (``ValueError`` naming the field).
    """

    a_max: float = 3.0
    b_comfort: float = 5.0
    s0: float = 5.0
    time_headway: float = 1.5
    delta: float = 4.0
    v0: float | None = None

    def __post_init__(self) -> None:
        for name in ("a_max", "b_comfort", "s0", "time_headway", "delta"):
            object.__setattr__(self, name, V.positive(name, getattr(self, name)))
        if self.v0 is not None:
            object.__setattr__(self, "v0", V.positive("v0", self.v0))


HIGHWAY_ENV_IDM = IDMParams()
"""highway-env's ``IDMVehicle`` parameters in this env's bumper-to-bumper convention."""


def _desired_speed(params: IDMParams, v0: float | None) -> float:
    if v0 is None:
        v0 = params.v0
    if v0 is None:
        raise ValueError("the IDM needs a desired speed: pass v0 or set IDMParams.v0")
    return V.positive("v0", v0)


def idm_desired_gap(v: FloatOrArray, dv_lead: FloatOrArray, params: IDMParams = HIGHWAY_ENV_IDM) -> FloatOrArray:
    """The desired gap ``s* = s0 + max(0, v T - v dv_lead / (2 sqrt(a_max b)))`` [m].

    ``v`` [m/s] is the ego speed (read as ``max(v, 0)``), ``dv_lead = v_lead - v`` [m/s] (the
    observation's sign, so the approach rate is ``-dv_lead``). Floats or numpy arrays.
    """
    p = params
    k = 1.0 / (2.0 * math.sqrt(p.a_max * p.b_comfort))
    if isinstance(v, np.ndarray) or isinstance(dv_lead, np.ndarray):
        speed = np.maximum(np.asarray(v, dtype=float), 0.0)
        return p.s0 + np.maximum(0.0, speed * p.time_headway - speed * dv_lead * k)
    speed = max(float(v), 0.0)
    return p.s0 + max(0.0, speed * p.time_headway - speed * float(dv_lead) * k)


def idm_acceleration(
    gap: FloatOrArray,
    v: FloatOrArray,
    dv_lead: FloatOrArray,
    params: IDMParams = HIGHWAY_ENV_IDM,
    v0: float | None = None,
) -> FloatOrArray:
    """The IDM acceleration [m/s^2], unsaturated (floats or broadcastable numpy arrays).

    ``gap`` [m] bumper to bumper (``inf``: no leader; ``<= GAP_FLOOR`` is read as
    ``GAP_FLOOR``, i.e. a very large deceleration), ``v`` [m/s] ego speed, ``dv_lead = v_lead - v``
    [m/s], ``v0`` [m/s] desired speed (default ``params.v0``)::

        a = a_max [1 - (max(v, 0) / v0)^delta - (s* / max(gap, GAP_FLOOR))^2]

    with ``s*`` from :func:`idm_desired_gap`.
    """
    v0 = _desired_speed(params, v0)
    p = params
    s_star = idm_desired_gap(v, dv_lead, p)
    if isinstance(s_star, np.ndarray) or isinstance(gap, np.ndarray):
        speed = np.maximum(np.asarray(v, dtype=float), 0.0)
        s = np.maximum(np.asarray(gap, dtype=float), GAP_FLOOR)
        return p.a_max * (1.0 - (speed / v0) ** p.delta - (s_star / s) ** 2)
    speed = max(float(v), 0.0)
    s = max(float(gap), GAP_FLOOR)
    return p.a_max * (1.0 - (speed / v0) ** p.delta - (s_star / s) ** 2)


def idm_equilibrium_gap(v: FloatOrArray, params: IDMParams = HIGHWAY_ENV_IDM, v0: float | None = None) -> FloatOrArray:
    """The IDM's steady gap [m] behind a leader at constant speed ``v`` [m/s], ``0 <= v < v0``.

    ``s_e = (s0 + v T) / sqrt(1 - (v / v0)^delta)`` (``inf`` at ``v >= v0``: no steady following).
    """
    v0 = _desired_speed(params, v0)
    p = params
    if isinstance(v, np.ndarray):
        r = 1.0 - (np.maximum(v, 0.0) / v0) ** p.delta
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(r > 0.0, (p.s0 + v * p.time_headway) / np.sqrt(np.maximum(r, 0.0)), np.inf)
    r = 1.0 - (max(float(v), 0.0) / v0) ** p.delta
    return (p.s0 + v * p.time_headway) / math.sqrt(r) if r > 0.0 else math.inf


class IDMPolicy:
    """The IDM as a policy for :class:`~dopcbf_gym.envs.GradedACCEnv`: ``obs -> action``.

    ## Call shape
    ``policy(obs)``: ``obs = [D [m], v [m/s], v_lead - v [m/s]]`` of shape ``(3,)`` gives an
    action of shape ``(1,)``; a batch of shape ``(N, k)`` (k >= 3: the env's observation starts with these three) gives ``(N, 1)`` (float32, in
    ``[-1, 1]``). The command is :func:`idm_acceleration` clipped to ``[u_min, u_max]`` and
    mapped by the env's piecewise map (``u_min -> -1``, ``0 -> 0``, ``u_max -> +1``), so
    ``env.action_to_input(policy(obs))`` is the clipped IDM acceleration (up to float32
    rounding). ``reset()`` does nothing (the IDM is memoryless).

    ## Parameters
    ``params``: :class:`IDMParams` (or a dict of its fields; default :data:`HIGHWAY_ENV_IDM`);
    ``vehicle``: the plant's :class:`~dopcbf_gym.model.VehicleParams` or
    :class:`~dopcbf_gym.model.ACCModel` (its ``u_min``, ``u_max`` [m/s^2]; default
    ``VehicleParams()``); ``v_ref`` [m/s]: the desired speed when ``params.v0`` is ``None``
    (default 25 m/s, the env's default). :meth:`for_env` reads both from an env.
    """

    def __init__(
        self,
        params: IDMParams | dict | None = None,
        vehicle: VehicleParams | ACCModel | None = None,
        v_ref: float | None = None,
    ) -> None:
        self.params = HIGHWAY_ENV_IDM if params is None else V.from_mapping(IDMParams, params, "params")
        if vehicle is None:
            vehicle = VehicleParams()
        if isinstance(vehicle, ACCModel):
            vehicle = vehicle.params
        if not isinstance(vehicle, VehicleParams):
            raise TypeError(f"vehicle must be a VehicleParams or an ACCModel, got {type(vehicle).__name__}")
        self.u_min, self.u_max = vehicle.accel_bounds
        if self.params.v0 is not None:
            self.v0 = self.params.v0
        else:
            self.v0 = V.positive("v_ref", DEFAULT_V_REF if v_ref is None else v_ref)

    @classmethod
    def for_env(cls, env, params: IDMParams | dict | None = None) -> IDMPolicy:
        """The policy for ``env`` (may be wrapped): ``u_min``/``u_max`` from ``env.unwrapped.acc_model``,
        the desired speed from ``env.unwrapped.config.v_ref`` (or ``env.unwrapped.v_ref``) unless
        ``params.v0`` is set."""
        base = getattr(env, "unwrapped", env)
        model = getattr(base, "acc_model", None)
        if not isinstance(model, ACCModel):
            raise TypeError(f"{type(base).__name__} has no acc_model (an ACCModel); cannot read u_min, u_max")
        v_ref = getattr(getattr(base, "config", None), "v_ref", None)
        if v_ref is None:
            v_ref = getattr(base, "v_ref", None)
        if v_ref is None:
            raise TypeError(f"{type(base).__name__} has no config.v_ref or v_ref; pass IDMParams(v0=...)")
        return cls(params, model, v_ref=v_ref)

    def reset(self) -> None:
        """Nothing to reset: the IDM has no memory."""

    def accel(self, D: FloatOrArray, v: FloatOrArray, v_lead: FloatOrArray) -> FloatOrArray:
        """The commanded acceleration [m/s^2]: the IDM's, clipped to ``[u_min, u_max]`` (scalar or batch)."""
        a = idm_acceleration(D, v, v_lead - v, self.params, self.v0)
        if isinstance(a, np.ndarray):
            return np.clip(a, self.u_min, self.u_max)
        return min(max(a, self.u_min), self.u_max)

    def __call__(self, obs) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim not in (1, 2) or o.shape[-1] < 3:
            raise ValueError(
                f"observation must have shape (k,) or (N, k), k >= 3, starting [D, v, v_lead - v], got shape {o.shape}"
            )
        if not np.all(np.isfinite(o)):
            raise ValueError(f"observation must be finite, got {obs!r}")
        rows = o.reshape(-1, o.shape[-1])  # one row and a batch take the same (array) path: identical results
        u = np.clip(idm_acceleration(rows[:, 0], rows[:, 1], rows[:, 2], self.params, self.v0), self.u_min, self.u_max)
        action = piecewise_accel_to_action(u, self.u_min, self.u_max)
        return np.asarray(action, dtype=np.float32).reshape(o.shape[:-1] + (1,))

    act = __call__  # no ``predict``: rollout() then calls reset() at each episode start


__all__ = [
    "GAP_FLOOR",
    "HIGHWAY_ENV_IDM",
    "IDMParams",
    "IDMPolicy",
    "idm_acceleration",
    "idm_desired_gap",
    "idm_equilibrium_gap",
]
