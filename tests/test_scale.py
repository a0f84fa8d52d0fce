"""The road study at scale: the fast per-road summary, the compact chunks, the agreement and the generated table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dopcbf_gym.experiments.batch import simulate_batch
from dopcbf_gym.experiments.runner import ExperimentConfig
from dopcbf_gym.metrics import summarize, summarize_many
from dopcbf_gym.roads import random_road
from dopcbf_gym.rollout import Trajectory


def _same(a, b) -> bool:
    """Equal values of the same type in the same order (NaN equals NaN)."""
    if list(a) != list(b):
        return False
    for k in a:
        x, y = a[k], b[k]
        if type(x) is not type(y):
            return False
        if not (x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))):
            return False
    return True


def _roads(n, seed=7):
    return [
        random_road(np.random.default_rng([seed, i]), length=4000.0, segment_length=100.0, theta_max=0.2,
                    max_grade_rate=0.004, start_grade=0.0)
        for i in range(n)
    ]  # fmt: skip


@pytest.fixture(scope="module")
def batch_records():
    """Batched records with safe roads, violations and roads cut at a collision (short horizon, coarse dt)."""
    roads = _roads(30)
    trajs = []
    for layer, gap, v0 in (("docbf", 70.0, 20.0), ("cbf", 70.0, 25.0), ("cbf", 12.0, 25.0), ("cbf", 6.0, 25.0)):
        exp = ExperimentConfig(layer=layer, road="random", horizon_s=20.0, dt=0.05, initial_gap=gap, initial_speed=v0,
                               leader_speed=15.0 if v0 > 20.0 else 20.0)  # fmt: skip
        trajs += simulate_batch(exp, roads)
    return trajs


def test_summarize_many_equals_summarize_bit_for_bit(batch_records):
    trajs = batch_records
    cut = [t for t in trajs if t.collided]
    assert cut and len({len(t) for t in cut}) > 1 and any(len(t) == 400 for t in trajs)  # cut at several steps
    assert any(t["h_true"].min() < 0 and not t.collided for t in trajs)  # violations without a collision
    assert any(t["h_true"].min() >= 0 for t in trajs)
    for warmup in (0.0, 5.0, 19.97, 30.0):  # 30 s > horizon: no step after the warm-up, RMS is NaN
        fast = summarize_many(trajs, warmup, g=9.81)
        ref = [summarize(t, warmup, g=9.81) for t in trajs]
        assert all(_same(a, b) for a, b in zip(ref, fast, strict=True)), warmup
    assert math.isnan(fast[0]["rms_jerk"]) and not math.isnan(summarize_many(trajs[:1], 5.0)[0]["rms_jerk"])


def test_summarize_many_hands_other_records_to_summarize(batch_records):
    tr = batch_records[0]
    timed = Trajectory(tr.dt, tr.v_ref, {**tr.data, "solve_time": np.linspace(1e-5, 2e-5, len(tr))})
    led = Trajectory(tr.dt, tr.v_ref, {**tr.data, "v_lead": np.full(len(tr), 15.0)})  # following metrics too
    flags = Trajectory(tr.dt, tr.v_ref, {**tr.data, "intervened": tr["intervened"].astype(float)})
    one = Trajectory(tr.dt, tr.v_ref, {k: v[:1] for k, v in tr.data.items()})  # a single step
    recs = [timed, led, flags, one, tr]
    for a, b in zip([summarize(t, 5.0) for t in recs], summarize_many(recs, 5.0), strict=True):
        assert _same(a, b)
    assert summarize_many([timed])[0]["solve_time_max_us"] == pytest.approx(20.0)
    assert "headway_median_s" in summarize_many([led])[0]
    assert summarize_many([]) == []
