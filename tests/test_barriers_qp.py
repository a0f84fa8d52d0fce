"""Barrier terms against finite differences and hand values; the QP against its closed form."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from dopcbf_gym.barriers import BARRIER_KINDS, ACCBarrier, CBFGains, iota_term, true_barrier
from dopcbf_gym.qp import OSQPProjector, ScalarFilterQP, project_1d


@pytest.mark.parametrize("kind", BARRIER_KINDS)
def test_gradients_match_finite_differences(model, kind):
    bar = ACCBarrier(kind, model)
    D, v, vl, dh = 60.0, 22.0, 20.0, 0.7
    t = bar.terms(D, v, vl, dh)
    eps = 1e-6
    assert t.dh_dD == pytest.approx((bar.terms(D + eps, v, vl, dh).h - bar.terms(D - eps, v, vl, dh).h) / (2 * eps))
    assert t.dh_dv == pytest.approx((bar.terms(D, v + eps, vl, dh).h - bar.terms(D, v - eps, vl, dh).h) / (2 * eps))
    fd = (bar.terms(D, v, vl, dh + eps).delta - bar.terms(D, v, vl, dh - eps).delta) / (2 * eps)
    assert t.ddelta_dd == pytest.approx(fd, abs=1e-7)
    assert t.a == t.dh_dv  # g1 = [0, 1]


def test_hand_computed_dopcbf_terms(model):
    g = CBFGains(alpha=1.0, sigma=5.0, nu=1.0, omega=0.5, observer_gain=3.0, kappa_max=0.0)
    bar = ACCBarrier("dopcbf", model, g)
    D, v, vl, dh = 70.0, 20.0, 20.0, -0.5
    den = 0.8 * 9.81 + 0.5
    t = bar.terms(D, v, vl, dh)
    assert t.h == pytest.approx(70 - 40 - 400 / (2 * den))
    assert t.dh_dv == pytest.approx(-2 - 20 / den)
    assert t.ddelta_dd == pytest.approx(-400 / (2 * den**2))
    b_err = t.dh_dv + t.ddelta_dd * 3.0
    alpha_d = 3.0 - 0.5  # l - nu/2 (the paper's l - nu/4 is a slip)
    assert t.iota == pytest.approx(b_err**2 / (4 * 5.0 * (alpha_d - 0.5)) + 5.0 * 0.25 / 2)
    # a u >= b  <=>  h_dot(u, d_hat) >= -alpha h + iota
    u = 0.3
    hdot = t.dh_dD * (vl - v) + t.dh_dv * (model.f_v(v) + u + dh)
    assert (t.a * u - t.b) == pytest.approx(hdot + 1.0 * t.h - t.iota)


def test_layers_differ_as_specified(model):
    D, v, vl, dh = 70.0, 20.0, 20.0, 1.0
    t = {k: ACCBarrier(k, model).terms(D, v, vl, dh) for k in BARRIER_KINDS}
    assert t["cbf"].iota == 0 and t["robust"].iota == 0 and t["cbf"].d_used == 0
    assert t["robust"].d_used == pytest.approx(9.81 * math.sin(0.2))
    assert t["docbf"].ddelta_dd == 0 and t["docbf"].d_used == dh
    assert t["docbf"].h == pytest.approx(t["robust"].h)
    assert t["docbf"].h == pytest.approx(true_barrier(D, v, -0.2, model))  # worst decline
    # DOp-CBF with the exact disturbance is the true barrier
    theta = -0.1
    d = model.disturbance(theta)
    assert ACCBarrier("dopcbf", model).terms(D, v, vl, d).h == pytest.approx(true_barrier(D, v, theta, model))


def test_arrays_give_the_same_terms(model, rng):
    bar = ACCBarrier("dopcbf", model, CBFGains(omega=0.3))
    D, v, dh = rng.uniform(10, 100, 50), rng.uniform(0, 35, 50), rng.uniform(-3, 3, 50)
    arr = bar.terms(D, v, 20.0, dh)
    for i in range(50):
        sc = bar.terms(float(D[i]), float(v[i]), 20.0, float(dh[i]))
        for name in ("h", "iota", "a", "b"):
            assert getattr(arr, name)[i] == pytest.approx(getattr(sc, name), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(
    "kwargs, msg",
    [
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": 5.5}, "2 alpha_d > alpha"),
        ({"nu": 6.0}, "nu"),
        ({"sigma": -1.0}, "sigma"),
        ({"omega": float("nan")}, "omega"),
        ({"observer_gain": 0.0}, "observer_gain"),
    ],
)
def test_gain_validation(kwargs, msg):
    with pytest.raises(ValueError, match=msg):
        CBFGains(**kwargs)


def test_iota_scales_as_documented():
    g = CBFGains(sigma=2.0, omega=0.0)
    assert iota_term(3.0, g) == pytest.approx(9.0 / (4 * 2.0 * (2.5 - 0.5)))


def test_osqp_and_closed_form_agree_on_thousands_of_states(model, rng):
    u_min, u_max = model.params.u_min, model.params.u_max
    qp = ScalarFilterQP(u_min, u_max, solver="osqp")
    bars = [ACCBarrier(k, model, CBFGains(omega=0.4)) for k in BARRIER_KINDS]
    n_checked = n_infeasible = 0
    for i in range(3000):
        bar = bars[i % 4]
        t = bar.terms(rng.uniform(0, 120), rng.uniform(0, 40), rng.uniform(0, 30), rng.uniform(-2, 2))
        u_ref = rng.uniform(u_min, u_max)
        res = qp.solve(u_ref, t.a, t.b)
        u_cf, feas_cf = project_1d(u_ref, t.a, t.b, u_min, u_max)
        assert res.feasible == feas_cf
        if not feas_cf:
            n_infeasible += 1
            assert res.u == u_min == u_cf  # maximal braking, reported
            continue
        n_checked += 1
        assert res.u == pytest.approx(u_cf, abs=1e-6)
        assert t.a * res.u - t.b >= -1e-6  # the barrier row holds to 1e-6
        assert u_min - 1e-9 <= res.u <= u_max + 1e-9
    assert n_checked > 1500 and n_infeasible > 20  # both cases really exercised


def test_closed_form_is_the_qp_optimum(rng):
    """Against a generic NLP solver (scipy SLSQP) on random 1-D instances."""
    for _ in range(200):
        a, b, u_ref = rng.normal(0, 3), rng.normal(0, 10), rng.uniform(-8, 3)
        u, feas = project_1d(u_ref, a, b, -7.8, 2.9)
        if not feas:
            assert max(a * -7.8, a * 2.9) < b  # truly no u in the box satisfies a u >= b
            continue
        res = minimize(
            lambda x, u_ref=u_ref: (x[0] - u_ref) ** 2,
            x0=[u],
            bounds=[(-7.8, 2.9)],
            constraints=[{"type": "ineq", "fun": lambda x, a=a, b=b: a * x[0] - b}],
            method="SLSQP",
            options={"ftol": 1e-14},
        )
        assert res.x[0] == pytest.approx(u, abs=1e-5)


def test_batch_closed_form_equals_scalar(rng):
    a, b, u_ref = rng.normal(0, 3, 500), rng.normal(0, 10, 500), rng.uniform(-8, 3, 500)
    a[:5] = 0.0
    u, feas = project_1d(u_ref, a, b, -7.8, 2.9)
    for i in range(500):
        us, fs = project_1d(float(u_ref[i]), float(a[i]), float(b[i]), -7.8, 2.9)
        assert u[i] == us and feas[i] == fs


def test_general_projector_two_inputs_two_rows(rng):
    qp = OSQPProjector([-1.0, -1.0], [1.0, 1.0], n_rows=2)
    for _ in range(100):
        A = rng.normal(size=(2, 2))
        b = rng.normal(size=2) * 0.3
        u_ref = rng.uniform(-2, 2, 2)
        res = qp.solve(u_ref, A, b)
        if not res.feasible:
            continue
        ref = minimize(
            lambda x, u_ref=u_ref: np.sum((x - u_ref) ** 2),
            x0=np.zeros(2),
            bounds=[(-1, 1)] * 2,
            constraints=[{"type": "ineq", "fun": lambda x, A=A, b=b: A @ x - b}],
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        if ref.success:
            np.testing.assert_allclose(res.u, ref.x, atol=1e-5)
            assert np.all(A @ res.u - b >= -1e-6)


def test_infeasible_reported_and_nothing_printed(capfd, model):
    qp = ScalarFilterQP(model.params.u_min, model.params.u_max, solver="osqp")
    res = qp.solve(2.0, -1.0, 100.0)  # needs u <= -100: impossible
    assert not res.feasible and res.u == model.params.u_min and res.status == "infeasible"
    res = qp.solve(2.0, -1.0, -100.0)  # inactive constraint
    assert res.feasible and res.u == pytest.approx(2.0, abs=1e-8)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_qp_input_validation():
    with pytest.raises(ValueError, match="solver"):
        ScalarFilterQP(-1.0, 1.0, solver="cvx")
    with pytest.raises(ValueError, match="u_min < u_max"):
        ScalarFilterQP(1.0, -1.0)
