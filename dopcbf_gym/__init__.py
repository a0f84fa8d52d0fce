"""dopcbf-gym: the Disturbance-Observer-parameterised CBF safety filter as Gymnasium software.

``import dopcbf_gym`` registers the environments:

- ``dopcbf_gym/GradedACC-v0``: adaptive cruise control on a graded road (no filter), the
  ``"acc"`` env preset (random leaders, time-headway reward);
- ``dopcbf_gym/GradedACCPaper-v0``: the ``"paper"`` env preset (constant 20 m/s leader, speed tracking);
- ``dopcbf_gym/GradedACCShielded-v0``: the same, wrapped in the safety filter
  (``gym.make(..., layer="dopcbf")``; other keyword arguments go to the env);
- ``dopcbf_gym/HighwayGraded-v0``: highway-env traffic with a graded road.

``gym.make_vec("dopcbf_gym/GradedACC-v0", num_envs=N, vectorization_mode="vector_entry_point")``
gives the native batched engine.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.interface import EnvInterface, SafetyInterface
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.roads import ConstantGrade, FlatRoad, KnotRoad, RoadProfile, random_road, three_section_road
from dopcbf_gym.system import Barrier, DisturbedSystem, Gains
from dopcbf_gym.systems.acc import ACCSystem, CBFGains, DesignEnvelope
from dopcbf_gym.task import true_barrier

__version__ = "0.1.0"

MAX_EPISODE_STEPS = 1000  # 100 s at the default control period of 0.1 s
QUADROTOR_EPISODE_STEPS = 600  # 30 s at the quadrotor's control period of 0.05 s


def _register() -> None:
    if "dopcbf_gym/GradedACC-v0" not in registry:
        register(
            id="dopcbf_gym/GradedACC-v0",
            entry_point="dopcbf_gym.envs.graded_acc:GradedACCEnv",
            vector_entry_point="dopcbf_gym.vector.vector_env:GradedACCVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )
    if "dopcbf_gym/GradedACCPaper-v0" not in registry:
        register(
            id="dopcbf_gym/GradedACCPaper-v0",
            entry_point="dopcbf_gym.envs.graded_acc:GradedACCEnv",
            vector_entry_point="dopcbf_gym.vector.vector_env:GradedACCVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"env_preset": "paper"},
        )
    if "dopcbf_gym/GradedACCShielded-v0" not in registry:
        register(
            id="dopcbf_gym/GradedACCShielded-v0",
            entry_point="dopcbf_gym.wrappers.safety_filter:make_shielded_env",
            max_episode_steps=MAX_EPISODE_STEPS,
        )
    if "dopcbf_gym/QuadrotorWind-v0" not in registry:
        register(
            id="dopcbf_gym/QuadrotorWind-v0",
            entry_point="dopcbf_gym.envs.quadrotor:QuadrotorWindEnv",
            vector_entry_point="dopcbf_gym.vector.quadrotor_env:QuadrotorVectorEnv",
            max_episode_steps=QUADROTOR_EPISODE_STEPS,
        )
    if "dopcbf_gym/QuadrotorWindShielded-v0" not in registry:
        register(
            id="dopcbf_gym/QuadrotorWindShielded-v0",
            entry_point="dopcbf_gym.wrappers.safety_filter:make_shielded_quadrotor",
            max_episode_steps=QUADROTOR_EPISODE_STEPS,
        )
    if "dopcbf_gym/HighwayGraded-v0" not in registry:
        register(
            id="dopcbf_gym/HighwayGraded-v0",
            entry_point="dopcbf_gym.envs.highway:HighwayGradedEnv",
        )


_register()

__all__ = [
    "ACCModel",
    "ACCSystem",
    "Barrier",
    "CBFGains",
    "ConstantGrade",
    "DesignEnvelope",
    "DisturbedSystem",
    "EnvInterface",
    "Filter",
    "FilterConfig",
    "FlatRoad",
    "Gains",
    "KnotRoad",
    "LAYERS",
    "MAX_EPISODE_STEPS",
    "RoadProfile",
    "SafetyInterface",
    "VehicleParams",
    "random_road",
    "three_section_road",
    "true_barrier",
]
