r"""PPO-Lagrangian (PPOLag) and PID-Lagrangian: constrained PPO on stable-baselines3, as OmniSafe's PPOLag / CPPOPID.

## Problem

A constrained MDP: maximise the return $J_R(\pi_\theta)$ subject to $J_C(\pi_\theta) = \mathbb{E}[\sum_t c_t] \le d$,
with $c_t$ = ``info["cost"]`` (for the ACC envs 1 on a step with $h_{\text{true}} < 0$: $J_C$ counts the
violating steps per episode) and $d$ = ``cost_limit`` (per episode, undiscounted, as OmniSafe's), through
the saddle point $\min_{\lambda \ge 0} \max_\theta J_R - \lambda (J_C - d)$.

## One iteration (one rollout of ``n_steps * n_envs`` transitions)

1. **Rollout**: SB3's ``collect_rollouts``, unchanged. The hook :meth:`PPOLag._update_info_buffer`, which
   SB3 calls once per env step with the step's ``infos``, reads ``info["cost"]``, keeps each env's
   running episode cost, and hands the step's costs to the buffer (:class:`CostRolloutBuffer`),
   bootstrapped at time-limit truncation exactly as SB3 bootstraps the reward:
   $c_T \leftarrow c_T + \gamma_c V_C(s_{\text{terminal}})$ when ``infos[i]["TimeLimit.truncated"]``.
   After the rollout, $V_C$ of the stored observations (one batched pass) gives the cost GAE $A^C$
   (``cost_gamma``, ``cost_gae_lambda``) beside SB3's reward GAE $A^R$.
2. **Multiplier**, once per :meth:`PPOLag.train`, before the policy update: $\hat J_C$ is
   (``cost_estimate="episodes"``, OmniSafe's) the mean cost of the episodes completed during the
   rollout (if none completed, of the last ``stats_window_size`` completed episodes), or
   (``"rollout"``) the rollout's mean cost per step times the mean length of the recent episodes:
   the current policy's cost, also when the rollout is much shorter than an episode (a completed
   episode's cost mixes the policies of every rollout it spanned). Without any completed episode
   the step is skipped. The multiplier law
   (``multiplier="gradient"``: OmniSafe's gradient step; ``"pid"``: the PID Lagrangian; see
   :mod:`dopcbf_gym.agents.lagrangian`) gives the new $\lambda$.
3. **Advantage**: over the whole buffer $A^R$ is standardised (if ``normalize_advantage``) and $A^C$
   centred (OmniSafe's ``standardized_rew_adv`` / ``standardized_cost_adv``), then
   $A = (A^R - \lambda A^C)/(1 + \lambda)$ is written into the buffer's ``advantages``.
4. **Update**: SB3's ``PPO.train``, unchanged, on $A$ -- with its per-minibatch advantage normalisation
   switched off for the call (it would remove the $1/(1+\lambda)$ scale) -- then the cost critic's own
   pass: ``n_epochs`` x minibatches of ``cost_vf_coef`` $\cdot$ MSE($V_C$, cost returns), with the
   policy's optimiser (the cost critic shares no parameter with the actor or the reward critic, so
   these steps move only $V_C$) and its own gradient clipping at ``max_grad_norm``.

## Logged (SB3 logger)

``lagrangian/multiplier``, ``lagrangian/ep_cost_mean`` ($\hat J_C$ used by the step),
``lagrangian/cost_limit`` (with ``multiplier="pid"`` also ``lagrangian/pid_p``, ``pid_i``, ``pid_d``),
``train/cost_value_loss``, ``train/cost_explained_variance`` and ``rollout/ep_cost_mean`` (mean over
the recent-episodes window).

## Usage

``PPOLag("MlpPolicy", vec_env, cost_limit=25.0)`` (``multiplier="pid"`` for PID-Lagrangian), ``learn``,
``save`` / ``PPOLag.load`` (lambda, its law's state and $V_C$ kept); ``lagrangian_multiplier`` is the
current lambda. The actor is SB3's ``ActorCriticPolicy`` actor unchanged (``mlp_extractor.policy_net``,
``action_net``, ``log_std``), so code that extracts a PPO actor works on a PPOLag policy too.

References: OmniSafe (Ji et al., JMLR 25(285), 2024: ``naive_lagrange/ppo_lag.py``, ``common/lagrange.py``,
``common/pid_lagrange.py``); Stooke, Achiam & Abbeel, ICML 2020 (PID Lagrangian); Ray, Achiam & Amodei,
2019 (the Lagrangian PPO baseline of Safety Gym).
"""

from __future__ import annotations

from collections import deque
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import explained_variance, obs_as_tensor, safe_mean
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.cost_critic import (
    CostActorCriticPolicy,
    CostRolloutBuffer,
    CostRolloutBufferSamples,
    costs_from_infos,
)
from dopcbf_gym.agents.lagrangian import (
    COST_ESTIMATE_DEFAULTS,
    LAMBDA_OPTIMIZERS,
    MULTIPLIERS,
    GradientMultiplier,
    Multiplier,
    PIDMultiplier,
    combine_advantages,
    init_lambda_state,
    lagrange_step,
    make_multiplier,
)

#: how the multiplier measures the episode cost (``PPOLag(cost_estimate=...)``)
COST_ESTIMATES = ("episodes", "rollout")
#: what a model file of the earlier PPOLag (one law, plain attributes) holds of its multiplier
_LEGACY_KEYS = (
    "cost_limit",
    "lagrangian_multiplier",
    "lambda_lr",
    "lambda_optimizer",
    "lagrangian_upper_bound",
    "_lambda_state",
)

__all__ = [
    "LAMBDA_OPTIMIZERS",
    "MULTIPLIERS",
    "CostActorCriticPolicy",
    "CostRolloutBuffer",
    "CostRolloutBufferSamples",
    "PPOLag",
    "combine_advantages",
    "init_lambda_state",
    "lagrange_step",
]


class PPOLag(PPO):
    """PPO-Lagrangian: SB3's PPO with a cost critic and a Lagrange multiplier (see the module docstring).

    All of ``stable_baselines3.PPO``'s arguments, plus (keyword):

    :param cost_limit: limit $d$ on the expected episode cost $\\mathbb{E}[\\sum_t c_t]$ (>= 0), with
        $c_t$ = ``info["cost"]``
    :param multiplier: the multiplier law, ``"gradient"`` (PPO-Lagrangian, algo ``ppo_lag``) or
        ``"pid"`` (PID-Lagrangian, algo ``ppo_pidlag``); see :mod:`dopcbf_gym.agents.lagrangian`
    :param lagrangian_multiplier_init: initial $\\lambda$ (>= 0; the PID law's initial integral)
    :param lagrangian_upper_bound: $\\lambda_{\\max}$ (``None``: unbounded)
    :param lambda_lr: ``"gradient"``: learning rate of the multiplier's optimiser (> 0; default 0.035)
    :param lambda_optimizer: ``"gradient"``: ``"Adam"`` (default) or ``"SGD"`` (plain, no momentum)
    :param pid_kp: ``"pid"``: proportional gain $K_P$ (>= 0; default 0.005)
    :param pid_ki: ``"pid"``: integral gain $K_I$ (>= 0; default 0.0005)
    :param pid_kd: ``"pid"``: derivative gain $K_D$ (>= 0; default 0.005)
    :param pid_d_delay: ``"pid"``: updates between the smoothed costs the derivative compares (>= 1; default 5)
    :param pid_p_ema_alpha: ``"pid"``: EMA factor of the error in [0, 1) (default 0.9)
    :param pid_d_ema_alpha: ``"pid"``: EMA factor of the cost for the derivative in [0, 1) (default 0.9)
    :param cost_gamma: discount of the cost critic / cost GAE (default: ``gamma``)
    :param cost_gae_lambda: GAE lambda of the cost advantage (default: ``gae_lambda``)
    :param cost_vf_coef: weight of the cost-critic MSE in its loss
    :param cost_estimate: $\\hat J_C$ from the episodes completed in the rollout (``"episodes"``) or from the
        rollout's cost rate (``"rollout"``); see the module docstring. Default: the law's (``"episodes"`` for
        ``"gradient"``, ``"rollout"`` for ``"pid"``)
    :param standardize_cost_advantage: also divide the (centred) cost advantage by its std (OmniSafe
        and Ray et al. only centre it: ``False``)

    A law's argument given with the other law is a ``ValueError`` (``None``: the default).
    ``normalize_advantage`` means buffer-wide standardisation of the reward advantage (OmniSafe's
    ``standardized_rew_adv``); there is no per-minibatch normalisation. Attributes:
    ``lagrangian_multiplier`` (float), ``lagrange`` (the law with its state), ``ep_cost_buffer``
    (costs of the recent completed episodes), ``last_ep_cost_mean`` ($\\hat J_C$ of the last multiplier
    step, or ``None``).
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
        multiplier: str = "gradient",
        lagrangian_multiplier_init: float = 0.001,
        lagrangian_upper_bound: float | None = None,
        lambda_lr: float | None = None,
        lambda_optimizer: str | None = None,
        pid_kp: float | None = None,
        pid_ki: float | None = None,
        pid_kd: float | None = None,
        pid_d_delay: int | None = None,
        pid_p_ema_alpha: float | None = None,
        pid_d_ema_alpha: float | None = None,
        cost_gamma: float | None = None,
        cost_gae_lambda: float | None = None,
        cost_vf_coef: float = 0.5,
        cost_estimate: str | None = None,
        standardize_cost_advantage: bool = False,
        _init_setup_model: bool = True,
    ):
        # validate the constrained-RL arguments before anything heavy (env wrapping, networks)
        self.lagrange: Multiplier = make_multiplier(
            multiplier,
            cost_limit,
            lagrangian_multiplier_init,
            lagrangian_upper_bound,
            lambda_lr=lambda_lr,
            lambda_optimizer=lambda_optimizer,
            pid_kp=pid_kp,
            pid_ki=pid_ki,
            pid_kd=pid_kd,
            pid_d_delay=pid_d_delay,
            pid_p_ema_alpha=pid_p_ema_alpha,
            pid_d_ema_alpha=pid_d_ema_alpha,
        )
        self.multiplier = multiplier
        self.lagrangian_multiplier_init = self.lagrange.value
        self.cost_gamma = V.in_range("cost_gamma", gamma if cost_gamma is None else cost_gamma, 0.0, 1.0)
        self.cost_gae_lambda = V.in_range(
            "cost_gae_lambda", gae_lambda if cost_gae_lambda is None else cost_gae_lambda, 0.0, 1.0
        )
        self.cost_vf_coef = V.nonnegative("cost_vf_coef", cost_vf_coef)
        self.cost_estimate = V.choice(
            "cost_estimate",
            COST_ESTIMATE_DEFAULTS[multiplier] if cost_estimate is None else cost_estimate,
            COST_ESTIMATES,
        )
        if not isinstance(standardize_cost_advantage, bool):
            raise TypeError(f"standardize_cost_advantage must be a bool, got {standardize_cost_advantage!r}")
        self.standardize_cost_advantage = standardize_cost_advantage
        self.last_ep_cost_mean: float | None = None
        self.ep_cost_buffer: deque[float] | None = None
        self._episode_costs: np.ndarray | None = None  # running cost of each env's current episode
        self._rollout_ep_costs: list[float] = []  # costs of the episodes completed in the latest rollout
        self._rollout_cost = [0.0, 0.0]  # the latest rollout's summed cost and env steps
        self._filling: CostRolloutBuffer | None = None  # the buffer collect_rollouts is filling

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

    @property
    def cost_limit(self) -> float:
        """The limit $d$ on the expected episode cost (the multiplier's)."""
        return self.lagrange.cost_limit

    @property
    def lagrangian_multiplier(self) -> float:
        """The current $\\lambda$."""
        return self.lagrange.value

    @lagrangian_multiplier.setter
    def lagrangian_multiplier(self, value: float) -> None:
        self.lagrange.set(value)

    # -- setup ---------------------------------------------------------------------------
    def _setup_model(self) -> None:
        if "_lambda_state" in self.__dict__:  # a model saved before the laws had their own objects (load() got here)
            old = {k: self.__dict__.pop(k, None) for k in _LEGACY_KEYS}
            self.lagrange = GradientMultiplier(
                old["cost_limit"],
                old["lagrangian_multiplier"],
                old["lambda_lr"],
                old["lambda_optimizer"],
                old["lagrangian_upper_bound"],
                old["_lambda_state"],
            )
            self.multiplier = "gradient"
        if self.rollout_buffer_class is None:
            self.rollout_buffer_class = CostRolloutBuffer
        if not issubclass(self.rollout_buffer_class, CostRolloutBuffer):
            raise TypeError(f"PPOLag needs a CostRolloutBuffer, got rollout_buffer_class={self.rollout_buffer_class!r}")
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

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_filling"]

    # -- rollouts: SB3's loop, the costs through its per-step hook -----------------------
    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """SB3's ``collect_rollouts``; then $V_C$ of the rollout and the cost GAE."""
        if not isinstance(rollout_buffer, CostRolloutBuffer):
            raise TypeError(f"PPOLag needs a CostRolloutBuffer, got {type(rollout_buffer).__name__}")
        if self._episode_costs is None or self.ep_cost_buffer is None:  # collect_rollouts outside learn()
            self._episode_costs = np.zeros(env.num_envs, dtype=np.float64)
            self.ep_cost_buffer = deque(maxlen=self._stats_window_size)
        self._rollout_ep_costs, self._rollout_cost = [], [0.0, 0.0]
        self._filling = rollout_buffer
        try:
            if not super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps):
                return False
        finally:
            self._filling = None
        buf = rollout_buffer
        with th.no_grad():
            obs = buf.observations.reshape(-1, *buf.obs_shape)
            values = self.policy.predict_cost_values(obs_as_tensor(obs, self.device))
            last = self.policy.predict_cost_values(obs_as_tensor(self._last_obs, self.device))  # type: ignore[arg-type]
        buf.compute_cost_returns_and_advantage(values, last, np.asarray(self._last_episode_starts))
        return True

    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        """SB3's episode bookkeeping, plus the costs: episode costs, and the step's costs to the buffer."""
        super()._update_info_buffer(infos, dones)
        dones = np.zeros(len(infos), dtype=bool) if dones is None else np.asarray(dones)
        costs = costs_from_infos(infos)  # raises if an env reports none
        assert self._episode_costs is not None and self.ep_cost_buffer is not None
        self._episode_costs += costs  # episode costs from the raw costs (before bootstrapping)
        self._rollout_cost = [self._rollout_cost[0] + float(costs.sum()), self._rollout_cost[1] + len(costs)]
        for i in np.flatnonzero(dones):
            self.ep_cost_buffer.append(float(self._episode_costs[i]))
            self._rollout_ep_costs.append(float(self._episode_costs[i]))
            self._episode_costs[i] = 0.0
        if self._filling is None:
            return
        # time-limit truncation: bootstrap the cost with V_C as SB3 bootstraps the reward (SB3 issue #633)
        for i in np.flatnonzero(dones):
            terminal = infos[i].get("terminal_observation")
            if terminal is not None and infos[i].get("TimeLimit.truncated", False):
                with th.no_grad():
                    v = self.policy.predict_cost_values(self.policy.obs_to_tensor(terminal)[0])
                costs[i] += self.cost_gamma * float(v.item())
        self._filling.stage_costs(costs)

    # -- the multiplier ------------------------------------------------------------------
    def _episode_cost_estimate(self) -> float | None:
        """$\\hat J_C$ of ``cost_estimate`` (module docstring); ``None`` before any episode has ended."""
        if self.cost_estimate == "rollout":
            lengths = [ep["l"] for ep in self.ep_info_buffer or () if "l" in ep]
            if not lengths or not self._rollout_cost[1]:
                return None
            return float(self._rollout_cost[0] / self._rollout_cost[1] * np.mean(lengths))
        if self._rollout_ep_costs:
            return float(np.mean(self._rollout_ep_costs))
        if self.ep_cost_buffer:
            return float(np.mean(self.ep_cost_buffer))
        return None

    def update_lagrange_multiplier(self) -> float | None:
        """One step of the multiplier law with $\\hat J_C$; returns the $\\hat J_C$ used (``None``: skipped)."""
        jc = self._episode_cost_estimate()
        self.last_ep_cost_mean = jc
        if jc is not None:
            self.lagrange.update(jc)
            self.logger.record("lagrangian/ep_cost_mean", jc)
            if isinstance(self.lagrange, PIDMultiplier):
                for term, x in self.lagrange.last_terms.items():
                    self.logger.record(f"lagrangian/pid_{term}", x)
        self.logger.record("lagrangian/multiplier", self.lagrangian_multiplier)
        self.logger.record("lagrangian/cost_limit", self.cost_limit)
        return jc

    # -- the update ----------------------------------------------------------------------
    def train(self) -> None:
        """Multiplier step, the combined advantage into the buffer, SB3's ``PPO.train``, the cost critic's pass."""
        self.update_lagrange_multiplier()  # first, so this update uses the new lambda (OmniSafe's PPOLag._update)
        buf = self.rollout_buffer
        # buffer-wide preprocessing (OmniSafe's buffer.get); reward_advantages keeps the raw reward GAE,
        # so this is idempotent (the arrays may already be flattened by an earlier get(): elementwise ops)
        buf.advantages = combine_advantages(
            buf.reward_advantages,
            buf.cost_advantages,
            self.lagrangian_multiplier,
            standardize_reward=self.normalize_advantage,
            standardize_cost=self.standardize_cost_advantage,
        ).reshape(buf.reward_advantages.shape)
        normalize = self.normalize_advantage
        self.normalize_advantage = False  # no per-minibatch re-standardisation of the combined advantage
        try:
            super().train()
        finally:
            self.normalize_advantage = normalize
        self._train_cost_critic()

    def _train_cost_critic(self) -> None:
        """``n_epochs`` passes of minibatch MSE steps of $V_C$ on the cost returns (SB3's lr and grad clip)."""
        losses = []
        for _ in range(self.n_epochs):
            for data in self.rollout_buffer.get(self.batch_size):
                assert isinstance(data, CostRolloutBufferSamples)
                pred = self.policy.predict_cost_values(data.observations).flatten()
                loss = F.mse_loss(data.cost_returns, pred)
                self.policy.optimizer.zero_grad()
                (self.cost_vf_coef * loss).backward()
                th.nn.utils.clip_grad_norm_(self.policy.cost_value_net.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                losses.append(loss.item())
        buf = self.rollout_buffer
        self.logger.record("train/cost_value_loss", float(np.mean(losses)))
        self.logger.record(
            "train/cost_explained_variance", explained_variance(buf.cost_values.flatten(), buf.cost_returns.flatten())
        )

    def dump_logs(self, iteration: int = 0) -> None:
        if self.ep_cost_buffer:
            self.logger.record("rollout/ep_cost_mean", safe_mean(list(self.ep_cost_buffer)))
        super().dump_logs(iteration)
