"""Safety of the filter: forward invariance of the true safe set on many seeded roads."""

import numpy as np
import pytest

from dopcbf_gym.envs import GradedACCEnv
from dopcbf_gym.layer_sets import DISTURBANCE_LAYERS
from dopcbf_gym.systems.acc import CBFGains
from dopcbf_gym.wrappers import SafetyFilter

N_ROADS = 200


def _run(env, policy, seed, steps=1000):
    env.reset(seed=seed)
    rng = np.random.default_rng(seed + 10_000)
    h, D, t, col = [], [], [], False
    for _ in range(steps):
        _, _, term, trunc, info = env.step(policy(rng))
        h.append(info["h_true"])
        D.append(info["D"])
        t.append(info["t"])
        col = col or info["collision"]
        if term or trunc:
            break
    return np.array(h), np.array(D), np.array(t), col


FULL_THROTTLE = staticmethod(lambda rng: np.ones(1, np.float32))
UNIFORM = staticmethod(lambda rng: rng.uniform(-1, 1, 1).astype(np.float32))


@pytest.mark.parametrize("policy", [FULL_THROTTLE, UNIFORM], ids=["full-throttle", "uniform-random"])
def test_dopcbf_keeps_true_barrier_on_200_random_roads(policy):
    env = SafetyFilter(GradedACCEnv(env_preset="paper", road="random"), layer="dopcbf", solver="closed_form")
    raw = GradedACCEnv(env_preset="paper", road="random")
    unsafe_unfiltered = []
    for seed in range(N_ROADS):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed + 10_000)
        interventions = 0
        for _ in range(1000):
            _, _, term, trunc, info = env.step(policy.__func__(rng))
            assert not info["collision"], f"collision on road seed {seed}"
            assert info["h_true"] >= 0.0, f"h_true = {info['h_true']:.4f} < 0 on road seed {seed}"
            interventions += info["safety_filter"]["intervened"]
            if term or trunc:
                break
        # the same agent (same action stream) without the filter: does this road test the filter?
        raw.reset(seed=seed)
        rng = np.random.default_rng(seed + 10_000)
        for _ in range(1000):
            _, _, term, trunc, info = raw.step(policy.__func__(rng))
            if info["h_true"] < 0.0:
                unsafe_unfiltered.append(seed)
                assert interventions > 0, f"road {seed}: unsafe unfiltered, yet the filter never acted"
                break
            if term or trunc:
                break
    # the roads are a real test: without the filter this agent leaves the true safe set on some of them
    assert len(unsafe_unfiltered) >= (N_ROADS // 2 if policy is FULL_THROTTLE else 3), unsafe_unfiltered


@pytest.mark.parametrize("layer", DISTURBANCE_LAYERS)
@pytest.mark.parametrize("solver", ["osqp", "closed_form"])
def test_observer_layers_safe_on_three_section_road(layer, solver):
    env = SafetyFilter(GradedACCEnv(env_preset="paper", road="three_section"), layer=layer, solver=solver)
    for policy in (FULL_THROTTLE, UNIFORM):
        h, _, _, col = _run(env, policy.__func__, 0)
        assert not col and h.min() >= 0.0


def test_regular_cbf_fails_on_the_decline():
    env = SafetyFilter(GradedACCEnv(env_preset="paper", road="three_section"), layer="cbf")
    h, _, t, _ = _run(env, FULL_THROTTLE.__func__, 0)
    assert h.min() < 0.0
    k = int(np.argmax(h < 0))
    # the first violation happens on the way down (the paper: near t = 26 s)
    env.reset(seed=0)
    for _ in range(k + 1):
        _, _, _, _, info = env.step(np.ones(1, np.float32))
    assert info["h_true"] < 0.0 and info["theta"] < 0.0
    assert 20.0 <= t[k] <= 32.0


def test_unfiltered_full_throttle_collides():
    env = SafetyFilter(GradedACCEnv(env_preset="paper", road="three_section"), layer="none")
    h, _, _, col = _run(env, FULL_THROTTLE.__func__, 0)
    assert col and h.min() < 0


def test_robust_safe_set_of_the_theorem_is_forward_invariant():
    """h_dhat - sigma V_e >= 0 along trajectories when omega bounds the true |d_dot|."""
    for seed in range(20):
        env = GradedACCEnv(env_preset="paper", road="random")
        env.reset(seed=seed)
        omega = env.road.disturbance_rate_bound(v_max=40.0)
        gains = CBFGains(omega=omega)
        f = SafetyFilter(env, layer="dopcbf", gains=gains, solver="closed_form")
        f.reset(seed=seed)
        for _ in range(1000):
            _, _, term, trunc, info = f.step(np.ones(1, np.float32))
            e = info["d"] - info["safety_filter"]["d_hat"]
            x = [info["D"], info["v"], info["v_lead"]]
            h_dhat = f.filter.rows("dopcbf", x, [info["safety_filter"]["d_hat"]])[0]["h"]
            assert h_dhat - gains.sigma * 0.5 * e * e >= -1e-9
            assert info["h_true"] >= 0.0
            if term or trunc:
                break
