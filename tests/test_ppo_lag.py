"""PPO-Lagrangian: the multiplier step, the cost GAE, cost bookkeeping, training, save/load, input checks."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from dopcbf_gym.agents.lagrangian import PIDMultiplier
from dopcbf_gym.agents.ppo_lag import (
    CostActorCriticPolicy,
    CostRolloutBuffer,
    PPOLag,
    combine_advantages,
    init_lambda_state,
    lagrange_step,
)

th.set_num_threads(1)

HORIZON = 20
SMALL = {"n_steps": 64, "batch_size": 64, "n_epochs": 4, "learning_rate": 1e-3, "device": "cpu"}


class ToyCostEnv(gym.Env):
    """1-D toy: reward 1 for action > 0, cost 1 for action > 0.5 (``cost="action"``) or on every step
    (``cost="always"``), or no ``info["cost"]`` at all (``cost="missing"``); truncated after HORIZON steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, cost: str = "action", horizon: int = HORIZON):
        self.cost, self.horizon, self.t = cost, horizon, 0

    def _obs(self) -> np.ndarray:
        return np.array([self.t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(np.asarray(action).reshape(-1)[0], -1.0, 1.0))
        self.t += 1
        info = {}
        if self.cost == "action":
            info["cost"] = 1.0 if a > 0.5 else 0.0
        elif self.cost == "always":
            info["cost"] = 1.0
        return self._obs(), 1.0 if a > 0.0 else 0.0, False, self.t >= self.horizon, info


def _venv(cost: str = "action", n: int = 2, horizon: int = HORIZON) -> DummyVecEnv:
    return DummyVecEnv([lambda: Monitor(ToyCostEnv(cost, horizon)) for _ in range(n)])


class _LambdaTrace(BaseCallback):
    """(lambda, Jc used for it) after every train(), read at the start of the next rollout."""

    def __init__(self):
        super().__init__()
        self.trace: list[tuple[float, float | None]] = []

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps > 0:
            self.trace.append((self.model.lagrangian_multiplier, self.model.last_ep_cost_mean))

    def _on_step(self) -> bool:
        return True


# ---------------------------------------------------------------------------------------
# 1. the multiplier step
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("opt", ["Adam", "SGD"])
def test_lagrange_step_rises_over_limit_falls_to_zero_under_and_respects_bound(opt):
    lam, st = 0.001, init_lambda_state(opt)
    ups = []
    for _ in range(30):  # Jc = 10 > d = 2: lambda rises strictly
        lam, st = lagrange_step(lam, 10.0, 2.0, st, 0.035, opt)
        ups.append(lam)
    assert all(b > a for a, b in zip([0.001, *ups], ups, strict=False)), ups
    assert ups[-1] > 0.5
    lam_top, st_top = lam, st
    lam, st = lam_top, init_lambda_state(opt)
    downs = []
    for _ in range(300):  # from there, with a fresh optimiser state, Jc = 0 < d = 2: lambda falls to exactly 0
        lam, st = lagrange_step(lam, 0.0, 2.0, st, 0.035, opt)
        downs.append(lam)
    assert all(b <= a for a, b in zip([lam_top, *downs], downs, strict=False)), downs
    assert min(downs) >= 0.0 and downs[-1] == 0.0 and downs[0] < lam_top
    # keeping the optimiser state (Adam's momentum may first carry lambda on up): still ends at 0, never < 0
    lam, st = lam_top, st_top
    cont = []
    for _ in range(400):
        lam, st = lagrange_step(lam, 0.0, 2.0, st, 0.035, opt)
        cont.append(lam)
    assert min(cont) >= 0.0 and cont[-1] == 0.0
    lam, st = 0.0, init_lambda_state(opt)
    seen = []
    for _ in range(50):  # upper bound
        lam, st = lagrange_step(lam, 100.0, 0.0, st, 0.035, opt, upper_bound=0.25)
        seen.append(lam)
    assert max(seen) <= 0.25 and seen[-1] == 0.25
    # SGD is plain projected dual ascent: lambda + lr * (Jc - d)
    if opt == "SGD":
        assert lagrange_step(0.3, 5.0, 2.0, {}, 0.1, "SGD")[0] == pytest.approx(0.6)
        assert lagrange_step(0.1, 0.0, 2.0, {}, 0.1, "SGD")[0] == 0.0


@pytest.mark.parametrize("opt", ["Adam", "SGD"])
def test_lagrange_step_matches_omnisafe_torch_multiplier(opt):
    """The float implementation equals OmniSafe's Lagrange (a torch Parameter, torch.optim, clamp_)."""
    rng = np.random.default_rng(0)
    cost_limit, lr, ub = 3.0, 0.05, 0.4
    p = th.nn.Parameter(th.tensor(0.01, dtype=th.float64))
    torch_opt = getattr(th.optim, opt)([p], lr=lr)
    lam, st = 0.01, init_lambda_state(opt)
    for jc in rng.uniform(0.0, 6.0, 60):
        torch_opt.zero_grad()
        (-p * (float(jc) - cost_limit)).backward()
        torch_opt.step()
        p.data.clamp_(0, ub)
        lam, st = lagrange_step(lam, float(jc), cost_limit, st, lr, opt, ub)
        assert lam == pytest.approx(p.item(), abs=1e-12)


def test_combine_advantages_is_omnisafe_formula():
    rng = np.random.default_rng(1)
    ar, ac = rng.normal(3.0, 2.0, (8, 2)), rng.normal(1.0, 5.0, (8, 2))
    lam = 0.7
    sr = (ar - ar.mean()) / (ar.std() + 1e-8)
    out = combine_advantages(ar, ac, lam)
    assert out.shape == (8, 2) and out.dtype == np.float32
    np.testing.assert_allclose(out, (sr - lam * (ac - ac.mean())) / (1 + lam), rtol=1e-5, atol=1e-6)
    sc = (ac - ac.mean()) / ((ac - ac.mean()).std() + 1e-8)
    np.testing.assert_allclose(
        combine_advantages(ar, ac, lam, standardize_cost=True), (sr - lam * sc) / (1 + lam), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(combine_advantages(ar, ac, 0.0, standardize_reward=False), ar, rtol=1e-6)


# ---------------------------------------------------------------------------------------
# 2. training on a toy env
# ---------------------------------------------------------------------------------------
def test_training_raises_multiplier_over_limit_and_drops_it_to_zero_under_limit():
    # the initial policy (mean 0, std 1) has P(a > 0.5) ~ 0.31: ~6 cost per 20-step episode
    tight = PPOLag("MlpPolicy", _venv(), cost_limit=0.5, lagrangian_multiplier_init=0.001, seed=0, **SMALL)
    cb = _LambdaTrace()
    tight.learn(3072, callback=cb)
    lams = [0.001] + [lam for lam, _ in cb.trace] + [tight.lagrangian_multiplier]
    assert all(jc is not None and jc > 0.5 for _, jc in cb.trace), cb.trace  # cost over the limit all along
    assert all(b > a for a, b in zip(lams, lams[1:], strict=False)), lams  # so lambda rose every iteration
    assert tight.lagrangian_multiplier > 0.3
    # episode costs are sums of per-step 0/1 costs over complete 20-step episodes
    costs = np.array(tight.ep_cost_buffer)
    assert len(costs) > 0 and np.all((costs >= 0) & (costs <= HORIZON)) and np.all(costs == np.round(costs))
    # the PPO loss read the combined advantage of the final lambda
    buf = tight.rollout_buffer
    want = combine_advantages(buf.reward_advantages, buf.cost_advantages, tight.lagrangian_multiplier)
    np.testing.assert_allclose(buf.advantages, want, rtol=1e-6)
    assert {
        "lagrangian/multiplier",
        "lagrangian/ep_cost_mean",
        "lagrangian/cost_limit",
        "train/cost_value_loss",
    } <= set(tight.logger.name_to_value)

    loose = PPOLag("MlpPolicy", _venv(), cost_limit=1e4, lagrangian_multiplier_init=0.2, seed=0, **SMALL)
    loose.learn(2048)
    assert loose.lagrangian_multiplier == 0.0


def test_collect_rollouts_records_costs_episode_costs_and_bootstraps_cost_on_truncation():
    model = PPOLag(
        "MlpPolicy", _venv("always", horizon=5), n_steps=12, batch_size=24, cost_gamma=0.9, device="cpu", seed=3
    )
    _, cb = model._setup_learn(24, None)
    assert model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=12)
    buf = model.rollout_buffer
    # each sub-env truncates at steps 5 and 10 (rows 4 and 9): cost 1 + cost_gamma * V_C(terminal obs)
    terminal = th.tensor([[1.0]])  # obs at t = horizon
    with th.no_grad():
        vc_term = model.policy.predict_cost_values(terminal).item()
    want = np.ones((12, 2))
    want[[4, 9], :] += 0.9 * vc_term
    np.testing.assert_allclose(buf.costs, want, rtol=1e-5)
    # stored cost values are V_C of the stored observations
    with th.no_grad():
        vc = model.policy.predict_cost_values(th.as_tensor(buf.observations.reshape(-1, 1))).numpy().reshape(12, 2)
    np.testing.assert_allclose(buf.cost_values, vc, rtol=1e-5)
    # episode costs: undiscounted sums of the raw costs (no bootstrap), 2 episodes per env
    assert list(model.ep_cost_buffer) == [5.0] * 4 and model._rollout_ep_costs == [5.0] * 4
    np.testing.assert_array_equal(model._episode_costs, [2.0, 2.0])  # the running third episodes
    # the multiplier step uses the mean episode cost of this rollout
    model.lagrangian_multiplier = 1.0
    assert model.update_lagrange_multiplier() == 5.0
    assert model.lagrangian_multiplier == pytest.approx(1.0 - model.lagrange.lr, abs=1e-6)  # Jc < d: one Adam step down


# ---------------------------------------------------------------------------------------
# 3. the cost GAE
# ---------------------------------------------------------------------------------------
def _closed_form_gae(c, v, starts, last_v, dones, g, lam):
    """A_t = sum_{k>=t, same episode} (g*lam)^(k-t) delta_k, delta_k = c_k + g*V_{k+1}*(not done) - V_k."""
    T, n = c.shape
    adv = np.zeros((T, n))
    for e in range(n):
        for t in range(T):
            total = 0.0
            for k in range(t, T):
                if k > t and starts[k, e]:
                    break
                if k == T - 1:
                    nxt = 0.0 if dones[e] else last_v[e]
                else:
                    nxt = 0.0 if starts[k + 1, e] else v[k + 1, e]
                total += (g * lam) ** (k - t) * (c[k, e] + g * nxt - v[k, e])
            adv[t, e] = total
    return adv


@pytest.mark.parametrize(("g", "lam"), [(0.7, 0.5), (0.9, 1.0), (0.95, 0.0)])
def test_cost_gae_equals_closed_form(g, lam):
    obs_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    buf = CostRolloutBuffer(
        6, obs_space, obs_space, device="cpu", gamma=0.99, gae_lambda=0.95, n_envs=2, cost_gamma=g, cost_gae_lambda=lam
    )
    c = np.array([[0, 1], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], dtype=np.float64)
    v = np.array([[0.5, 1.0], [0.2, 0.4], [1.5, 0.3], [0.1, 0.9], [0.7, 0.0], [0.3, 0.6]], dtype=np.float64)
    starts = np.array([[1, 1], [0, 0], [0, 1], [1, 0], [0, 0], [0, 1]], dtype=np.float64)
    last_v, dones = np.array([2.0, 3.0]), np.array([False, True])
    for t in range(6):
        buf.add(
            np.zeros((2, 1)),
            np.zeros((2, 1)),
            np.zeros(2),
            starts[t],
            th.zeros(2),
            th.zeros(2),
            cost=c[t],
        )
    buf.compute_returns_and_advantage(th.zeros(2), dones)
    buf.compute_cost_returns_and_advantage(th.tensor(v), th.tensor(last_v), dones)
    want = _closed_form_gae(c, v, starts, last_v, dones, g, lam)
    np.testing.assert_allclose(buf.cost_advantages, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(buf.cost_returns, want + v, rtol=1e-5, atol=1e-6)
    if lam == 1.0:  # Monte-Carlo: discounted cost-to-go within the episode, bootstrapped at the buffer end
        # env 0, rows 3..5 are one episode that runs past the buffer: c3 + g c4 + g^2 c5 + g^3 V_last
        assert buf.cost_returns[3, 0] == pytest.approx(0 + g * 1 + g**2 * 0 + g**3 * 2.0, rel=1e-5)
        # env 1, row 5 starts an episode that ends with the buffer (done): return = c5
        assert buf.cost_returns[5, 1] == pytest.approx(1.0)
    # the reward side is untouched SB3 (all rewards/values zero here)
    np.testing.assert_array_equal(buf.reward_advantages, np.zeros((6, 2)))


# ---------------------------------------------------------------------------------------
# 4. save / load
# ---------------------------------------------------------------------------------------
def test_save_load_round_trip_keeps_multiplier_cost_critic_and_actions(tmp_path):
    model = PPOLag("MlpPolicy", _venv(), cost_limit=0.5, lambda_lr=0.1, seed=1, **SMALL)
    model.learn(256)
    assert isinstance(model.policy, CostActorCriticPolicy) and model.lagrangian_multiplier > 0.001
    # the actor is SB3's, the cost critic is trained by the policy optimizer
    assert {"mlp_extractor", "action_net", "value_net", "cost_value_net"} <= {
        n for n, _ in model.policy.named_children()
    }
    assert hasattr(model.policy, "log_std") and hasattr(model.policy.mlp_extractor, "policy_net")
    opt_ids = {id(p) for g in model.policy.optimizer.param_groups for p in g["params"]}
    assert {id(p) for p in model.policy.cost_value_net.parameters()} <= opt_ids
    assert len(opt_ids) == len(list(model.policy.parameters()))
    model.save(tmp_path / "ppolag.zip")

    loaded = PPOLag.load(tmp_path / "ppolag.zip", device="cpu")
    assert loaded.lagrangian_multiplier == model.lagrangian_multiplier
    assert loaded.lagrange == model.lagrange and loaded.cost_limit == 0.5 and loaded.lagrange.lr == 0.1
    obs = np.linspace(0.0, 1.0, 11, dtype=np.float32).reshape(-1, 1)
    a0, _ = model.predict(obs, deterministic=True)
    a1, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(a0, a1)
    with th.no_grad():
        c0 = model.policy.predict_cost_values(th.as_tensor(obs))
        c1 = loaded.policy.predict_cost_values(th.as_tensor(obs))
    assert th.equal(c0, c1) and not th.allclose(c1, th.zeros_like(c1))
    # it trains on after loading (with an env), lambda continuing from the saved value and Adam state
    loaded.set_env(_venv())
    loaded.learn(128, reset_num_timesteps=False)
    assert loaded.lagrange.state["t"] == model.lagrange.state["t"] + 1


# ---------------------------------------------------------------------------------------
# 5. bad inputs
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"cost_limit": -1.0}, ValueError, r"cost_limit must be >= 0, got -1.0"),
        ({"cost_limit": math.nan}, ValueError, r"cost_limit must be finite"),
        ({"cost_limit": math.inf}, ValueError, r"cost_limit must be finite"),
        ({"lambda_lr": 0.0}, ValueError, r"lambda_lr must be > 0, got 0.0"),
        ({"lambda_optimizer": "RMSprop"}, ValueError, r"lambda_optimizer must be one of .*'RMSprop'"),
        ({"lambda_optimizer": 1}, TypeError, r"lambda_optimizer must be a str"),
        ({"lagrangian_multiplier_init": -0.1}, ValueError, r"lagrangian_multiplier_init must be >= 0"),
        ({"lagrangian_upper_bound": 0.5, "lagrangian_multiplier_init": 1.0}, ValueError, r"<= lagrangian_upper_bound"),
        ({"cost_gamma": 1.5}, ValueError, r"cost_gamma must be in \[0, 1\], got 1.5"),
        ({"cost_vf_coef": "x"}, TypeError, r"cost_vf_coef must be a real number"),
    ],
)
def test_bad_constructor_arguments_raise_early(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        PPOLag("MlpPolicy", _venv(n=1), **kwargs)


def test_env_without_cost_raises_clear_error_and_other_policies_are_rejected():
    model = PPOLag("MlpPolicy", _venv("missing"), n_steps=8, batch_size=16, device="cpu")
    with pytest.raises(KeyError, match=r"info\['cost'\].*env 0"):
        model.learn(16)
    with pytest.raises(TypeError, match="CostActorCriticPolicy"):
        PPOLag(ActorCriticPolicy, _venv(n=1))
    with pytest.raises(ValueError, match="lambda_optimizer"):
        lagrange_step(0.1, 1.0, 0.0, None, 0.1, "Adagrad")


# ---------------------------------------------------------------------------------------
# 6. PID-Lagrangian: the same class with the PID law
# ---------------------------------------------------------------------------------------
def test_pid_lagrangian_trains_follows_its_law_and_saves_and_loads(tmp_path):
    gains = {"pid_kp": 0.05, "pid_ki": 0.02, "pid_kd": 0.1, "pid_d_delay": 2, "pid_p_ema_alpha": 0.5}
    model = PPOLag("MlpPolicy", _venv(), cost_limit=0.5, multiplier="pid", seed=0, **gains, **SMALL)
    cb = _LambdaTrace()
    model.learn(1024, callback=cb)
    # lambda after each update is the PID law applied to the measured costs, in order
    law = PIDMultiplier(0.5, kp=0.05, ki=0.02, kd=0.1, d_delay=2, p_ema_alpha=0.5)
    want = [law.update(jc) for _, jc in cb.trace if jc is not None]
    assert len(want) == len(cb.trace) >= 6 and [lam for lam, _ in cb.trace] == pytest.approx(want, abs=1e-12)
    assert model.lagrangian_multiplier > 0.1  # the cost (~6 per episode) is far over the limit
    assert {"lagrangian/pid_p", "lagrangian/pid_i", "lagrangian/pid_d"} <= set(model.logger.name_to_value)
    model.save(tmp_path / "pid.zip")
    loaded = PPOLag.load(tmp_path / "pid.zip", device="cpu")
    assert isinstance(loaded.lagrange, PIDMultiplier) and loaded.lagrange == model.lagrange
    assert loaded.multiplier == "pid" and loaded.lagrangian_multiplier == model.lagrangian_multiplier


def test_zero_cost_limit_trains_with_finite_multiplier_and_advantages():
    """OmniSafe issue #384: cost limit 0 with episodes of zero and of positive cost."""
    for cost, law in (("always", "pid"), ("action", "pid"), ("action", "gradient")):
        model = PPOLag(
            "MlpPolicy", _venv(cost), cost_limit=0.0, multiplier=law, lagrangian_upper_bound=5.0, seed=0, **SMALL
        )
        model.learn(640)
        buf = model.rollout_buffer
        assert 0.0 < model.lagrangian_multiplier <= 5.0
        assert np.all(np.isfinite(buf.advantages)) and np.all(np.isfinite(buf.cost_returns))


@pytest.mark.parametrize("algo", ["ppo_lag", "ppo_pidlag"])
def test_both_lagrangian_algos_train_end_to_end_on_the_batched_engine_and_load(tmp_path, algo):
    from dopcbf_gym.agents import rl
    from dopcbf_gym.agents.policies import SB3Policy
    from dopcbf_gym.cli import main

    run = tmp_path / algo
    argv = ["train", "--layer", "none", "--algo", algo, "--cost-limit", "25", "--engine", "batched"]
    argv += ["--n-envs", "8", "--timesteps", "3072", "--run-dir", str(run), "--no-progress", "--no-tensorboard"]
    argv += ["--hp", "n_steps=128", "--hp", "batch_size=256", "--hp", "n_epochs=2"]
    if algo == "ppo_pidlag":
        argv += ["--hp", "pid_kp=0.02"]
    assert main(argv) == 0
    log = rl.read_training_log(run / "training_log.csv")
    assert rl.run_algo(run) == algo and len(log["timesteps"]) == 3
    assert np.all(np.isfinite(log["lagrangian_multiplier"])) and np.all(log["lagrangian_multiplier"] >= 0)
    pol = rl.load_policy(run, fast=False)
    assert isinstance(pol.model, PPOLag)
    actor = rl.load_policy(run)  # the numpy actor, extracted from the PPOLag policy at the end of training
    obs = np.zeros((1, 5), np.float32)
    np.testing.assert_allclose(actor(obs), pol(obs[0])[None], atol=1e-5)
    from dopcbf_gym.agents.cost_report import law_settings

    assert law_settings(run).startswith({"ppo_lag": "gradient", "ppo_pidlag": "pid"}[algo])
    assert pol.model.multiplier == {"ppo_lag": "gradient", "ppo_pidlag": "pid"}[algo]
    if algo == "ppo_pidlag":
        assert pol.model.lagrange.kp == 0.02
    obs = np.array([[80.0, 20.0, 0.0, 4.0, 0.0]], np.float32)
    slow = SB3Policy(pol.model, pol.normalizer, fast=False)  # the same policy through model.predict
    np.testing.assert_allclose(pol(obs), slow(obs), atol=1e-5)


def test_train_config_refuses_the_other_laws_hyperparameters():
    from dopcbf_gym.agents import rl

    with pytest.raises(ValueError, match=r"\['pid_kp'\].*belong to algo='ppo_pidlag', not to algo='ppo_lag'"):
        rl.TrainConfig.resolve(layer="none", algo="ppo_lag", cost_limit=25, overrides={"pid_kp": 0.1})
    with pytest.raises(ValueError, match=r"\['lambda_lr'\].*belong to algo='ppo_lag', not to algo='ppo_pidlag'"):
        rl.TrainConfig.resolve(layer="none", algo="ppo_pidlag", cost_limit=25, overrides={"lambda_lr": 0.1})
    with pytest.raises(ValueError, match=r"'multiplier'.*is set by algo"):
        rl.TrainConfig.resolve(layer="none", algo="ppo_pidlag", cost_limit=25, overrides={"multiplier": "gradient"})
    with pytest.raises(ValueError, match=r"algo='ppo_pidlag' needs a cost_limit"):
        rl.TrainConfig(algo="ppo_pidlag")
    cfg = rl.TrainConfig.resolve(layer="none", algo="ppo_pidlag", cost_limit=0, overrides={"pid_ki": 0.001})
    assert cfg.cost_limit == 0.0 and cfg.hyperparams["pid_ki"] == 0.001


def test_rollout_cost_estimate_is_the_rollouts_cost_rate_times_the_episode_length():
    # 2 envs x 12 steps, 5-step episodes: 4 episodes end in the rollout; cost 1 on every step
    model = PPOLag(
        "MlpPolicy", _venv("always", horizon=5), n_steps=12, batch_size=24, cost_estimate="rollout", device="cpu"
    )
    assert (
        model.cost_estimate == "rollout"
        and PPOLag("MlpPolicy", _venv(n=1), multiplier="pid").cost_estimate == "rollout"
    )
    assert PPOLag("MlpPolicy", _venv(n=1)).cost_estimate == "episodes"  # the gradient law's default: OmniSafe's
    _, cb = model._setup_learn(24, None)
    assert model._episode_cost_estimate() is None  # no episode has ended: no length to scale by
    model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=12)
    assert model._rollout_cost == [24.0, 24.0]
    assert model._episode_cost_estimate() == pytest.approx(5.0)  # rate 1 x mean episode length 5
    with pytest.raises(ValueError, match="cost_estimate must be one of"):
        PPOLag("MlpPolicy", _venv(n=1), cost_estimate="window")
