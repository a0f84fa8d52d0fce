"""The SB3 adapter against a DummyVecEnv of Monitor-wrapped scalar envs (SB3's own semantics)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

import dopcbf_gym  # noqa: F401
from dopcbf_gym.vector import make_sb3_vecenv
from dopcbf_gym.wrappers.safety_filter import SafetyFilter

N = 3


ENV_IDS = {"acc": "dopcbf_gym/GradedACC-v0", "quadrotor": "dopcbf_gym/QuadrotorWind-v0"}


def dummy(layer, max_steps, seed, system="acc"):
    def make():
        env = gym.make(ENV_IDS[system], max_episode_steps=max_steps)
        if layer is not None:
            env = SafetyFilter(env, layer=layer, solver="closed_form", fused=False)  # the wrapper's own loops
        return Monitor(env)

    vec = DummyVecEnv([make for _ in range(N)])
    vec.seed(seed)
    return vec


@pytest.mark.parametrize(
    "system,layer", [("acc", None), ("acc", "none"), ("acc", "dopcbf"), ("quadrotor", None), ("quadrotor", "dopcbf")]
)
def test_adapter_matches_dummy_vec_env_of_monitored_envs(system, layer):
    ref = dummy(layer, 60, 4, system)
    vec = make_sb3_vecenv(N, layer, seed=4, env_kwargs={"max_episode_steps": 60}, env_id=ENV_IDS[system])
    assert isinstance(vec, VecEnv) and vec.num_envs == N
    assert vec.observation_space == ref.observation_space and vec.action_space == ref.action_space
    np.testing.assert_array_equal(vec.reset(), ref.reset())
    rng = np.random.default_rng(0)
    episodes = 0
    m = vec.action_space.shape[0]
    for _ in range(200):
        a = np.where(rng.uniform(size=(N, m)) < 0.7, 1.0, rng.uniform(-1, 1, (N, m))).astype(np.float32)
        o_v, r_v, d_v, i_v = vec.step(a)
        o_r, r_r, d_r, i_r = ref.step(a)
        np.testing.assert_array_equal(d_v, d_r)
        np.testing.assert_allclose(o_v, o_r, atol=1e-4)
        np.testing.assert_allclose(r_v, r_r, atol=1e-5)  # float32 rewards
        for k in range(N):
            assert i_v[k]["cost"] == i_r[k]["cost"]
            assert i_v[k]["collision"] == i_r[k]["collision"]
            assert i_v[k]["jerk"] == pytest.approx(i_r[k]["jerk"], abs=1e-9)
            if layer is None:  # no filter at all: no filter info, as the bare scalar env
                assert "intervened" not in i_v[k] and "safety_filter" not in i_r[k]
            else:  # "none" means what it means in SafetyFilter: the observer runs, nothing is projected
                assert i_v[k]["intervened"] == i_r[k]["safety_filter"]["intervened"]
                assert not (layer == "none" and i_v[k]["intervened"])
            if d_r[k]:
                episodes += 1
                np.testing.assert_allclose(i_v[k]["terminal_observation"], i_r[k]["terminal_observation"], atol=1e-4)
                assert i_v[k]["TimeLimit.truncated"] == i_r[k]["TimeLimit.truncated"]
                assert i_v[k]["episode"]["l"] == i_r[k]["episode"]["l"]
                assert i_v[k]["episode"]["r"] == pytest.approx(i_r[k]["episode"]["r"], abs=1e-6)
    assert episodes >= N


def test_ppo_learns_on_the_adapter_and_logs_episodes():
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    vec = make_sb3_vecenv(4, "dopcbf", seed=0, env_kwargs={"max_episode_steps": 50})
    model = PPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(512)
    assert model.num_timesteps == 512
    assert len(model.ep_info_buffer) >= 4  # Monitor-style episode infos reached SB3's logger
    assert all(ep["l"] == 50 for ep in model.ep_info_buffer)  # the filter kept every episode crash-free


def test_training_torch_settings_change_no_float():
    """``configure_torch`` (what ``dopcbf train`` and ``dopcbf perf`` set: one thread, no argument checks in
    ``torch.distributions``) trains the same weights, bit for bit, as torch's checks on."""
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO

    from dopcbf_gym.agents.training import configure_torch

    def weights(validate):
        configure_torch()
        torch.distributions.Distribution.set_default_validate_args(validate)
        vec = make_sb3_vecenv(4, "dopcbf", seed=0, env_kwargs={"max_episode_steps": 50})
        model = PPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
        model.learn(512)
        return [p.detach().numpy().copy() for p in model.policy.parameters()]

    try:
        checked, unchecked = weights(True), weights(False)
    finally:
        torch.distributions.Distribution.set_default_validate_args(True)
    assert len(checked) == len(unchecked) > 0
    for a, b in zip(checked, unchecked, strict=True):
        np.testing.assert_array_equal(a, b)


def test_adapter_rejects_bad_layer_and_system():
    with pytest.raises(ValueError, match="layer"):
        make_sb3_vecenv(2, "shield")
    with pytest.raises(ValueError, match="Quadcopter"):
        make_sb3_vecenv(2, "dopcbf", env_id="dopcbf_gym/Quadcopter-v0")


def test_sb3_infos_carry_collision_and_jerk_like_the_scalar_env():
    from dopcbf_gym.vector import make_sb3_vecenv

    venv = make_sb3_vecenv(2, "none", seed=0, env_kwargs={"road": "flat", "initial_gap": 8.0, "initial_speed": 25.0})
    venv.reset()
    full = np.ones((2, 1), dtype=np.float32)
    _, _, done, infos = venv.step(full)
    assert infos[0]["jerk"] == pytest.approx(0.3 * 9.81 / 0.1) and infos[0]["collision"] is False
    for _ in range(100):
        _, _, done, infos = venv.step(full)
        if done.any():
            break
    i = int(np.flatnonzero(done)[0])
    assert infos[i]["collision"] is True and infos[i]["cost"] == 1.0
    venv.close()
