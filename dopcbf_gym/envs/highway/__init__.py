"""highway-env traffic on a graded road, HighwayEnv-style: one module each for the configuration,
the ego vehicle, the action, the observation and the env (``dopcbf_gym/HighwayGraded-v0``)."""

from dopcbf_gym.envs.highway.action import GradedLongitudinalAction
from dopcbf_gym.envs.highway.config import ACTION_MAPPINGS, GRADED_KEYS, OBSERVATIONS, HighwayGradedConfig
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
]
