"""Run the nominal CLF controller behind a safety layer on one road and record it.

The runner is a thin composition of the package's pieces: :class:`GradedACCEnv` (true
plant), :class:`SafetyFilter` (observer + barrier + QP of the chosen layer), the CLF-only
:class:`NominalController` as the filter's nominal source (using the filter's own ``d_hat``),
:func:`dopcbf_gym.rollout.rollout` (recording) and :func:`dopcbf_gym.metrics.summarize`.
Because the filter clips the CLF minimiser to the barrier's interval, this equals the
paper's joint CLF-CBF-QP (see :mod:`dopcbf_gym.agents.nominal`).

The regular CBF and the robust layer have no disturbance knowledge: their CLF uses
``d_hat = 0``. DO-CBF and DOp-CBF use the observer's estimate in the CLF too.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.nominal import CLFParams, NominalController
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.filter import EnvelopeWarning, resolve_fallback
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.metrics import summarize
from dopcbf_gym.model import VehicleParams
from dopcbf_gym.roads import RoadProfile, make_road
from dopcbf_gym.rollout import Trajectory, rollout
from dopcbf_gym.systems.acc import CBFGains, DesignEnvelope
from dopcbf_gym.wrappers.safety_filter import SafetyFilter

#: columns of the tidy time series (one row per control step)
TIMESERIES_COLUMNS = (
    "t",
    "s",
    "D",
    "v",
    "u",
    "u_agent",
    "theta",
    "theta_hat",
    "d_hat",
    "h",
    "h_true",
    "iota",
    "intervened",
    "feasible",
)

#: gain presets of an experiment (as the filter's, :data:`~dopcbf_gym.envelope.GAIN_PRESETS`, with
#: the road's own grade rate as the envelope's ``kappa_max``)
PRESETS = ("paper", "certified", "certified_constant")


@dataclass(frozen=True)
class ExperimentConfig:
    """One controller + safety layer on one road for a horizon.

    | field | unit | meaning |
    | --- | --- | --- |
    | `layer` | - | a safety layer (:data:`~dopcbf_gym.layers.LAYERS`) |
    | `road` | - | a road spec (`"three_section"`, dict, :class:`RoadProfile`) |
    | `horizon_s` | s | simulated time |
    | `dt` | s | control period (the paper's ode45 runs continuously; 0.01 s is close) |
    | `substeps` | - | RK4 sub-steps per period |
    | `gains` | - | :class:`CBFGains` (its `omega`/`kappa_max` are set by the preset) |
    | `clf` | - | :class:`CLFParams` of the nominal controller |
    | `preset` | - | `"paper"` (`omega` as given, 0 by default; no state-dependent bound), `"certified"` (`omega(v) = g kappa v` with the road's grade rate `kappa`) or `"certified_constant"` (`omega` = the road's bound at `v_max`) |
    | `v_max` | m/s | speed bound used to turn the road's grade-rate bound into `omega` |
    | `solver` | - | `"osqp"` or `"closed_form"` for the filter QP |
    | `warmup_s` | s | observer warm-up excluded from the RMS of du/dt |
    | `initial_gap`, `initial_speed`, `leader_speed` | m, m/s, m/s | initial state |
    | `timing` | - | record the filter's solve time |
    | `fallback` | - | the filter's fallback (default `None`: the layer alone, as the paper runs it; `"auto"`: the filter's default) |
    """

    layer: str = "dopcbf"
    road: Any = "three_section"
    horizon_s: float = 100.0
    dt: float = 0.01
    substeps: int = 1
    gains: CBFGains = field(default_factory=CBFGains)
    clf: CLFParams = field(default_factory=CLFParams)
    params: VehicleParams = field(default_factory=VehicleParams)
    preset: str = "paper"
    v_max: float = 30.0
    solver: str = "osqp"
    warmup_s: float = 5.0
    initial_gap: float = 70.0
    initial_speed: float = 20.0
    leader_speed: float = 20.0
    timing: bool = False
    fallback: str | None = None

    def __post_init__(self) -> None:
        V.choice("layer", self.layer, LAYERS)
        resolve_fallback(self.layer, self.fallback)
        V.choice("preset", self.preset, PRESETS)
        object.__setattr__(self, "gains", V.from_mapping(CBFGains, self.gains, "gains"))
        object.__setattr__(self, "clf", V.from_mapping(CLFParams, self.clf, "clf"))
        object.__setattr__(self, "params", V.from_mapping(VehicleParams, self.params, "params"))
        V.positive("horizon_s", self.horizon_s)
        V.positive("dt", self.dt)
        V.positive_int("substeps", self.substeps)
        V.positive("v_max", self.v_max)
        V.nonnegative("warmup_s", self.warmup_s)
        if not isinstance(self.road, (str, dict, RoadProfile)):
            raise TypeError(f"road must be a kind name, a dict or a RoadProfile, got {type(self.road).__name__}")

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / self.dt))

    def replace(self, **changes) -> ExperimentConfig:
        return replace(self, **changes)


def effective_gains(gains: CBFGains, preset: str, road: RoadProfile | None, v_max: float, g: float) -> CBFGains:
    """The gains a preset uses on ``road`` (see :class:`ExperimentConfig`'s ``preset``)."""
    V.choice("preset", preset, PRESETS)
    if preset == "paper":
        return gains.replace(kappa_max=0.0)
    if road is None:
        raise ValueError(f"preset {preset!r} needs the road whose grade rate it certifies")
    if preset == "certified":
        return gains.replace(kappa_max=road.max_grade_rate)
    return gains.replace(omega=road.disturbance_rate_bound(v_max, g), kappa_max=0.0)


@dataclass
class ExperimentResult:
    config: ExperimentConfig
    road: RoadProfile
    gains: CBFGains  # the gains actually used (after the preset)
    trajectory: Trajectory
    summary: dict[str, Any]
    filter: Any = None  # the filter (:class:`~dopcbf_gym.filter.Filter`) it ran

    def timeseries(self) -> dict[str, np.ndarray]:
        """The tidy time series: :data:`TIMESERIES_COLUMNS` (+ ``u_upper``) -> arrays of equal length."""
        out = {k: self.trajectory[k] for k in TIMESERIES_COLUMNS}
        out["u_upper"] = self.admissible_upper()
        return out

    def admissible_upper(self) -> np.ndarray:
        """Largest input [m/s^2] the layer's constraint allowed at each decision (the QP's search space
        is ``[u_min, u_upper]``; the paper's Fig. 2 "search space"). NaN for layer ``none``.

        Recomputed with the filter's derived rows (:meth:`~dopcbf_gym.filter.Filter.terms`) from the
        state and estimate at each decision (the previous step's recorded values; the initial state
        for the first).
        """
        cfg, tr = self.config, self.trajectory
        if cfg.layer == "none":
            return np.full(len(tr), np.nan)
        prev = lambda key, x0: np.concatenate([[x0], tr[key][:-1]])  # noqa: E731
        x = np.stack([prev("D", cfg.initial_gap), prev("v", cfg.initial_speed), prev("v_lead", cfg.leader_speed)], 1)
        t = self.filter.terms(cfg.layer, x, prev("d_hat", 0.0)[:, None])["gap"]
        a, b = t["a"][:, 0], t["b"]
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(a < 0.0, b / a, np.inf)
        return np.minimum(bound, cfg.params.u_max)


def build(cfg: ExperimentConfig, road: RoadProfile | None = None, gains: CBFGains | None = None):
    """The env, filter and nominal controller of an experiment (for custom loops).

    ``gains`` overrides the preset's (:func:`effective_gains`), as :func:`simulate_batch`'s does.
    """
    road = make_road(cfg.road) if road is None else road
    env = GradedACCEnv(
        dt=cfg.dt,
        substeps=cfg.substeps,
        road=road,
        params=cfg.params,
        v_ref=cfg.clf.v_ref,
        initial_gap=cfg.initial_gap,
        initial_speed=cfg.initial_speed,
        leader={"speed": cfg.leader_speed},
        reward="paper",
    )
    if gains is None:
        gains = effective_gains(cfg.gains, cfg.preset, road, cfg.v_max, cfg.params.g)
    # the certified presets certify the road they run on: the filter's envelope is that road's
    envelope = (
        None
        if cfg.preset == "paper"
        else DesignEnvelope.for_model(cfg.params, kappa_max=road.max_grade_rate, v_max=cfg.v_max)
    )
    with warnings.catch_warnings():
        if cfg.preset == "paper":  # the paper's omega = 0 is chosen on purpose here: no EnvelopeWarning
            warnings.simplefilter("ignore", EnvelopeWarning)
        # the paper's layers as the paper runs them (no fallback), unless the config asks for one
        filt = SafetyFilter(
            env,
            layer=cfg.layer,
            gains=gains,
            solver=cfg.solver,
            timing=cfg.timing,
            envelope=envelope,
            fallback=cfg.fallback,
        )
    nominal = NominalController.behind(filt, cfg.clf)
    return env, filt, nominal, road, gains


def run_experiment(
    cfg: ExperimentConfig, road: RoadProfile | None = None, gains: CBFGains | None = None
) -> ExperimentResult:
    """Run ``cfg`` (optionally on a given road object, with given gains) and summarise it."""
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    _, filt, nominal, road, gains = build(cfg, road, gains)
    traj = rollout(filt, nominal, seed=0, max_steps=cfg.steps)
    traj.meta.update(layer=cfg.layer, gains=gains, road=road.describe())
    sections = getattr(road, "sections", None)
    summary = summarize(traj, cfg.warmup_s, sections=sections, g=cfg.params.g)
    summary["omega"] = gains.omega
    return ExperimentResult(cfg, road, gains, traj, summary, filt.filter)


__all__ = [
    "ExperimentConfig",
    "ExperimentResult",
    "PRESETS",
    "TIMESERIES_COLUMNS",
    "build",
    "effective_gains",
    "run_experiment",
]
