"""The configuration of :class:`~dopcbf_gym.envs.highway.env.HighwayGradedEnv`: the graded-road keys
(:class:`HighwayGradedConfig`) beside highway-env's own configuration dict."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from dopcbf_gym import _validate as V
from dopcbf_gym.envs.rewards import RewardConfig
from dopcbf_gym.model import VehicleParams
from dopcbf_gym.roads import RoadProfile

ACTION_MAPPINGS = ("linear", "piecewise")
OBSERVATIONS = ("acc", "kinematics")


@dataclass(frozen=True)
class HighwayGradedConfig:
    """The graded-road part of :class:`HighwayGradedEnv`'s configuration (a misspelt key is an error).

    | field | unit | meaning |
    | --- | --- | --- |
    | `params` | - | :class:`VehicleParams` of the ego (plant and nominal model; dict allowed) |
    | `road` | - | `"random"`, `"three_section"`, `"flat"`, a dict `{"kind": ...}` or a `RoadProfile` |
    | `v_ref` | m/s | desired cruise speed (reward, metrics) |
    | `initial_speed` | m/s | ego speed at reset |
    | `initial_gap` | m | bumper-to-bumper gap to the leader at reset |
    | `leader_speed` | m/s | `(lo, hi)`: the leader's initial speed is drawn in it |
    | `traffic_speed` | m/s | `(lo, hi)`: initial and desired speeds of the other vehicles |
    | `traffic_spacing` | m | `(lo, hi)`: bumper gaps between consecutive other vehicles of a lane |
    | `speed_change_rate` | 1/s | rate at which each other vehicle draws a new desired speed (IDM target) |
    | `sensor_range` | m | leaders beyond it are not seen: the gap reads as a stopped obstacle at this range |
    | `action_mapping` | - | `"linear"` (highway-env's: `[-1, 1] -> [u_min, u_max]`) or `"piecewise"` (`0 -> 0`) |
    | `lateral` | - | add a steering action (highway-env's continuous steering) |
    | `observation_kind` | - | `"acc"`: `[gap, v, v_lead - v]`; `"kinematics"`: highway-env's Kinematics |
    | `drag_in_plant` | - | apply the drag `-c v^2/M` to the ego (True: plant = nominal model) |
    | `lane_change_max_braking` | m/s^2 | MOBIL's limit on the braking a lane change imposes (cut-in aggressiveness) |
    | `reward` | - | :class:`RewardConfig` (default: the paper task's speed-tracking reward, `RewardConfig.paper()`) |
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    road: Any = "random"
    v_ref: float = 25.0
    initial_speed: float = 20.0
    initial_gap: float = 70.0
    leader_speed: tuple[float, float] = (18.0, 24.0)
    traffic_speed: tuple[float, float] = (15.0, 28.0)
    traffic_spacing: tuple[float, float] = (25.0, 60.0)
    speed_change_rate: float = 0.1
    sensor_range: float = 250.0
    action_mapping: str = "linear"
    lateral: bool = False
    observation_kind: str = "acc"
    drag_in_plant: bool = True
    lane_change_max_braking: float = 2.0
    reward: RewardConfig = field(default_factory=RewardConfig.paper)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", V.from_mapping(VehicleParams, self.params, "params"))
        object.__setattr__(self, "reward", V.from_mapping(RewardConfig, self.reward, "reward"))
        V.positive("v_ref", self.v_ref)
        V.nonnegative("initial_speed", self.initial_speed)
        V.positive("initial_gap", self.initial_gap)
        for name in ("leader_speed", "traffic_speed", "traffic_spacing"):
            object.__setattr__(self, name, _range(name, getattr(self, name)))
        V.nonnegative("speed_change_rate", self.speed_change_rate)
        V.positive("sensor_range", self.sensor_range)
        V.choice("action_mapping", self.action_mapping, ACTION_MAPPINGS)
        V.choice("observation_kind", self.observation_kind, OBSERVATIONS)
        for name in ("lateral", "drag_in_plant"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool, got {getattr(self, name)!r}")
        V.positive("lane_change_max_braking", self.lane_change_max_braking)
        if not isinstance(self.road, (str, dict, RoadProfile)):
            raise TypeError(f"road must be a kind name, a dict or a RoadProfile, got {type(self.road).__name__}")


def _range(name: str, value: Any) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (lo, hi), got {value!r}") from None
    lo, hi = V.nonnegative(f"{name}[0]", lo), V.nonnegative(f"{name}[1]", hi)
    if lo > hi:
        raise ValueError(f"{name} must have lo <= hi, got {value!r}")
    return (lo, hi)


GRADED_KEYS = tuple(f.name for f in fields(HighwayGradedConfig))


def _is_random(spec) -> bool:
    return spec == "random" or isinstance(spec, dict) and spec.get("kind") == "random"


def _nonnegative_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value
