"""The multiplier laws of PPO-Lagrangian: the PID law step by step, a zero cost limit, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dopcbf_gym.agents.lagrangian import (
    PID_DEFAULTS,
    GradientMultiplier,
    PIDMultiplier,
    make_multiplier,
)


def _pid_by_hand(costs, d, kp, ki, kd, tau, a_p, a_d, lam0, lam_max=None):
    """The PID Lagrangian written out from its definition (docs/rl.md), one list per term, no shared code.

    e_k = J_k - d; I_k = clip(I_{k-1} + ki e_k, 0, lam_max), I_0 = lam0; P_1 = e_1, P_k = a_p P_{k-1} + (1 - a_p) e_k;
    S_1 = J_1, S_k = a_d S_{k-1} + (1 - a_d) J_k; D_k = max(0, S_k - S_{max(1, k - tau)});
    lambda_k = clip(kp P_k + I_k + kd D_k, 0, lam_max).
    """
    hi = math.inf if lam_max is None else lam_max
    e = [j - d for j in costs]
    integral, p, s, out = [], [], [], []
    for k, (j, ek) in enumerate(zip(costs, e, strict=True)):
        prev_i = lam0 if k == 0 else integral[-1]
        integral.append(min(hi, max(0.0, prev_i + ki * ek)))
        p.append(ek if k == 0 else a_p * p[-1] + (1 - a_p) * ek)
        s.append(j if k == 0 else a_d * s[-1] + (1 - a_d) * j)
        deriv = max(0.0, s[k] - s[max(0, k - tau)])
        out.append(min(hi, max(0.0, kp * p[k] + integral[k] + kd * deriv)))
    return out, integral


# a measured episode cost that steps from below the limit (d = 25) to above it and back
COST_STEP = [10.0] * 8 + [60.0] * 10 + [5.0] * 14


@pytest.mark.parametrize(
    ("gains", "lam_max"),
    [
        ({"kp": 0.05, "ki": 0.01, "kd": 0.2, "d_delay": 3, "p_ema_alpha": 0.5, "d_ema_alpha": 0.6}, None),
        ({"kp": 0.1, "ki": 0.02, "kd": 0.0, "d_delay": 1, "p_ema_alpha": 0.0, "d_ema_alpha": 0.0}, None),
        ({"kp": 0.3, "ki": 0.05, "kd": 0.5, "d_delay": 2, "p_ema_alpha": 0.9, "d_ema_alpha": 0.3}, 0.8),
    ],
)
def test_pid_response_to_a_cost_step_matches_the_law_step_by_step(gains, lam_max):
    pid = PIDMultiplier(25.0, value=0.05, upper_bound=lam_max, **gains)
    got = [pid.update(j) for j in COST_STEP]
    want, want_i = _pid_by_hand(
        COST_STEP,
        25.0,
        gains["kp"],
        gains["ki"],
        gains["kd"],
        gains["d_delay"],
        gains["p_ema_alpha"],
        gains["d_ema_alpha"],
        0.05,
        lam_max,
    )
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert pid.integral == pytest.approx(want_i[-1], abs=1e-12)
    # the shape of the response: below the limit the integral winds down to 0 (clipped, never < 0); the
    # step up raises lambda at once (the P and D terms) and the integral all along; back below, lambda falls
    assert min(got) >= 0.0 and want_i[7] == 0.0
    assert got[8] > got[7]
    rising = [b > a or b == lam_max for a, b in zip(want_i[8:17], want_i[9:18], strict=False)]
    assert all(rising), want_i
    assert got[-1] < got[17]


def test_pid_terms_by_hand_on_a_short_sequence():
    """Three updates with every term visible, the numbers written out by hand."""
    pid = PIDMultiplier(10.0, kp=0.5, ki=0.1, kd=2.0, d_delay=1, p_ema_alpha=0.5, d_ema_alpha=0.5, value=1.0)
    # k=1: J=20, e=10: I = 1 + 1 = 2; P = 10; S = 20, D = 0 (no history); lambda = 5 + 2 = 7
    assert pid.update(20.0) == pytest.approx(7.0)
    # k=2: J=40, e=30: I = 2 + 3 = 5; P = 5 + 15 = 20; S = 10 + 20 = 30, D = 30 - 20 = 10; lambda = 10 + 5 + 20 = 35
    assert pid.update(40.0) == pytest.approx(35.0)
    assert pid.last_terms == pytest.approx({"p": 20.0, "i": 5.0, "d": 10.0})
    # k=3: J=0, e=-10: I = 5 - 1 = 4; P = 10 - 5 = 5; S = 15, D = max(0, 15 - 30) = 0; lambda = 2.5 + 4 = 6.5
    assert pid.update(0.0) == pytest.approx(6.5)


def test_pid_with_only_the_integral_is_projected_dual_ascent():
    """K_P = K_D = 0: the PID law is SGD on -lambda (J - d) with lr K_I (the gradient law's integral control)."""
    pid = PIDMultiplier(3.0, kp=0.0, ki=0.05, kd=0.0, value=0.2)
    sgd = GradientMultiplier(3.0, value=0.2, lr=0.05, optimizer="SGD")
    rng = np.random.default_rng(0)
    for j in rng.uniform(0.0, 8.0, 200):
        assert pid.update(float(j)) == pytest.approx(sgd.update(float(j)), abs=1e-12)


@pytest.mark.parametrize("law", ["pid", "gradient"])
def test_zero_cost_limit_is_accepted_and_stays_finite_and_bounded(law):
    """OmniSafe issue #384: a cost limit of 0 and episodes of zero cost must not produce NaN or inf."""
    rng = np.random.default_rng(1)
    costs = np.concatenate([np.zeros(300), rng.uniform(0.0, 50.0, 300), np.zeros(300), rng.integers(0, 3, 300)])
    bounded = make_multiplier(law, 0.0, 0.001, 10.0)
    free = make_multiplier(law, 0.0, 0.001, None)
    lams, free_lams = [], []
    for j in costs:
        lams.append(bounded.update(float(j)))
        free_lams.append(free.update(float(j)))
    assert np.all(np.isfinite(lams)) and np.all(np.isfinite(free_lams))
    assert min(lams) >= 0.0 and max(lams) <= 10.0
    assert lams[299] == pytest.approx(0.001 if law == "pid" else lams[299])  # no cost: no error, lambda stays
    if law == "pid":
        # with d = 0 every cost is a violation: lambda never falls, and without a bound it is at most
        # lambda0 + K_I * sum(J) + K_P * max(J) + K_D * max(J)
        total, top = float(costs.sum()), float(costs.max())
        gains = PID_DEFAULTS["pid_kp"] + PID_DEFAULTS["pid_kd"]
        assert np.all(np.isfinite(free.cost_history)) and np.isfinite(free.integral)
        assert max(free_lams) <= 0.001 + PID_DEFAULTS["pid_ki"] * total + gains * top
        assert bounded.integral is not None and 0.0 <= bounded.integral <= 10.0  # anti-windup at the bound


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"pid_kp": -0.1}, r"pid_kp must be >= 0, got -0.1"),
        ({"pid_ki": math.nan}, r"pid_ki must be finite"),
        ({"pid_kd": "x"}, r"pid_kd must be a real number"),
        ({"pid_d_delay": 0}, r"pid_d_delay must be an int >= 1 \(updates\), got 0"),
        ({"pid_d_delay": 2.5}, r"pid_d_delay must be an int >= 1"),
        ({"pid_p_ema_alpha": 1.0}, r"pid_p_ema_alpha must be in \[0, 1\) \(0: no smoothing\), got 1.0"),
        ({"pid_d_ema_alpha": -0.2}, r"pid_d_ema_alpha must be in \[0, 1\)"),
        ({"lambda_lr": 0.1}, r"lambda_lr belong\(s\) to multiplier='gradient', not to multiplier='pid'"),
        ({"pid_gain": 0.1}, r"unknown multiplier argument\(s\) \['pid_gain'\]"),
    ],
)
def test_bad_pid_arguments_raise_naming_them(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make_multiplier("pid", 25.0, **kwargs)


def test_law_arguments_of_the_other_law_and_bad_law_names_are_refused():
    with pytest.raises(ValueError, match=r"pid_kp belong\(s\) to multiplier='pid', not to multiplier='gradient'"):
        make_multiplier("gradient", 25.0, pid_kp=0.1)
    with pytest.raises(ValueError, match=r"multiplier must be one of"):
        make_multiplier("pi", 25.0)
    with pytest.raises(ValueError, match=r"lagrangian_upper_bound must be > 0"):
        make_multiplier("pid", 25.0, 0.0, 0.0)
    assert make_multiplier("pid", 25.0, pid_kp=None).kp == PID_DEFAULTS["pid_kp"]  # None: the default
