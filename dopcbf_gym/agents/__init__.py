"""Agents: the nominal CLF-CBF-QP cruise controller and PPO helpers."""
