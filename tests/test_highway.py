"""HighwayGradedEnv: highway-env traffic on a graded road, filtered by the unchanged SafetyFilter."""

from __future__ import annotations

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import dopcbf_gym  # noqa: F401 (registers the envs)
from dopcbf_gym.agents.highway_driver import HighwayDriverPolicy
from dopcbf_gym.envs.highway import HighwayGradedEnv
from dopcbf_gym.filter import EnvelopeWarning
from dopcbf_gym.interface import SafetyInterface
from dopcbf_gym.metrics import aggregate, cut_in_violation_mask, summarize
from dopcbf_gym.roads import ConstantGrade, KnotRoad
from dopcbf_gym.rollout import rollout
from dopcbf_gym.systems.acc import CBFGains
from dopcbf_gym.wrappers import SafetyFilter

FULL = np.array([1.0], dtype=np.float32)


def full_throttle(obs):
    return FULL


# --- Gymnasium / SB3 conventions ---------------------------------------------------------
def test_check_env_gymnasium_and_sb3():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checkers' warnings are failures
        check_env(gym.make("dopcbf_gym/HighwayGraded-v0", duration=2.0).unwrapped)
        check_env(
            gym.make(
                "dopcbf_gym/HighwayGraded-v0", duration=2.0, lanes_count=3, vehicles_count=9, lateral=True
            ).unwrapped
        )
        sb3_check_env(HighwayGradedEnv(duration=2.0), warn=True)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        check_env(SafetyFilter(gym.make("dopcbf_gym/HighwayGraded-v0", duration=2.0)))
    assert all("different from the unwrapped version" in str(x.message) for x in w)


def test_registered_and_implements_safety_interface():
    env = gym.make("dopcbf_gym/HighwayGraded-v0", duration=1.0)
    assert isinstance(env.unwrapped, SafetyInterface)
    assert env.spec.max_episode_steps is None  # highway-env's own duration ends the episode
    env.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        _, _, term, trunc, _ = env.step(np.zeros(1, np.float32))
        assert not term
        steps += 1
    assert steps == 10  # 1 s at 10 Hz


def test_config_errors_are_early_and_named():
    with pytest.raises(ValueError, match="intial_gap"):
        HighwayGradedEnv(intial_gap=50.0)
    with pytest.raises(ValueError, match="leader_speed"):
        HighwayGradedEnv(leader_speed=(25.0, 20.0))
    with pytest.raises(ValueError, match="simulation_frequency"):
        HighwayGradedEnv(simulation_frequency=15, policy_frequency=10)
    with pytest.raises(ValueError, match="action_mapping"):
        HighwayGradedEnv(action_mapping="cubic")
    with pytest.raises(ValueError, match="observation"):
        HighwayGradedEnv(observation={"type": "Kinematics"})
    env = HighwayGradedEnv(duration=1.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="reset option"):
        env.reset(options={"gap": 3.0})


@pytest.mark.parametrize("mapping", ["linear", "piecewise"])
def test_action_accel_mapping_round_trip(mapping):
    env = HighwayGradedEnv(action_mapping=mapping)
    p = env.acc_model.params
    assert env.action_to_input(np.array([-1.0]))[0] == pytest.approx(p.u_min)
    assert env.action_to_input(np.array([1.0]))[0] == pytest.approx(p.u_max)
    for a in np.linspace(-1.0, 1.0, 9):
        u = env.action_to_input(np.array([a]))[0]
        assert env.input_to_action([u])[0] == pytest.approx(a, abs=1e-12)
    mid = env.action_to_input(np.array([0.0]))[0]
    assert mid == pytest.approx(0.0 if mapping == "piecewise" else 0.5 * (p.u_min + p.u_max))


# --- dynamics: the grade term ------------------------------------------------------------
def _one_step_dv(theta: float, drag: bool, u_action: float = 0.0):
    env = HighwayGradedEnv(
        road=ConstantGrade(theta), action_mapping="piecewise", drag_in_plant=drag, vehicles_count=0, duration=5.0
    )
    env.reset(seed=0, options={"initial_speed": 20.0})
    _, _, _, _, info = env.step(np.array([u_action]))
    return info["v"] - 20.0, info


def test_grade_term_changes_ego_acceleration_by_minus_g_sin_theta():
    # hand computation: g sin(0.1) = 9.81 * 0.0998334 = 0.979366 m/s^2; one Euler step of 0.1 s
    dv_flat, _ = _one_step_dv(0.0, drag=False)
    dv_up, info_up = _one_step_dv(0.1, drag=False)
    dv_down, _ = _one_step_dv(-0.1, drag=False)
    assert dv_flat == pytest.approx(0.0, abs=1e-12)
    assert dv_up == pytest.approx(-0.0979366, abs=1e-6)
    assert dv_down == pytest.approx(+0.0979366, abs=1e-6)
    assert info_up["accel"] == pytest.approx(-0.979366, abs=1e-5)
    assert info_up["d"] == pytest.approx(-0.979366, abs=1e-5)
    # with drag c v^2 / M = 0.99428 * 400 / 1650 = 0.241037 m/s^2 and u = 0.3 g = 2.943 m/s^2
    dv, info = _one_step_dv(0.1, drag=True, u_action=1.0)
    assert info["u"] == pytest.approx(2.943)
    assert info["accel"] == pytest.approx(2.943 - 0.979366 - 0.241037, abs=1e-5)
    assert dv == pytest.approx(0.1 * (2.943 - 0.979366 - 0.241037), abs=1e-6)


def test_grade_is_read_at_the_ego_position_and_traffic_is_unaffected():
    road = KnotRoad([0.0, 100.0], [0.0, 0.15], interpolation="linear")
    env = HighwayGradedEnv(road=road, action_mapping="piecewise", drag_in_plant=False, duration=10.0)
    flat = HighwayGradedEnv(road=ConstantGrade(0.0), action_mapping="piecewise", drag_in_plant=False, duration=10.0)
    env.reset(seed=4)
    flat.reset(seed=4)
    for _ in range(30):
        s = env.vehicle.s
        v0 = env.vehicle.speed
        _, _, _, _, info = env.step(np.array([0.5]))
        flat.step(np.array([0.5]))
        theta = float(road.grade(s))
        assert info["accel"] == pytest.approx(0.5 * 2.943 - 9.81 * math.sin(theta), abs=1e-9)
        assert info["v"] == pytest.approx(v0 + 0.1 * info["accel"], abs=1e-9)
        # the other vehicles do not feel the grade: same traffic as on the flat road
        for a, b in zip(env.road.vehicles[1:], flat.road.vehicles[1:], strict=True):
            np.testing.assert_allclose(a.position, b.position)
    assert info["theta"] > 0.0


# --- measurement -----------------------------------------------------------------------
def test_gap_is_bumper_to_bumper_and_leader_speed_is_measured_each_step():
    env = HighwayGradedEnv(duration=20.0, speed_change_rate=0.5, action_mapping="piecewise")
    env.reset(seed=1)
    v_leads = []
    for _ in range(100):
        _, _, term, _, info = env.step(np.array([0.0]))
        ego, leader = env.vehicle, env.leader
        gap = leader.position[0] - ego.position[0] - 0.5 * (ego.LENGTH + leader.LENGTH)
        assert info["gap"] == pytest.approx(gap)
        assert env.measurement() == (info["gap"], info["v"], info["v_lead"])
        assert info["v_lead"] == pytest.approx(leader.speed, abs=1e-6)
        v_leads.append(info["v_lead"])
        assert not term
    assert np.ptp(v_leads) > 1.0  # the IDM leader's speed varies


def test_no_leader_reads_as_a_stopped_obstacle_at_the_sensor_range():
    env = SafetyFilter(HighwayGradedEnv(vehicles_count=0, duration=5.0, sensor_range=250.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(FULL)
    assert (info["gap"], info["v_lead"], info["leader_present"]) == (250.0, 0.0, False)
    assert not info["safety_filter"]["intervened"]  # far from the limit: full throttle passes
    assert info["h_true"] > 0.0


def test_cut_in_is_flagged_once_when_a_vehicle_enters_the_lane_ahead():
    from highway_env.vehicle.behavior import IDMVehicle

    env = HighwayGradedEnv(
        lanes_count=2, vehicles_count=0, duration=20.0, speed_change_rate=0.0, action_mapping="piecewise"
    )
    env.reset(seed=0, options={"initial_speed": 20.0})
    ego = env.vehicle
    lane1 = env.road.network.get_lane(("0", "1", 1))
    x = ego.position[0] + 40.0
    cutter = IDMVehicle(env.road, lane1.position(x, 0.0), lane1.heading_at(x), 20.0, target_speed=20.0)
    cutter.enable_lane_change = False
    cutter.target_lane_index = ("0", "1", 0)  # steer into the ego's lane
    env.road.vehicles.append(cutter)
    flags, gaps = [], []
    for _ in range(60):
        _, _, _, _, info = env.step(np.array([0.0]))
        flags.append(info["cut_in"])
        gaps.append(info["gap"])
    k = flags.index(True)
    assert sum(flags) == 1
    assert gaps[k - 1] == env.acc.sensor_range and gaps[k] < 40.0  # the gap jumps down at the cut-in
    assert env.leader is cutter


# --- the safety filter on this env -----------------------------------------------------
def test_dopcbf_keeps_full_throttle_safe_in_single_lane_traffic():
    env = SafetyFilter(HighwayGradedEnv(duration=15.0), layer="dopcbf", solver="closed_form")
    rows = [summarize(rollout(env, full_throttle, seed=s, extra_keys=("cut_in",))) for s in range(50)]
    agg = aggregate(rows)
    assert agg["episodes"] == 50
    assert agg["violation_episodes_pct"] == 0.0
    assert agg["collisions"] == 0
    assert agg["cut_ins"] == 0  # one lane: nobody can cut in
    assert agg["min_h_true"] >= 0.0
    assert all(r["steps"] == 150 for r in rows)  # every episode ran its full duration


def test_without_the_filter_full_throttle_collides():
    env = HighwayGradedEnv(duration=20.0)
    trajs = [rollout(env, full_throttle, seed=s) for s in range(10)]
    assert all(t.collided and t.terminated for t in trajs)
    assert all((t["h_true"] < 0).any() for t in trajs)


def test_filter_reports_observer_estimate_of_the_grade():
    env = SafetyFilter(HighwayGradedEnv(road=ConstantGrade(0.1), duration=10.0), layer="dopcbf")
    traj = rollout(env, lambda obs: np.array([0.5], np.float32), seed=0)
    assert traj["theta_hat"][-1] == pytest.approx(0.1, abs=2e-3)  # the DO converges on this plant


# --- policies, metrics, rollout ---------------------------------------------------------
@pytest.mark.parametrize("kind", ["idm", "linear"])
def test_highway_driver_policy_commands_bounded_accelerations(kind):
    env = HighwayGradedEnv(duration=5.0)
    pol = HighwayDriverPolicy(env, kind)
    obs, _ = env.reset(seed=2, options={"initial_gap": 200.0, "initial_speed": 10.0})
    assert pol.accel() > 0.0  # far leader, slower than v_ref: speed up
    p = env.acc_model.params
    for _ in range(20):
        a = pol(obs)
        assert env.action_space.contains(a)
        assert p.u_min <= env.action_to_input(a)[0] <= p.u_max
        obs, *_ = env.step(a)


def test_cut_in_violation_mask_by_hand():
    h = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -2.0])
    cut = np.array([0, 1, 0, 0, 0, 0, 1, 0], dtype=float)
    mask = cut_in_violation_mask(h, cut, dt=0.1, window_s=0.1)
    assert mask.tolist() == [False, True, True, False, False, False, False, True]
    assert cut_in_violation_mask(h, cut, dt=0.1, window_s=0.0).tolist() == [False, True, True] + [False] * 5


def test_rollout_extra_keys_and_v_ref():
    env = HighwayGradedEnv(duration=1.0, v_ref=22.0)
    traj = rollout(env, full_throttle, seed=0, extra_keys=("cut_in", "side_collision", "leader_present"))
    assert traj.v_ref == 22.0
    assert traj["leader_present"].tolist() == [1.0] * 10
    with pytest.raises(ValueError, match="extra_keys"):
        rollout(env, full_throttle, seed=0, extra_keys=("D",))


def test_seeded_reset_draws_the_same_road_and_traffic():
    env = HighwayGradedEnv(duration=3.0)
    runs = []
    for seed in (5, 5, 6):
        traj = rollout(env, lambda obs: np.array([0.2], np.float32), seed=seed)
        runs.append((traj["theta"], traj["v_lead"], env.profile.grade(np.linspace(0, 2000, 50))))
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(runs[0][2], runs[2][2])


def test_render_shows_highway_env_view_and_grade_strip():
    env = HighwayGradedEnv(render_mode="rgb_array", duration=2.0)
    env.reset(seed=0)
    env.step(np.array([0.5]))
    frame = env.render()
    h = env.config["screen_height"]
    assert frame.dtype == np.uint8 and frame.shape == (h + 70, env.config["screen_width"], 3)
    assert frame[:h].std() > 1.0  # highway-env drew the road and vehicles
    assert frame[h:].std() > 1.0  # the strip has the profile and the text
    env.close()


# --- the benchmark command ---------------------------------------------------------------
def test_highway_command_writes_tables_and_resumes(tmp_path):
    from dopcbf_gym.cli import main

    argv = [
        "highway",
        "--episodes",
        "2",
        "--scenarios",
        "single",
        "--agents",
        "full_throttle",
        "--layers",
        "none,dopcbf",
        "--duration",
        "5",
        "--timing-steps",
        "10",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    data = json.loads((tmp_path / "highway.json").read_text())
    rows = {r["layer"]: r for r in data["rows"]}
    assert rows["none"]["episodes"] == rows["dopcbf"]["episodes"] == 2
    assert rows["dopcbf"]["collisions"] == 0 and rows["dopcbf"]["violation_episodes_pct"] == 0.0
    # "none": the observer runs and reports, nothing is projected (full throttle is unsafe there)
    assert rows["none"]["intervention_rate"] == 0.0 and rows["dopcbf"]["intervention_rate"] > 0.0
    assert set(data["timing"]) >= {"none_ms", "dopcbf_osqp_ms", "dopcbf_closed_form_ms"}
    assert (tmp_path / "highway.md").read_text().count("| single | full_throttle |") == 2
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 4
    assert main([*argv[:-2], "--timing-steps", "0", "--out", str(tmp_path)]) == 0  # resumes: nothing to rerun
    from tests.figures import assert_figure

    assert_figure(tmp_path / "highway.png", (1000, 300))
    assert (tmp_path / "episodes.jsonl").read_text().splitlines() == lines
    assert json.loads((tmp_path / "highway.json").read_text())["rows"] == data["rows"]


def test_highway_command_is_a_thin_parser_over_the_library_module():
    from dopcbf_gym.commands import highway as cmd
    from dopcbf_gym.experiments import highway as lib
    from dopcbf_gym.layers import LAYERS

    assert tuple(lib.SCENARIOS) == cmd.SCENARIOS and cmd.AGENTS == lib.AGENTS
    assert cmd.LAYERS == lib.LAYERS and set(lib.LAYERS) == set(LAYERS)
    with pytest.raises(ValueError, match="layers"):
        lib.HighwayOptions(layers=("dop",))


def test_observer_lag_needs_the_omega_margin_on_fast_grade_changes():
    # seed 98 (found by `dopcbf highway`): the grade falls by 0.07 rad in 1.4 s while the ego
    # rides the barrier; with the paper's omega = 0 the observer's lag lets h_true dip by ~1 cm
    # (the filter's own barrier, at the estimated grade, stays >= 0); a bound omega = 0.5 m/s^3
    # on |d_dot| in iota removes the violation, and so does the default (certified) filter
    runs = {}
    for omega in (0.0, 0.5):
        with pytest.warns(EnvelopeWarning, match="do not cover"):
            env = SafetyFilter(HighwayGradedEnv(duration=16.0), gains=CBFGains.paper(omega=omega), solver="closed_form")
        runs[omega] = rollout(env, full_throttle, seed=98)
    runs["default"] = rollout(
        SafetyFilter(HighwayGradedEnv(duration=16.0), solver="closed_form"), full_throttle, seed=98
    )
    lagged = runs[0.0]
    assert -0.05 < lagged["h_true"].min() < 0.0
    assert lagged["h"].min() >= -1e-6 and not lagged.collided
    assert runs[0.5]["h_true"].min() > 0.0
    assert runs["default"]["h_true"].min() > 0.0
