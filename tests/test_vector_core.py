"""One formula for a float and for a batch: the batched core equals the scalar core row by row."""

from __future__ import annotations

import numpy as np
import pytest

from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.leaders import leader_speed_limit
from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.model import ACCModel
from dopcbf_gym.qp import project_1d
from dopcbf_gym.roads import RoadBatch, random_road
from dopcbf_gym.systems.acc import ACCSystem
from dopcbf_gym.vector import BatchedACC

RNG = np.random.default_rng(42)
M = 64


def test_model_step_batch_equals_scalar_rows():
    model = ACCModel()
    roads = [random_road(RNG) for _ in range(M)]
    batch = RoadBatch(roads)
    D, v, s = RNG.uniform(1, 100, M), RNG.uniform(0, 35, M), RNG.uniform(0, 3000, M)
    vl, u, al = RNG.uniform(0, 30, M), RNG.uniform(-7.8, 2.9, M), RNG.uniform(-3, 1, M)
    out = model.step(D, v, s, vl, u, 0.1, batch.grade, 2, al)
    for i in range(M):
        ref = model.step(D[i], v[i], s[i], vl[i], u[i], 0.1, roads[i].grade, 2, al[i])
        np.testing.assert_allclose([o[i] for o in out], ref, rtol=1e-15, atol=1e-12)


def test_rk4_is_fourth_order_on_a_constant_grade():
    """Halving the step divides the error by ~16 (reference: a very fine integration)."""
    model = ACCModel()

    def run(substeps):
        return np.array(model.step(50.0, 20.0, 0.0, 15.0, 1.0, 2.0, lambda s: 0.1, substeps, 0.0))

    fine = run(2000)
    e1, e2 = np.abs(run(4) - fine)[1], np.abs(run(8) - fine)[1]
    assert 12.0 < e1 / e2 < 20.0


def test_leader_limit_batch_equals_scalar():
    a, vl = RNG.uniform(-5, 1, M), RNG.uniform(0, 35, M)
    got = leader_speed_limit(a, vl, 0.1, 5.0, 30.0)
    want = [leader_speed_limit(float(x), float(y), 0.1, 5.0, 30.0) for x, y in zip(a, vl, strict=True)]
    np.testing.assert_array_equal(got, want)
    assert leader_speed_limit(-2.0, 5.1, 0.1, 5.0, 30.0) == pytest.approx(-1.0)  # (5 - 5.1) / 0.1
    assert leader_speed_limit(1.0, 29.95, 0.1, 5.0, 30.0) == pytest.approx(0.5)


@pytest.mark.parametrize("layer", LAYERS)
@pytest.mark.parametrize("fallback", [None, "robust"])
def test_decisions_on_many_rows_equal_each_row_alone(layer, fallback):
    """The compiled loop over rows (serial and parallel) against one row at a time."""
    flt = Filter(ACCSystem(), FilterConfig(layer=layer, gains={"omega": 0.1}, fallback=fallback), 0.1)
    n = 600  # above PARALLEL_MIN_ROWS: the parallel loop
    x = np.stack([RNG.uniform(1, 100, n), RNG.uniform(0, 35, n), RNG.uniform(0, 30, n)], 1)
    u_ref = RNG.uniform(-7.8, 2.9, (n, 1))
    many = flt.new_rows(n)
    many.d_hat[:] = RNG.uniform(-3, 3, (n, 1))
    many.hold[:] = RNG.uniform(size=n) < 0.5
    many.decide(x, u_ref)
    for i in range(0, n, 7):
        one = flt.new_rows(1)
        one.d_hat[:], one.hold[:] = many.d_hat[i], many.hold[i]
        one.decide(x[i : i + 1], u_ref[i : i + 1])
        assert one.u[0, 0] == many.u[i, 0] and np.array_equal(one.out[0], many.out[i])
    fb = many.out[:, 5].astype(bool)
    np.testing.assert_array_equal(fb, (fallback is not None) & ~many.hold)  # an explicit fallback acts on any layer
    if layer == "none" and fallback is None:
        np.testing.assert_array_equal(many.u, u_ref)  # 'none' projects nothing
    if fallback is not None and layer != "none":  # the fallback only ever tightens
        alone = Filter(ACCSystem(), FilterConfig(layer=layer, gains={"omega": 0.1}, fallback=None), 0.1).new_rows(n)
        alone.d_hat[:] = many.d_hat
        alone.decide(x, u_ref)
        assert np.all(many.u <= alone.u + 1e-12)


def test_observer_on_many_rows_equals_each_row_alone():
    flt = Filter(ACCSystem(), FilterConfig(), 0.1)
    n = 8
    v0 = RNG.uniform(5, 30, n)
    x0 = np.stack([np.full(n, 50.0), v0, np.full(n, 20.0)], 1)
    many = flt.new_rows(n)
    many.reset(slice(None), x0, declared_ok=np.array([True, True, False] + [True] * 5))
    singles = [flt.new_rows(1) for _ in range(n)]
    for i, o in enumerate(singles):
        o.reset(0, x0[i : i + 1], declared_ok=bool(many.declared_ok[i]))
    x = x0.copy()
    for _ in range(40):
        u = RNG.uniform(-7.8, 2.9, (n, 1))
        x_new = x.copy()
        x_new[:, 1] = np.maximum(x[:, 1] + 0.1 * (u[:, 0] + RNG.normal(0, 1, n)), 0.0)
        many.observe(x_new, u)
        for i, o in enumerate(singles):
            o.observe(x_new[i : i + 1], u[i : i + 1])
            assert o.d_hat[0, 0] == many.d_hat[i, 0] and o.error_bound[0] == many.error_bound[i]
            assert o.hold[0] == many.hold[i]
        x = x_new
    assert not many.hold[2]  # a disturbance declared outside the envelope is never 'holding'


def test_engine_observer_converges_to_a_constant_grade():
    """The batched observer estimates d = -g sin(theta) on constant grades (rate exp(-l t))."""
    thetas = np.array([-0.1, 0.0, 0.05, 0.15])
    eng = BatchedACC(4, GradedACCConfig.for_preset("paper", road="flat"), layer="none")
    from dopcbf_gym.roads import ConstantGrade

    eng.set_rows(np.arange(4), np.full(4, 80.0), np.full(4, 20.0), np.full(4, 20.0), [ConstantGrade(t) for t in thetas])
    for _ in range(60):  # 6 s at l = 3/s: error down by exp(-18)
        eng.step(np.zeros(4))
    np.testing.assert_allclose(eng.d_hat, -9.81 * np.sin(thetas), atol=1e-5)  # trapezoid drift: O(1e-6)
    np.testing.assert_allclose(eng.theta_hat, thetas, atol=1e-6 * 2)


def test_engine_rejects_bad_rows():
    eng = BatchedACC(3, GradedACCConfig.for_preset("paper"))
    with pytest.raises(ValueError, match="every row"):
        eng.set_rows(np.array([0]), 1.0, 1.0, 1.0, [random_road(RNG)])
    with pytest.raises(ValueError, match="one road per row"):
        eng.set_rows(np.arange(3), 1.0, 1.0, 1.0, [random_road(RNG)])


def test_osqp_scalar_fast_path_matches_closed_form_and_general_path():
    """The float fast path of OSQPProjector (skips the matrix update unless the row's sign flips)."""
    from dopcbf_gym.qp import OSQPProjector

    lo, hi = -7.848, 2.943
    fast, general = OSQPProjector(lo, hi), OSQPProjector(lo, hi)
    rng = np.random.default_rng(1)
    flips = 0
    prev = 1.0
    for _ in range(400):
        a = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 5.0))
        flips += np.sign(a) != np.sign(prev)
        prev = a
        b, u = float(rng.uniform(-10, 10)), float(rng.uniform(-8, 3))
        rf = fast.solve(u, a, b)
        rg = general.solve(np.array([u]), np.array([a]), np.array([b]))  # arrays: the general path
        uc, fc = project_1d(u, a, b, lo, hi)
        assert rf.feasible == rg.feasible == fc
        if fc:
            assert abs(rf.u[0] - uc) < 1e-8 and abs(rg.u[0] - uc) < 1e-8
        else:
            assert rf.u[0] == rg.u[0] == lo
    assert flips > 50
