"""The batched quadrotor vector env against N scalar envs (behind the scalar SafetyFilter) in Gymnasium's
own SyncVectorEnv, in every autoreset mode, with seeding, masks and bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import dopcbf_gym  # noqa: F401  (registers the ids)
from dopcbf_gym.envs.quadrotor import QuadrotorWindEnv
from dopcbf_gym.vector.quadrotor_env import QuadrotorVectorEnv
from dopcbf_gym.wrappers.safety_filter import SafetyFilter

ENV_ID = "dopcbf_gym/QuadrotorWind-v0"
N = 4
TOL = 1e-9


def scalar_vec(layer, mode, max_steps, **filter_kw):
    def make():
        env = gym.make(ENV_ID, max_episode_steps=max_steps)
        return env if layer is None else SafetyFilter(env, layer=layer, **filter_kw)

    return SyncVectorEnv([make for _ in range(N)], autoreset_mode=mode)


def batched_vec(layer, mode, max_steps, **filter_kw):
    return gym.make_vec(
        ENV_ID,
        num_envs=N,
        vectorization_mode="vector_entry_point",
        layer=layer,
        max_episode_steps=max_steps,
        autoreset_mode=mode,
        **filter_kw,
    )


def actions(rng, steps):
    """Bursts towards the walls and the obstacle, so that unfiltered drones crash and filters intervene."""
    direction = rng.uniform(-1, 1, size=(steps // 20 + 1, N, 2))
    a = np.repeat(direction, 20, axis=0)[:steps] + rng.normal(0, 0.3, size=(steps, N, 2))
    return np.clip(a, -1, 1).astype(np.float32)


def _f(x):
    return np.asarray(x, dtype=float)


def _stack(x):
    return np.stack([np.asarray(v, dtype=float) for v in x])


def _check_info(i_v, i_r, layer, rows=slice(None)):
    for key in ("cost", "h_true", "jerk", "goals", "t"):
        np.testing.assert_allclose(i_v[key][rows], _f(i_r[key])[rows], rtol=0, atol=TOL, err_msg=key)
    for key in ("p", "v", "u", "wind"):
        np.testing.assert_allclose(i_v[key][rows], _stack(i_r[key])[rows], rtol=0, atol=TOL, err_msg=key)
    np.testing.assert_array_equal(i_v["collision"][rows], np.asarray(i_r["collision"], dtype=bool)[rows])
    np.testing.assert_array_equal(i_v["barrier"][rows], np.asarray(i_r["barrier"], dtype=object)[rows])
    if layer is not None:
        sv, sr = i_v["safety_filter"], i_r["safety_filter"]
        for key in ("d_hat", "error_bound"):
            np.testing.assert_allclose(sv[key][rows], _stack(sr[key])[rows], atol=TOL, err_msg=key)
        for key in ("intervened", "feasible", "assumptions_hold"):
            np.testing.assert_array_equal(sv[key][rows], np.asarray(sr[key], dtype=bool)[rows], err_msg=key)


def compare(layer, mode, steps=500, max_steps=60, seed=11, **filter_kw):
    ref, vec = scalar_vec(layer, mode, max_steps, **filter_kw), batched_vec(layer, mode, max_steps, **filter_kw)
    assert vec.metadata["autoreset_mode"] == mode == ref.metadata["autoreset_mode"]
    o_r, i_r = ref.reset(seed=seed)
    o_v, i_v = vec.reset(seed=seed)
    np.testing.assert_array_equal(o_v, o_r)
    _check_info(i_v, i_r, layer)
    seen = {"terminated": 0, "truncated": 0, "intervened": 0, "goals": 0, "cost": 0, "final": 0, "return": 0.0}
    for a in actions(np.random.default_rng(seed), steps):
        o_r, r_r, te_r, tr_r, i_r = ref.step(a)
        o_v, r_v, te_v, tr_v, i_v = vec.step(a)
        np.testing.assert_array_equal(te_v, te_r)
        np.testing.assert_array_equal(tr_v, tr_r)
        np.testing.assert_allclose(o_v, o_r, rtol=0, atol=1e-4)
        np.testing.assert_allclose(r_v, r_r, rtol=0, atol=TOL)
        seen["return"] += float(np.sum(r_v))
        _check_info(i_v, i_r, layer)
        if mode == AutoresetMode.SAME_STEP and (te_v | tr_v).any():
            done = te_v | tr_v
            np.testing.assert_array_equal(i_v["_final_info"], i_r["_final_info"])
            fv, fr = i_v["final_info"], i_r["final_info"]
            _check_info(fv, fr, layer, rows=done)  # the episode's last step: its cost, h_true, filter info
            for i in np.flatnonzero(done):
                np.testing.assert_allclose(i_v["final_obs"][i], i_r["final_obs"][i], atol=1e-4)
            seen["final"] += int(done.sum())
            seen["cost"] += int(fv["cost"][done].sum())
        seen["terminated"] += int(te_v.sum())
        seen["truncated"] += int(tr_v.sum())
        seen["goals"] += int(i_v["goals"].max())
        seen["cost"] += int(i_v["cost"].sum())
        if layer is not None:
            seen["intervened"] += int(i_v["safety_filter"]["intervened"].sum())
        if mode == AutoresetMode.DISABLED and (te_v | tr_v).any():
            mask = te_v | tr_v
            o_r, i_r = ref.reset(options={"reset_mask": mask})
            o_v, i_v = vec.reset(options={"reset_mask": mask})
            np.testing.assert_allclose(o_v, o_r, atol=1e-4)
    assert seen["truncated"] > 0
    if layer is None:
        assert seen["terminated"] > 0 and seen["cost"] > 0
    else:
        assert seen["terminated"] == 0 and seen["intervened"] > 0
    if mode == AutoresetMode.SAME_STEP:
        assert seen["final"] > 0
    return seen


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("layer", [None, "dopcbf"])
def test_batched_equals_scalar_envs_in_every_autoreset_mode(layer, mode):
    compare(layer, mode)


def test_the_intervention_penalty_is_the_wrappers():
    """The batched engine charges the penalty as SafetyFilter does (per unit of the filter's change of the
    normalised action, on the steps it intervenes): rewards equal step by step, and lower than without it."""
    with_penalty = compare("dopcbf", AutoresetMode.NEXT_STEP, intervention_penalty=1.0)
    without = compare("dopcbf", AutoresetMode.NEXT_STEP)
    assert with_penalty["intervened"] == without["intervened"] > 0
    assert with_penalty["return"] < without["return"] - 1.0


def test_reset_options_seeds_and_bad_input():
    env = QuadrotorVectorEnv(num_envs=3, layer="dopcbf")
    obs, info = env.reset(seed=[5, 6, 7], options={"start": [3.0, 4.0]})
    np.testing.assert_allclose(info["p"], [[3.0, 4.0]] * 3)
    single = gym.make(ENV_ID)
    o1, _ = single.reset(seed=6, options={"start": [3.0, 4.0]})
    np.testing.assert_array_equal(obs[1], o1)
    with pytest.raises(ValueError, match="start"):
        env.reset(options={"start": [20.0, 4.0]})  # inside the obstacle
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"wind": 1})
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full((3, 2), np.nan))
    with pytest.raises(ValueError, match="render_mode"):
        QuadrotorVectorEnv(num_envs=2, render_mode="human")
    with pytest.raises(ValueError, match="layer"):
        QuadrotorVectorEnv(num_envs=2, layer="dopcbff")


def test_lean_info_agrees_with_full_info():
    full = QuadrotorVectorEnv(num_envs=3, layer="dopcbf", autoreset_mode="SameStep")
    lean = QuadrotorVectorEnv(num_envs=3, layer="dopcbf", autoreset_mode="SameStep", info="lean")
    full.reset(seed=1)
    lean.reset(seed=1)
    for a in actions(np.random.default_rng(1), 200)[:, :3]:
        *_, i_f = full.step(a)
        *_, i_l = lean.step(a)
        for key in ("cost", "h_true", "collision", "jerk", "goals"):
            np.testing.assert_array_equal(i_l[key], i_f[key])
        np.testing.assert_array_equal(i_l["safety_filter"]["intervened"], i_f["safety_filter"]["intervened"])


def test_an_ignored_step_does_not_draw_from_the_row_generator():
    """NextStep: the step after a truncation ignores the row's action; if the drone reaches its goal in
    that step, no goal is drawn (the scalar env is reset instead): the row's generator continues as the
    scalar env's does, so the reset that follows is the same."""
    opts = {"start": [5.0, 4.0], "goal": [6.013, 4.0]}
    a = np.array([[1.0, 0.0]], dtype=np.float32)
    vec = QuadrotorVectorEnv(num_envs=1, max_episode_steps=1, wind="calm", goal_radius=1.0)
    vec.reset(seed=3, options=opts)
    *_, trunc, info1 = vec.step(a)
    assert trunc[0] and info1["goals"][0] == 0
    assert np.linalg.norm(np.array(opts["goal"]) - info1["p"][0]) < 1.0 + 0.015  # the ignored step reaches it
    obs, *_ = vec.step(a)
    single = QuadrotorWindEnv(wind="calm", goal_radius=1.0)
    single.reset(seed=3, options=opts)
    single.step(a[0])
    o_ref, _ = single.reset()
    np.testing.assert_array_equal(obs[0], o_ref)
