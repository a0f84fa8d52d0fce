"""The random-road study: many seeded roads, several layers, batched, chunked and resumable.

Road ``i`` of a study with seed ``S`` is ``random_road(default_rng([S, i]), ...)``: it does
not depend on how the roads are cut into chunks or on the number of workers. Each chunk of
roads is simulated with :func:`dopcbf_gym.experiments.batch.simulate_batch` for every layer,
summarised with :func:`dopcbf_gym.metrics.summarize`, and written atomically to
``<dir>/chunk_<lo>_<hi>.json`` together with a fingerprint of the study's configuration. A
rerun with the same configuration loads the finished chunks and computes only the missing
ones; a chunk written under another configuration is recomputed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.barriers import BARRIER_KINDS, CBFGains
from dopcbf_gym.experiments.batch import summarize_batch
from dopcbf_gym.experiments.runner import PRESETS, ExperimentConfig, effective_gains
from dopcbf_gym.io import atomic_write_json, fingerprint, jsonable
from dopcbf_gym.parallel import map_jobs
from dopcbf_gym.roads import KnotRoad, random_road

#: the per-road summary fields the study keeps (all from :func:`summarize`)
KEEP = (
    "steps", "any_violation", "violation_steps", "first_violation_s", "collision", "min_h_true", "min_gap",
    "mean_gap", "speed_error", "max_speed", "rms_jerk", "rms_jerk_g", "rms_u", "interventions", "infeasible_steps",
)  # fmt: skip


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
        return fingerprint(d, 16)


def run_chunk(cfg: StudyConfig, lo: int, hi: int, gains: CBFGains) -> dict[str, Any]:
    """Simulate roads ``lo..hi-1`` for every layer with ``gains``; per-road summaries (JSON-ready)."""
    roads = [cfg.road(i) for i in range(lo, hi)]
    per_layer = {}
    for layer in cfg.layers:
        exp = cfg.experiment.replace(layer=layer)
        per_layer[layer] = [{k: s[k] for k in KEEP} for s in summarize_batch(exp, roads, gains)]
    return {"lo": lo, "hi": hi, "omega": gains.omega, "kappa_max": gains.kappa_max, "results": jsonable(per_layer)}


def _chunk_path(out_dir: Path, lo: int, hi: int) -> Path:
    return out_dir / f"chunk_{lo:05d}_{hi:05d}.json"


def _load_chunk(path: Path, fingerprint: str) -> dict[str, Any] | None:
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return None
    return data if data.get("fingerprint") == fingerprint else None


def _worker(args):
    cfg, lo, hi, gains = args
    return run_chunk(cfg, lo, hi, gains)


def run_study(
    cfg: StudyConfig,
    out_dir: str | os.PathLike,
    workers: int | None = None,
    progress: bool = True,
    on_chunk: Callable[[dict[str, Any]], None] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) the study; returns ``{"gains", "omega", "kappa_max", "fingerprint", "layers": {layer: [per-road dict]}}``.

    ``workers``: processes (default: all cores; 1 runs in this process). ``backend="ray"``
    runs the chunks as Ray tasks (``address``: an existing cluster, e.g. ``"auto"``); road
    ``i`` is seeded by ``[seed, i]``, so the result does not depend on the chunking, the
    workers or the backend. Finished chunks are read back from ``out_dir`` instead of being
    recomputed. ``on_chunk`` is called after each
    newly computed chunk is saved (used by the tests to interrupt a run).
    """
    if not isinstance(cfg, StudyConfig):
        raise TypeError(f"cfg must be a StudyConfig, got {type(cfg).__name__}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    workers = (os.cpu_count() or 1) if workers is None else V.positive_int("workers", workers)
    gains = cfg.gains()
    fp = cfg.fingerprint(gains)
    done: dict[tuple[int, int], dict[str, Any]] = {}
    todo = []
    for lo, hi in cfg.chunks():
        data = _load_chunk(_chunk_path(out, lo, hi), fp)
        if data is None:
            todo.append((lo, hi))
        else:
            done[(lo, hi)] = data
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.roads, initial=sum(hi - lo for lo, hi in done), unit="road", desc="random roads")

    def save(res: dict[str, Any]) -> None:
        res["fingerprint"] = fp
        atomic_write_json(_chunk_path(out, res["lo"], res["hi"]), res)
        done[(res["lo"], res["hi"])] = res
        if bar is not None:
            bar.update(res["hi"] - res["lo"])
        if on_chunk is not None:
            on_chunk(res)

    jobs = [(cfg, lo, hi, gains) for lo, hi in todo]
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
    layers = {layer: [r for lo, hi in cfg.chunks() for r in done[(lo, hi)]["results"][layer]] for layer in cfg.layers}
    return {"gains": gains, "omega": gains.omega, "kappa_max": gains.kappa_max, "fingerprint": fp, "layers": layers}


__all__ = ["KEEP", "StudyConfig", "run_chunk", "run_study"]
