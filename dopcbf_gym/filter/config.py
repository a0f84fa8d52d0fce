"""A filter's configuration (:class:`FilterConfig`, the one description every constructor takes) and what a
system makes of it (:class:`FilterSetup`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from dopcbf_gym import _validate as V
from dopcbf_gym.layers import FALLBACK_LAYERS, LAYERS
from dopcbf_gym.system import DisturbedSystem, Gains

#: the projection's solvers: the compiled exact one (closed form for one input, enumeration of the
#: active sets for two), and OSQP, the reference (any number of inputs)
SOLVERS = ("closed_form", "osqp")
#: the default ``fallback=``: the robust layer's rows while the assumptions fail, for every layer that
#: projects and is not robust itself; nothing for ``"none"`` and ``"robust"``
AUTO_FALLBACK = "auto"
#: the envelope monitor's tolerances: relative and absolute slack on the measured disturbance rate
#: (in the system's units of d per second), on the disturbance bound, and the unaccounted observer
#: error below which the flag clears again
MONITOR_TOLERANCES = {"mon_rate_rel": 0.05, "mon_rate_abs": 0.05, "mon_bound_abs": 0.02, "mon_excess": 0.02}


class EnvelopeWarning(UserWarning):
    """A filter runs outside, or is not certified for, its design envelope."""


def resolve_fallback(layer: str, fallback: str | None) -> str | None:
    """What ``fallback=`` means for ``layer``: ``"auto"`` (the default) is ``"robust"`` unless the layer is
    ``"none"`` or ``"robust"``; ``None`` is no fallback; a layer name is that layer."""
    if fallback == AUTO_FALLBACK:
        return None if layer in ("none", "robust") else "robust"
    return None if fallback is None else V.choice("fallback", fallback, (*FALLBACK_LAYERS, AUTO_FALLBACK))


@dataclass(frozen=True)
class FilterConfig:
    """A safety filter's configuration (a misspelt key or a bad value is an error naming it).

    | field | meaning |
    | --- | --- |
    | `layer` | a safety layer (:data:`~dopcbf_gym.layers.LAYERS`; default `"dopcbf"`; `"none"`: the observer runs, the action passes) |
    | `gains` | the system's gains: a :class:`~dopcbf_gym.system.Gains` or dict, or a preset name the system defines (the ACC: `"certified"`, `"certified_constant"`, `"paper"`); `None`: the system's default |
    | `envelope` | the design envelope the guarantee is claimed for, in the system's terms (the ACC: a :class:`~dopcbf_gym.systems.acc.DesignEnvelope` or dict); `None`: the system's default |
    | `fallback` | a layer whose rows are added while the assumptions fail; `"auto"` (default): `"robust"` for the projecting layers, none for `"none"` and `"robust"`; `None`: the layer alone |
    | `solver` | `"closed_form"` (compiled, exact) or `"osqp"` (the reference) |
    | `model` | the system the filter believes (default: the env's); pass another for robustness studies |
    | `smoothing` | the weight `lambda` of `abs(u - u_prev)^2` in the projection's objective `abs(u - u_ref)^2 + lambda abs(u - u_prev)^2` (`u_prev`: the input applied a period before): it penalises the change of the applied input; the safe set is the same, so the guarantee is too (default 0: the paper's projection) |
    | `intervention_penalty` | reward penalty per unit of `abs(a_applied - a_agent)` (normalised action units) |
    | `intervention_tol` | changes of the input below this (the input's unit) do not count as interventions |
    | `observer_discretization` | `"exact"` (the sampled error decays as `exp(-l g2 t)`) or `"euler"` |
    | `timing` | report the projection's wall time in `info` (off: `info` is deterministic under a seed) |
    """

    layer: str = "dopcbf"
    gains: Any = None
    envelope: Any = None
    fallback: str | None = AUTO_FALLBACK
    solver: str = "closed_form"
    model: Any = None
    smoothing: float = 0.0
    intervention_penalty: float = 0.0
    intervention_tol: float = 1e-6
    observer_discretization: str = "exact"
    timing: bool = False

    def __post_init__(self) -> None:
        V.choice("layer", self.layer, LAYERS)
        resolve_fallback(self.layer, self.fallback)
        V.choice("solver", self.solver, SOLVERS)
        object.__setattr__(
            self, "intervention_penalty", V.nonnegative("intervention_penalty", self.intervention_penalty)
        )
        object.__setattr__(self, "intervention_tol", V.nonnegative("intervention_tol", self.intervention_tol))
        object.__setattr__(self, "smoothing", V.nonnegative("smoothing", self.smoothing))
        V.choice("observer_discretization", self.observer_discretization, ("exact", "euler"))
        if not isinstance(self.timing, bool):
            raise TypeError(f"timing must be a bool, got {self.timing!r}")

    @classmethod
    def build(cls, config: FilterConfig | Mapping[str, Any] | None = None, **overrides: Any) -> FilterConfig:
        """A configuration from a config (object or mapping) with keyword overrides."""
        base = V.from_mapping(cls, config, "FilterConfig")
        return replace(base, **overrides) if overrides else base

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def split(cls, kwargs: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """``kwargs`` as (filter keys, the rest): how ``gym.make`` keyword arguments are routed."""
        keys = set(cls.keys())
        return {k: v for k, v in kwargs.items() if k in keys}, {k: v for k, v in kwargs.items() if k not in keys}

    @property
    def resolved_fallback(self) -> str | None:
        return resolve_fallback(self.layer, self.fallback)


@dataclass(frozen=True)
class FilterSetup:
    """What a system makes of a configuration (:meth:`DisturbedSystem.filter_setup`)."""

    gains: Gains
    values: Mapping[str, float]  # the filter's parameter values (barriers, iota, observer)
    monitor_values: Mapping[str, float]  # the envelope monitor's (the envelope's bounds)
    certified: bool = True  # the gains cover the envelope
    envelope: Any = None  # the system's envelope object (reported)
    extra: Mapping[str, Any] = field(default_factory=dict)


def default_setup(system: DisturbedSystem, config: FilterConfig) -> FilterSetup:
    """The setup of a system that defines no presets: ``Gains`` (or a dict of them), its own values."""
    if isinstance(config.gains, str):
        raise ValueError(f"{type(system).__name__} defines no gain presets, got gains={config.gains!r}")
    if config.envelope is not None:
        raise ValueError(f"{type(system).__name__} declares its envelope in its parameters; got envelope=")
    base = system.default_gains or Gains()
    if config.gains is None:
        gains = base
    elif isinstance(config.gains, Mapping):
        gains = V.from_mapping(
            Gains, {**{f: getattr(base, f) for f in ("alpha", "sigma", "nu")}, **config.gains}, "gains"
        )
    else:
        gains = V.from_mapping(Gains, config.gains, "gains")
    return FilterSetup(gains, dict(system.values), dict(system.values))


__all__ = [
    "AUTO_FALLBACK",
    "EnvelopeWarning",
    "FilterConfig",
    "FilterSetup",
    "MONITOR_TOLERANCES",
    "SOLVERS",
    "default_setup",
    "resolve_fallback",
]
