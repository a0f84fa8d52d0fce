"""The conservatism study and the comfort ablation (short horizons; the full runs are `dopcbf reproduce`)."""

from __future__ import annotations

import numpy as np
import pytest

from dopcbf_gym.experiments import comfort, conservatism
from dopcbf_gym.experiments.batch import simulate_batch
from dopcbf_gym.experiments.runner import ExperimentConfig
from dopcbf_gym.experiments.study import StudyConfig
from dopcbf_gym.metrics import improvement_pct, summarize
from dopcbf_gym.roads import three_section_road
from tests.figures import assert_figure


@pytest.fixture(scope="module")
def exp():
    return ExperimentConfig(horizon_s=40.0, dt=0.05, solver="closed_form")


def test_certifying_costs_gap_in_the_order_of_the_bounds(exp, tmp_path):
    roads = [StudyConfig().road(i) for i in range(4)]
    rows = conservatism.conservatism(exp, {"three-section": [three_section_road()], "random": roads})
    by = {(r["roads"], r["setting"]): r for r in rows}
    for s in ("three-section", "random"):
        gap = {k: by[(s, k)]["mean_gap"] for k in conservatism.SETTINGS}
        # a larger bound in iota keeps a larger gap: omega = 0 <= omega(v) <= omega(v_max); robust is widest
        assert gap["paper"] <= gap["certified"] <= gap["certified_constant"] <= gap["robust"]
        assert by[(s, "paper")]["gap_vs_paper_pct"] == 0.0
        assert by[(s, "certified")]["violating_roads"] == 0
        # the default: the robust fallback costs nothing where the roads stay inside the envelope
        assert by[(s, "default")]["violating_roads"] == 0
        assert by[(s, "default")]["mean_gap"] == pytest.approx(by[(s, "certified")]["mean_gap"], rel=1e-12)
    assert "| random (4) | default: certified + robust fallback |" in conservatism.markdown(rows)
    conservatism.figure(rows, tmp_path / "c.png")
    assert_figure(tmp_path / "c.png")


def test_comfort_ablation_varies_one_factor_at_a_time_and_measures_the_improvement(exp):
    points = comfort.grid()
    assert points[0] == {k: v[0] for k, v in comfort.AXES.items()}
    assert len(points) == 1 + sum(len(v) - 1 for v in comfort.AXES.values())
    for p in points[1:]:  # each differs from the paper's setting in exactly one axis
        assert sum(p[k] != points[0][k] for k in p) == 1
    road = three_section_road()
    rows = comfort.ablation(exp, road, [])
    assert len(rows) == len(points)
    # the paper's point, recomputed directly
    from dopcbf_gym.systems.acc import DesignEnvelope, preset_gains

    g = preset_gains("paper", DesignEnvelope(), base=exp.gains)
    rms = [
        summarize(simulate_batch(exp.replace(layer=k), [road], gains=g)[0], exp.warmup_s)["rms_jerk"]
        for k in ("docbf", "dopcbf")
    ]
    assert rows[0]["three_section_pct"] == pytest.approx(improvement_pct(*rms))
    assert np.isnan(rows[0]["random_mean_pct"])
    md = comfort.markdown(rows)
    assert "the paper reports +11.96 %" in md
