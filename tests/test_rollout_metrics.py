"""The rollout recorder and the shared metrics, against hand-computed values."""

import math

import numpy as np
import pytest

from dopcbf_gym.envs import GradedACCEnv
from dopcbf_gym.metrics import aggregate, mean_ci95, rms_jerk, summarize
from dopcbf_gym.rollout import Trajectory, rollout
from dopcbf_gym.wrappers import SafetyFilter


def _synthetic() -> Trajectory:
    n = 6
    data = {
        "t": 0.1 * np.arange(1, n + 1),
        "s": np.array([1.0, 2.0, 3.0, 600.0, 700.0, 800.0]),
        "D": np.array([50.0, 40.0, 30.0, 20.0, 10.0, 5.0]),
        "v": np.array([20.0, 22.0, 24.0, 26.0, 28.0, 30.0]),
        "u": np.array([0.0, 1.0, 1.0, -1.0, 0.0, 0.0]),
        "h_true": np.array([3.0, 1.0, -1.0, -2.0, 0.5, 0.2]),
        "reward": np.ones(n),
        "intervened": np.array([False, True, True, False, False, False]),
        "feasible": np.array([True, True, True, True, False, True]),
        "solve_time": np.full(n, np.nan),
    }
    return Trajectory(dt=0.1, v_ref=25.0, data=data)


def test_summary_matches_hand_computation():
    m = summarize(_synthetic(), warmup_s=0.0, sections={"flat": (0.0, 500.0)})
    assert m["violation_steps"] == 2 and m["any_violation"] and m["violation_share"] == pytest.approx(2 / 6)
    assert m["first_violation_s"] == pytest.approx(0.3)
    assert m["min_h_true"] == -2.0 and m["min_gap"] == 5.0 and m["mean_gap"] == pytest.approx(155 / 6)
    assert m["speed_error"] == pytest.approx((5 + 3 + 1 + 1 + 3 + 5) / 6)
    # du/dt: [10, 0, -20, 10, 0] m/s^3
    assert m["rms_jerk"] == pytest.approx(math.sqrt((100 + 0 + 400 + 100 + 0) / 5))
    assert m["rms_jerk_g"] == pytest.approx(m["rms_jerk"] / 9.81)
    assert m["interventions"] == 2 and m["intervention_rate"] == pytest.approx(1 / 3)
    assert m["infeasible_steps"] == 1 and m["return"] == 6.0
    assert m["mean_gap_flat"] == pytest.approx(40.0)
    # warm-up drops the changes that happen at t <= 0.25 s
    assert rms_jerk(_synthetic()["u"], 0.1, warmup_s=0.25) == pytest.approx(math.sqrt(500 / 3))


def test_aggregate_and_interval():
    a = summarize(_synthetic())
    b = dict(a, any_violation=False, violation_steps=0, collision=True)
    agg = aggregate([a, b])
    assert agg["episodes"] == 2 and agg["violation_episodes_pct"] == 50.0 and agg["collisions"] == 1
    assert agg["violation_time_share"] == pytest.approx(2 / 12)
    m, lo, hi = mean_ci95([1.0, 2.0, 3.0])
    assert m == 2.0 and lo == pytest.approx(2 - 4.302652729911275 / math.sqrt(3)) and hi > 3.0


def test_rollout_records_filtered_and_bare_envs():
    env = SafetyFilter(GradedACCEnv(road="three_section"), layer="dopcbf", solver="closed_form")
    traj = rollout(env, lambda obs: np.ones(1, np.float32), seed=0)
    assert len(traj) == 1000 and traj.truncated is False  # bare env: capped at MAX_EPISODE_STEPS
    assert traj["intervened"].any() and np.isfinite(traj["d_hat"]).all()
    assert np.all(traj["u"] <= traj["u_agent"] + 1e-12)
    bare = rollout(GradedACCEnv(road="flat"), lambda obs: np.zeros(1, np.float32), seed=0, max_steps=50)
    assert len(bare) == 50 and np.isnan(bare["d_hat"]).all() and not bare["intervened"].any()
    again = rollout(env, lambda obs: np.ones(1, np.float32), seed=0)
    for k in traj.data:
        np.testing.assert_array_equal(traj[k], again[k])
