"""The paper's example (its Section 5): adaptive cruise control on a road of unknown grade.

``x = [D, v, v_lead]`` (gap [m], ego speed [m/s], leader speed [m/s]), ``u`` the commanded
acceleration [m/s^2], ``d = -g sin(theta(s))`` the along-road gravity [m/s^2]::

    D' = v_lead - v,   v' = -(c/M) v^2 + u + d,   v_lead' = 0 (measured; its changes do not enter h)

The observer is ``p(x) = l v`` (so ``l(x) g2 = l``, the paper's road-grade observer), and the one
barrier is the braking distance on the estimated grade,
``h = D - T v``, ``delta = -v^2 / (2 (mu g - d))``: the safe gap grows on a decline (``d > 0``).
The disturbance bound is ``d_max = g sin(theta_max)``; the rate bound ``omega(v) = omega0 +
g kappa_max |v|`` (the certified default, see docs/safety.md). At standstill the brakes hold the
car, so the speed carries no information on ``d`` and the estimate is held.

| parameter | unit | meaning |
| --- | --- | --- |
| `T` | s | reaction time |
| `mu_g` | m/s^2 | `mu g`, the tyres' braking limit on the flat |
| `drag` | 1/m | `c / M` |
| `u_min`, `u_max` | m/s^2 | input bounds |
| `d_max` | m/s^2 | disturbance bound `g sin(theta_max)` |
| `l` | 1/s | observer gain |
| `omega0` | m/s^3 | constant part of the rate bound |
| `g_kappa` | m/s^3 per m/s | `g kappa_max`: the rate bound's speed-proportional part |
| `v_min`, `v_max` | m/s | the speed range the guarantee is claimed for |
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Any

from dopcbf_gym import _validate as V
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.system import Barrier, DisturbedSystem

#: the largest grade rate [rad/m] of the road generators the package ships (the three-section road)
KAPPA_MAX_SHIPPED_ROADS = 0.0045
#: the speed range [m/s] of the default envelope (the env's speeds stay below it in practice)
DEFAULT_V_MAX = 40.0
#: named gain presets (``gains=`` of the filter): the first is the default
GAIN_PRESETS = ("certified", "certified_constant", "paper")


class ACCSystem(DisturbedSystem):
    """Adaptive cruise control on a graded road (see the module docstring)."""

    name = "acc"
    states = ("D", "v", "v_lead")
    inputs = ("u",)
    disturbances = ("d",)
    params = {
        "T": 2.0,
        "mu_g": 0.8 * 9.81,
        "drag": 0.99428 / 1650.0,
        "u_min": -0.8 * 9.81,
        "u_max": 0.3 * 9.81,
        "d_max": 9.81 * math.sin(0.2),
        "l": 3.0,
        "omega0": 0.0,
        "g_kappa": 9.81 * KAPPA_MAX_SHIPPED_ROADS,
        "v_min": 0.0,
        "v_max": DEFAULT_V_MAX,
        "g": 9.81,
        "theta_max": 0.2,
    }

    @classmethod
    def from_vehicle(cls, params: VehicleParams | ACCModel) -> ACCSystem:
        """The ACC with a vehicle's parameters (its reaction time, grip, drag, input bounds and
        ``theta_max``); the observer and bound parameters keep their defaults."""
        p = params.params if isinstance(params, ACCModel) else params
        if not isinstance(p, VehicleParams):
            raise TypeError(f"need VehicleParams or an ACCModel, got {type(params).__name__}")
        u_min, u_max = p.accel_bounds
        return cls(
            T=p.reaction_time,
            mu_g=p.mu * p.g,
            drag=p.drag / p.mass,
            u_min=u_min,
            u_max=u_max,
            d_max=p.g * math.sin(p.theta_max),
            g=p.g,
            theta_max=p.theta_max,
        )

    def f(self, x, k):
        return [x.v_lead - x.v, -k.drag * x.v**2, 0]

    def g1(self, x, k):
        return [[0], [1], [0]]

    def g2(self, x, k):
        return [[0], [1], [0]]

    def observer(self, x, k):
        return [k.l * x.v]

    def barriers(self, x, d, k):
        return [Barrier("gap", h=x.D - k.T * x.v, delta=-(x.v**2) / (2 * (k.mu_g - d.d)), d_worst=[k.d_max])]

    def omega(self, x, k):
        import sympy as sp

        return k.omega0 + k.g_kappa * sp.Abs(x.v)

    def at_rest(self, x, k):
        return x.v <= 0

    def emergency(self, x, k):
        return [k.u_min]  # full braking

    def input_bounds(self, k):
        return [k.u_min], [k.u_max]

    def disturbance_bound(self, k):
        return [k.d_max]

    def state_bounds(self, k):
        return [-math.inf, k.v_min, -math.inf], [math.inf, k.v_max, math.inf]

    # --- the filter in the ACC's own terms: its gain presets, its envelope, its grade estimate --------
    @property
    def mu(self) -> float:
        return self.values["mu_g"] / self.values["g"]

    def coerce_model(self, model: Any) -> ACCSystem:
        """The filter's model: an :class:`ACCSystem`, or a vehicle (:class:`ACCModel`, :class:`VehicleParams`)."""
        if model is None:
            return self
        if isinstance(model, ACCSystem):
            return model
        if isinstance(model, (ACCModel, VehicleParams)):
            return ACCSystem.from_vehicle(model)
        raise TypeError(f"model must be an ACCSystem, ACCModel or VehicleParams, got {type(model).__name__}")

    def filter_setup(self, config: Any) -> Any:
        """The envelope (default: this vehicle's ``theta_max``, :class:`DesignEnvelope`'s defaults), the
        gains (:func:`resolve_gains`; a warning when they do not cover the envelope), and the parameter
        values: the filter's carry the gains' rate bound, the monitor's the envelope's."""
        from dopcbf_gym.filter import FilterSetup

        v = self.values
        env = V.from_mapping(
            DesignEnvelope,
            DesignEnvelope(theta_max=v["theta_max"]) if config.envelope is None else config.envelope,
            "envelope",
        )
        env.check_grip(self.mu)
        g = v["g"]
        gains = resolve_gains(config.gains, env, g)
        certified = warn_if_uncertified(gains, env, g, "SafetyFilter", stacklevel=5)
        common = {
            "d_max": g * math.sin(env.theta_max),
            "theta_max": env.theta_max,
            "l": gains.observer_gain,
            "v_min": env.v_min,
            "v_max": env.v_max,
        }
        values = {**v, **common, "omega0": gains.omega, "g_kappa": g * gains.kappa_max}
        monitor = {**v, **common, "omega0": 0.0, "g_kappa": g * env.kappa_max}
        return FilterSetup(gains.general, values, monitor, certified, env, {"cbf_gains": gains})

    def info_extras(self, d_hat: Any, setup: Any) -> dict[str, Any]:
        """``theta_hat`` [rad]: the grade estimate (one row's ``d_hat`` (1,), or all rows' (N, 1))."""
        v = setup.values
        if d_hat.ndim == 1:
            return {"theta_hat": theta_from_disturbance(float(d_hat[0]), v["g"], v["theta_max"])}
        return {"theta_hat": theta_from_disturbance(d_hat[:, 0], v["g"], v["theta_max"])}


def theta_from_disturbance(d_hat: Any, g: float, theta_max: float) -> Any:
    """Grade estimate ``arcsin(clip(-d_hat/g, +-sin theta_max))`` [rad] (floats or arrays)."""
    lim = math.sin(theta_max)
    if type(d_hat) is not float:  # (a float, the one-env path, skips the import)
        import numpy as np

        if isinstance(d_hat, np.ndarray):
            return np.arcsin(np.clip(-d_hat / g, -lim, lim))
    return math.asin(min(max(-d_hat / g, -lim), lim))


@dataclass(frozen=True)
class CBFGains:
    """The ACC's filter design: the general :class:`~dopcbf_gym.system.Gains` and its observer and rate bound.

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
    on constant grades. With `d = -g sin(theta(s))`, `d_dot = -g cos(theta) theta'(s) v`, so
    `abs(d_dot) <= g kappa_max v` holds pointwise in time on any road whose grade rate stays within
    `kappa_max`: the theorem's inequality holds with the bound evaluated at the current speed.
    Derived: `alpha_d = l - nu/2` [1/s]; needs `2 alpha_d > alpha`.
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

    @property
    def general(self) -> Any:
        """The general gains (alpha, sigma, nu)."""
        from dopcbf_gym.system import Gains

        return Gains(self.alpha, self.sigma, self.nu)

    @classmethod
    def certified(cls, kappa_max: float = KAPPA_MAX_SHIPPED_ROADS, **changes: Any) -> CBFGains:
        """Gains certified for roads whose grade rate stays within ``kappa_max`` [rad/m] (the default
        covers every road generator the package ships)."""
        return cls(kappa_max=kappa_max, **changes)

    @classmethod
    def paper(cls, **changes: Any) -> CBFGains:
        """The paper's design: ``omega = 0`` (the grade assumed constant), no state-dependent bound."""
        return cls(**{"omega": 0.0, "kappa_max": 0.0, **changes})

    def omega_at(self, v: Any, g: float = 9.81) -> Any:
        """The disturbance-rate bound ``omega + g kappa_max |v|`` [m/s^3] at speed ``v`` [m/s]."""
        return self.omega + g * self.kappa_max * abs(v)

    def replace(self, **changes: Any) -> CBFGains:
        return replace(self, **changes)


@dataclass(frozen=True)
class DesignEnvelope:
    """The roads and speeds the ACC filter's guarantee covers (see docs/safety.md).

    | field | unit | meaning |
    | --- | --- | --- |
    | `theta_max` | rad | largest grade magnitude (the barriers plan for the decline `-theta_max`) |
    | `kappa_max` | rad/m | largest grade rate `abs(dtheta/ds)` |
    | `v_min`, `v_max` | m/s | the speed range |

    The default `kappa_max` (0.0045 rad/m) covers every road generator the package ships: the
    random roads (0.004 rad/m) and the three-section road (0.0045 rad/m). That is a change of
    grade of 0.26 degrees per metre, a 10 % grade reached in 22 m: beyond what highway design
    guides allow on sag and crest curves at speed, about what steep urban or mountain roads do at
    low speed. Abrupt steps (a kerb ramp, a car-park ramp) are outside it.
    """

    theta_max: float = 0.2
    kappa_max: float = KAPPA_MAX_SHIPPED_ROADS
    v_min: float = 0.0
    v_max: float = DEFAULT_V_MAX

    def __post_init__(self) -> None:
        theta = V.positive("envelope theta_max", self.theta_max)
        if theta >= math.pi / 2:
            raise ValueError(f"envelope theta_max={theta!r} rad must be < pi/2")
        object.__setattr__(self, "theta_max", theta)
        object.__setattr__(self, "kappa_max", V.nonnegative("envelope kappa_max", self.kappa_max))
        object.__setattr__(self, "v_min", V.nonnegative("envelope v_min", self.v_min))
        object.__setattr__(self, "v_max", V.positive("envelope v_max", self.v_max))
        if not self.v_min < self.v_max:
            raise ValueError(f"envelope needs v_min < v_max, got v_min={self.v_min!r}, v_max={self.v_max!r} m/s")

    @classmethod
    def for_model(cls, model: ACCModel | VehicleParams, **changes: Any) -> DesignEnvelope:
        """The default envelope with the vehicle's ``theta_max`` (``changes`` override fields)."""
        params = model.params if isinstance(model, ACCModel) else model
        return cls(**{"theta_max": params.theta_max, **changes})

    def check_grip(self, mu: float) -> None:
        """Reject a ``theta_max`` whose decline the tyres cannot hold (``mu - sin(theta_max) <= 0``)."""
        if mu - math.sin(self.theta_max) <= 0.0:
            raise ValueError(
                f"envelope theta_max={self.theta_max!r} rad is a decline the tyres cannot hold with "
                f"mu={mu!r}: mu - sin(theta_max) = {mu - math.sin(self.theta_max):.4f} <= 0"
            )

    def rate_bound(self, v: Any, g: float = 9.81) -> Any:
        """``abs(d_dot)`` bound [m/s^3] at speed ``v`` [m/s] on roads inside the envelope: ``g kappa_max v``."""
        return g * self.kappa_max * abs(v)

    def road_violations(self, theta_lo: float, theta_hi: float, grade_rate: float) -> list[str]:
        """Why a road with grades in ``[theta_lo, theta_hi]`` [rad] and rate ``grade_rate`` [rad/m] is outside."""
        out = []
        if max(-theta_lo, theta_hi) > self.theta_max * (1.0 + 1e-9):
            out.append(f"grade up to {max(-theta_lo, theta_hi):.4g} rad > theta_max = {self.theta_max:.4g} rad")
        if grade_rate > self.kappa_max * (1.0 + 1e-9) + 1e-12:
            out.append(f"grade rate {grade_rate:.4g} rad/m > kappa_max = {self.kappa_max:.4g} rad/m")
        return out

    def replace(self, **changes: Any) -> DesignEnvelope:
        return replace(self, **changes)


def preset_gains(name: str, envelope: DesignEnvelope, base: CBFGains | None = None, g: float = 9.81) -> CBFGains:
    """The gains of preset ``name`` (:data:`GAIN_PRESETS`) for ``envelope``; other fields from ``base``.

    ``certified``: ``omega(v) = g kappa_max v`` (state-dependent, the default);
    ``certified_constant``: ``omega = g kappa_max v_max``; ``paper``: ``omega = 0`` (the paper's).
    """
    V.choice("gain preset", name, GAIN_PRESETS)
    base = CBFGains() if base is None else base
    if name == "certified":
        return base.replace(omega=0.0, kappa_max=envelope.kappa_max)
    if name == "certified_constant":
        return base.replace(omega=g * envelope.kappa_max * envelope.v_max, kappa_max=0.0)
    return base.replace(omega=0.0, kappa_max=0.0)


def certifies(gains: CBFGains, envelope: DesignEnvelope, g: float = 9.81) -> bool:
    """Does ``gains``' bound ``omega + g kappa v`` dominate ``g kappa_max v`` over the envelope's speeds?

    Both sides are affine in ``v``, so checking the two ends of the speed range suffices.
    """
    return all(
        gains.omega_at(v, g) >= envelope.rate_bound(v, g) * (1.0 - 1e-12) for v in (envelope.v_min, envelope.v_max)
    )


def resolve_gains(gains: Any, envelope: DesignEnvelope, g: float = 9.81) -> CBFGains:
    """What a filter's ``gains=`` means: ``None`` is the ``certified`` preset for ``envelope``; a preset
    name picks :func:`preset_gains`; a mapping is a set of :class:`CBFGains` fields (unset ones: the
    certified defaults for ``envelope``); a :class:`CBFGains` is used as is."""
    if gains is None:
        return preset_gains("certified", envelope, g=g)
    if isinstance(gains, str):
        return preset_gains(gains, envelope, g=g)
    if isinstance(gains, dict):
        base = preset_gains("certified", envelope, g=g)
        return V.from_mapping(CBFGains, {**{"kappa_max": base.kappa_max}, **gains}, "gains")
    return V.from_mapping(CBFGains, gains, "gains")


def warn_if_uncertified(gains: CBFGains, envelope: DesignEnvelope, g: float, who: str, stacklevel: int = 3) -> bool:
    """Warn (:class:`~dopcbf_gym.filter.EnvelopeWarning`) when ``gains`` do not certify ``envelope``; returns whether they do."""
    from dopcbf_gym.filter import EnvelopeWarning

    ok = certifies(gains, envelope, g)
    if not ok:
        warnings.warn(
            f"{who}: gains (omega={gains.omega:g} m/s^3, kappa_max={gains.kappa_max:g} rad/m) do not cover the "
            f"envelope's grade rate kappa_max={envelope.kappa_max:g} rad/m up to v_max={envelope.v_max:g} m/s; "
            "the guarantee then holds only on roads of slower grade change (gains='paper': constant grade)",
            EnvelopeWarning,
            stacklevel=stacklevel,
        )
    return ok


__all__ = [
    "ACCSystem",
    "CBFGains",
    "DEFAULT_V_MAX",
    "DesignEnvelope",
    "GAIN_PRESETS",
    "KAPPA_MAX_SHIPPED_ROADS",
    "certifies",
    "preset_gains",
    "resolve_gains",
    "theta_from_disturbance",
    "warn_if_uncertified",
]
