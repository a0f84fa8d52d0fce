r"""The cost side of PPO-Lagrangian on stable-baselines3: a policy with a cost critic, a buffer with costs.

- :class:`CostActorCriticPolicy`: SB3's ``ActorCriticPolicy`` (actor and reward critic untouched)
  plus a cost critic $V_C$ (``cost_value_net``) that the policy's optimiser also holds;
- :class:`CostRolloutBuffer`: SB3's ``RolloutBuffer`` plus the per-step costs, $V_C$ of the
  stored observations, and the cost GAE / TD($\lambda$) cost returns (:func:`gae`, SB3's
  recursion). Its minibatches (:class:`CostRolloutBufferSamples`) are SB3's plus the cost fields,
  so SB3's ``PPO.train`` reads them unchanged.

Importing this module imports torch and stable-baselines3.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Mapping, Sequence
from functools import partial
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn

#: the buffer's cost arrays, (n_steps, n_envs) until SB3's ``get()`` flattens them with the others
COST_ARRAYS = ("costs", "cost_values", "cost_returns", "cost_advantages", "reward_advantages")


class CostActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` plus a cost critic $V_C$ (``cost_value_net``).

    The actor (``mlp_extractor.policy_net``, ``action_net``, ``log_std``) and the reward critic are
    SB3's, untouched, so code that reads a PPO actor reads this one. ``cost_value_net`` is its own
    MLP on the critic's observation features, with the value net's hidden sizes (``net_arch["vf"]``,
    or ``net_arch`` when it is a list) and activation, and a linear output; orthogonal init like the
    value net (hidden gain sqrt(2), output gain 1) when ``ortho_init``. Its parameters are in
    ``self.optimizer`` and in the policy's state dict, so saving/loading keeps them.
    """

    cost_value_net: nn.Sequential

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        if isinstance(self.net_arch, dict):
            sizes = [int(h) for h in self.net_arch.get("vf", [])]
        else:
            sizes = [int(h) for h in self.net_arch]
        layers: list[nn.Module] = []
        last = self.features_dim
        for size in sizes:
            layers += [nn.Linear(last, size), self.activation_fn()]
            last = size
        layers.append(nn.Linear(last, 1))
        self.cost_value_net = nn.Sequential(*layers).to(self.device)
        if self.ortho_init:
            for layer in layers[:-1]:
                layer.apply(partial(self.init_weights, gain=np.sqrt(2)))
            layers[-1].apply(partial(self.init_weights, gain=1.0))
        # the optimizer built by super() does not know the cost critic: rebuild it over all parameters
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def predict_cost_values(self, obs: PyTorchObs) -> th.Tensor:
        """Estimated cost values $V_C(s)$, shape ``(batch, 1)`` (as ``predict_values``)."""
        features = BasePolicy.extract_features(self, obs, self.vf_features_extractor)
        return self.cost_value_net(features)


class CostRolloutBufferSamples(NamedTuple):
    """SB3's ``RolloutBufferSamples`` (same fields, same order) plus the cost fields."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_cost_values: th.Tensor
    cost_advantages: th.Tensor
    cost_returns: th.Tensor


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> np.ndarray:
    """GAE($\\lambda$) over a ``(n_steps, n_envs)`` rollout: the recursion of SB3's ``RolloutBuffer``."""
    adv = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam = np.zeros(rewards.shape[1], dtype=np.float32)
    for step in reversed(range(rewards.shape[0])):
        if step == rewards.shape[0] - 1:
            next_non_terminal, next_values = 1.0 - dones.astype(np.float32), last_values
        else:
            next_non_terminal, next_values = 1.0 - episode_starts[step + 1], values[step + 1]
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        adv[step] = last_gae_lam
    return adv


class CostRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` plus per-step costs, cost values, cost returns and cost advantages.

    SB3's ``collect_rollouts`` calls ``add`` without a cost: the algorithm hands the step's costs
    (one per env, already bootstrapped on time-limit truncation) to :meth:`stage_costs` first, and
    ``add`` stores them in the row it fills (``add(..., cost=...)`` passes them directly). After
    the rollout, :meth:`compute_cost_returns_and_advantage` takes $V_C$ of the stored observations
    and of the last ones. ``compute_returns_and_advantage`` (SB3's, called by ``collect_rollouts``)
    also keeps the reward GAE in ``reward_advantages``: ``advantages``, which the PPO loss reads,
    is the algorithm's to overwrite with the combined advantage. ``get`` flattens the cost arrays
    with SB3's and yields :class:`CostRolloutBufferSamples`.
    """

    costs: np.ndarray
    cost_values: np.ndarray
    cost_returns: np.ndarray
    cost_advantages: np.ndarray
    reward_advantages: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        gae_lambda: float = 1,
        gamma: float = 0.99,
        n_envs: int = 1,
        cost_gamma: float | None = None,
        cost_gae_lambda: float | None = None,
    ):
        if isinstance(observation_space, spaces.Dict):
            raise TypeError("CostRolloutBuffer does not support Dict observation spaces")
        self.cost_gamma = float(gamma if cost_gamma is None else cost_gamma)
        self.cost_gae_lambda = float(gae_lambda if cost_gae_lambda is None else cost_gae_lambda)
        self._staged_costs: np.ndarray | None = None
        super().__init__(buffer_size, observation_space, action_space, device, gae_lambda, gamma, n_envs)

    def reset(self) -> None:
        for name in COST_ARRAYS:
            setattr(self, name, np.zeros((self.buffer_size, self.n_envs), dtype=np.float32))
        self._staged_costs = None
        super().reset()

    def stage_costs(self, costs: np.ndarray) -> None:
        """The costs of the step that the next ``add`` stores (one per env)."""
        self._staged_costs = np.asarray(costs, dtype=np.float32).reshape(self.n_envs)

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor,
        log_prob: th.Tensor,
        cost: np.ndarray | None = None,
    ) -> None:
        if cost is not None:
            self.stage_costs(cost)
        if self._staged_costs is None:
            raise ValueError("CostRolloutBuffer.add needs the step's costs: stage_costs(costs) or add(..., cost=...)")
        self.costs[self.pos] = self._staged_costs  # the row super().add fills, before it advances pos
        self._staged_costs = None
        super().add(obs, action, reward, episode_start, value, log_prob)

    def compute_returns_and_advantage(self, last_values: th.Tensor, dones: np.ndarray) -> None:
        super().compute_returns_and_advantage(last_values, dones)
        self.reward_advantages = self.advantages.copy()

    def compute_cost_returns_and_advantage(
        self, cost_values: np.ndarray | th.Tensor, last_cost_values: np.ndarray | th.Tensor, dones: np.ndarray
    ) -> None:
        """Cost GAE and TD($\\lambda$) cost returns from $V_C$ of the stored and of the last observations."""
        shape = (self.buffer_size, self.n_envs)
        self.cost_values = _numpy(cost_values).reshape(shape).astype(np.float32)
        last = _numpy(last_cost_values).reshape(self.n_envs)
        self.cost_advantages = gae(
            self.costs, self.cost_values, self.episode_starts, last, dones, self.cost_gamma, self.cost_gae_lambda
        )
        self.cost_returns = self.cost_advantages + self.cost_values

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:  # type: ignore[override]
        if not self.generator_ready:  # flatten the cost arrays as super() flattens its own, once
            for name in COST_ARRAYS:
                setattr(self, name, self.swap_and_flatten(getattr(self, name)))
        yield from super().get(batch_size)  # type: ignore[misc]

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> CostRolloutBufferSamples:
        cost = (self.cost_values, self.cost_advantages, self.cost_returns)
        extra = tuple(self.to_torch(a[batch_inds].flatten()) for a in cost)
        return CostRolloutBufferSamples(*super()._get_samples(batch_inds, env), *extra)


def costs_from_infos(infos: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """The per-step costs ``info["cost"]`` of every env, or one clear error naming the env."""
    costs = np.empty(len(infos), dtype=np.float64)
    for i, info in enumerate(infos):
        if "cost" not in info:
            raise KeyError(
                f"PPOLag reads the per-step constraint cost from info['cost'], but env {i} returned an info "
                f"without it (keys: {sorted(info)}); the env must report info['cost'] on every step "
                "(e.g. 1.0 when the safety constraint is violated, else 0.0)"
            )
        try:
            c = float(info["cost"])
        except (TypeError, ValueError) as e:
            raise ValueError(f"info['cost'] of env {i} must be a real number, got {info['cost']!r}") from e
        if not math.isfinite(c):
            raise ValueError(f"info['cost'] of env {i} must be finite, got {c!r}")
        costs[i] = c
    return costs


def _numpy(x: np.ndarray | th.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, th.Tensor) else np.asarray(x)


__all__ = [
    "COST_ARRAYS",
    "CostActorCriticPolicy",
    "CostRolloutBuffer",
    "CostRolloutBufferSamples",
    "costs_from_infos",
    "gae",
]
