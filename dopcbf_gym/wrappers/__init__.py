"""Wrappers of dopcbf-gym."""

from dopcbf_gym.wrappers.safety_filter import LAYERS, SafetyFilter, ShieldedEnv, make_shielded_env

__all__ = ["LAYERS", "SafetyFilter", "ShieldedEnv", "make_shielded_env"]
