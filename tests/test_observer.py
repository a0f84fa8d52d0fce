"""The derived disturbance observer on the ACC: convergence at rate l, error bounds, standstill."""

import math

import numpy as np
import pytest

from dopcbf_gym.envs import GradedACCEnv
from dopcbf_gym.filter import Filter, FilterConfig, lyapunov_error_bound
from dopcbf_gym.systems.acc import ACCSystem, theta_from_disturbance
from dopcbf_gym.wrappers import SafetyFilter


class _Observer:
    """The ACC filter's observer on one row: reset(v, d_hat0), update(u, v_new), d_hat, error_bound."""

    def __init__(self, drag: float = 0.0, discretization: str = "exact", gain: float = 3.0, dt: float = 0.1):
        cfg = FilterConfig(gains={"observer_gain": gain}, observer_discretization=discretization, fallback=None)
        self.f = Filter(ACCSystem(drag=drag), cfg, dt)
        self.rows = self.f.new_rows(1)

    def reset(self, v: float, d_hat0: float = 0.0) -> None:
        self.rows.reset(0, np.array([[50.0, v, 20.0]]), d_hat0=d_hat0)

    def update(self, u: float, v_new: float) -> None:
        self.rows.observe(np.array([[50.0, v_new, 20.0]]), np.array([[u]]), check=False)

    @property
    def d_hat(self) -> float:
        return float(self.rows.d_hat[0, 0])

    @property
    def error_bound(self) -> float:
        return float(self.rows.error_bound[0])


def test_constant_grade_error_decays_at_rate_l():
    env = SafetyFilter(GradedACCEnv(env_preset="paper", road={"kind": "constant", "theta": 0.08}), layer="none")
    env.reset(seed=0)
    d_true = -9.81 * math.sin(0.08)
    e0 = d_true - 0.0
    rng = np.random.default_rng(1)
    for k in range(1, 41):
        _, _, _, _, info = env.step(rng.uniform(-0.3, 0.3, 1))
        e = d_true - info["safety_filter"]["d_hat"]
        # the exact discretisation gives e_k = e_0 exp(-l t_k) (up to the trapezoid drag error)
        assert e == pytest.approx(e0 * math.exp(-3.0 * 0.1 * k), abs=2e-4 * abs(e0))
    assert info["safety_filter"]["theta_hat"] == pytest.approx(0.08, abs=1e-4)


def test_euler_discretisation_decays_at_its_own_rate():
    obs = _Observer(discretization="euler")
    obs.reset(10.0)
    v, d = 10.0, -1.0
    for k in range(1, 20):
        v += 0.1 * d
        obs.update(0.0, v)
        assert d - obs.d_hat == pytest.approx(d * 0.7**k, abs=1e-12)


def test_exact_discretisation_decays_as_exp_minus_l_t():
    obs = _Observer()
    obs.reset(10.0)
    v, d = 10.0, -1.0
    for k in range(1, 20):
        v += 0.1 * d
        obs.update(0.0, v)
        assert d - obs.d_hat == pytest.approx(d * math.exp(-0.3 * k), abs=1e-12)


def test_varying_grade_error_stays_within_bounds():
    env = GradedACCEnv(env_preset="paper", road="random")
    for seed in range(5):
        env.reset(seed=seed)
        omega = env.road.disturbance_rate_bound(v_max=40.0)
        envelope = {"kappa_max": env.road.max_grade_rate}  # the road's own: the constant bound covers it
        f = SafetyFilter(env, layer="dopcbf", gains={"omega": omega, "kappa_max": 0.0}, envelope=envelope)
        f.reset(seed=seed)
        road = env.road
        nu, l = 1.0, 3.0
        alpha_d = l - nu / 2
        rng = np.random.default_rng(seed)
        e0 = env.model.disturbance(road.grade(0.0))
        for k in range(1, 1001):
            _, _, term, trunc, info = f.step(rng.uniform(-0.3, 1, 1))  # keeps moving
            assert info["v"] > 0.0
            e = info["d"] - info["safety_filter"]["d_hat"]
            assert abs(e) <= info["safety_filter"]["error_bound"] + 1e-9
            assert 0.5 * e * e <= lyapunov_error_bound(0.1 * k, 0.5 * e0 * e0, alpha_d, omega, nu) + 1e-9
            if term:
                break


def _ramp_disturbance_errors(omega=1.0, steps=400, dt=0.1):
    """Observer on a disturbance that grows at the constant rate omega (drag-free model)."""
    obs = _Observer(dt=dt)
    obs.reset(10.0)
    v0, d0, errs = 10.0, 0.0, []
    for k in range(1, steps + 1):
        t = k * dt
        v = v0 + d0 * t + 0.5 * omega * t * t  # exact speed under d(t) = d0 + omega t, u = 0
        obs.update(0.0, v)
        errs.append(d0 + omega * t - obs.d_hat)
    return np.array(errs)


def test_paper_alpha_d_slip_corrected_bound_holds_and_papers_does_not():
    """V_e for a ramp disturbance: the corrected alpha_d = l - nu/2 bounds it, l - nu/4 does not."""
    omega, nu, l = 1.0, 4.0, 3.0
    e = _ramp_disturbance_errors(omega)
    V = 0.5 * e**2
    t = 0.1 * np.arange(1, len(e) + 1)
    ours = lyapunov_error_bound(t, 0.0, l - nu / 2, omega, nu)
    papers = lyapunov_error_bound(t, 0.0, l - nu / 4, omega, nu)
    assert np.all(ours + 1e-12 >= V)
    assert V[-1] > papers[-1]  # the paper's rate would claim a smaller steady error than the truth
    assert e[-1] == pytest.approx(omega / l, rel=0.02)  # continuous-time steady error omega / l


def test_theta_hat_is_clipped_and_gains_checked():
    assert theta_from_disturbance(100.0, 9.81, 0.2) == pytest.approx(-0.2)
    assert theta_from_disturbance(np.array([-100.0]), 9.81, 0.2)[0] == pytest.approx(0.2)
    with pytest.raises(ValueError, match="observer_gain"):
        _Observer(gain=-1.0)
    with pytest.raises(ValueError, match="unstable"):
        _Observer(gain=30.0, discretization="euler")


def test_estimate_is_held_at_standstill():
    obs = _Observer(drag=0.99428 / 1650)
    obs.reset(5.0, d_hat0=-0.4)
    bound = obs.error_bound
    obs.update(-7.0, 0.0)  # braked to a stop: the brakes hold, the speed says nothing about d
    assert obs.d_hat == pytest.approx(-0.4, abs=1e-12) and obs.error_bound == bound
    obs.update(1.0, 0.1)  # moving again: the observer resumes from the held estimate
    assert abs(obs.d_hat + 0.4) > 1e-3
