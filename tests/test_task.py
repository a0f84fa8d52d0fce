"""The ACC task: leaders (constant, braking, trace, HWFET, mixed), the reward, named env presets, safe starts."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats as sps

import dopcbf_gym  # noqa: F401
from dopcbf_gym.envs import GradedACCConfig, GradedACCEnv, LeaderConfig, RewardConfig, hwfet_trace
from dopcbf_gym.envs.leaders import draw_plan, trace_plan
from dopcbf_gym.envs.rewards import ZHU_SIGMA, headway_term, reward_terms
from dopcbf_gym.systems.acc import CBFGains
from dopcbf_gym.task import true_barrier

# --- leaders ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"kind": "trace", "time": [0, 2, 1], "speed": [1, 2, 3]}, "strictly increasing"),
        ({"kind": "trace", "time": [0, 1, 1], "speed": [1, 2, 3]}, "strictly increasing"),
        ({"kind": "trace", "time": [0, 1, 2], "speed": [1, float("nan"), 3]}, "finite"),
        ({"kind": "trace", "time": [0, 1, 2], "speed": [1, -0.5, 3]}, r"in \[0, 100\] m/s"),
        ({"kind": "trace", "time": [0, 1, 2], "speed": [1, 2]}, "same length"),
        ({"kind": "trace", "time": [0, 1], "speed": [1, 2], "offset": 5.0}, "past the trace"),
        ({"kind": "teleport"}, "leader.kind"),
        ({"kind": "mixed", "mix": ["constant", "ufo"]}, "mix"),
        ({"kind": "constant", "time": [0, 1]}, "only for kind='trace'"),
    ],
)
def test_bad_leaders_raise_at_construction(spec, match):
    with pytest.raises((ValueError, TypeError), match=match):
        GradedACCEnv(leader=spec)


def test_unknown_leader_name_raises():
    with pytest.raises(ValueError, match="leader"):
        GradedACCEnv(leader="hwfett")


def test_hwfet_is_shipped_with_its_provenance():
    t, s = hwfet_trace()
    assert len(t) == 766 and t[0] == 0.0 and t[-1] == 765.0
    assert max(s) == pytest.approx(26.8, abs=0.05) and np.mean(s) == pytest.approx(21.55, abs=0.05)
    from importlib import resources

    readme = (resources.files("dopcbf_gym") / "data" / "drive-cycles" / "README.md").read_text()
    assert "public domain" in readme.replace("\n", " ")
    assert "HWFET" in readme


def test_trace_leader_drives_the_schedule_exactly_at_the_samples():
    t, s = hwfet_trace()
    env = GradedACCEnv(leader={"kind": "hwfet", "offset": 100.0}, road="flat", initial_gap=500.0, initial_speed=0.0)
    env.reset(seed=0)
    assert env.v_lead == pytest.approx(s[100])
    for k in range(1, 601):
        _, _, term, _, info = env.step(np.zeros(1, np.float32))
        assert not term
        if k % 10 == 0:
            assert info["v_lead"] == pytest.approx(s[100 + k // 10], abs=1e-9), k


def test_trace_plan_interpolates_between_samples():
    plan = trace_plan([0.0, 10.0, 20.0], [0.0, 10.0, 0.0], offset=5.0)
    assert plan.speed0 == 5.0 and plan.times[:2].tolist() == [5.0, 15.0] and plan.acc[:2].tolist() == [1.0, -1.0]
    assert math.isinf(plan.times[-1]) and plan.acc[-1] == 0.0


def test_a_trace_plays_what_it_holds_now():
    """A trace's table is made once and found again by its tuples' identity (a reset plays the same trace); a
    list may change between plays: it is looked up by content, never served a stale table."""
    time, speed = [0.0, 10.0, 20.0], [0.0, 10.0, 0.0]
    assert trace_plan(time, speed, offset=5.0).acc[:2].tolist() == [1.0, -1.0]
    speed[1] = 20.0
    assert trace_plan(time, speed, offset=5.0).acc[:2].tolist() == [2.0, -2.0]
    t, s = tuple(time), tuple(speed)
    first, again = trace_plan(t, s, 5.0), trace_plan(t, s, 5.0)
    assert first.acc.tolist() == again.acc.tolist() == trace_plan(list(t), list(s), 5.0).acc.tolist()
    assert trace_plan((0.0, 10.0, 20.0), (0.0, 10.0, 0.0), 5.0).acc[:2].tolist() == [1.0, -1.0]  # equal, not same


def test_random_trace_offset_is_seeded_and_leaves_room_for_the_episode():
    lc = LeaderConfig.hwfet(window_s=100.0)
    p1 = draw_plan(lc, np.random.default_rng(3))
    p2 = draw_plan(lc, np.random.default_rng(3))
    assert p1.speed0 == p2.speed0 and np.array_equal(p1.times, p2.times) and np.array_equal(p1.acc, p2.acc)
    t, s = hwfet_trace()
    offsets = [765.0 - draw_plan(lc, np.random.default_rng(i)).times[-2] for i in range(50)]
    assert max(offsets) <= 665.0 + 1e-9 and min(offsets) >= 0.0 and np.std(offsets) > 50.0


def test_mixed_leader_draws_every_kind_and_the_env_reports_it():
    env = GradedACCEnv()
    kinds = set()
    for seed in range(40):
        _, info = env.reset(seed=seed)
        kinds.add(info["leader"])
    assert kinds == {"constant", "braking", "trace"}


def test_braking_leader_stays_in_its_speed_range():
    env = GradedACCEnv(leader="braking", road="flat", initial_gap=1e4)
    env.reset(seed=5)
    lo, hi = env.config.leader.min_speed, env.config.leader.max_speed
    v = []
    for _ in range(1000):
        _, _, _, _, info = env.step(np.zeros(1, np.float32))
        v.append(info["v_lead"])
    assert min(v) >= lo - 1e-9 and max(v) <= hi + 1e-9 and max(v) - min(v) > 5.0


# --- the reward ----------------------------------------------------------------------------


def test_headway_term_is_the_lognormal_density_normalised_at_its_mode():
    mode = 3.5
    mu = math.log(mode) + ZHU_SIGMA**2
    dist = sps.lognorm(s=ZHU_SIGMA, scale=math.exp(mu))
    assert dist.pdf(mode) > dist.pdf(mode * 1.01) and dist.pdf(mode) > dist.pdf(mode * 0.99)  # the mode
    for tau in (0.5, 1.26, 2.0, 3.5, 5.0, 9.0):
        assert headway_term(20.0 * tau, 20.0, mode, ZHU_SIGMA) == pytest.approx(
            dist.pdf(tau) / dist.pdf(mode), rel=1e-12
        )
    arr = headway_term(np.array([35.0, 70.0, 10.0]), np.array([10.0, 20.0, 0.0]), mode, ZHU_SIGMA)
    assert arr[0] == pytest.approx(arr[1]) and arr[2] == 0.0  # standstill: no headway


def test_reward_pays_the_headway_when_following_and_speed_when_free():
    w = RewardConfig().resolve(-7.848, 2.943, 0.1)
    follow = reward_terms(70.0, 20.0, 0.0, 0.0, 0.1, 0.0, 25.0, w)  # 3.5 s behind, at the leader's 20 m/s
    close_fast = reward_terms(40.0, 25.0, 0.0, 0.0, 0.1, 0.0, 25.0, w)  # 1.6 s at v_ref: closing in
    free = reward_terms(1000.0, 25.0, 0.0, 0.0, 0.1, 0.0, 25.0, w)
    assert follow.efficiency == pytest.approx(1.0) and free.efficiency == pytest.approx(1.0)
    assert close_fast.efficiency < 0.3  # tailgating at the cruise speed does not pay
    assert follow.alive == w.jerk and follow.reward == pytest.approx(1.0 + w.jerk)


def test_every_step_reward_is_nonnegative_so_a_crash_never_pays():
    """The alive-bonus argument, numerically: under PPO's initial exploration noise (std 1) and under
    bang-bang actions, no step's reward is negative; a crash ends a stream of >= 0 rewards and costs more."""
    env = gym.make("dopcbf_gym/GradedACC-v0")
    cfg = env.unwrapped.config
    p = cfg.params
    assert cfg.reward.min_step_reward(p.u_min, p.u_max, cfg.dt) >= 0.0
    rng = np.random.default_rng(0)
    rewards, crashes = [], 0
    for ep in range(30):
        env.reset(seed=ep)
        for k in range(1000):
            a = rng.normal(0.0, 1.0, 1) if ep % 2 else np.array([1.0 if k % 2 else -1.0])
            _, r, term, trunc, info = env.step(a.astype(np.float32))
            if term:
                crashes += 1
                assert r <= 2.0 - cfg.reward.collision  # the crash step is the only negative one
                break
            rewards.append(r)
            if trunc:
                break
    rewards = np.array(rewards)
    assert rewards.min() >= 0.0 and rewards.mean() > 0.0
    assert crashes > 0  # the noisy agents did crash, so the statement was tested


def test_safety_is_not_in_the_reward():
    env = GradedACCEnv(road="three_section", leader="constant", initial_gap=40.0, initial_speed=20.0)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["cost"] == 1.0  # inside the unsafe set ...
    t = info["reward_terms"]
    assert r == pytest.approx(t["efficiency"] + t["jerk"] + t["collision"] + t["alive"])  # ... and no term says so


def test_paper_preset_is_the_papers_experiment():
    cfg = GradedACCConfig.for_preset("paper")
    assert cfg.leader.kind == "constant" and cfg.leader.speed == 20.0
    assert cfg.initial_gap == 70.0 and cfg.initial_speed == 20.0 and cfg.v_ref == 25.0
    assert cfg.reward.headway_mode_s is None and cfg.reward.alive == 0.0
    env = gym.make("dopcbf_gym/GradedACCPaper-v0", road="flat")
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs, [70.0, 20.0, 0.0, 3.5, 0.0])  # gap, speed, relative speed, headway, closing rate
    _, r, *_ = env.step(np.zeros(1, np.float32))
    assert r == pytest.approx(math.exp(-(((info["v"] - 25.0) / 5.0) ** 2)), abs=0.02)
    with pytest.raises(ValueError, match="env_preset"):
        GradedACCEnv(env_preset="pap")


def test_reward_validation():
    with pytest.raises(ValueError, match="free_headway_s"):
        RewardConfig(headway_mode_s=3.0, free_headway_s=2.0)
    with pytest.raises(ValueError, match="reward.alive"):
        RewardConfig(alive=-1.0)
    with pytest.raises(ValueError, match="reward"):
        GradedACCEnv(reward="fast")


# --- starts and roads ------------------------------------------------------------------------


def test_acc_task_starts_inside_the_true_safe_set():
    env = GradedACCEnv()
    for seed in range(200):
        env.reset(seed=seed)
        assert true_barrier(env.D, env.v, env.road.grade(0.0), env.model) >= 0.0
        assert env.v == env.v_lead  # the ego starts at the leader's speed


def test_road_as_pairs_is_accepted_and_a_bad_sequence_says_what_is_accepted():
    env = GradedACCEnv(road=[(0.0, 0.0), (500.0, -0.1), (1000.0, 0.05)])
    env.reset(seed=0)
    assert env.road.grade(500.0) == pytest.approx(-0.1)
    with pytest.raises(TypeError, match=r'\{"kind": "table"'):
        GradedACCEnv(road=[1.0, 2.0, 3.0])


# --- the filter on the ACC task ------------------------------------------------------------


def _worst_h(gains, seeds):
    """Full throttle behind DOp-CBF on the acc task, one episode per seed, on the batched engine
    (the scalar env + SafetyFilter path, step for step: tests/test_rl_benchmark.py)."""
    from dopcbf_gym.agents.simple import FullThrottle
    from dopcbf_gym.evaluation import evaluate_batched

    runs = evaluate_batched(FullThrottle(), seeds, "dopcbf", gains=gains)
    return min(r["min_h_true"] for r in runs), sum(int(r["collision"]) for r in runs)


def test_certified_dopcbf_keeps_full_throttle_safe_with_every_leader():
    """kappa_max covers every shipped road generator: 0 violations on 500 roads x mixed leaders."""
    worst, collisions = _worst_h(CBFGains.certified(), range(500))
    assert collisions == 0 and worst >= 0.0


def test_the_papers_omega_zero_design_is_not_certified_on_the_acc_task():
    """With omega = 0 (the paper's constant-grade design) full throttle leaves the true safe set on
    some road of the acc task (observer lag on a changing grade); the certified gains do not."""
    from dopcbf_gym.filter import EnvelopeWarning

    with pytest.warns(EnvelopeWarning, match="do not cover"):
        worst, collisions = _worst_h(CBFGains.paper(), range(500))
    assert collisions == 0 and worst < 0.0


def test_state_dependent_bound_enters_iota_and_the_observer_bound():
    from dopcbf_gym.filter import EnvelopeWarning, Filter, FilterConfig
    from dopcbf_gym.systems.acc import ACCSystem

    g = CBFGains.certified()
    assert g.omega_at(20.0) == pytest.approx(9.81 * 0.0045 * 20.0)
    with pytest.warns(EnvelopeWarning):
        b0 = Filter(ACCSystem(), FilterConfig(gains=CBFGains.paper())).rows("dopcbf", [80.0, 20.0, 20.0], [0.0])[0]
    b1 = Filter(ACCSystem(), FilterConfig(gains=g)).rows("dopcbf", [80.0, 20.0, 20.0], [0.0])[0]
    assert b1["iota"] - b0["iota"] == pytest.approx(g.sigma * g.omega_at(20.0) ** 2 / (2 * g.nu))
    with pytest.raises(ValueError, match="kappa_max"):
        CBFGains(kappa_max=-1e-3)
