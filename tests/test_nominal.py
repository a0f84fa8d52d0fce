"""The nominal CLF-CBF-QP controller: closed form vs OSQP, tracking, equivalence with the filter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from dopcbf_gym.agents.nominal import (
    CLFCBFQP,
    CLFParams,
    NominalController,
    clf_cbf_closed_form,
    clf_terms,
    clf_unconstrained,
)
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.experiments.runner import ExperimentConfig, run_experiment
from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.layers import PROJECTING_LAYERS
from dopcbf_gym.model import ACCModel
from dopcbf_gym.rollout import rollout
from dopcbf_gym.systems.acc import ACCSystem

MODEL = ACCModel()
P = MODEL.params
CLF = CLFParams()


def _random_states(rng, n):
    return (
        rng.uniform(-10.0, 150.0, n),  # D
        rng.uniform(0.0, 35.0, n),  # v
        rng.uniform(0.0, 35.0, n),  # v_lead
        rng.uniform(-2.5, 2.5, n),  # d_hat
    )


def test_clf_unconstrained_minimises_the_eliminated_objective():
    rng = np.random.default_rng(1)
    for v, d_hat in zip(rng.uniform(0, 35, 200), rng.uniform(-2, 2, 200), strict=True):
        w, c = clf_terms(v, d_hat, MODEL, CLF)

        def cost(u, w=w, c=c):
            return u * u + CLF.p * max(0.0, w * u + c) ** 2

        ref = minimize_scalar(cost, bounds=(-50, 50), method="bounded", options={"xatol": 1e-12}).x
        u = clf_unconstrained(v, d_hat, MODEL, CLF)
        assert cost(u) <= cost(ref) + 1e-9
        assert u == pytest.approx(ref, abs=1e-5)


@pytest.mark.parametrize("kind", [*PROJECTING_LAYERS, "none"])
def test_closed_form_equals_osqp_on_random_states(kind):
    rng = np.random.default_rng(7)
    qp = CLFCBFQP(CLF, P.u_min, P.u_max)
    flt = Filter(ACCSystem.from_vehicle(MODEL), FilterConfig(layer=kind), 0.1)
    D, v, vl, dh = _random_states(rng, 800)
    t = flt.terms(kind, np.stack([D, v, vl], 1), np.asarray(dh)[:, None])["gap"]
    a, b = (t["a"][:, 0], t["b"]) if kind != "none" else (np.zeros(800), -np.ones(800))
    u_cf, ok_cf = clf_cbf_closed_form(v, dh, a, b, MODEL, CLF, P.u_min, P.u_max)  # batch
    w, c = clf_terms(v, dh, MODEL, CLF)
    checked = 0
    for i in range(800):
        lo = max(P.u_min, b[i] / a[i]) if a[i] > 0 else P.u_min
        hi = min(P.u_max, b[i] / a[i]) if a[i] < 0 else P.u_max
        if abs(hi - lo) < 1e-6:  # degenerate interval: feasibility is a matter of rounding
            continue
        u, slack, ok = qp.solve(float(w[i]), float(c[i]), float(a[i]), float(b[i]))
        assert ok == bool(ok_cf[i])
        u_s, ok_s = clf_cbf_closed_form(v[i], dh[i], a[i], b[i], MODEL, CLF, P.u_min, P.u_max)  # scalar
        assert ok_s == ok and u_s == pytest.approx(float(u_cf[i]), abs=1e-12)
        if ok:
            assert u == pytest.approx(float(u_cf[i]), abs=1e-6)
            assert slack == pytest.approx(max(0.0, w[i] * u + c[i]), abs=1e-5)
            assert a[i] * u - b[i] >= -1e-6 * max(1.0, abs(b[i]))
        else:
            assert u == P.u_min
        checked += 1
    assert checked > 700


def _steady_error(q, clf=CLF):
    """Hand-derived steady speed deficit of the soft CLF: e = (q / (2 p gamma))^(1/3)."""
    return np.cbrt(q / (2.0 * clf.p * clf.gamma))


@pytest.mark.parametrize("theta", [0.0, 0.15])
def test_tracks_v_ref_on_flat_road_and_climbs(theta):
    env = GradedACCEnv(env_preset="paper", dt=0.1, road={"kind": "constant", "theta": theta}, initial_gap=1e5)
    ctl = NominalController(env.model, CLF, layer="dopcbf", dt=0.1, solver="osqp")
    tr = rollout(env, ctl, seed=0, max_steps=600)
    v_end = tr["v"][-200:]
    q = -(MODEL.f_v(CLF.v_ref) + MODEL.disturbance(theta))  # acceleration that holds v_ref
    e = _steady_error(q)
    assert np.all(np.abs(v_end - (CLF.v_ref - e)) < 0.02)
    assert np.all(np.abs(v_end - CLF.v_ref) < 0.15)
    assert ctl.last["feasible"]


def test_observer_lets_the_clf_climb_better_than_without():
    errs = {}
    for use in (True, False):
        env = GradedACCEnv(env_preset="paper", dt=0.1, road={"kind": "constant", "theta": 0.15}, initial_gap=1e5)
        ctl = NominalController(env.model, CLF, layer="none", dt=0.1, solver="closed_form", use_observer=use)
        tr = rollout(env, ctl, seed=0, max_steps=400)
        errs[use] = abs(tr["v"][-1] - CLF.v_ref)
    assert errs[True] < 0.5 * errs[False]


@pytest.mark.parametrize("layer", ["cbf", "dopcbf"])
def test_joint_qp_equals_clf_only_nominal_behind_the_filter(layer):
    cfg = ExperimentConfig(layer=layer, horizon_s=40.0, solver="osqp")
    ref = run_experiment(cfg)
    env = GradedACCEnv(env_preset="paper", dt=cfg.dt, substeps=cfg.substeps, road="three_section")
    ctl = NominalController(
        env.model,
        cfg.clf,
        layer=layer,
        gains=ref.gains,
        dt=cfg.dt,
        solver="osqp",
        state_source=lambda: tuple(env.safety_state()),
    )
    tr = rollout(env, ctl, seed=0, max_steps=cfg.steps)
    assert np.max(np.abs(tr["u"] - ref.trajectory["u"])) < 1e-6
    assert np.max(np.abs(tr["D"] - ref.trajectory["D"])) < 1e-6


def test_policy_from_observation_resets_its_observer_each_episode():
    env = GradedACCEnv(env_preset="paper", dt=0.1, road={"kind": "constant", "theta": 0.1}, initial_gap=1e5)
    ctl = NominalController(env.model, CLF, layer="none", dt=0.1, solver="closed_form")
    a = rollout(env, ctl, seed=0, max_steps=50)
    b = rollout(env, ctl, seed=0, max_steps=50)
    np.testing.assert_array_equal(a["u"], b["u"])
    # the observer converged to the true disturbance (float32 observations: 1e-3 m/s^2)
    assert ctl.d_hat == pytest.approx(MODEL.disturbance(0.1), abs=1e-3)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="gamma"):
        CLFParams(gamma=-1.0)
    with pytest.raises(ValueError, match="layer"):
        NominalController(layer="magic")
    with pytest.raises(ValueError, match="solver"):
        NominalController(solver="cvx")
    with pytest.raises(ValueError, match="unknown clf key"):
        NominalController(clf={"gama": 1.0})
    ctl = NominalController()
    with pytest.raises(ValueError, match="observation"):
        ctl(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="observation"):
        ctl(np.array([1.0, np.nan, 0.0]))


def test_closed_form_equals_osqp_for_generic_rows_of_either_sign():
    rng = np.random.default_rng(11)
    qp = CLFCBFQP(CLF, P.u_min, P.u_max)
    n, checked, infeasible = 1500, 0, 0
    v, dh = rng.uniform(0, 35, n), rng.uniform(-2.5, 2.5, n)
    a, b = rng.uniform(-5, 5, n), rng.uniform(-40, 40, n)
    u_cf, ok_cf = clf_cbf_closed_form(v, dh, a, b, MODEL, CLF, P.u_min, P.u_max)
    w, c = clf_terms(v, dh, MODEL, CLF)
    for i in range(n):
        r = b[i] / a[i]
        if min(abs(r - P.u_min), abs(r - P.u_max)) < 1e-6:
            continue
        u, _, ok = qp.solve(float(w[i]), float(c[i]), float(a[i]), float(b[i]))
        assert ok == bool(ok_cf[i])
        if ok:
            assert u == pytest.approx(float(u_cf[i]), abs=1e-6)
        infeasible += not ok
        checked += 1
    assert checked > 1400 and 0 < infeasible < checked  # both cases occur
