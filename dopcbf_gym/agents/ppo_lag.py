r"""PPO-Lagrangian (PPOLag): constrained PPO on stable-baselines3, following OmniSafe's PPOLag.

## Problem

A constrained MDP: maximise the expected return subject to a limit on the expected *episode cost*

$$\max_\theta \; J_R(\pi_\theta) \quad \text{s.t.} \quad J_C(\pi_\theta) = \mathbb{E}_{\pi_\theta}\Big[\sum_{t=0}^{T-1} c_t\Big] \le d ,$$

where $c_t$ is the per-step cost the env reports as ``info["cost"]`` (for the graded-road ACC envs
$c_t = 1$ on a step with $h_{\text{true}} < 0$, so $J_C$ is the expected number of violating steps per
episode) and $d$ is ``cost_limit`` (same unit as $J_C$: cost per episode, undiscounted, as
OmniSafe's ``cost_limit``). The Lagrangian relaxation is the saddle-point problem

$$\min_{\lambda \ge 0} \max_\theta \; L(\theta, \lambda) = J_R(\pi_\theta) - \lambda \big(J_C(\pi_\theta) - d\big).$$

## One iteration (one rollout of ``n_steps * n_envs`` transitions)

1. **Multiplier (dual) step**, once per :meth:`PPOLag.train`, before the policy update, as OmniSafe's
   ``Lagrange.update_lagrange_multiplier(Jc)``: the loss $\ell(\lambda) = -\lambda(\hat J_C - d)$ gets one
   step of Adam or SGD (learning rate ``lambda_lr``), then $\lambda \leftarrow \mathrm{clip}(\lambda, 0,
   \lambda_{\max})$ (``lagrangian_upper_bound``, unbounded by default). With SGD this is plain projected
   dual ascent $\lambda \leftarrow \max(0, \lambda + \eta(\hat J_C - d))$: $\lambda$ grows while the
   constraint is violated and shrinks (to 0) while it holds. $\hat J_C$ is the mean cost of the episodes
   completed during the latest rollout (if none completed, the mean of the last ``stats_window_size``
   completed episodes; if there are none at all, the step is skipped). See :func:`lagrange_step`.
2. **Advantages**: reward GAE $A^R$ (``gamma``, ``gae_lambda``) with SB3's reward critic $V_R$, cost GAE
   $A^C$ (``cost_gamma``, ``cost_gae_lambda``) with a separate cost critic $V_C$
   (:class:`CostActorCriticPolicy`). Over the whole buffer, $A^R$ is standardised (if
   ``normalize_advantage``) and $A^C$ is centred -- OmniSafe's ``standardized_rew_adv`` /
   ``standardized_cost_adv`` and the "centre, but do not rescale" of Ray et al.'s reference code;
   ``standardize_cost_advantage=True`` also divides $A^C$ by its std. Then
   $$A = \frac{A^R - \lambda A^C}{1 + \lambda}.$$
   (With $A^R$ standardised, $\lambda$ has the unit 1/cost.)
3. **Policy/critic update**: SB3's PPO loop with the clipped surrogate on $A$ (no further per-minibatch
   advantage normalisation), plus ``vf_coef`` $\cdot$ MSE($V_R$, reward returns) $+$ ``cost_vf_coef``
   $\cdot$ MSE($V_C$, cost returns) $-$ ``ent_coef`` $\cdot$ entropy, in one loss and one optimiser step.

Time-limit truncation is bootstrapped for the cost exactly as SB3 does for the reward:
$c_T \leftarrow c_T + \gamma_c V_C(s_{\text{terminal}})$ when ``infos[i]["TimeLimit.truncated"]``.

## Logged (SB3 logger)

``lagrangian/multiplier``, ``lagrangian/ep_cost_mean`` ($\hat J_C$ used by the step),
``lagrangian/cost_limit``, ``train/cost_value_loss``, ``train/cost_explained_variance`` and
``rollout/ep_cost_mean`` (mean over the recent-episodes window).

## Usage

```python
from dopcbf_gym.agents.ppo_lag import PPOLag

model = PPOLag("MlpPolicy", vec_env, cost_limit=5.0, lambda_lr=0.035, n_steps=1024)
model.learn(100_000)
model.lagrangian_multiplier  # current lambda (float)
model.save("ppolag.zip"); model = PPOLag.load("ppolag.zip")  # lambda, its optimiser state and V_C kept
```

The actor is SB3's ``ActorCriticPolicy`` actor unchanged (``mlp_extractor.policy_net``, ``action_net``,
``log_std``), so code that extracts a PPO actor works on a PPOLag policy too.

## References

- J. Ji, J. Zhou, B. Zhang, J. Dai, X. Pan, R. Sun, W. Huang, Y. Geng, M. Liu, Y. Yang, "OmniSafe: An
  Infrastructure for Accelerating Safe Reinforcement Learning Research", *Journal of Machine Learning
  Research* 25(285):1-6, 2024 (``omnisafe/algorithms/on_policy/naive_lagrange/ppo_lag.py``,
  ``omnisafe/common/lagrange.py``).
- A. Ray, J. Achiam, D. Amodei, "Benchmarking Safe Exploration in Deep Reinforcement Learning", OpenAI, 2019
  (the Lagrangian PPO baseline of Safety Gym).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Generator, Mapping, Sequence
from functools import partial
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs, Schedule
from stable_baselines3.common.utils import explained_variance, obs_as_tensor, safe_mean
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch import nn
from torch.nn import functional as F

from dopcbf_gym import _validate as V

__all__ = [
    "LAMBDA_OPTIMIZERS",
    "CostActorCriticPolicy",
    "CostRolloutBuffer",
    "CostRolloutBufferSamples",
    "PPOLag",
    "combine_advantages",
    "init_lambda_state",
    "lagrange_step",
]

SelfPPOLag = TypeVar("SelfPPOLag", bound="PPOLag")

#: optimisers of the multiplier (the names of OmniSafe's ``lambda_optimizer`` that are supported)
LAMBDA_OPTIMIZERS = ("Adam", "SGD")
#: torch.optim.Adam defaults (OmniSafe builds the multiplier's Adam with them)
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


# ---------------------------------------------------------------------------------------
# the Lagrange multiplier
# ---------------------------------------------------------------------------------------
def init_lambda_state(optimizer: str = "Adam") -> dict[str, float]:
    """Fresh optimiser state of the multiplier: Adam's moments and step count; SGD has none."""
    V.choice("lambda_optimizer", optimizer, LAMBDA_OPTIMIZERS)
    return {"m": 0.0, "v": 0.0, "t": 0} if optimizer == "Adam" else {}


def lagrange_step(
    lmbda: float,
    jc: float,
    cost_limit: float,
    state: Mapping[str, float] | None,
    lr: float,
    optimizer: str = "Adam",
    upper_bound: float | None = None,
) -> tuple[float, dict[str, float]]:
    """One update of the Lagrange multiplier, as OmniSafe's ``Lagrange.update_lagrange_multiplier(Jc)``.

    The loss $\\ell(\\lambda) = -\\lambda (J_c - d)$ has the gradient $g = -(J_c - d)$; one step of
    ``optimizer`` (``"SGD"``: $\\lambda - \\eta g$; ``"Adam"``: torch's Adam with betas (0.9, 0.999),
    eps 1e-8, no weight decay, reproduced in plain floats) is taken and the result is clamped to
    $[0, \\text{upper\\_bound}]$ (``None``: no upper bound). Pure: ``state`` (from :func:`init_lambda_state`
    or a previous call; ``None`` = fresh) is not modified, the new state is returned.

    :param lmbda: current multiplier (>= 0)
    :param jc: measured mean episode cost $J_c$ (same unit as ``cost_limit``)
    :param cost_limit: the limit $d$ on the expected episode cost
    :return: ``(new_lambda, new_state)``
    """
    lmbda = V.nonnegative("lagrangian_multiplier", lmbda)
    jc = V.finite("Jc (mean episode cost)", jc)
    cost_limit = V.nonnegative("cost_limit", cost_limit)
    lr = V.positive("lambda_lr", lr)
    V.choice("lambda_optimizer", optimizer, LAMBDA_OPTIMIZERS)
    if upper_bound is not None:
        upper_bound = V.nonnegative("lagrangian_upper_bound", upper_bound)
    grad = -(jc - cost_limit)  # d/d(lambda) of -lambda * (Jc - cost_limit)
    if optimizer == "SGD":
        new = lmbda - lr * grad
        new_state: dict[str, float] = {}
    else:
        st = dict(state) if state else init_lambda_state("Adam")
        b1, b2 = ADAM_BETAS
        t = int(st.get("t", 0)) + 1
        m = b1 * float(st.get("m", 0.0)) + (1.0 - b1) * grad
        v = b2 * float(st.get("v", 0.0)) + (1.0 - b2) * grad * grad
        # torch.optim.Adam (single-tensor path): p -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps)
        bc1, bc2 = 1.0 - b1**t, 1.0 - b2**t
        new = lmbda - (lr / bc1) * m / (math.sqrt(v) / math.sqrt(bc2) + ADAM_EPS)
        new_state = {"m": m, "v": v, "t": t}
    new = max(0.0, new)  # lambda >= 0 (OmniSafe: clamp_(0, upper_bound))
    if upper_bound is not None:
        new = min(new, upper_bound)
    return float(new), new_state


def combine_advantages(
    adv_r: np.ndarray,
    adv_c: np.ndarray,
    lmbda: float,
    standardize_reward: bool = True,
    standardize_cost: bool = False,
) -> np.ndarray:
    """OmniSafe's PPOLag advantage: ``(A_R - lambda * A_C) / (1 + lambda)`` after the buffer-wide preprocessing.

    ``A_R`` is standardised over the whole buffer (``standardize_reward``), ``A_C`` is centred over the
    whole buffer and, with ``standardize_cost``, also divided by its std (population std + 1e-8, as
    OmniSafe's buffer). Shapes are kept; the result is float32.
    """
    lmbda = V.nonnegative("lagrangian_multiplier", lmbda)
    adv_r = np.asarray(adv_r, dtype=np.float64)
    adv_c = np.asarray(adv_c, dtype=np.float64)
    if adv_r.shape != adv_c.shape:
        raise ValueError(f"reward and cost advantages must have the same shape, got {adv_r.shape} and {adv_c.shape}")
    if standardize_reward:
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
    adv_c = adv_c - adv_c.mean()
    if standardize_cost:
        adv_c = adv_c / (adv_c.std() + 1e-8)
    return ((adv_r - lmbda * adv_c) / (1.0 + lmbda)).astype(np.float32)


# ---------------------------------------------------------------------------------------
# policy with a cost critic
# ---------------------------------------------------------------------------------------
class CostActorCriticPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` plus a cost critic $V_C$ (``cost_value_net``).

    The actor (``mlp_extractor.policy_net``, ``action_net``, ``log_std``) and the reward critic are
    SB3's, untouched. ``cost_value_net`` is its own MLP on the critic's observation features, with the
    hidden sizes of the value net (``net_arch["vf"]``, or ``net_arch`` when it is a list) and the value
    net's activation (``activation_fn``, Tanh by default), and a linear output; orthogonal init like the
    value net (hidden gain sqrt(2), output gain 1) when ``ortho_init``. Its parameters are in
    ``self.optimizer`` and in the policy's state dict, so saving/loading keeps them.
    """

    cost_value_net: nn.Sequential

    def _cost_hidden_sizes(self) -> list[int]:
        if isinstance(self.net_arch, dict):
            return [int(h) for h in self.net_arch.get("vf", [])]
        return [int(h) for h in self.net_arch]

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        layers: list[nn.Module] = []
        last = self.features_dim
        for size in self._cost_hidden_sizes():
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


# ---------------------------------------------------------------------------------------
# rollout buffer with costs
# ---------------------------------------------------------------------------------------
class CostRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_cost_values: th.Tensor
    cost_advantages: th.Tensor
    cost_returns: th.Tensor


def _gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> np.ndarray:
    """GAE(lambda) over a ``(n_steps, n_envs)`` rollout, the recursion of SB3's ``RolloutBuffer``."""
    n_steps = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam = 0.0
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            next_non_terminal = 1.0 - dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        adv[step] = last_gae_lam
    return adv


class CostRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` plus per-step costs, cost values, cost returns and cost advantages.

    ``add`` takes the step's ``cost`` (one per env, already bootstrapped on time-limit truncation) and
    the cost critic's ``cost_value``; :meth:`compute_cost_returns_and_advantage` runs the same GAE
    recursion as SB3's rewards with ``cost_gamma`` / ``cost_gae_lambda`` and keeps the reward advantages
    in ``reward_advantages`` (``advantages`` is what the PPO loss reads: PPOLag overwrites it with the
    combined advantage). ``get`` yields :class:`CostRolloutBufferSamples`.
    """

    costs: np.ndarray
    cost_values: np.ndarray
    cost_returns: np.ndarray
    cost_advantages: np.ndarray
    reward_advantages: np.ndarray

    _TENSOR_NAMES = (
        "observations", "actions", "values", "log_probs", "advantages", "returns",
        "cost_values", "cost_advantages", "cost_returns", "reward_advantages",
    )  # fmt: skip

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
        super().__init__(
            buffer_size, observation_space, action_space, device, gae_lambda=gae_lambda, gamma=gamma, n_envs=n_envs
        )

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs)
        self.costs = np.zeros(shape, dtype=np.float32)
        self.cost_values = np.zeros(shape, dtype=np.float32)
        self.cost_returns = np.zeros(shape, dtype=np.float32)
        self.cost_advantages = np.zeros(shape, dtype=np.float32)
        self.reward_advantages = np.zeros(shape, dtype=np.float32)
        super().reset()

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor,
        log_prob: th.Tensor,
        cost: np.ndarray | None = None,
        cost_value: th.Tensor | None = None,
    ) -> None:
        if cost is None or cost_value is None:
            raise ValueError("CostRolloutBuffer.add needs cost= and cost_value= (one per env)")
        # written at self.pos before super().add advances it
        self.costs[self.pos] = np.asarray(cost, dtype=np.float32).reshape(self.n_envs)
        self.cost_values[self.pos] = cost_value.clone().cpu().numpy().flatten()
        super().add(obs, action, reward, episode_start, value, log_prob)

    def compute_cost_returns_and_advantage(self, last_cost_values: th.Tensor, dones: np.ndarray) -> None:
        """Cost GAE and TD(lambda) cost returns (``cost_returns = cost_advantages + cost_values``).

        Call after SB3's ``compute_returns_and_advantage`` (it also snapshots the reward advantages).
        """
        last = last_cost_values.clone().cpu().numpy().flatten()
        self.cost_advantages = _gae(
            self.costs, self.cost_values, self.episode_starts, last, dones, self.cost_gamma, self.cost_gae_lambda
        )
        self.cost_returns = self.cost_advantages + self.cost_values
        self.reward_advantages = self.advantages.copy()

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:  # type: ignore[override]
        assert self.full, ""
        indices = np.random.permutation(self.buffer_size * self.n_envs)
        # Prepare the data (SB3: flatten (n_steps, n_envs) -> (n_steps * n_envs) once)
        if not self.generator_ready:
            for tensor in self._TENSOR_NAMES:
                self.__dict__[tensor] = self.swap_and_flatten(self.__dict__[tensor])
            self.generator_ready = True
        if batch_size is None:
            batch_size = self.buffer_size * self.n_envs
        start_idx = 0
        while start_idx < self.buffer_size * self.n_envs:
            yield self._get_samples(indices[start_idx : start_idx + batch_size])
            start_idx += batch_size

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> CostRolloutBufferSamples:
        data = (
            self.observations[batch_inds],
            self.actions[batch_inds].astype(np.float32, copy=False),
            self.values[batch_inds].flatten(),
            self.log_probs[batch_inds].flatten(),
            self.advantages[batch_inds].flatten(),
            self.returns[batch_inds].flatten(),
            self.cost_values[batch_inds].flatten(),
            self.cost_advantages[batch_inds].flatten(),
            self.cost_returns[batch_inds].flatten(),
        )
        return CostRolloutBufferSamples(*tuple(map(self.to_torch, data)))


# ---------------------------------------------------------------------------------------
# the algorithm
# ---------------------------------------------------------------------------------------
class PPOLag(PPO):
    """PPO-Lagrangian: SB3's PPO with a cost critic and a Lagrange multiplier (see the module docstring).

    All of ``stable_baselines3.PPO``'s arguments, plus (keyword):

    :param cost_limit: limit $d$ on the expected episode cost $\\mathbb{E}[\\sum_t c_t]$ (>= 0), with
        $c_t$ = ``info["cost"]``
    :param lagrangian_multiplier_init: initial $\\lambda$ (>= 0)
    :param lambda_lr: learning rate of the multiplier's optimiser (> 0)
    :param lambda_optimizer: ``"Adam"`` or ``"SGD"`` (plain, no momentum)
    :param lagrangian_upper_bound: $\\lambda_{\\max}$ (``None``: unbounded)
    :param cost_gamma: discount of the cost critic / cost GAE (default: ``gamma``)
    :param cost_gae_lambda: GAE lambda of the cost advantage (default: ``gae_lambda``)
    :param cost_vf_coef: weight of the cost-critic MSE in the loss
    :param standardize_cost_advantage: also divide the (centred) cost advantage by its std (OmniSafe
        and Ray et al. only centre it: ``False``)

    ``normalize_advantage`` means buffer-wide standardisation of the reward advantage (OmniSafe's
    ``standardized_rew_adv``); there is no per-minibatch normalisation. Attributes:
    ``lagrangian_multiplier`` (float), ``ep_cost_buffer`` (costs of the recent completed episodes),
    ``last_ep_cost_mean`` ($\\hat J_C$ of the last multiplier step, or ``None``).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": CostActorCriticPolicy}
    rollout_buffer: CostRolloutBuffer
    policy: CostActorCriticPolicy

    def __init__(
        self,
        policy: str | type[CostActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 2048,
        batch_size: int = 64,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        rollout_buffer_class: type[RolloutBuffer] | None = None,
        rollout_buffer_kwargs: dict[str, Any] | None = None,
        target_kl: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        *,
        cost_limit: float = 25.0,
        lagrangian_multiplier_init: float = 0.001,
        lambda_lr: float = 0.035,
        lambda_optimizer: str = "Adam",
        lagrangian_upper_bound: float | None = None,
        cost_gamma: float | None = None,
        cost_gae_lambda: float | None = None,
        cost_vf_coef: float = 0.5,
        standardize_cost_advantage: bool = False,
        _init_setup_model: bool = True,
    ):
        # validate the constrained-RL arguments before anything heavy (env wrapping, networks)
        self.cost_limit = V.nonnegative("cost_limit", cost_limit)
        lam0 = V.nonnegative("lagrangian_multiplier_init", lagrangian_multiplier_init)
        self.lambda_lr = V.positive("lambda_lr", lambda_lr)
        if not isinstance(lambda_optimizer, str):
            raise TypeError(f"lambda_optimizer must be a str, got {lambda_optimizer!r}")
        self.lambda_optimizer = V.choice("lambda_optimizer", lambda_optimizer, LAMBDA_OPTIMIZERS)
        if lagrangian_upper_bound is not None:
            lagrangian_upper_bound = V.positive("lagrangian_upper_bound", lagrangian_upper_bound)
            if lam0 > lagrangian_upper_bound:
                raise ValueError(
                    f"lagrangian_multiplier_init must be <= lagrangian_upper_bound, "
                    f"got {lagrangian_multiplier_init!r} > {lagrangian_upper_bound!r}"
                )
        self.lagrangian_upper_bound = lagrangian_upper_bound
        gamma_c = V.finite("gamma", gamma) if cost_gamma is None else V.finite("cost_gamma", cost_gamma)
        lam_c = V.finite("gae_lambda", gae_lambda) if cost_gae_lambda is None else V.finite("cost_gae_lambda", cost_gae_lambda)  # fmt: skip
        for name, x in (("cost_gamma", gamma_c), ("cost_gae_lambda", lam_c)):
            if not 0.0 <= x <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {x!r}")
        self.cost_gamma = gamma_c
        self.cost_gae_lambda = lam_c
        self.cost_vf_coef = V.nonnegative("cost_vf_coef", cost_vf_coef)
        if not isinstance(standardize_cost_advantage, bool):
            raise TypeError(f"standardize_cost_advantage must be a bool, got {standardize_cost_advantage!r}")
        self.standardize_cost_advantage = standardize_cost_advantage
        self.lagrangian_multiplier_init = lam0
        self.lagrangian_multiplier = lam0
        self._lambda_state: dict[str, float] = init_lambda_state(self.lambda_optimizer)
        self.last_ep_cost_mean: float | None = None
        self.ep_cost_buffer: deque[float] | None = None
        self._episode_costs: np.ndarray | None = None  # running cost of each env's current episode
        self._rollout_ep_costs: list[float] = []  # costs of the episodes completed in the latest rollout

        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=rollout_buffer_class,
            rollout_buffer_kwargs=rollout_buffer_kwargs,
            target_kl=target_kl,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if not (isinstance(self.policy_class, type) and issubclass(self.policy_class, CostActorCriticPolicy)):
            raise TypeError(f"PPOLag needs a CostActorCriticPolicy (policy='MlpPolicy'), got {self.policy_class!r}")
        if _init_setup_model:
            self._setup_model()

    # -- setup ---------------------------------------------------------------------------
    def _setup_model(self) -> None:
        if self.rollout_buffer_class is None:
            self.rollout_buffer_class = CostRolloutBuffer
        if not issubclass(self.rollout_buffer_class, CostRolloutBuffer):
            raise TypeError(f"PPOLag needs a CostRolloutBuffer, got rollout_buffer_class={self.rollout_buffer_class!r}")
        if not issubclass(self.policy_class, CostActorCriticPolicy):
            raise TypeError(f"PPOLag needs a CostActorCriticPolicy, got {self.policy_class!r}")
        super()._setup_model()
        self.rollout_buffer.cost_gamma = self.cost_gamma
        self.rollout_buffer.cost_gae_lambda = self.cost_gae_lambda

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        env_reset = reset_num_timesteps or self._last_obs is None  # super() resets the env exactly then
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if self.ep_cost_buffer is None or reset_num_timesteps:  # as SB3's ep_info_buffer
            self.ep_cost_buffer = deque(maxlen=self._stats_window_size)
        if env_reset or self._episode_costs is None or len(self._episode_costs) != self.n_envs:
            self._episode_costs = np.zeros(self.n_envs, dtype=np.float64)
        return out

    # -- rollouts ------------------------------------------------------------------------
    @staticmethod
    def _costs_from_infos(infos: Sequence[Mapping[str, Any]]) -> np.ndarray:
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

    def _update_cost_buffer(self, costs: np.ndarray, dones: np.ndarray) -> None:
        """Accumulate each env's episode cost; on done, record it (recent window and this rollout)."""
        assert self._episode_costs is not None and self.ep_cost_buffer is not None
        self._episode_costs += costs
        for i in np.flatnonzero(dones):
            ep_cost = float(self._episode_costs[i])
            self.ep_cost_buffer.append(ep_cost)
            self._rollout_ep_costs.append(ep_cost)
            self._episode_costs[i] = 0.0

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """SB3's ``OnPolicyAlgorithm.collect_rollouts`` plus the cost bookkeeping (costs, V_C, episode costs)."""
        assert self._last_obs is not None, "No previous observation was provided"
        assert isinstance(rollout_buffer, CostRolloutBuffer), "PPOLag needs a CostRolloutBuffer"
        if self._episode_costs is None or self.ep_cost_buffer is None:  # collect_rollouts outside learn()
            self._episode_costs = np.zeros(env.num_envs, dtype=np.float64)
            self.ep_cost_buffer = deque(maxlen=self._stats_window_size)
        # Switch to eval mode (this affects batch norm / dropout)
        self.policy.set_training_mode(False)

        n_steps = 0
        rollout_buffer.reset()
        self._rollout_ep_costs = []
        # Sample new weights for the state dependent exploration
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)

        callback.on_rollout_start()

        while n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                # Sample a new noise matrix
                self.policy.reset_noise(env.num_envs)

            with th.no_grad():
                # Convert to pytorch tensor or to TensorDict
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                actions, values, log_probs = self.policy(obs_tensor)
                cost_values = self.policy.predict_cost_values(obs_tensor)
            actions = actions.cpu().numpy()

            # Rescale and perform action
            clipped_actions = actions

            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    # Unscale the actions to match env bounds
                    # if they were previously squashed (scaled in [-1, 1])
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    # Otherwise, clip the actions to avoid out of bound error
                    # as we are sampling from an unbounded Gaussian distribution
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)

            new_obs, rewards, dones, infos = env.step(clipped_actions)
            costs = self._costs_from_infos(infos)  # raw per-step costs (raises if an env reports none)

            self.num_timesteps += env.num_envs

            # Give access to local variables
            callback.update_locals(locals())
            if not callback.on_step():
                return False

            self._update_info_buffer(infos, dones)
            self._update_cost_buffer(costs, dones)  # episode costs from the raw costs (before bootstrapping)
            n_steps += 1

            if isinstance(self.action_space, spaces.Discrete):
                # Reshape in case of discrete action
                actions = actions.reshape(-1, 1)

            # Handle timeout by bootstrapping with value function (SB3, GitHub issue #633), for the
            # reward critic and, the same way, for the cost critic
            buffer_costs = costs.copy()
            for idx, done in enumerate(dones):
                if (
                    done
                    and infos[idx].get("terminal_observation") is not None
                    and infos[idx].get("TimeLimit.truncated", False)
                ):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.no_grad():
                        terminal_value = self.policy.predict_values(terminal_obs)[0]
                        terminal_cost_value = self.policy.predict_cost_values(terminal_obs)[0]
                    rewards[idx] += self.gamma * terminal_value
                    buffer_costs[idx] += self.cost_gamma * float(terminal_cost_value.item())

            rollout_buffer.add(
                self._last_obs,  # type: ignore[arg-type]
                actions,
                rewards,
                self._last_episode_starts,  # type: ignore[arg-type]
                values,
                log_probs,
                cost=buffer_costs,
                cost_value=cost_values,
            )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

        with th.no_grad():
            # Compute value for the last timestep
            last_obs_tensor = obs_as_tensor(new_obs, self.device)  # type: ignore[arg-type]
            values = self.policy.predict_values(last_obs_tensor)
            last_cost_values = self.policy.predict_cost_values(last_obs_tensor)

        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
        rollout_buffer.compute_cost_returns_and_advantage(last_cost_values=last_cost_values, dones=dones)

        callback.update_locals(locals())

        callback.on_rollout_end()

        return True

    # -- the multiplier ------------------------------------------------------------------
    def _episode_cost_estimate(self) -> float | None:
        """$\\hat J_C$: mean cost of the episodes completed in the latest rollout, else of the recent window."""
        if self._rollout_ep_costs:
            return float(np.mean(self._rollout_ep_costs))
        if self.ep_cost_buffer:
            return float(np.mean(self.ep_cost_buffer))
        return None

    def update_lagrange_multiplier(self) -> float | None:
        """One multiplier step (:func:`lagrange_step`) with $\\hat J_C$; returns the $\\hat J_C$ used (``None``: skipped)."""
        jc = self._episode_cost_estimate()
        self.last_ep_cost_mean = jc
        if jc is not None:
            self.lagrangian_multiplier, self._lambda_state = lagrange_step(
                self.lagrangian_multiplier,
                jc,
                self.cost_limit,
                self._lambda_state,
                self.lambda_lr,
                self.lambda_optimizer,
                self.lagrangian_upper_bound,
            )
            self.logger.record("lagrangian/ep_cost_mean", jc)
        self.logger.record("lagrangian/multiplier", self.lagrangian_multiplier)
        self.logger.record("lagrangian/cost_limit", self.cost_limit)
        return jc

    # -- the update ----------------------------------------------------------------------
    def train(self) -> None:
        """Multiplier step, then SB3's PPO update on the combined advantage, plus the cost-critic loss."""
        # 1. dual step first, so this update uses the new lambda (OmniSafe's PPOLag._update)
        self.update_lagrange_multiplier()
        lmbda = self.lagrangian_multiplier

        # 2. combined advantage, written into the buffer's ``advantages`` that the loss reads. The
        # preprocessing is buffer-wide (OmniSafe's buffer.get): reward advantage standardised (when
        # normalize_advantage), cost advantage centred. SB3's *per-minibatch* normalisation is NOT
        # applied below: re-standardising the combined advantage per minibatch would remove the
        # 1 / (1 + lambda) scale and replace the buffer-wide statistics by noisy minibatch ones, which
        # is not OmniSafe's objective. ``reward_advantages`` keeps the raw reward GAE, so this is
        # idempotent (the arrays may already be flattened by an earlier get(): the ops are elementwise).
        buf = self.rollout_buffer
        buf.advantages = combine_advantages(
            buf.reward_advantages,
            buf.cost_advantages,
            lmbda,
            standardize_reward=self.normalize_advantage,
            standardize_cost=self.standardize_cost_advantage,
        ).reshape(buf.reward_advantages.shape)

        # 3. SB3's PPO.train loop (stable-baselines3 2.x), with the cost value loss added
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update optimizer learning rate
        self._update_learning_rate(self.policy.optimizer)
        # Compute current clip range
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        # Optional: clip range for the value function
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]

        entropy_losses = []
        pg_losses, value_losses, cost_value_losses = [], [], []
        clip_fractions = []

        continue_training = True
        # train for n_epochs epochs
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            # Do a complete pass on the rollout buffer
            for rollout_data in buf.get(self.batch_size):
                actions = rollout_data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    # Convert discrete action from float to long
                    actions = rollout_data.actions.long().flatten()

                values, log_prob, entropy = self.policy.evaluate_actions(rollout_data.observations, actions)
                values = values.flatten()
                cost_values = self.policy.predict_cost_values(rollout_data.observations).flatten()
                # combined advantage, already preprocessed buffer-wide (no per-minibatch normalisation)
                advantages = rollout_data.advantages

                # ratio between old and new policy, should be one at the first iteration
                ratio = th.exp(log_prob - rollout_data.old_log_prob)

                # clipped surrogate loss
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()

                # Logging
                pg_losses.append(policy_loss.item())
                clip_fraction = th.mean((th.abs(ratio - 1) > clip_range).float()).item()
                clip_fractions.append(clip_fraction)

                if self.clip_range_vf is None:
                    # No clipping
                    values_pred = values
                else:
                    # Clip the difference between old and new value
                    # NOTE: this depends on the reward scaling
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                # Value loss using the TD(gae_lambda) target
                value_loss = F.mse_loss(rollout_data.returns, values_pred)
                value_losses.append(value_loss.item())
                # Cost value loss using the TD(cost_gae_lambda) target (not clipped: clip_range_vf is
                # in reward units)
                cost_value_loss = F.mse_loss(rollout_data.cost_returns, cost_values)
                cost_value_losses.append(cost_value_loss.item())

                # Entropy loss favor exploration
                if entropy is None:
                    # Approximate entropy when no analytical form
                    entropy_loss = -th.mean(-log_prob)
                else:
                    entropy_loss = -th.mean(entropy)

                entropy_losses.append(entropy_loss.item())

                loss = (
                    policy_loss
                    + self.ent_coef * entropy_loss
                    + self.vf_coef * value_loss
                    + self.cost_vf_coef * cost_value_loss
                )

                # Calculate approximate form of reverse KL Divergence for early stopping
                # see issue #417: https://github.com/DLR-RM/stable-baselines3/issues/417
                # and discussion in PR #419: https://github.com/DLR-RM/stable-baselines3/pull/419
                # and Schulman blog: http://joschu.net/blog/kl-approx.html
                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)

                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break

                # Optimization step
                self.policy.optimizer.zero_grad()
                loss.backward()
                # Clip grad norm
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()

            self._n_updates += 1
            if not continue_training:
                break

        explained_var = explained_variance(buf.values.flatten(), buf.returns.flatten())
        cost_explained_var = explained_variance(buf.cost_values.flatten(), buf.cost_returns.flatten())

        # Logs
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        self.logger.record("train/cost_value_loss", np.mean(cost_value_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/cost_explained_variance", cost_explained_var)
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if self.clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)

    def dump_logs(self, iteration: int = 0) -> None:
        if self.ep_cost_buffer:
            self.logger.record("rollout/ep_cost_mean", safe_mean(list(self.ep_cost_buffer)))
        super().dump_logs(iteration)

    def learn(
        self: SelfPPOLag,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PPOLag",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPPOLag:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
