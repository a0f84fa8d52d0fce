"""The ACC env's configuration: the named presets, :class:`GradedACCConfig` (validated at construction), the
road and start specifications and the observation (the env is :mod:`dopcbf_gym.envs.graded_acc`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.envs.leaders import SPEED_RANGE_MPS, LeaderConfig
from dopcbf_gym.envs.rewards import RewardConfig
from dopcbf_gym.kernel import observation_terms
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.roads import RoadProfile

#: the env's named presets (``env_preset=``): the keyword defaults each one sets (explicit keywords win); not
#: the benchmark's tasks (``dopcbf benchmark --task``) nor the filter's gain presets (``gains=``)
ENV_PRESETS: dict[str, dict[str, Any]] = {
    # ACC as it is meant: random leaders (constant, braking events, the HWFET schedule), a
    # time-headway efficiency term, an alive bonus, a safe initial state (the default)
    "acc": {},
    # the paper's experiment: a constant 20 m/s leader, speed tracking to 25 m/s, 70 m / 20 m/s start
    "paper": {
        "leader": LeaderConfig(kind="constant", speed=20.0),
        "reward": RewardConfig.paper(),
        "initial_gap": 70.0,
        "initial_speed": 20.0,
    },
}
#: the margin [m] that ``initial_gap="safe"`` adds to the worst-decline safe distance
SAFE_START_MARGIN_M = 10.0
#: the initial gaps [m] the env accepts (speeds: :data:`~dopcbf_gym.envs.leaders.SPEED_RANGE_MPS`)
GAP_RANGE_M = (0.0, 100_000.0)


def initial_speed(name: str, value: Any) -> float:
    """A speed [m/s] in :data:`SPEED_RANGE_MPS` (ego or leader at a reset), or a ``ValueError`` naming it."""
    return V.in_range(name, value, *SPEED_RANGE_MPS, unit="m/s")


def initial_gap(name: str, value: Any) -> float:
    """A gap [m] in ``(0, 100,000]`` (:data:`GAP_RANGE_M`), or a ``ValueError`` naming it."""
    return V.in_range(name, value, *GAP_RANGE_M, unit="m", lo_open=True)


@dataclass(frozen=True)
class GradedACCConfig:
    """Configuration of :class:`GradedACCEnv` (a misspelt key is an error).

    The defaults are the ``"acc"`` preset; ``GradedACCConfig.for_preset("paper", ...)`` (or
    ``gym.make(..., env_preset="paper")``) the paper's constant-leader experiment.

    | field | unit | meaning |
    | --- | --- | --- |
    | `params` | - | :class:`VehicleParams` (or a dict of its fields) |
    | `dt` | s | control period |
    | `substeps` | - | RK4 sub-steps per period |
    | `v_ref` | m/s | desired cruise speed |
    | `initial_gap` | m | `D(0)`, or `"safe"`: the safe distance on the worst decline at `v(0)` plus 10 m |
    | `initial_speed` | m/s | `v(0)`, or `"leader"`: the leader's initial speed |
    | `road` | - | `"random"`, `"three_section"`, `"flat"`, a dict `{"kind": ..., ...}`, `(s, theta)` pairs or a `RoadProfile` |
    | `leader` | - | :class:`LeaderConfig`, a dict, or a kind name (`"constant"`, `"braking"`, `"hwfet"`, `"mixed"`) |
    | `reward` | - | :class:`RewardConfig`, a dict, or `"acc"` / `"paper"` |
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    dt: float = 0.1
    substeps: int = 2
    v_ref: float = 25.0
    initial_gap: Any = "safe"
    initial_speed: Any = "leader"
    road: Any = "random"
    leader: Any = field(default_factory=lambda: LeaderConfig(kind="mixed"))
    reward: Any = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", V.from_mapping(VehicleParams, self.params, "params"))
        object.__setattr__(self, "leader", LeaderConfig.from_spec(self.leader))
        reward = self.reward
        if isinstance(reward, str):
            V.choice("reward", reward, ("acc", "paper"))
            reward = RewardConfig.paper() if reward == "paper" else RewardConfig()
        object.__setattr__(self, "reward", V.from_mapping(RewardConfig, reward, "reward"))
        V.positive("dt", self.dt)
        V.positive_int("substeps", self.substeps)
        V.positive("v_ref", self.v_ref)
        if self.initial_gap != "safe":
            initial_gap("initial_gap", self.initial_gap)
        if self.initial_speed != "leader":
            initial_speed("initial_speed", self.initial_speed)
        object.__setattr__(self, "road", road_spec(self.road))

    @classmethod
    def for_preset(cls, env_preset: str = "acc", **overrides: Any) -> GradedACCConfig:
        """The configuration of a named preset (:data:`ENV_PRESETS`), with explicit keys overriding it."""
        V.choice("env_preset", env_preset, tuple(ENV_PRESETS))
        return V.from_mapping(cls, {**ENV_PRESETS[env_preset], **overrides}, "GradedACCConfig")

    @classmethod
    def build(cls, config: Any = None, env_preset: str | None = None, **kwargs: Any) -> GradedACCConfig:
        """What the env constructors take: a ``config`` (object or mapping), or an ``env_preset`` and keywords."""
        if config is not None and (kwargs or env_preset is not None):
            raise TypeError("pass either config or env_preset/keyword arguments, not both")
        if config is None:
            return cls.for_preset(env_preset or "acc", **kwargs)
        return V.from_mapping(cls, config, "GradedACCConfig")


#: the id of this env behind the safety filter (it takes the filter's keys too)
SHIELDED_ID = "dopcbf_gym/GradedACCShielded-v0"
#: every keyword :class:`GradedACCEnv` takes: its config's fields, ``config``, ``env_preset`` and ``render_mode``
ENV_KEYS = (*(f.name for f in fields(GradedACCConfig)), "config", "env_preset", "render_mode")


def road_spec(road: Any) -> Any:
    """A ``road`` value (config key or reset option) in :func:`~dopcbf_gym.roads.make_road`'s forms: a
    sequence of ``(s, theta)`` pairs becomes the table dict; anything else but a kind name, a dict
    or a :class:`RoadProfile` is a ``TypeError``."""
    if isinstance(road, (list, tuple)):
        return _pairs_to_table(road)
    if not isinstance(road, (str, dict, RoadProfile)):
        raise TypeError(
            f"road must be a kind name, a dict, a sequence of (s, theta) pairs or a RoadProfile, "
            f"got {type(road).__name__}"
        )
    return road


def _pairs_to_table(pairs) -> dict[str, Any]:
    """``[(s, theta), ...]`` as the road-table dict ``{"kind": "table", "s": [...], "theta": [...]}``."""
    try:
        arr = np.asarray(pairs, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise TypeError(
            "a road given as a sequence must be (s [m], theta [rad]) pairs, e.g. [(0, 0.0), (500, -0.1)]; "
            'or pass {"kind": "table", "s": [...], "theta": [...]}'
        )
    return {"kind": "table", "s": arr[:, 0].tolist(), "theta": arr[:, 1].tolist()}


def acc_observation(D, v, v_lead):
    """The observation ``[D, v, v_lead - v, headway, closing rate]`` (floats -> (5,), arrays (N,) -> (N, 5)), float32.

    ``headway = min(D / v, 10)`` [s] (10 at standstill); ``closing rate = (v - v_lead) / max(D, 1 m)``
    [1/s], the inverse time-to-collision (positive while closing in) (:func:`~dopcbf_gym.kernel.observation_terms`).
    The last two are functions of the first three, given so that a small network need not learn a division.
    """
    tau, rate = observation_terms(D, v, v_lead)
    if isinstance(D, np.ndarray):
        return np.stack([D, v, v_lead - v, tau, rate], axis=1).astype(np.float32)
    return np.array([D, v, v_lead - v, tau, rate], dtype=np.float32)


def safe_start_gap(v: float, model: ACCModel, margin_m: float = SAFE_START_MARGIN_M) -> float:
    """``T v + v^2 / (2 g (mu - sin theta_max)) + margin``: safe at speed ``v`` on the steepest decline [m]."""
    p = model.params
    return p.reaction_time * v + v * v / (2.0 * p.g * (p.mu - math.sin(p.theta_max))) + margin_m


__all__ = [
    "ENV_KEYS",
    "ENV_PRESETS",
    "GAP_RANGE_M",
    "SAFE_START_MARGIN_M",
    "SHIELDED_ID",
    "GradedACCConfig",
    "acc_observation",
    "initial_gap",
    "initial_speed",
    "road_spec",
    "safe_start_gap",
]
