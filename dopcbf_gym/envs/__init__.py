"""Environments of dopcbf-gym: the graded-road ACC env, its leaders and its reward."""

from dopcbf_gym.envs.acc_config import ENV_PRESETS, GradedACCConfig, safe_start_gap
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.envs.leaders import LEADER_KINDS, LeaderConfig, LeaderPlan, hwfet_trace
from dopcbf_gym.envs.rewards import RewardConfig, RewardTerms, reward_terms

__all__ = [
    "ENV_PRESETS",
    "LEADER_KINDS",
    "GradedACCConfig",
    "GradedACCEnv",
    "LeaderConfig",
    "LeaderPlan",
    "RewardConfig",
    "RewardTerms",
    "hwfet_trace",
    "reward_terms",
    "safe_start_gap",
]
