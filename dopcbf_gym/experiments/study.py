"""The random-road study: many seeded roads, several layers, batched, chunked and resumable.

Road ``i`` of a study with seed ``S`` is ``random_road(default_rng([S, i]), ...)``: it does
not depend on how the roads are cut into chunks or on the number of workers. Each chunk of
roads is simulated with :func:`dopcbf_gym.experiments.batch.simulate_batch` for every layer,
summarised with :func:`dopcbf_gym.metrics.summarize`, and written atomically to
``<dir>/chunk_<lo>_<hi>.json`` together with a fingerprint of the study's configuration. A
rerun with the same configuration loads the finished chunks and computes only the missing
ones; a chunk written under another configuration is recomputed.

A chunk keeps the per-road summaries (:data:`KEEP`) of its roads below ``detail`` (all roads by
default), and for every road only what the study's aggregates need: per layer the count, sum,
min and max of each kept field (:func:`field_stats`), and DOp-CBF's (each later layer's)
per-road RMS-du/dt improvement over the first layer. A study of ``10^5`` roads with
``detail=1000`` so writes a few MB instead of about 100 MB, and holds no per-road dicts in memory.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.experiments.batch import summarize_batch
from dopcbf_gym.experiments.runner import PRESETS, ExperimentConfig, effective_gains
from dopcbf_gym.io import atomic_write_text, fingerprint, jsonable
from dopcbf_gym.layers import PROJECTING_LAYERS as BARRIER_KINDS
from dopcbf_gym.metrics import improvement_pct
from dopcbf_gym.parallel import map_jobs
from dopcbf_gym.roads import KnotRoad, random_road
from dopcbf_gym.systems.acc import CBFGains

#: the per-road summary fields the study keeps (all from :func:`summarize`)
KEEP = (
    "steps",
    "any_violation",
    "violation_steps",
    "first_violation_s",
    "collision",
    "min_h_true",
    "min_gap",
    "mean_gap",
    "speed_error",
    "max_speed",
    "rms_jerk",
    "rms_jerk_g",
    "rms_u",
    "interventions",
    "infeasible_steps",
)
#: aggregated over every road per layer (:func:`field_stats`): the kept fields and ``safe`` (no violation, no collision)
STATS = (*KEEP, "safe")
#: version of the chunk files' layout (part of the fingerprint: files of another layout are recomputed)
CHUNK_FORMAT = 2


@dataclass(frozen=True)
class StudyConfig:
    """The random-road study.

    | field | unit | meaning |
    | --- | --- | --- |
    | `roads` | - | number of roads |
    | `seed` | - | study seed (road `i` uses `default_rng([seed, i])`) |
    | `layers` | - | safety layers to compare |
    | `chunk_size` | - | roads per batch / per checkpoint file |
    | `experiment` | - | :class:`ExperimentConfig` (horizon, dt, gains, CLF, preset, warm-up) |
    | `road_length`, `segment_length` | m | road generator: length and knot spacing |
    | `theta_max` | rad | grades drawn in `[-theta_max, theta_max]` |
    | `max_grade_rate` | rad/m | bound on `abs(dtheta/ds)` |
    """

    roads: int = 1000
    seed: int = 0
    layers: tuple[str, ...] = ("docbf", "dopcbf")
    chunk_size: int = 200
    experiment: ExperimentConfig = field(default_factory=lambda: ExperimentConfig(road="random"))
    road_length: float = 4000.0
    segment_length: float = 100.0
    theta_max: float = 0.2
    max_grade_rate: float = 0.004

    def __post_init__(self) -> None:
        V.positive_int("roads", self.roads)
        V.positive_int("chunk_size", self.chunk_size)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {self.seed!r}")
        object.__setattr__(self, "layers", tuple(self.layers))
        if not self.layers:
            raise ValueError("layers must not be empty")
        for layer in self.layers:
            V.choice("layer", layer, BARRIER_KINDS)
        if not isinstance(self.experiment, ExperimentConfig):
            raise TypeError(f"experiment must be an ExperimentConfig, got {type(self.experiment).__name__}")
        V.choice("preset", self.experiment.preset, PRESETS)
        for name in ("road_length", "segment_length", "theta_max", "max_grade_rate"):
            V.positive(name, getattr(self, name))

    def road(self, i: int) -> KnotRoad:
        """Road ``i`` of the study (flat start, so the observer's initial estimate is right)."""
        if not 0 <= i < self.roads:
            raise ValueError(f"road index {i!r} outside [0, {self.roads})")
        return random_road(
            np.random.default_rng([self.seed, i]),
            length=self.road_length,
            segment_length=self.segment_length,
            theta_max=self.theta_max,
            max_grade_rate=self.max_grade_rate,
            start_grade=0.0,
        )

    def chunks(self) -> list[tuple[int, int]]:
        return [(lo, min(lo + self.chunk_size, self.roads)) for lo in range(0, self.roads, self.chunk_size)]

    def gains(self) -> CBFGains:
        """The gains the study uses on every road: the preset's (:func:`effective_gains`) for the
        roads' largest grade rate (``certified``) or ``abs(d_dot)`` bound (``certified_constant``)."""
        e = self.experiment
        if e.preset == "paper":
            return effective_gains(e.gains, "paper", None, e.v_max, e.params.g)
        worst = max((self.road(i) for i in range(self.roads)), key=lambda r: r.max_grade_rate)
        return effective_gains(e.gains, e.preset, worst, e.v_max, e.params.g)

    def fingerprint(self, gains: CBFGains) -> str:
        """Hash of everything that determines a road's result (not ``roads``: chunks stay valid)."""
        d = asdict(self)
        d.pop("roads")
        d.pop("chunk_size")
        d["gains"] = asdict(gains)
        d["chunk_format"] = CHUNK_FORMAT
        return fingerprint(d, 16)


def field_stats(values: Any) -> dict[str, Any]:
    """``n`` (finite values), ``sum``, ``min``, ``max`` of ``values`` (bools count as 0/1; NaN/None skipped)."""
    x = np.asarray([np.nan if v is None else v for v in values], dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"n": 0, "sum": 0.0, "min": None, "max": None}
    return {"n": int(len(x)), "sum": float(x.sum()), "min": float(x.min()), "max": float(x.max())}


def merge_stats(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """The :func:`field_stats` of two sets of values together."""
    lo = [v for v in (a["min"], b["min"]) if v is not None]
    hi = [v for v in (a["max"], b["max"]) if v is not None]
    return {
        "n": a["n"] + b["n"],
        "sum": a["sum"] + b["sum"],
        "min": min(lo, default=None),
        "max": max(hi, default=None),
    }


def run_chunk(cfg: StudyConfig, lo: int, hi: int, gains: CBFGains, detail: int | None = None) -> dict[str, Any]:
    """Simulate roads ``lo..hi-1`` for every layer with ``gains`` (JSON-ready).

    ``results``: per layer the per-road summaries (:data:`KEEP`) of the roads below ``detail``
    (all if ``None``); ``stats``: per layer and field of :data:`STATS` the :func:`field_stats` of
    all roads; ``improvement``: per layer after the first, the per-road RMS-du/dt improvement over
    the first layer [%] (``rms_jerk_pct``) and the :func:`field_stats` of the RMS-u one (``rms_u_pct``);
    ``seconds``: the chunk's wall and CPU time in its process (not part of the results).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    roads = [cfg.road(i) for i in range(lo, hi)]
    n_detail = hi - lo if detail is None else min(max(detail - lo, 0), hi - lo)
    results, stats, sums = {}, {}, {}
    for layer in cfg.layers:
        exp = cfg.experiment.replace(layer=layer)
        rows = [{k: s[k] for k in KEEP} for s in summarize_batch(exp, roads, gains)]
        for r in rows:
            r["safe"] = not r["any_violation"] and not r["collision"]
        sums[layer] = rows
        stats[layer] = {k: field_stats([r[k] for r in rows]) for k in STATS}
        results[layer] = [{k: r[k] for k in KEEP} for r in rows[:n_detail]]
    base = sums[cfg.layers[0]]
    improvement: dict[str, dict[str, Any]] = {}
    for layer in cfg.layers[1:]:
        pct = {
            m: improvement_pct([r[m] for r in base], [r[m] for r in sums[layer]]) if base else np.zeros(0)
            for m in ("rms_jerk", "rms_u")
        }
        improvement[layer] = {"rms_jerk_pct": pct["rms_jerk"], "rms_u_pct": field_stats(pct["rms_u"])}
    return jsonable(
        {
            "lo": lo,
            "hi": hi,
            "omega": gains.omega,
            "kappa_max": gains.kappa_max,
            "baseline": cfg.layers[0],
            "results": results,
            "stats": stats,
            "improvement": improvement,
            "seconds": {"wall": time.perf_counter() - t0, "cpu": time.process_time() - c0},
        }
    )


def _chunk_path(out_dir: Path, lo: int, hi: int) -> Path:
    return out_dir / f"chunk_{lo:05d}_{hi:05d}.json"


def _load_chunk(path: Path, fingerprint: str, detail_roads: int) -> dict[str, Any] | None:
    """The chunk at ``path`` if it was written under ``fingerprint`` with per-road results for at least ``detail_roads``."""
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    if data.get("fingerprint") != fingerprint:
        return None
    if any(len(rows) < detail_roads for rows in data["results"].values()):
        return None  # written with fewer per-road summaries than asked for
    data["results"] = {layer: rows[:detail_roads] for layer, rows in data["results"].items()}
    return data


def _save_chunk(path: Path, data: dict[str, Any]) -> None:
    """Compact JSON (no indentation: the chunk files of a large study stay small), written atomically."""
    atomic_write_text(path, json.dumps(data, separators=(",", ":"), sort_keys=True, allow_nan=False) + "\n")


def _worker(args):
    cfg, lo, hi, gains, detail, one_thread = args
    if one_thread:  # one of several processes: the kernel's own threads would only oversubscribe the cores
        import numba

        numba.set_num_threads(1)
    return run_chunk(cfg, lo, hi, gains, detail)


def run_study(
    cfg: StudyConfig,
    out_dir: str | os.PathLike,
    workers: int | None = None,
    progress: bool = True,
    on_chunk: Callable[[dict[str, Any]], None] | None = None,
    backend: str = "local",
    address: str | None = None,
    detail: int | None = None,
    desc: str = "random roads",
) -> dict[str, Any]:
    """Run (or resume) the study.

    Returns ``{"gains", "omega", "kappa_max", "fingerprint", "layers": {layer: [per-road dict]},
    "stats": {layer: {field: field_stats}}, "improvement": {layer: {"rms_jerk_pct": [per road],
    "rms_u_pct": field_stats}}, "baseline": first layer}``; ``layers`` holds the roads below
    ``detail`` (default: all), the rest covers every road (see the module doc).

    ``workers``: processes (default: all cores; 1 runs in this process). ``backend="ray"``
    runs the chunks as Ray tasks (``address``: an existing cluster, e.g. ``"auto"``); road
    ``i`` is seeded by ``[seed, i]``, so the result does not depend on the chunking, the
    workers or the backend. Finished chunks are read back from ``out_dir`` instead of being
    recomputed. ``on_chunk`` is called after each
    newly computed chunk is saved (used by the tests to interrupt a run). ``desc``: the
    progress bar's label.
    """
    if not isinstance(cfg, StudyConfig):
        raise TypeError(f"cfg must be a StudyConfig, got {type(cfg).__name__}")
    if detail is not None and (isinstance(detail, bool) or not isinstance(detail, int) or detail < 0):
        raise ValueError(f"detail must be None or an int >= 0, got {detail!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    workers = (os.cpu_count() or 1) if workers is None else V.positive_int("workers", workers)
    gains = cfg.gains()
    fp = cfg.fingerprint(gains)
    n_detail = cfg.roads if detail is None else min(detail, cfg.roads)
    done: dict[tuple[int, int], dict[str, Any]] = {}
    todo = []
    for lo, hi in cfg.chunks():
        data = _load_chunk(_chunk_path(out, lo, hi), fp, min(max(n_detail - lo, 0), hi - lo))
        if data is None:
            todo.append((lo, hi))
        else:
            done[(lo, hi)] = data
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.roads, initial=sum(hi - lo for lo, hi in done), unit="road", desc=desc)

    def save(res: dict[str, Any]) -> None:
        res["fingerprint"] = fp
        _save_chunk(_chunk_path(out, res["lo"], res["hi"]), res)
        done[(res["lo"], res["hi"])] = res
        if bar is not None:
            bar.update(res["hi"] - res["lo"])
        if on_chunk is not None:
            on_chunk(res)

    one_thread = backend == "local" and workers > 1 and len(todo) > 1  # else the chunks run in this process
    jobs = [(cfg, lo, hi, gains, n_detail, one_thread) for lo, hi in todo]
    failed: list[str] = []

    def collect(o) -> None:
        if o.ok:
            save(o.value)
        else:
            lo, hi = jobs[o.index][1:3]
            failed.append(f"roads {lo}..{hi - 1}: {(o.error or '').splitlines()[0]}")

    try:
        map_jobs(_worker, jobs, backend=backend, workers=workers, address=address, on_result=collect)
    finally:
        if bar is not None:
            bar.close()
    if failed:  # the finished chunks are saved: a rerun computes only these
        raise RuntimeError(f"{len(failed)} chunk(s) of the road study failed: " + "; ".join(failed))
    chunks = [done[c] for c in cfg.chunks()]
    layers = {layer: [r for c in chunks for r in c["results"][layer]] for layer in cfg.layers}
    stats: dict[str, dict[str, Any]] = {}
    for layer in cfg.layers:
        stats[layer] = {}
        for k in STATS:
            acc = chunks[0]["stats"][layer][k]
            for c in chunks[1:]:
                acc = merge_stats(acc, c["stats"][layer][k])
            stats[layer][k] = acc
    improvement: dict[str, dict[str, Any]] = {}
    for layer in cfg.layers[1:]:
        rms_u = chunks[0]["improvement"][layer]["rms_u_pct"]
        for c in chunks[1:]:
            rms_u = merge_stats(rms_u, c["improvement"][layer]["rms_u_pct"])
        pct = [x for c in chunks for x in c["improvement"][layer]["rms_jerk_pct"]]
        improvement[layer] = {"rms_jerk_pct": pct, "rms_u_pct": rms_u}
    return {
        "gains": gains,
        "omega": gains.omega,
        "kappa_max": gains.kappa_max,
        "fingerprint": fp,
        "layers": layers,
        "stats": stats,
        "improvement": improvement,
        "baseline": cfg.layers[0],
    }


__all__ = ["CHUNK_FORMAT", "KEEP", "STATS", "StudyConfig", "field_stats", "merge_stats", "run_chunk", "run_study"]
