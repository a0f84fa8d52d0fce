"""Sweeps: a grid (or list) of jobs, each with its own result directory.

A sweep file (YAML)::

    name: filters-vs-seeds
    kind: rollout            # a job kind of JOB_KINDS (rollout, study, train_eval)
    params: {roads: 20}      # fixed parameters of every job
    grid:                    # cartesian product, added to params
      layer: [none, dopcbf]
      seed: [0, 1, 2]
    jobs: []                 # optional list of variants (parameter dicts), each crossed with the grid
    group_by: [layer]        # aggregate over the rest (default: every parameter but seed)

Every job is identified by a hash of its kind and parameters. Its directory
``OUT/jobs/<id>/`` gets ``params.json`` and, atomically, ``result.json`` when it succeeds or
``error.json`` when it fails. A rerun skips jobs with a result and retries failed ones; the
aggregate table (mean and 95% interval per configuration) is rebuilt from whatever finished.
"""

from __future__ import annotations

import hashlib
import importlib
import io
import itertools
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dopcbf_gym.io import atomic_write_json, atomic_write_text, jsonable, markdown_table
from dopcbf_gym.metrics import mean_ci95
from dopcbf_gym.parallel import JobOutcome, map_jobs

# kind -> "module:function"; each function takes (params: dict, job_dir: Path) -> dict of metrics
_BUILTIN: dict[str, str] = {
    "rollout": "dopcbf_gym.sweep.jobs:rollout_job",
    "study": "dopcbf_gym.sweep.jobs:study_job",
    "train_eval": "dopcbf_gym.sweep.jobs:train_eval_job",
}
JOB_KINDS: dict[str, str] = dict(_BUILTIN)


#: the sweep's JSON files go through the project's one writer (NaN is stored as null)
write_json_atomic = atomic_write_json


def canonical(params: Mapping[str, Any]) -> str:
    """The job parameters as canonical JSON (the job id hashes it: unchanged, so old sweeps resume)."""
    return json.dumps(jsonable(params), sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True)
class Job:
    kind: str
    params: dict[str, Any]

    @property
    def id(self) -> str:
        return hashlib.sha1(f"{self.kind}|{canonical(self.params)}".encode()).hexdigest()[:12]

    @property
    def label(self) -> str:
        return ",".join(f"{k}={v}" for k, v in sorted(self.params.items()) if not isinstance(v, (dict, list)))


@dataclass(frozen=True)
class SweepConfig:
    name: str
    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    jobs: list[dict[str, Any]] = field(default_factory=list)
    group_by: list[str] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"sweep name must be a non-empty string, got {self.name!r}")
        if self.kind not in JOB_KINDS:
            raise ValueError(f"unknown job kind {self.kind!r}; known kinds: {sorted(JOB_KINDS)}")
        for key, values in self.grid.items():
            if not isinstance(values, list) or not values:
                raise ValueError(f"grid entry {key!r} must be a non-empty list, got {values!r}")
        for i, extra in enumerate(self.jobs):
            if not isinstance(extra, dict):
                raise ValueError(f"jobs[{i}] must be a mapping, got {extra!r}")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> SweepConfig:
        known = {"name", "kind", "params", "grid", "jobs", "group_by"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown sweep key(s) {unknown}; valid keys are {sorted(known)}")
        return cls(**dict(data))

    @classmethod
    def load(cls, path: str | Path) -> SweepConfig:
        import yaml

        with open(path) as f:
            data = yaml.safe_load(f)
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a sweep file must be a mapping")
        return cls.from_mapping(data)

    def expand(self) -> list[Job]:
        keys = list(self.grid)
        combos = [dict(zip(keys, vals, strict=True)) for vals in itertools.product(*(self.grid[k] for k in keys))]
        out, seen = [], set()
        for variant in self.jobs or [{}]:
            for combo in combos:
                job = Job(self.kind, {**self.params, **variant, **combo})
                if job.id not in seen:
                    seen.add(job.id)
                    out.append(job)
        return out

    def validate(self) -> list[Job]:
        """Check every job's parameters before any job runs; returns the jobs.

        A ``ValueError`` names the first bad job (index and label), its bad key or value and a
        close valid spelling, and how many jobs are bad in all. Kinds without a check
        (:data:`dopcbf_gym.sweep.jobs.CHECKS`) are checked only when they run.
        """
        from dopcbf_gym.sweep.jobs import CHECKS

        jobs = self.expand()
        check = CHECKS.get(self.kind) if JOB_KINDS.get(self.kind) == _BUILTIN.get(self.kind) else None
        if check is None:
            return jobs
        bad = []
        for i, job in enumerate(jobs):
            try:
                check(job.params)
            except (ValueError, TypeError) as exc:
                bad.append(f"sweep {self.name!r}: job {i} ({job.label or job.id}): {str(exc).splitlines()[0]}")
        if bad:
            more = f" (and {len(bad) - 1} more bad job(s); nothing was run)" if len(bad) > 1 else " (nothing was run)"
            raise ValueError(bad[0] + more)
        return jobs

    def groups(self) -> list[str]:
        if self.group_by is not None:
            return list(self.group_by)
        varying = list(self.grid) + sorted({k for j in self.jobs for k in j})
        return [k for k in dict.fromkeys(varying) if k != "seed"]


def resolve_target(target: str) -> Callable[[dict[str, Any], Path], dict[str, Any]]:
    """Import ``"module:function"``."""
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def _execute(task: tuple[str, str, dict[str, Any], str]) -> dict[str, Any]:
    """Run one job in a worker and return its result (the driver writes it).

    The job may write artefacts (models, logs) into its directory; on a multi-node Ray
    cluster that directory must be on a shared filesystem for the artefacts to be kept.
    """
    kind, target, params, job_dir = task
    d = Path(job_dir)
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    metrics = resolve_target(target)(params, d)
    return {"kind": kind, "params": params, "metrics": metrics, "wall_time_s": time.time() - t0}


def job_status(job_dir: Path) -> str:
    if (job_dir / "result.json").exists():
        return "done"
    if (job_dir / "error.json").exists():
        return "failed"
    return "pending"


def run_sweep(
    config: SweepConfig,
    out: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    plots: bool = True,
) -> dict[str, Any]:
    """Run the sweep's unfinished jobs, then rebuild the aggregate (and, with ``plots``, its figure
    ``aggregate.png``). Returns a status summary."""
    out = Path(out)
    jobs = config.validate()  # a typo in any job fails here, before the first job runs
    todo = []
    for job in jobs:
        d = out / "jobs" / job.id
        d.mkdir(parents=True, exist_ok=True)
        write_json_atomic(d / "params.json", {"kind": job.kind, "params": job.params, "label": job.label})
        if job_status(d) != "done":
            todo.append(job)
    skipped = len(jobs) - len(todo)
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"sweep {config.name}", unit="job")
    failures: list[dict[str, str]] = []

    def on_result(o: JobOutcome) -> None:
        job = todo[o.index]
        d = out / "jobs" / job.id
        if o.ok:
            write_json_atomic(d / "result.json", o.value)
            (d / "error.json").unlink(missing_ok=True)
        else:
            failures.append({"job": job.id, "label": job.label, "error": (o.error or "").splitlines()[0]})
            write_json_atomic(d / "error.json", {"error": o.error})
        if bar is not None:
            bar.update(1)

    tasks = [(j.kind, JOB_KINDS[j.kind], j.params, str(out / "jobs" / j.id)) for j in todo]
    map_jobs(_execute, tasks, backend=backend, workers=workers, address=address, on_result=on_result)
    if bar is not None:
        bar.close()
    table = aggregate_sweep(config, out)
    if plots and table:
        from dopcbf_gym.sweep.plots import sweep_figure

        sweep_figure(table, config.groups(), out / "aggregate.png", title=f"sweep {config.name}")
    status = {
        "jobs": len(jobs),
        "skipped_finished": skipped,
        "ran": len(todo),
        "failed": failures,
        "done": sum(job_status(out / "jobs" / j.id) == "done" for j in jobs),
        "configurations": len(table),
    }
    write_json_atomic(out / "status.json", status)
    return status


def aggregate_sweep(config: SweepConfig, out: str | Path) -> list[dict[str, Any]]:
    """Mean and 95% interval of every numeric metric per configuration, from finished jobs."""
    out = Path(out)
    group_keys = config.groups()
    groups: dict[str, dict[str, Any]] = {}
    for job in config.expand():
        f = out / "jobs" / job.id / "result.json"
        if not f.exists():
            continue
        res = json.loads(f.read_text())
        key_vals = {k: job.params.get(k) for k in group_keys}
        g = groups.setdefault(canonical(key_vals), {"config": key_vals, "runs": []})
        g["runs"].append(res["metrics"])
    rows = []
    for g in groups.values():
        row: dict[str, Any] = dict(g["config"])
        row["n"] = len(g["runs"])
        names = sorted({k for r in g["runs"] for k, v in r.items() if isinstance(v, (int, float))})
        for name in names:  # a metric stored as null (NaN) counts as NaN
            m, lo, hi = mean_ci95([math.nan if r[name] is None else float(r[name]) for r in g["runs"] if name in r])
            row[name] = m
            row[f"{name}_ci95"] = [lo, hi]
        rows.append(row)
    write_json_atomic(out / "aggregate.json", rows)
    _write_table(rows, group_keys, out)
    return rows


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def _write_table(rows: list[dict[str, Any]], group_keys: list[str], out: Path) -> None:
    import csv

    metric_names = sorted({k for r in rows for k in r if k not in group_keys and k != "n" and not k.endswith("_ci95")})
    header = [*group_keys, "n", *metric_names]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for r in rows:
        w.writerow([r.get(k, "") for k in header])
    atomic_write_text(out / "aggregate.csv", buf.getvalue())
    body = []
    for r in rows:
        cells = [_fmt(r.get(k, "")) for k in [*group_keys, "n"]]
        for k in metric_names:
            if k in r:
                lo, hi = r[f"{k}_ci95"]
                cells.append(_fmt(r[k]) if r["n"] == 1 else f"{_fmt(r[k])} [{_fmt(lo)}, {_fmt(hi)}]")
            else:
                cells.append("")
        body.append(cells)
    atomic_write_text(out / "aggregate.md", markdown_table(header, body, right=False) + "\n")
