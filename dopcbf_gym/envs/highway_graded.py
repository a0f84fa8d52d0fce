"""The highway env's former single module, kept as a facade: the code lives in :mod:`dopcbf_gym.envs.highway`
(config, vehicle, action, observation, env). ``dopcbf_gym/HighwayGraded-v0`` is unchanged."""

from __future__ import annotations

from dopcbf_gym.envs.highway.action import GradedLongitudinalAction, _check_action
from dopcbf_gym.envs.highway.config import (
    ACTION_MAPPINGS,
    GRADED_KEYS,
    OBSERVATIONS,
    HighwayGradedConfig,
)
from dopcbf_gym.envs.highway.env import HighwayGradedEnv
from dopcbf_gym.envs.highway.observation import ACCObservation
from dopcbf_gym.envs.highway.vehicle import GradedEgoVehicle

__all__ = [
    "ACTION_MAPPINGS",
    "GRADED_KEYS",
    "OBSERVATIONS",
    "ACCObservation",
    "GradedEgoVehicle",
    "GradedLongitudinalAction",
    "HighwayGradedConfig",
    "HighwayGradedEnv",
    "_check_action",
]


def __getattr__(name: str):
    # HighwayDriverPolicy and DRIVER_KINDS moved to dopcbf_gym.agents.highway_driver (an agent, not the env)
    if name in ("HighwayDriverPolicy", "DRIVER_KINDS"):
        import importlib

        from dopcbf_gym.layers import warn_deprecated

        warn_deprecated(
            f"highway_graded.{name}", f"dopcbf_gym.envs.highway_graded.{name} moved to dopcbf_gym.agents.highway_driver"
        )
        return getattr(importlib.import_module("dopcbf_gym.agents.highway_driver"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
