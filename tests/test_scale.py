"""The road study at scale: the fast per-road summary, the compact chunks, the agreement and the generated table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dopcbf_gym.experiments.batch import simulate_batch
from dopcbf_gym.experiments.runner import ExperimentConfig
from dopcbf_gym.metrics import rms_after, rms_jerk, summarize, summarize_many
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
        random_road(
            np.random.default_rng([seed, i]),
            length=4000.0,
            segment_length=100.0,
            theta_max=0.2,
            max_grade_rate=0.004,
            start_grade=0.0,
        )
        for i in range(n)
    ]


@pytest.fixture(scope="module")
def batch_records():
    """Batched records with safe roads, violations and roads cut at a collision (short horizon, coarse dt)."""
    roads = _roads(30)
    trajs = []
    for layer, gap, v0 in (("docbf", 70.0, 20.0), ("cbf", 70.0, 25.0), ("cbf", 12.0, 25.0), ("cbf", 6.0, 25.0)):
        exp = ExperimentConfig(
            layer=layer,
            road="random",
            horizon_s=20.0,
            dt=0.05,
            initial_gap=gap,
            initial_speed=v0,
            leader_speed=15.0 if v0 > 20.0 else 20.0,
        )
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


def test_summary_is_the_textbook_numpy_of_each_definition_bit_for_bit(batch_records):
    """The bare-ufunc arithmetic of the one summary gives the floats of the plain numpy definitions."""
    for tr in batch_records[::7]:
        d = tr.data
        for warmup in (0.0, 5.0, 30.0):
            s = summarize(tr, warmup, g=9.81)
            viol = d["h_true"] < 0.0
            ref = {
                "return": float(np.sum(d["reward"])),
                "violation_steps": int(viol.sum()),
                "violation_share": float(viol.mean()),
                "first_violation_s": float(d["t"][np.argmax(viol)]) if viol.any() else math.nan,
                "min_h_true": float(d["h_true"].min()),
                "min_gap": float(d["D"].min()),
                "mean_gap": float(d["D"].mean()),
                "speed_error": float(np.mean(np.abs(d["v"] - tr.v_ref))),
                "speed_error_rms": float(np.sqrt(np.mean((d["v"] - tr.v_ref) ** 2))),
                "mean_speed": float(d["v"].mean()),
                "max_speed": float(d["v"].max()),
                "rms_jerk": rms_jerk(d["u"], tr.dt, warmup),
                "rms_u": rms_after(d["u"], tr.dt, warmup),
                "interventions": int(d["intervened"].sum()),
                "intervention_rate": float(d["intervened"].mean()),
                "infeasible_steps": int((~d["feasible"]).sum()),
            }
            assert _same({k: s[k] for k in ref}, ref), warmup


def test_a_nan_barrier_does_not_hide_the_violations(batch_records):
    tr = batch_records[0]
    h = tr["h_true"].copy()
    h[3], h[10] = math.nan, -1.0
    nan_h = Trajectory(tr.dt, tr.v_ref, {**tr.data, "h_true": h})
    for s in (summarize(nan_h), summarize_many([nan_h])[0]):
        assert s["violation_steps"] == int((h < 0.0).sum()) >= 1 and s["first_violation_s"] == tr["t"][10]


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


# --- the compact study, the aggregates, the agreement and the generated table --------------------------------------

_SHORT = ExperimentConfig(road="random", horizon_s=8.0, dt=0.05, solver="closed_form")


def test_compact_chunks_keep_the_aggregates_of_the_full_study(tmp_path):
    from dopcbf_gym.experiments.scale import aggregates
    from dopcbf_gym.experiments.study import StudyConfig, run_study
    from dopcbf_gym.metrics import distribution, improvement_pct, safety_counts

    # steep, fast-changing roads: DO-CBF keeps some of them safe and not the others
    cfg = StudyConfig(
        roads=7,
        chunk_size=3,
        experiment=_SHORT.replace(initial_gap=66.0),
        segment_length=20.0,
        max_grade_rate=0.02,
        theta_max=0.3,
    )
    full = run_study(cfg, tmp_path / "a", workers=1, progress=False)
    part = run_study(cfg, tmp_path / "b", workers=1, progress=False, detail=4)
    assert [len(v) for v in part["layers"].values()] == [4, 4]
    assert {k: v[:4] for k, v in full["layers"].items()} == part["layers"]
    assert part["stats"] == full["stats"] and part["improvement"] == full["improvement"]
    agg = aggregates(part)
    for layer, rows in full["layers"].items():
        counts = safety_counts(rows)
        a = agg["layers"][layer]
        assert (a["roads"], a["safe"], a["violating"], a["collisions"]) == (7, counts["safe"], counts["violating"], 0)
        assert a["min_h_true"] == counts["min_h_true"] and a["earliest_violation_s"] == counts["earliest_violation_s"]
        assert a["rms_jerk_mean"] == pytest.approx(np.mean([r["rms_jerk"] for r in rows]), rel=1e-12)
        assert a["top_speed"] == max(r["max_speed"] for r in rows)
        assert a["steps"] == sum(r["steps"] for r in rows) == 7 * 160
    assert 0 < agg["layers"]["docbf"]["violating"] < 7  # the test sees both kinds of road
    imp = improvement_pct(
        [r["rms_jerk"] for r in full["layers"]["docbf"]], [r["rms_jerk"] for r in full["layers"]["dopcbf"]]
    )
    assert agg["improvement"]["dopcbf"]["rms_jerk_pct"] == distribution(imp)
    imp_u = improvement_pct(
        [r["rms_u"] for r in full["layers"]["docbf"]], [r["rms_u"] for r in full["layers"]["dopcbf"]]
    )
    u = agg["improvement"]["dopcbf"]["rms_u_pct"]
    assert (u["n"], u["min"], u["max"]) == (7, imp_u.min(), imp_u.max()) and u["mean"] == pytest.approx(imp_u.mean())
    # a chunk with fewer per-road summaries than asked for is recomputed, one with more is cut
    calls = []
    again = run_study(
        cfg, tmp_path / "b", workers=1, progress=False, detail=5, on_chunk=lambda r: calls.append(r["lo"])
    )
    assert calls == [3] and [len(v) for v in again["layers"].values()] == [5, 5]
    calls.clear()
    run_study(cfg, tmp_path / "a", workers=1, progress=False, detail=2, on_chunk=lambda r: calls.append(r["lo"]))
    assert calls == []


def test_agreement_counts_what_differs_road_by_road():
    from dopcbf_gym.experiments.scale import agreement
    from dopcbf_gym.experiments.study import KEEP

    def road(i, **change):
        r = {k: 0 for k in KEEP}
        r.update(any_violation=False, collision=False, min_h_true=1.0 + i, rms_jerk=0.5, first_violation_s=None)
        r.update(change)
        return r

    ref = {"docbf": [road(0), road(1), road(2)], "dopcbf": [road(0)]}
    new = {
        "docbf": [road(0), road(1, min_h_true=2.0 + 1e-9, rms_jerk=0.25), road(2, any_violation=True), road(3)],
        "dopcbf": [road(0, first_violation_s=3.0), road(1)],
    }
    ag = agreement(ref, new)
    do, dop = ag["docbf"], ag["dopcbf"]
    assert do["roads"] == 3 and dop["roads"] == 1  # the roads both runs have
    assert do["max_abs_diff"]["min_h_true"] == pytest.approx(1e-9) and do["max_abs_diff"]["rms_jerk"] == 0.25
    assert do["differing_roads"]["any_violation"] == 1 and do["differing_roads"]["min_h_true"] == 1
    assert do["identical_roads"] == 1 and "any_violation" not in do["max_abs_diff"]  # flags are counted, not diffed
    assert dop["max_abs_diff"]["first_violation_s"] == math.inf and dop["identical_roads"] == 0  # NaN vs a number
    same = agreement(ref, ref)
    assert all(v["identical_roads"] == v["roads"] and max(v["max_abs_diff"].values()) == 0 for v in same.values())


def test_study_roads_writes_the_table_into_the_docs_and_resumes(tmp_path, capsys):
    import argparse
    import json

    from dopcbf_gym.commands import reproduce as cmd
    from dopcbf_gym.experiments.reproduce import ReproduceOptions

    docs = tmp_path / "reproduction.md"
    start, end = cmd.SCALE_MARKERS
    docs.write_text(f"# Title\n\nbefore\n\n{start}\nold table\n{end}\n\nafter\n")
    out = tmp_path / "rep"
    args = argparse.Namespace(study_roads=6, study_chunk_size=4, docs=str(docs))
    opts = ReproduceOptions(out=str(out), roads=3, chunk_size=2, horizon_s=6.0, dt=0.05, workers=1, progress=False)
    assert cmd.run_scale(args, opts) == 0
    text = docs.read_text()
    assert (
        "old table" not in text
        and text.startswith("# Title\n\nbefore\n\n" + start)
        and text.endswith(end + "\n\nafter\n")
    )
    md = (out / "study_6.md").read_text()
    assert md.strip() in text and "### Random roads at scale: 6 roads" in md
    res = json.loads((out / "study_6.json").read_text())
    for layer in ("docbf", "dopcbf"):
        assert res["agreement"][layer]["roads"] == 3 and res["agreement"][layer]["identical_roads"] == 3
        assert (
            f"| {'DO-CBF' if layer == 'docbf' else 'DOp-CBF'} | 3 | 0 m | 0 m/s^3 | 0 | 3/3 = 100.00 % | 3/3 = 100.00 % |"
            in md
        )
        assert f"{res['study']['layers'][layer]['safe']}/6" in md
    assert res["timing"]["study"]["steps"] == 2 * 6 * 120 and f"| {2 * 6 * 120:,} |" in md.replace(" | ", " |\n| ")
    assert sorted(p.name for p in (out / "roads_6").iterdir()) == ["chunk_00000_00004.json", "chunk_00004_00006.json"]
    assert sorted(p.name for p in (out / "roads").iterdir()) == ["chunk_00000_00002.json", "chunk_00002_00003.json"]
    assert json.loads((out / "roads_6" / "chunk_00004_00006.json").read_text())["results"] == {
        "docbf": [],
        "dopcbf": [],
    }
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["roads"] == 6 and summary["identical_to_reference"] == {"docbf": "3/3", "dopcbf": "3/3"}
    # a rerun loads every chunk: nothing is recomputed and the table says so
    assert cmd.run_scale(args, opts) == 0
    assert "computed 0/2 chunks, the rest loaded" in (out / "study_6.md").read_text()


def test_study_roads_errors_are_one_line_before_any_work(tmp_path, capsys):
    from dopcbf_gym.cli import main

    bad = tmp_path / "no_markers.md"
    bad.write_text("# nothing here\n")
    out = tmp_path / "rep"
    assert main(["reproduce", "--study-roads", "10", "--docs", str(bad), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dopcbf reproduce: error:") and "markers" in err and len(err.splitlines()) == 1
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["reproduce", "--study-roads", "0"])
    assert "expected an integer >= 1" in capsys.readouterr().err
