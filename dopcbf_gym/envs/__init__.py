"""Environments of dopcbf-gym."""

from dopcbf_gym.envs.graded_acc import GradedACCConfig, GradedACCEnv, LeaderConfig, RewardConfig, reward_terms

__all__ = ["GradedACCConfig", "GradedACCEnv", "LeaderConfig", "RewardConfig", "reward_terms"]
