"""Agents: the nominal CLF-CBF-QP cruise controller and PPO helpers.

:mod:`dopcbf_gym.agents.rl` (PPO training, policies, evaluation) imports torch and
stable-baselines3, so it is loaded on first use: ``from dopcbf_gym.agents import rl`` or
``dopcbf_gym.agents.evaluate`` both work, ``import dopcbf_gym`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

_RL_NAMES = (
    "make_env",
    "make_vec_env",
    "train",
    "configure_torch",
    "evaluate",
    "load_policy",
    "heldout_roads",
    "RandomPolicy",
    "SB3Policy",
    "EvalReport",
    "TrainConfig",
)


def __getattr__(name: str) -> Any:
    if name == "rl":
        return importlib.import_module("dopcbf_gym.agents.rl")
    if name in _RL_NAMES:
        return getattr(importlib.import_module("dopcbf_gym.agents.rl"), name)
    raise AttributeError(f"module 'dopcbf_gym.agents' has no attribute {name!r}")
