"""Sweeps: expansion, fault tolerance, resuming, aggregation; local and Ray backends."""

import json

import numpy as np
import pytest

from dopcbf_gym.sweep import JOB_KINDS, SweepConfig, chunks, map_jobs, run_sweep
from dopcbf_gym.sweep.jobs import rollout_job


@pytest.fixture
def flaky_kind(monkeypatch):
    monkeypatch.setitem(JOB_KINDS, "flaky", "tests.sweep_helpers:flaky_job")
    return "flaky"


def _square(x):
    if x == 3:
        raise ValueError("three is bad")
    return x * x


def test_expansion_is_deterministic_and_validated():
    cfg = SweepConfig.from_mapping(
        {"name": "t", "kind": "rollout", "params": {"roads": 1}, "grid": {"layer": ["cbf", "dopcbf"], "seed": [0, 1]}}
    )
    jobs = cfg.expand()
    assert len(jobs) == 4 and len({j.id for j in jobs}) == 4
    assert [j.id for j in jobs] == [j.id for j in cfg.expand()]
    assert cfg.groups() == ["layer"]
    crossed = SweepConfig(
        name="t", kind="rollout", jobs=[{"layer": "cbf"}, {"layer": "none"}], grid={"seed": [0, 1, 2]}
    )
    assert sorted((j.params["layer"], j.params["seed"]) for j in crossed.expand()) == sorted(
        (lay, s) for lay in ("cbf", "none") for s in (0, 1, 2)
    )
    with pytest.raises(ValueError, match="gird"):
        SweepConfig.from_mapping({"name": "t", "kind": "rollout", "gird": {}})
    with pytest.raises(ValueError, match="job kind"):
        SweepConfig.from_mapping({"name": "t", "kind": "nope"})
    with pytest.raises(ValueError, match="non-empty list"):
        SweepConfig.from_mapping({"name": "t", "kind": "rollout", "grid": {"seed": []}})


def test_map_jobs_reports_errors_without_stopping():
    out = map_jobs(_square, [1, 2, 3, 4], workers=1)
    assert [o.ok for o in out] == [True, True, False, True]
    assert out[3].value == 16 and "three is bad" in out[2].error
    assert list(chunks(10, 4)) == [(0, 4), (4, 8), (8, 10)]


def test_failed_jobs_are_retried_finished_ones_skipped(tmp_path, flaky_kind):
    variants = [{"x": 1}, {"x": 2}, {"x": 3}, {"x": 9, "flaky": True}]
    cfg = SweepConfig(name="t", kind=flaky_kind, grid={"seed": [0, 1]}, jobs=variants)
    st = run_sweep(cfg, tmp_path, workers=2, progress=False)
    assert st["jobs"] == 8 and st["done"] == 6 and len(st["failed"]) == 2
    assert "first attempt fails" in st["failed"][0]["error"]
    results = {p.parent.name: p.stat().st_mtime_ns for p in tmp_path.glob("jobs/*/result.json")}
    st2 = run_sweep(cfg, tmp_path, workers=2, progress=False)
    assert st2["skipped_finished"] == 6 and st2["ran"] == 2 and st2["done"] == 8 and not st2["failed"]
    for name, mtime in results.items():  # finished jobs were not redone
        assert (tmp_path / "jobs" / name / "result.json").stat().st_mtime_ns == mtime
    rows = {(r["x"], r.get("flaky")): r for r in json.loads((tmp_path / "aggregate.json").read_text())}
    # x=2 over seeds 0 and 1: values 4 and 5
    assert rows[(2, None)]["n"] == 2 and rows[(2, None)]["value"] == pytest.approx(4.5)
    lo, hi = rows[(2, None)]["value_ci95"]
    assert lo < 4.5 < hi
    assert "| x |" in (tmp_path / "aggregate.md").read_text().replace("| flaky | x |", "| x |")
    from tests.figures import assert_figure

    assert_figure(tmp_path / "aggregate.png", (400, 200))
    run_sweep(cfg, tmp_path / "np", workers=1, progress=False, plots=False)
    assert not (tmp_path / "np" / "aggregate.png").exists()


def test_a_dying_worker_fails_only_its_job(tmp_path, flaky_kind):
    cfg = SweepConfig(name="t", kind=flaky_kind, jobs=[{"x": 1}, {"x": 2}, {"x": 3}, {"x": 5, "crash": True}])
    st = run_sweep(cfg, tmp_path, workers=2, progress=False)
    assert st["done"] == 3 and len(st["failed"]) == 1 and "died" in st["failed"][0]["error"]


def test_rollout_job_measures_safety(tmp_path):
    shielded = rollout_job({"layer": "dopcbf", "policy": "full_throttle", "roads": 2}, tmp_path)
    raw = rollout_job({"layer": "none", "policy": "full_throttle", "roads": 2}, tmp_path)
    assert shielded["violation_episodes_pct"] == 0.0 and shielded["collisions"] == 0
    assert raw["collisions"] == 2
    with pytest.raises(ValueError, match="raods"):
        rollout_job({"raods": 3}, tmp_path)


def test_ray_backend_gives_the_local_results(tmp_path, flaky_kind):
    pytest.importorskip("ray", reason="the Ray backend is an optional extra")
    import ray

    cfg = SweepConfig(name="t", kind=flaky_kind, grid={"x": [1, 2, 3]})
    try:
        st = run_sweep(cfg, tmp_path / "ray", backend="ray", workers=2, progress=False)
    finally:
        ray.shutdown()
    run_sweep(cfg, tmp_path / "local", workers=1, progress=False)
    a = json.loads((tmp_path / "ray" / "aggregate.json").read_text())
    b = json.loads((tmp_path / "local" / "aggregate.json").read_text())
    assert st["done"] == 3 and a == b


def test_road_study_same_result_for_any_chunking_workers_and_backend(tmp_path):
    """Studies at scale: chunks run in one process, a pool or on Ray give the same numbers."""
    from dopcbf_gym.experiments.runner import ExperimentConfig
    from dopcbf_gym.experiments.study import StudyConfig, run_study

    exp = ExperimentConfig(road="random", horizon_s=5.0, dt=0.05, solver="closed_form")
    one = run_study(StudyConfig(roads=6, chunk_size=6, experiment=exp), tmp_path / "a", workers=1, progress=False)
    pool = run_study(StudyConfig(roads=6, chunk_size=2, experiment=exp), tmp_path / "b", workers=2, progress=False)
    assert one["layers"] == pool["layers"]
    pytest.importorskip("ray", reason="the Ray backend is an optional extra")
    import ray

    try:
        on_ray = run_study(
            StudyConfig(roads=6, chunk_size=3, experiment=exp), tmp_path / "c", workers=2, progress=False, backend="ray"
        )
    finally:
        ray.shutdown()
    assert one["layers"] == on_ray["layers"]


def test_study_job_reports_both_layers(tmp_path):
    from dopcbf_gym.sweep.jobs import study_job

    m = study_job({"roads": 3, "horizon_s": 8.0, "dt": 0.05, "chunk_size": 3}, tmp_path)
    assert m["docbf_safe_pct"] == 100.0 and m["dopcbf_safe_pct"] == 100.0
    assert np.isfinite(m["rms_jerk_improvement_mean"])
    assert sorted(p.name for p in (tmp_path / "roads").glob("chunk_*.json")) == ["chunk_00000_00003.json"]


def test_train_eval_job_trains_evaluates_and_resumes(tmp_path):
    from dopcbf_gym.agents import rl
    from dopcbf_gym.sweep.jobs import train_eval_job

    params = {
        "layer": "dopcbf",
        "timesteps": 512,
        "n_envs": 1,
        "eval_roads": 1,
        "overrides": {"n_steps": 256, "batch_size": 128},
    }
    m = train_eval_job(params, tmp_path)
    assert m["episodes"] == 1 and m["violation_episodes_pct"] == 0.0 and m["collisions"] == 0
    assert m["train_collisions"] == 0 and (tmp_path / "run" / "model.zip").exists()
    mtime = (tmp_path / "run" / "model.zip").stat().st_mtime_ns
    again = train_eval_job(params, tmp_path)  # finished run: not retrained, same evaluation
    assert (tmp_path / "run" / "model.zip").stat().st_mtime_ns == mtime and again == m
    # a job killed while writing its only checkpoint, before its final model: run again, not refused
    run = tmp_path / "run"
    for name in ("model.zip", "train_info.json", "checkpoints/vecnormalize_512_steps.pkl"):
        (run / name).unlink()
    assert rl.latest_checkpoint(run) is None
    third = train_eval_job(params, tmp_path)
    assert third["episodes"] == 1 and rl.run_complete(run, 512)


def test_every_job_is_validated_before_any_runs(tmp_path, monkeypatch):
    import dopcbf_gym.sweep.core as core

    ran = []
    monkeypatch.setattr(core, "map_jobs", lambda *a, **k: ran.append(1))
    typo_value = SweepConfig(name="t", kind="rollout", params={"roads": 1}, grid={"layer": ["none", "dopcfb"]})
    with pytest.raises(
        ValueError, match=r"job 1 \(layer=dopcfb,roads=1\): layer .* 'dopcfb' \(did you mean 'dopcbf'\?\)"
    ):
        run_sweep(typo_value, tmp_path / "a", progress=False)
    typo_key = SweepConfig(name="t", kind="rollout", params={"layr": "none"}, grid={"seed": [0, 1]})
    with pytest.raises(ValueError, match=r"job 0 .*'layr' \(did you mean 'layer'\?\).*and 1 more bad job"):
        typo_key.validate()
    for kind, params, match in [
        ("study", {"layers": ["docbf", "dopcbff"]}, "dopcbff"),
        ("study", {"roads": 0}, "roads"),
        ("train_eval", {"overrides": {"n_stepz": 64}}, r"n_stepz.*did you mean 'n_steps'"),
        ("train_eval", {"engine": "gpu"}, "engine"),
        ("rollout", {"env": {"leadr": "braking"}}, "leadr"),
    ]:
        with pytest.raises((ValueError, TypeError), match=match):
            SweepConfig(name="t", kind=kind, params=params).validate()
    assert not ran and not (tmp_path / "a").exists()
    ok = SweepConfig(name="t", kind="train_eval", params={"timesteps": 512, "overrides": {"n_steps": 64}})
    assert len(ok.validate()) == 1


def test_sweep_command_fails_before_creating_out(tmp_path, capsys):
    from dopcbf_gym.cli import main

    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: t\nkind: rollout\ngrid:\n  layr: [none, dopcbf]\n")
    out = tmp_path / "out"
    assert main(["sweep", str(cfg), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'layer'" in err and "Traceback" not in err
    assert not out.exists()


def test_local_workers_compute_on_one_thread_each():
    """The workers are the parallelism: numba's parallel loops in every worker on every core would oversubscribe
    them (a benchmark of 2 workers x 2 threads on 2 cores ran several times slower)."""
    import numba

    out = map_jobs(eval, ["__import__('numba').get_num_threads()"] * 2, workers=2)
    assert [o.value for o in out] == [1, 1], out
    assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS  # the parent is left as it was
