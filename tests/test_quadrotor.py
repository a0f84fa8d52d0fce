"""The quadrotor in wind: the env's conventions, its wind fields' bounds, the batched engine, the study."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dopcbf_gym  # noqa: F401 (registers the envs)
from dopcbf_gym.agents.goal_pd import GoalPD
from dopcbf_gym.envs.quadrotor import QuadrotorConfig, QuadrotorWindEnv
from dopcbf_gym.envs.wind import WindBatch, WindConfig
from dopcbf_gym.experiments.quadrotor import QuadrotorStudyConfig, run_study
from dopcbf_gym.layer_sets import DISTURBANCE_LAYERS
from dopcbf_gym.vector.quadrotor import BatchedQuadrotor
from dopcbf_gym.wrappers import SafetyFilter


def test_checkers_pass_on_the_env_and_the_shielded_env():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_env(gym.make("dopcbf_gym/QuadrotorWind-v0").unwrapped)
        check_env(gym.make("dopcbf_gym/QuadrotorWind-v0", render_mode="rgb_array").unwrapped)
        check_env(gym.make("dopcbf_gym/QuadrotorWindShielded-v0").unwrapped)
        check_env(SafetyFilter(gym.make("dopcbf_gym/QuadrotorWind-v0")))
    assert all("different from the unwrapped version" in str(x.message) for x in w)


def test_episodes_are_deterministic_under_a_seed_and_the_wind_is_hidden():
    runs = []
    for _ in range(2):
        env = gym.make("dopcbf_gym/QuadrotorWindShielded-v0")
        obs, _ = env.reset(seed=5)
        trace = [obs]
        for _ in range(100):
            obs, r, term, trunc, info = env.step(GoalPD()(obs))
            trace.append(np.concatenate([obs, [r, info["h_true"]], info["wind"]]))
        runs.append(np.concatenate(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert env.observation_space.shape == (12,)  # position, velocity, goal, obstacle, distances: no wind


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"dt": 0.0}, "dt"),
        ({"wind": {"kind": "hurricane"}}, "wind.kind"),
        ({"wind": {"max_x": -1.0}}, "wind.max_x"),
        ({"wind": {"gusts": -2}}, "wind.gusts"),
        ({"params": {"a_x": 20.0}}, "not flyable"),
        ({"params": {"radiuss": 1.0}}, "unknown parameter"),
        ({"params": {"x_hi": -1.0}}, "x_lo < x_hi"),
        ({"goal_radius": math.nan}, "goal_radius"),
    ],
)
def test_bad_configurations_are_rejected_naming_the_value(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        QuadrotorWindEnv(**kwargs)


def test_reset_options_are_checked():
    env = QuadrotorWindEnv()
    with pytest.raises(ValueError, match="free space"):
        env.reset(seed=0, options={"start": [20.0, 4.0]})  # inside the obstacle
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"wind": 3})
    obs, _ = env.reset(seed=0, options={"start": [3.0, 2.0], "goal": [35.0, 6.0]})
    assert obs[:2].tolist() == [3.0, 2.0] and obs[4:6].tolist() == [32.0, 4.0]


@pytest.mark.parametrize("kind", ["mixed", "gusts", "shear", "constant", "calm"])
def test_wind_fields_keep_their_bounds_and_rate_bounds(kind):
    """|d| within the box; |d(t + dt, z + dz) - d(t, z)| <= (rate_t + gradient |dz/dt|) dt along random motions."""
    cfg = WindConfig(kind=kind)
    n = 400
    wind = WindBatch(n, cfg)
    rng = np.random.default_rng(0)
    wind.set_rows(slice(None), rng, (0.0, 8.0))
    rate, grad = wind.bounds()
    assert np.all(rate <= cfg.rate_t * (1 + 1e-12)) and np.all(grad <= cfg.gradient * (1 + 1e-12))
    dt = 1e-3
    z = rng.uniform(0, 8, n)
    vz = rng.uniform(-5, 5, n)
    for t in np.linspace(0.0, 30.0, 60):
        d0 = wind(np.full(n, t), z)
        d1 = wind(np.full(n, t + dt), z + vz * dt)
        assert np.all(np.abs(d0) <= wind.box + 1e-12)
        lhs = np.linalg.norm(d1 - d0, axis=1) / dt
        assert np.all(lhs <= cfg.rate_t + cfg.gradient * np.abs(vz) + 1e-6)
    if kind == "calm":
        assert np.all(wind(np.zeros(n), z) == 0.0)


def test_batched_engine_equals_the_scalar_env_with_the_filter():
    n = 6
    envs = [SafetyFilter(QuadrotorWindEnv()) for _ in range(n)]
    rngs = []
    for i, e in enumerate(envs):
        e.reset(seed=100 + i)
        rngs.append(np.random.default_rng(100 + i))  # the same stream: wind, start, goal
    eng = BatchedQuadrotor(n, None, "dopcbf")
    eng.set_rows(slice(None), rngs)
    pd = GoalPD()
    for _ in range(300):
        obs = eng.observation()
        a = pd(obs)
        res = eng.step(a)
        for i, e in enumerate(envs):
            o, r, term, trunc, info = e.step(a[i])
            np.testing.assert_allclose(o, eng.observation()[i], rtol=0, atol=1e-4)  # float32 observations
            assert r == pytest.approx(res.reward[i], abs=1e-9)
            assert info["h_true"] == pytest.approx(res.h_true[i], abs=1e-9)
            assert info["safety_filter"]["intervened"] == res.intervened[i]
            assert term == res.collided[i]


def test_the_study_shows_the_layers_apart():
    """On 60 wind fields: the layers that account for the wind never leave the true safe set, the CBF does; DOp-CBF is faster
    to the goal than the robust layer."""
    res = run_study(QuadrotorStudyConfig(fields=60, horizon_s=20.0))
    by = {r["layer"]: r for r in res["rows"]}
    for layer in DISTURBANCE_LAYERS:
        assert by[layer]["violations"] == 0 and by[layer]["collisions"] == 0
    assert by["cbf"]["violations"] > 10
    assert by["dopcbf"]["time_to_goal_median_s"] < by["robust"]["time_to_goal_median_s"]
    assert by["dopcbf"]["goals_mean"] > by["robust"]["goals_mean"]


def test_stepping_after_a_crash_says_the_episode_ended_not_before_reset():
    env = QuadrotorWindEnv(wind="calm")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(2, np.float32))
    k = env.k
    env.reset(seed=0, options={"start": [k["x_lo"] + k["radius"] + 0.5, 0.5 * (k["z_lo"] + k["z_hi"])]})
    for _ in range(100):
        if env.step(np.array([-1.0, 0.0], np.float32))[2]:  # full acceleration into the wall behind it
            break
    else:
        pytest.fail("the drone did not hit the wall")
    with pytest.raises(RuntimeError, match=r"after the episode ended \(it terminated on a collision\); call reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))


def test_render_returns_a_frame():
    env = QuadrotorWindEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_config_round_trips_and_the_input_box_is_flyable_by_default():
    from dopcbf_gym.systems.quadrotor import input_box_is_flyable

    cfg = QuadrotorConfig()
    assert input_box_is_flyable(cfg.params) == []
    assert QuadrotorConfig(**{**cfg.__dict__}).params == cfg.params


def test_the_frame_names_every_number_and_marks_a_collision_and_the_filters_change():
    from test_env_wrapper import _texts, assert_every_number_is_named

    from dopcbf_gym.envs.quadrotor_render import frame_figure

    shielded = SafetyFilter(QuadrotorWindEnv(render_mode="rgb_array"))
    shielded.reset(seed=0)
    for _ in range(80):
        if shielded.step(np.array([1.0, 0.3], np.float32))[4]["safety_filter"]["intervened"]:
            break
    texts = _texts(frame_figure(shielded.unwrapped))
    assert_every_number_is_named(texts)
    du = (
        np.asarray(shielded.unwrapped.render_filter_state["u_applied"])
        - shielded.unwrapped.render_filter_state["u_agent"]
    )
    assert f"the filter's change \u0394u = ({du[0]:+.2f}, {du[1]:+.2f}) m/s\u00b2 (x, z)" in texts
    env = QuadrotorWindEnv(render_mode="rgb_array", wind="calm")
    k = env.k
    env.reset(seed=0, options={"start": [k["x_lo"] + k["radius"] + 0.5, 0.5 * (k["z_lo"] + k["z_hi"])]})
    while not env.step(np.array([-1.0, 0.0], np.float32))[2]:
        pass
    texts = _texts(frame_figure(env))
    assert_every_number_is_named(texts)
    assert "COLLISION with the left wall" in texts and any(t.startswith("VIOLATION: h_true = -") for t in texts)
