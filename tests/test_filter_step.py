"""The filtered step written once: the same decisions on floats (the wrapper) and on rows (the engines)."""

from __future__ import annotations

import numpy as np
import pytest

from dopcbf_gym.barriers import ACCBarrier, CBFGains
from dopcbf_gym.envelope import DesignEnvelope, EnvelopeMonitor
from dopcbf_gym.filter_step import closed_form, decide, observe
from dopcbf_gym.model import ACCModel
from dopcbf_gym.observer import RoadGradeObserver
from dopcbf_gym.qp import ScalarFilterQP

M = ACCModel()
U_MIN, U_MAX = float(M.params.u_min), float(M.params.u_max)


@pytest.mark.parametrize("layer", ["dopcbf", "docbf", "cbf", "robust", "none"])
@pytest.mark.parametrize("fallback", [None, "robust"])
def test_decide_on_rows_equals_decide_on_each_float(layer, fallback):
    rng = np.random.default_rng(0)
    n = 200
    D, v, vl = rng.uniform(1, 120, n), rng.uniform(0, 35, n), rng.uniform(0, 35, n)
    d_hat, u_ref = rng.uniform(-2, 2, n), rng.uniform(U_MIN, U_MAX, n)
    hold = rng.uniform(size=n) < 0.5
    g = CBFGains()
    bar = ACCBarrier("dopcbf" if layer == "none" else layer, M, g)
    fb = None if fallback is None else ACCBarrier(fallback, M, g)
    proj = closed_form(U_MIN, U_MAX)
    rows = decide(layer, bar, fb, D, v, vl, d_hat, u_ref, hold, proj, 1e-6)
    qp = ScalarFilterQP(U_MIN, U_MAX, solver="osqp")

    def osqp(u, a, b):
        r = qp.solve(u, a, b)
        return float(r.u), bool(r.feasible), r.solve_time

    for i in range(n):
        one = decide(layer, bar, fb, float(D[i]), float(v[i]), float(vl[i]), float(d_hat[i]), float(u_ref[i]),
                     bool(hold[i]), osqp, 1e-6)  # fmt: skip
        assert one.u == pytest.approx(rows.u[i], abs=1e-8)
        assert one.feasible == rows.feasible[i] and one.intervened == rows.intervened[i]
        assert one.fallback_active == rows.fallback_active[i] == (fallback is not None and not hold[i])
        assert one.terms.b == pytest.approx(rows.terms.b[i], rel=1e-12)
    if layer == "none" and fallback is None:
        np.testing.assert_array_equal(rows.u, u_ref)  # 'none' projects nothing
    if fallback is not None:  # the fallback only ever tightens the layer's row
        alone = decide(layer, bar, None, D, v, vl, d_hat, u_ref, hold, proj, 1e-6)
        if layer != "none":
            assert np.all(rows.u <= alone.u + 1e-12)


def test_observe_on_rows_equals_observe_on_each_float():
    rng = np.random.default_rng(1)
    n, env = 6, DesignEnvelope()
    mon_rows = EnvelopeMonitor(env, M, 0.1, 3.0)
    obs_rows = RoadGradeObserver(M, 3.0, 0.1, kappa_max=env.kappa_max)
    v0 = rng.uniform(5, 30, n)
    obs_rows.reset(v0.copy())
    singles = [RoadGradeObserver(M, 3.0, 0.1, kappa_max=env.kappa_max) for _ in range(n)]
    for i, o in enumerate(singles):
        o.reset(float(v0[i]))
    mr, ms = mon_rows.initial(n), [mon_rows.initial() for _ in range(n)]
    road_ok = np.array([True, True, False, True, True, True])
    v = v0.copy()
    for _ in range(40):
        u = rng.uniform(U_MIN, U_MAX, n)
        v_new = np.maximum(v + 0.1 * (u + rng.normal(0, 1, n)), 0.0)
        mr, hold = observe(obs_rows, mon_rows, mr, u, v_new, road_ok)
        for i in range(n):
            ms[i], h = observe(singles[i], mon_rows, ms[i], float(u[i]), float(v_new[i]), bool(road_ok[i]))
            assert h == hold[i]
            assert singles[i].d_hat == pytest.approx(obs_rows.d_hat[i], abs=1e-12)
            assert singles[i].error_bound == pytest.approx(obs_rows.error_bound[i], abs=1e-12)
        v = v_new
    assert not hold[2]  # a road outside the envelope is never 'holding'
