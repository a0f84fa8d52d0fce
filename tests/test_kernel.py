"""The compiled kernel: the same formulas compiled and interpreted, serial and parallel, cached on disk."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from numba import njit

from dopcbf_gym import _jit as J
from dopcbf_gym import kernel as K
from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.leaders import draw_plan
from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.pool import Pool, knot_table
from dopcbf_gym.roads import ConstantGrade, KnotRoad, RoadBatch, RoadProfile, knot_grade, random_road
from dopcbf_gym.systems.acc import ACCSystem


def _problem(n: int, layer: str | None, fallback: str | None, seed: int = 0, leader: str = "braking"):
    """``n`` rows on mixed roads, random states inside and outside the safe set, scheduled leaders."""
    rng = np.random.default_rng(seed)
    cfg = GradedACCConfig(leader={"kind": leader})
    flt = Filter(ACCSystem.from_vehicle(cfg.params), FilterConfig(layer=layer or "dopcbf", fallback=fallback), cfg.dt)
    params = K.kernel_params(cfg, flt if layer is not None else None, 0.3)
    fpp = np.stack([flt.P, flt.PM]) if layer is not None else K.NO_FILTERS
    roads = [
        random_road(rng, theta_max=0.15)
        if i % 3
        else (ConstantGrade(-0.1) if i % 2 else KnotRoad([0, 50, 90], [0, 0.2, -0.2]))
        for i in range(n)
    ]
    rows = np.zeros(n, K.ROW)
    rows["D"] = rng.uniform(1.0, 120.0, n)
    rows["v"] = rows["v_obs"] = rng.uniform(0.0, 35.0, n)
    rows["v_lead"] = rng.uniform(0.0, 30.0, n)
    rows["d_hat"] = rng.uniform(-1.5, 1.5, n)
    rows["z"] = rows["d_hat"] - flt.param("phi_0_0") * flt.param("l") * rows["v"]
    rows["error_bound"] = 1.0
    rows["mon_d"], rows["mon_rate"] = np.nan, np.nan
    rows["hold"] = rng.uniform(size=n) < 0.5  # half the rows with the fallback acting
    rows["road_ok"] = True
    plans = [draw_plan(cfg.leader, np.random.default_rng([seed, i])) for i in range(n)]
    pool = Pool(8)
    for i, (road, p) in enumerate(zip(roads, plans, strict=True)):
        s, th, smooth = knot_table(road)
        rows["knot_lo"][i], rows["knot_n"][i], rows["smooth"][i] = pool.put((s, th))[0], len(s), smooth
        rows["lead_lo"][i], rows["lead_n"][i] = (
            pool.put((np.asarray(p.times, float), np.asarray(p.acc, float)))[0],
            len(p.times),
        )
    rows["lead_min"] = [p.min_speed for p in plans]
    rows["lead_max"] = [p.max_speed for p in plans]
    return rows, params, fpp, roads, pool.data, rng


def _interpreted_step(rows, params, fpp, roads, pool, action):
    """The same engine_row, run by Python (floats, numpy records) with the roads as callables."""
    bufs = K.buffers(len(rows))
    for i in range(len(rows)):
        K.engine_row(rows[i], params[0], *fpp, K.SCRATCH, roads[i], pool, float(action[i]), False, *bufs, i)
    return bufs


@pytest.mark.parametrize(
    ("layer", "fallback"), [("dopcbf", None), ("docbf", "robust"), ("none", "robust"), (None, None), ("cbf", None)]
)
def test_compiled_step_equals_the_interpreted_formulas(layer, fallback):
    rows, params, fpp, roads, pool, rng = _problem(24, layer, fallback)
    rows_py = rows.copy()
    for _ in range(30):  # 3 s of mixed braking, cruising and full throttle
        action = rng.uniform(-1.0, 1.0, len(rows))
        bufs = K.buffers(len(rows))
        assert K.step_rows(rows, params, fpp, pool, action, *bufs) >= 0
        bufs_py = _interpreted_step(rows_py, params, fpp, roads, pool, action)
        for a, b, names in zip(bufs[:2], bufs_py[:2], (K.FLOATS, K.BOOLS), strict=True):
            for k, name in enumerate(names):
                np.testing.assert_allclose(a[k].astype(float), b[k].astype(float), rtol=1e-12, atol=1e-12, err_msg=name)
        np.testing.assert_array_equal(bufs[2], bufs_py[2])
        np.testing.assert_allclose(bufs[3], bufs_py[3], rtol=1e-6)
        for name in K.ROW.names:
            np.testing.assert_allclose(
                rows[name].astype(float), rows_py[name].astype(float), rtol=1e-12, atol=1e-12, err_msg=name
            )
    if layer not in (None, "none"):  # the filter acted on some rows, not on all
        assert 0 < bufs[1][K.INTERVENED].sum() < len(rows)


def test_parallel_step_equals_the_serial_one_bit_for_bit():
    rows, params, fpp, roads, pool, rng = _problem(2 * K.PARALLEL_MIN_ROWS, "dopcbf", "robust")
    rows_s = rows.copy()
    for _ in range(5):
        action = rng.uniform(-1.0, 1.0, len(rows))
        out_p, out_s = K.buffers(len(rows)), K.buffers(len(rows))
        done_p = K.step_rows_parallel(rows, params, fpp, pool, action, False, *out_p)
        done_s = K.step_rows_serial(rows_s, params, fpp, pool, action, False, *out_s)
        assert done_p == done_s and all(p.tobytes() == s.tobytes() for p, s in zip(out_p, out_s, strict=True))
    assert rows.tobytes() == rows_s.tobytes()


def test_a_non_finite_action_steps_nothing():
    rows, params, fpp, roads, pool, rng = _problem(4, "dopcbf", None)
    before = rows.copy()
    assert K.step_rows(rows, params, fpp, pool, np.array([0.0, np.nan, 0.0, 0.0]), *K.buffers(4)) == -1
    assert rows.tobytes() == before.tobytes()


def test_pool_reuses_segments_and_never_moves_a_live_one():
    pool = Pool(4)
    a = pool.put((np.arange(3.0),))
    b = pool.put((np.arange(5.0), np.arange(2.0)))
    assert pool.put((np.arange(4.0),), a) == a  # fits: written in place
    c = pool.put((np.arange(9.0),), a)  # does not fit: a new segment, a's freed
    assert c != a and pool.put((np.arange(3.0),)) == a  # the freed segment is reused (its size class)
    np.testing.assert_array_equal(pool.data[b[0] : b[0] + 7], [0, 1, 2, 3, 4, 0, 1])
    np.testing.assert_array_equal(pool.data[c[0] : c[0] + 9], np.arange(9.0))


def test_study_rows_equal_the_interpreted_study_row():
    rows, params, fpp, roads, *_ = _problem(6, "dopcbf", None, seed=3, leader="constant")
    fp, batch = tuple(fpp), RoadBatch(roads)
    params["clf_v_ref"], params["clf_gamma"], params["clf_p"], params["monitor"] = 25.0, 1.0, 1000.0, False
    steps = 50
    rec, flags, extra = np.zeros((6, steps, 4)), np.zeros((6, steps, 2), bool), np.zeros((6, steps, 6))
    rows_py = rows.copy()
    K.study_rows(rows, params, *fp, batch.tables(), steps, rec, flags, extra, True)
    for i in range(6):
        r_rec, r_flags, r_extra = np.zeros((steps, 4)), np.zeros((steps, 2), bool), np.zeros((steps, 6))
        K.study_row(rows_py[i], params[0], *fp, K.SCRATCH, batch.roads[i], steps, r_rec, r_flags, r_extra, True)
        np.testing.assert_allclose(rec[i], r_rec, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(flags[i], r_flags)
        np.testing.assert_allclose(extra[i], r_extra, rtol=1e-12, atol=1e-12)


def test_knot_grade_compiled_equals_python_on_floats_and_arrays():
    road = KnotRoad([0.0, 10.0, 35.0, 36.0], [0.0, 0.1, -0.05, 0.02])
    s = np.concatenate([[-5.0, 0.0, 10.0, 35.0, 36.0, 1e6], np.random.default_rng(0).uniform(-1, 40, 500)])
    vec = road.grade(s)
    for x, y in zip(s, vec, strict=True):
        assert road.grade(float(x)) == pytest.approx(y, abs=1e-15)
    assert road.grade(-5.0) == 0.0 and road.grade(1e6) == 0.02  # held exactly beyond the end knots
    compiled = njit(lambda sk, tk, x: knot_grade(sk, tk, True, x))
    assert compiled(road.s_knots, road.theta_knots, 20.0) == pytest.approx(road.grade(20.0), abs=1e-15)


def test_primitives_agree_for_floats_arrays_and_compiled_code():
    @njit
    def f(c, a, b):
        return J.where(c, a, b) + J.maximum(a, b) - J.minimum(a, b) + J.clip(a, -1.0, 1.0) + J.absolute(b) + J.sin(a)

    for a, b in [(0.3, -2.0), (-4.0, 1.5), (2.0, 2.0)]:
        for c in (True, False):
            py = f.py_func(c, a, b)
            assert f(c, a, b) == pytest.approx(py, abs=1e-15)
            arr = f.py_func(np.array([c]), np.array([a]), np.array([b]))
            assert arr.shape == (1,) and arr[0] == pytest.approx(py, abs=1e-15)
    assert J.logical_not(True) is False and J.isfinite(math.nan) is False
    np.testing.assert_array_equal(J.logical_not(np.array([True, False])), [False, True])


_CHILD = """
import json, time
t0 = time.perf_counter()
import dopcbf_gym.kernel as K
K.warmup()
from dopcbf_gym.systems._generated import acc as F
fns = [K.step_rows_serial, K.study_rows_parallel, F.decide_loop("dopcbf", "robust", False), F.observe_rows_serial, K.fresh_rows]
print(json.dumps({"hits": sum(sum(f.stats.cache_hits.values()) for f in fns),
                  "misses": sum(sum(f.stats.cache_misses.values()) for f in fns),
                  "dir": str(K.J.cache_dir()), "s": time.perf_counter() - t0}))
"""


def test_compiled_code_is_cached_on_disk_and_loaded_by_the_next_process(tmp_path):
    env = {**os.environ, "DOPCBF_CACHE_DIR": str(tmp_path)}

    def child():
        done = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True)
        return json.loads(done.stdout.strip().splitlines()[-1])

    first, second = child(), child()
    assert first["dir"].startswith(str(tmp_path)) and first["dir"] == second["dir"]
    assert first["misses"] > 0 and first["hits"] == 0  # compiled, and written to the folder
    assert any(p.suffix == ".nbi" for p in tmp_path.rglob("*"))
    assert second["hits"] >= 5 and second["misses"] == 0  # every kernel loaded from the disk cache


def test_cache_folder_changes_with_any_compiled_source(tmp_path, monkeypatch):
    import shutil
    from pathlib import Path

    root = Path(J.__file__).parent
    fake = tmp_path / "pkg"
    for name in J._SOURCES:
        (fake / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(root / f"{name}.py", fake / f"{name}.py")
    monkeypatch.setenv("DOPCBF_CACHE_DIR", str(tmp_path / "cache"))
    before = J.source_digest(fake)
    (fake / "model.py").write_text((fake / "model.py").read_text() + "\n# an edit\n")
    assert J.source_digest(fake) != before
    before = J.source_digest(fake)
    gen = fake / "systems" / "_generated" / "acc.py"
    gen.write_text(gen.read_text() + "\n# a regenerated filter\n")
    assert J.source_digest(fake) != before


class _Delegating(RoadProfile):  # a RoadProfile with no knot table: the env's Python path
    def __init__(self, road):
        self.road = road

    def grade(self, s):
        return self.road.grade(s)

    theta_range = property(lambda self: self.road.theta_range)
    max_grade_rate = property(lambda self: self.road.max_grade_rate)

    def describe(self):
        return {"kind": "delegating"}


def test_env_on_a_road_without_knot_table_steps_as_the_compiled_env():
    from dopcbf_gym.envs.graded_acc import GradedACCEnv

    road = KnotRoad([0.0, 60.0, 200.0, 400.0], [0.0, 0.15, -0.18, 0.0])
    runs = []
    for r in (road, _Delegating(road)):
        env = GradedACCEnv(road=r, leader={"kind": "braking"})
        env.reset(seed=7)
        assert env._compiled_road == (r is road)
        rng = np.random.default_rng(1)
        trace = []
        for _ in range(200):
            _, rew, term, _, info = env.step(np.array([rng.uniform(-1, 1)], dtype=np.float32))
            trace.append((rew, info["h_true"], info["D"], info["v"], info["s"], info["v_lead"], info["jerk"]))
            if term:
                break
        runs.append(np.array(trace))
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-12, atol=1e-12)
