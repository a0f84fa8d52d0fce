"""The paper's experiments: three-section road, batched study vs OSQP, resume, the CLI run."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from dopcbf_gym.experiments.batch import simulate_batch
from dopcbf_gym.experiments.reproduce import OUTPUT_FILES
from dopcbf_gym.experiments.runner import ExperimentConfig, effective_gains, run_experiment
from dopcbf_gym.experiments.study import StudyConfig, run_study
from dopcbf_gym.layer_sets import PAPER_LAYERS
from dopcbf_gym.metrics import distribution, improvement_pct, safety_counts
from dopcbf_gym.roads import three_section_road


@pytest.fixture(scope="module")
def three_section():
    road = three_section_road()
    return road, {
        layer: run_experiment(ExperimentConfig(layer=layer, solver="closed_form"), road=road) for layer in PAPER_LAYERS
    }


def test_regular_cbf_loses_safety_on_the_decline(three_section):
    road, runs = three_section
    s = runs["cbf"].summary
    assert s["any_violation"] and not s["collision"]
    tr = runs["cbf"].trajectory
    k = int(np.argmax(tr["h_true"] < 0))
    ramp_start, decline_end = road.sections["flat"][1], road.sections["decline"][1]
    assert ramp_start <= tr["s"][k] <= decline_end  # it fails where the road goes downhill
    assert tr["theta"][k] < 0.0
    assert 20.0 <= s["first_violation_s"] <= 32.0  # the paper: near t = 26 s
    # it ignores the grade in its constraint too, so even its own barrier is left on the decline
    assert np.min(tr["h"][tr["theta"] < -0.1]) < 0.0


@pytest.mark.parametrize("layer", ["docbf", "dopcbf"])
def test_observer_layers_stay_safe_on_the_three_section_road(three_section, layer):
    s = three_section[1][layer].summary
    assert not s["any_violation"] and s["min_h_true"] >= 0.0 and s["infeasible_steps"] == 0


def test_dopcbf_follows_closer_than_docbf_on_the_flat(three_section):
    runs = three_section[1]
    assert runs["dopcbf"].summary["mean_gap_flat"] < runs["docbf"].summary["mean_gap_flat"]


def test_batched_study_matches_the_scalar_osqp_path():
    cfg = StudyConfig(roads=2, experiment=ExperimentConfig(road="random", horizon_s=20.0))
    roads = [cfg.road(i) for i in range(2)]
    for layer in ("docbf", "dopcbf"):
        exp = cfg.experiment.replace(layer=layer, solver="osqp")
        batch = simulate_batch(exp, roads, full=True)
        for road, b in zip(roads, batch, strict=True):
            ref = run_experiment(exp, road=road)
            for key in ("u", "D", "v", "h", "h_true", "d_hat"):
                assert np.max(np.abs(ref.trajectory[key] - b[key])) < 1e-6, key
            np.testing.assert_array_equal(ref.trajectory["intervened"], b["intervened"])
            from dopcbf_gym.metrics import summarize

            sb = summarize(b, exp.warmup_s)
            for key in ("rms_jerk", "min_h_true", "mean_gap", "speed_error", "return"):
                assert sb[key] == pytest.approx(ref.summary[key], rel=1e-6, abs=1e-8), key


def test_presets_take_their_bound_from_the_road():
    road = three_section_road()
    cfg = ExperimentConfig(preset="certified", v_max=30.0)
    const = effective_gains(cfg.gains, "certified_constant", road, 30.0, 9.81)
    assert const.omega == pytest.approx(9.81 * road.max_grade_rate * 30.0) and const.kappa_max == 0.0
    state = effective_gains(cfg.gains, "certified", road, 30.0, 9.81)
    assert state.omega == 0.0 and state.kappa_max == road.max_grade_rate
    # the state-dependent bound equals the constant one at v_max and is smaller below it
    assert state.omega_at(30.0) == pytest.approx(const.omega_at(30.0))
    assert state.omega_at(20.0) < const.omega_at(20.0)
    paper = effective_gains(cfg.gains, "paper", road, 30.0, 9.81)
    assert paper.omega == 0.0 and paper.kappa_max == 0.0
    st = StudyConfig(roads=3, experiment=ExperimentConfig(road="random", preset="certified_constant"))
    assert 0.0 < st.gains().omega <= 9.81 * st.max_grade_rate * 30.0 + 1e-12
    st = StudyConfig(roads=3, experiment=ExperimentConfig(road="random", preset="certified"))
    assert 0.9 * st.max_grade_rate < st.gains().kappa_max <= st.max_grade_rate


class _StopError(Exception):
    pass


def test_interrupted_study_resumes_without_redoing_chunks(tmp_path):
    cfg = StudyConfig(roads=6, chunk_size=2, experiment=ExperimentConfig(road="random", horizon_s=3.0))
    full = run_study(cfg, tmp_path / "a", workers=1, progress=False)
    seen = []

    def interrupt(res):
        seen.append(res["lo"])
        if len(seen) == 1:
            raise _StopError

    with pytest.raises(_StopError):
        run_study(cfg, tmp_path / "b", workers=1, progress=False, on_chunk=interrupt)
    assert len(list((tmp_path / "b").glob("chunk_*.json"))) == 1
    resumed = run_study(cfg, tmp_path / "b", workers=1, progress=False, on_chunk=interrupt)
    assert seen == [0, 2, 4]  # the finished chunk was loaded, not recomputed
    assert resumed == full
    from dopcbf_gym.experiments.reproduce import road_table

    imp = np.zeros(cfg.roads)
    assert [list(r.items()) for r in road_table(cfg, resumed, imp)] == [
        list(r.items()) for r in road_table(cfg, full, imp)
    ]  # same table, same column order
    # other chunking and more workers: the same roads and results
    other = run_study(cfg.__class__(**{**cfg.__dict__, "chunk_size": 3}), tmp_path / "c", workers=2, progress=False)
    assert other["layers"] == full["layers"]
    # a changed configuration does not reuse stale chunks
    changed = StudyConfig(roads=6, chunk_size=2, seed=1, experiment=cfg.experiment)
    calls = []
    run_study(changed, tmp_path / "b", workers=1, progress=False, on_chunk=lambda r: calls.append(r["lo"]))
    assert calls == [0, 2, 4]


def test_study_metrics_helpers_hand_computed():
    assert improvement_pct(0.0038, 0.0034) == pytest.approx(100 * 0.0004 / 0.0038)
    np.testing.assert_allclose(improvement_pct([2.0, 4.0], [1.0, 5.0]), [50.0, -25.0])
    d = distribution([1.0, 2.0, float("nan"), 6.0])
    assert (d["n"], d["mean"], d["min"], d["median"], d["max"]) == (3, 3.0, 1.0, 2.0, 6.0)
    rows = [
        {"any_violation": False, "collision": False, "min_h_true": 1.0, "first_violation_s": None},
        {"any_violation": True, "collision": False, "min_h_true": -2.0, "first_violation_s": 12.5},
    ]
    c = safety_counts(rows)
    assert (c["safe"], c["safe_fraction"], c["min_h_true"], c["earliest_violation_s"]) == (1, 0.5, -2.0, 12.5)


def test_bad_study_inputs():
    with pytest.raises(ValueError, match="layer"):
        StudyConfig(layers=("none",))
    with pytest.raises(ValueError, match="roads"):
        StudyConfig(roads=0)
    with pytest.raises(ValueError, match="preset"):
        ExperimentConfig(preset="best")
    with pytest.raises(ValueError, match="none"):
        simulate_batch(ExperimentConfig(layer="none", horizon_s=1.0), [three_section_road()])


def test_quick_reproduce_writes_every_output(tmp_path):
    import argparse

    from dopcbf_gym.commands import reproduce as cmd  # the `dopcbf reproduce` subcommand itself

    parser = argparse.ArgumentParser()
    cmd.configure(parser)
    out = tmp_path / "rep"
    assert cmd.run(parser.parse_args(["--quick", "--out", str(out), "--no-progress", "--workers", "1"])) == 0
    for name in OUTPUT_FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    res = json.loads((out / "summary.json").read_text())
    assert res["random_roads"]["roads"] == 20 and res["parameters"]["preset"] == "paper"
    with open(out / "random_roads.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 20
    # the table is generated from the JSON: the measured first violation appears in it
    md = (out / "paper_vs_measured.md").read_text()
    assert f"{res['three_section']['cbf']['first_violation_s']:.2f} s" in md
    assert md.count("\n| ") >= 15
    assert len(res["sigma_study"]) >= 3
    from tests.figures import assert_figure

    assert_figure(out / "three_section.png", (900, 1200))
    assert_figure(out / "sigma.png", (800, 600))
    assert_figure(out / "random_roads.png", (1400, 400))  # three panels: safety, improvement, RMS


def test_applied_input_lies_in_the_recomputed_search_space(three_section):
    for layer, r in three_section[1].items():
        ts = r.timeseries()
        assert np.all(ts["u"] <= ts["u_upper"] + 1e-9), layer
        # the constraint is active while following: the applied input is on the bound most of the time
        assert np.mean(np.isclose(ts["u"], ts["u_upper"], atol=1e-9)) > 0.5, layer
