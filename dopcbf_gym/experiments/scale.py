"""The random-road study at scale (``dopcbf reproduce --study-roads N``): ``N`` roads, compared with the reference run.

Road ``i`` of a study with seed ``S`` is the same road whatever the study's size, so the first
roads of an ``N``-road study are the reference study's roads (``dopcbf reproduce``'s 1,000, in
``<out>/roads``, computed there if missing). :func:`run_scale` runs both with
:func:`~dopcbf_gym.experiments.study.run_study` (the ``N``-road one with per-road summaries for
the reference's roads only, aggregates for all: a few MB of chunk files for ``10^5`` roads),
compares the shared roads' per-road summaries (:func:`agreement`) and writes
``<out>/study_<N>.json`` and ``<out>/study_<N>.md`` (:func:`markdown`, the table of
``docs/reproduction.md``). Nothing in the table is typed by hand.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.experiments.study import KEEP, run_study
from dopcbf_gym.io import atomic_write_json, atomic_write_text, jsonable, markdown_table
from dopcbf_gym.metrics import distribution

LABELS = {"cbf": "CBF", "docbf": "DO-CBF", "dopcbf": "DOp-CBF", "robust": "robust"}
#: the kept fields that are counts or flags (the others are floats, compared by their difference)
COUNTS = ("steps", "any_violation", "violation_steps", "collision", "interventions", "infeasible_steps")


def aggregates(study: Mapping[str, Any]) -> dict[str, Any]:
    """Per layer and per compared layer, the study-wide numbers of the table (from :func:`run_study`'s aggregates)."""
    layers = {}
    for layer, st in study["stats"].items():
        n = st["steps"]["n"]
        layers[layer] = {
            "roads": n,
            "steps": int(st["steps"]["sum"]),
            "safe": int(st["safe"]["sum"]),
            "violating": int(st["any_violation"]["sum"]),
            "violation_steps": int(st["violation_steps"]["sum"]),
            "collisions": int(st["collision"]["sum"]),
            "min_h_true": st["min_h_true"]["min"],
            "earliest_violation_s": st["first_violation_s"]["min"],
            "rms_jerk_mean": st["rms_jerk"]["sum"] / st["rms_jerk"]["n"] if st["rms_jerk"]["n"] else math.nan,
            "rms_jerk_max": st["rms_jerk"]["max"],
            "mean_gap": st["mean_gap"]["sum"] / n if n else math.nan,
            "min_gap": st["min_gap"]["min"],
            "top_speed": st["max_speed"]["max"],
            "interventions": int(st["interventions"]["sum"]),
            "infeasible_steps": int(st["infeasible_steps"]["sum"]),
        }
    improvement = {}
    for layer, imp in study["improvement"].items():
        pct = np.asarray([math.nan if x is None else x for x in imp["rms_jerk_pct"]], dtype=float)
        u = imp["rms_u_pct"]
        improvement[layer] = {
            "rms_jerk_pct": distribution(pct),
            "smoother_roads": int(np.sum(pct > 0)),
            "rms_u_pct": {
                "n": u["n"],
                "mean": u["sum"] / u["n"] if u["n"] else math.nan,
                "min": u["min"],
                "max": u["max"],
            },
        }
    return {"baseline": study["baseline"], "layers": layers, "improvement": improvement}


def _same(a: Any, b: Any) -> bool:
    nan_a = a is None or (isinstance(a, float) and math.isnan(a))
    nan_b = b is None or (isinstance(b, float) and math.isnan(b))
    return (nan_a and nan_b) or (not nan_a and not nan_b and a == b)


def agreement(reference: Mapping[str, Sequence[Mapping[str, Any]]], study: Mapping[str, Sequence[Mapping[str, Any]]]):
    """Road by road over the roads both have: per layer and kept field, how far the two runs' summaries are apart.

    ``reference`` and ``study``: ``{layer: [per-road dict]}`` (:func:`run_study`'s ``layers``;
    road ``i`` is entry ``i``). Per layer: ``roads`` compared, ``max_abs_diff`` of each float field
    (0 where both are NaN, ``inf`` where only one is), ``differing_roads`` per field (exact
    comparison) and ``identical_roads`` (every field equal).
    """
    out: dict[str, Any] = {}
    for layer in study:
        if layer not in reference:
            continue
        ref, new = reference[layer], study[layer]
        n = min(len(ref), len(new))
        max_diff: dict[str, float] = {}
        differ = dict.fromkeys(KEEP, 0)
        identical = 0
        for a, b in zip(ref[:n], new[:n], strict=True):
            same_road = True
            for k in KEEP:
                x, y = a[k], b[k]
                if not _same(x, y):
                    differ[k] += 1
                    same_road = False
                if k not in COUNTS:
                    if _same(x, y):
                        d = 0.0
                    elif x is None or y is None or math.isnan(x) or math.isnan(y):
                        d = math.inf
                    else:
                        d = abs(float(x) - float(y))
                    max_diff[k] = max(max_diff.get(k, 0.0), d)
            identical += same_road
        out[layer] = {"roads": n, "max_abs_diff": max_diff, "differing_roads": differ, "identical_roads": identical}
    return out


def run_scale(
    opts: Any,
    roads: int,
    chunk_size: int = 1000,
    out: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """The ``roads``-road study next to the reference study of ``opts`` (a :class:`ReproduceOptions`).

    The reference is ``opts.study()`` in ``<out>/roads`` (what ``dopcbf reproduce`` runs, reused if
    there); the large study is the same configuration with ``roads`` roads in chunks of
    ``chunk_size``, in ``<out>/roads_<roads>``. Both are resumable. Returns the results dict also
    written to ``<out>/study_<roads>.json`` (and the table to ``study_<roads>.md``).
    """
    roads = V.positive_int("roads", roads)
    chunk_size = V.positive_int("chunk_size", chunk_size)
    base = Path(opts.out if out is None else out)
    ref_cfg = opts.study()
    cfg = replace(ref_cfg, roads=roads, chunk_size=min(chunk_size, roads))
    timing = {}
    runs = {}
    for name, c, d, detail in (
        ("reference", ref_cfg, base / "roads", None),
        ("study", cfg, base / f"roads_{roads}", ref_cfg.roads),
    ):
        computed: list[int] = []
        cpu: list[float] = []

        def count(r: dict[str, Any], computed: list[int] = computed, cpu: list[float] = cpu) -> None:
            computed.append(r["hi"] - r["lo"])
            cpu.append(r["seconds"]["cpu"])

        t0 = time.perf_counter()
        runs[name] = run_study(
            c,
            d,
            workers=opts.workers,
            progress=opts.progress,
            backend=opts.backend,
            address=opts.address,
            detail=detail,
            desc=f"random roads ({c.roads:,})",
            on_chunk=count,
        )
        wall = time.perf_counter() - t0
        agg = aggregates(runs[name])
        steps = sum(v["steps"] for v in agg["layers"].values())
        timing[name] = {
            "wall_time_s": wall,
            "roads_computed": int(sum(computed)),
            "chunks_computed": len(computed),
            "chunks": len(c.chunks()),
            "chunk_size": c.chunk_size,
            "chunk_cpu_s": float(sum(cpu)),  # CPU time of the chunks this call computed, summed over the workers
            "steps": steps,
            # only meaningful when this call computed every chunk (otherwise part was loaded from disk)
            "steps_per_s": steps / wall if len(computed) == len(c.chunks()) and wall > 0 else math.nan,
        }
        runs[name]["aggregates"] = agg
    study, ref = runs["study"], runs["reference"]
    e = cfg.experiment
    res = {
        "roads": roads,
        "reference_roads": ref_cfg.roads,
        "layers": list(cfg.layers),
        "parameters": {
            "seed": cfg.seed,
            "preset": e.preset,
            "dt_s": e.dt,
            "horizon_s": e.horizon_s,
            "steps_per_road": e.steps,
            "warmup_s": e.warmup_s,
            "workers": opts.workers or (os.cpu_count() or 1),
            "cpus": os.cpu_count(),
            "backend": opts.backend,
            "omega": study["omega"],
            "kappa_max": study["kappa_max"],
            "fingerprint": study["fingerprint"],
        },
        "timing": timing,
        "study": study["aggregates"],
        "reference": ref["aggregates"],
        "agreement": agreement(ref["layers"], study["layers"]),
    }
    res = jsonable(res)
    atomic_write_json(base / f"study_{roads}.json", res)
    atomic_write_text(base / f"study_{roads}.md", markdown(res))
    return res


def _num(x: Any, fmt: str, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return fmt.format(x) + (f" {unit}" if unit else "")


def _count(k: int, n: int) -> str:
    return f"{k:,}/{n:,} = {100.0 * k / n:.2f} %" if n else "n/a"


def _time(t: Mapping[str, Any]) -> str:
    s = _num(t["wall_time_s"], "{:.1f}", "s")
    if t["chunks_computed"] < t["chunks"]:
        s += f" (computed {t['chunks_computed']}/{t['chunks']} chunks, the rest loaded)"
    return s


def _cpu(t: Mapping[str, Any], res: Mapping[str, Any]) -> str:
    per = t["chunk_cpu_s"] / (t["roads_computed"] * len(res["layers"])) if t["roads_computed"] else math.nan
    return f"{_num(t['chunk_cpu_s'], '{:,.1f}', 's')} ({_num(1e3 * per, '{:.2f}', 'ms')})"


def markdown(res: Mapping[str, Any]) -> str:
    """The generated table: the large study beside the reference, and the road-by-road agreement."""
    n, n_ref = res["roads"], res["reference_roads"]
    cols = [res["reference"], res["study"]]
    t_ref, t = res["timing"]["reference"], res["timing"]["study"]
    p = res["parameters"]
    lines = [
        "<!-- generated by `dopcbf reproduce --study-roads N`; do not edit by hand -->",
        f"### Random roads at scale: {n:,} roads",
        "",
        f"Layers {', '.join(LABELS.get(x, x) for x in res['layers'])}; {p['horizon_s']:g} s per road at dt = "
        f"{p['dt_s']:g} s ({p['steps_per_road']:,} steps), preset `{p['preset']}`, road seed {p['seed']}, "
        f"{p['workers']} worker(s) on {p['cpus']} core(s), backend `{p['backend']}`.",
        "",
    ]
    head = ["quantity", f"{n_ref:,} roads", f"{n:,} roads"]
    body: list[list[str]] = [
        ["filtered steps (roads x layers x steps)", f"{t_ref['steps']:,}", f"{t['steps']:,}"],
        ["wall time", _time(t_ref), _time(t)],
        ["filtered steps / s", _num(t_ref["steps_per_s"], "{:,.0f}"), _num(t["steps_per_s"], "{:,.0f}")],
        ["CPU time of the computed chunks, all workers (per road and layer)", _cpu(t_ref, res), _cpu(t, res)],
        [
            "roads per chunk (checkpoint files)",
            f"{t_ref['chunk_size']:,} ({t_ref['chunks']})",
            f"{t['chunk_size']:,} ({t['chunks']})",
        ],
    ]
    for layer in res["layers"]:
        name = LABELS.get(layer, layer)
        a, b = (c["layers"][layer] for c in cols)

        def row(q: str, f, a=a, b=b) -> list[str]:
            return [q, f(a), f(b)]

        body += [
            row(f"{name}: roads with h_true >= 0 throughout and no collision", lambda x: _count(x["safe"], x["roads"])),
            row(
                f"{name}: violating roads / violation steps / collisions",
                lambda x: f"{x['violating']:,} / {x['violation_steps']:,} / {x['collisions']:,}",
            ),
            row(
                f"{name}: worst min h_true / earliest violation",
                lambda x: f"{_num(x['min_h_true'], '{:.3f}', 'm')} / {_num(x['earliest_violation_s'], '{:.2f}', 's')}",
            ),
            row(
                f"{name}: mean RMS du/dt after warm-up (max)",
                lambda x: f"{_num(x['rms_jerk_mean'], '{:.4f}')} ({_num(x['rms_jerk_max'], '{:.4f}')}) m/s^3",
            ),
            row(
                f"{name}: mean gap / min gap / top speed",
                lambda x: (
                    f"{_num(x['mean_gap'], '{:.1f}', 'm')} / {_num(x['min_gap'], '{:.1f}', 'm')} / "
                    f"{_num(x['top_speed'], '{:.2f}', 'm/s')}"
                ),
            ),
            row(f"{name}: infeasible steps", lambda x: f"{x['infeasible_steps']:,}"),
        ]
    base = LABELS.get(res["study"]["baseline"], res["study"]["baseline"])
    for layer in res["study"]["improvement"]:
        name = LABELS.get(layer, layer)
        a, b = (c["improvement"][layer] for c in cols)

        def jerk(x: Mapping[str, Any]) -> str:
            d = x["rms_jerk_pct"]
            return (
                f"{_num(d['mean'], '{:.2f}')} / {_num(d['median'], '{:.2f}')} "
                f"[{_num(d['min'], '{:.2f}')}, {_num(d['max'], '{:.2f}')}] %"
            )

        def rms_u(x: Mapping[str, Any]) -> str:
            d = x["rms_u_pct"]
            return f"{_num(d['mean'], '{:.2f}')} [{_num(d['min'], '{:.2f}')}, {_num(d['max'], '{:.2f}')}] %"

        body += [
            [f"RMS du/dt improvement of {name} over {base}, mean / median [min, max]", jerk(a), jerk(b)],
            [
                f"roads where {name} is smoother than {base}",
                _count(a["smoother_roads"], a["rms_jerk_pct"]["n"]),
                _count(b["smoother_roads"], b["rms_jerk_pct"]["n"]),
            ],
            [f"RMS u improvement of {name} over {base}, mean [min, max]", rms_u(a), rms_u(b)],
        ]
    lines.append(markdown_table(head, body, right=False))
    ag = res["agreement"]
    m = min((v["roads"] for v in ag.values()), default=0)
    lines += [
        "",
        f"Roads 0..{m - 1:,} of the {n:,}-road run against the {n_ref:,}-road run (same roads, other chunking: "
        f"{t['chunk_size']:,} vs {t_ref['chunk_size']:,} roads per batch), per-road summaries:",
        "",
    ]
    head = [
        "layer",
        "roads",
        "max abs diff min_h_true",
        "max abs diff rms_jerk",
        "max abs diff over every float field",
        "violation flags equal",
        "roads identical in every kept field",
    ]
    body = []
    for layer, v in ag.items():
        d = v["max_abs_diff"]
        worst = max(d.values(), default=0.0)
        body.append(
            [
                LABELS.get(layer, layer),
                f"{v['roads']:,}",
                _num(d.get("min_h_true"), "{:.3g}", "m"),
                _num(d.get("rms_jerk"), "{:.3g}", "m/s^3"),
                _num(worst, "{:.3g}"),
                _count(v["roads"] - v["differing_roads"]["any_violation"], v["roads"]),
                _count(v["identical_roads"], v["roads"]),
            ]
        )
    lines.append(markdown_table(head, body, right=False))
    return "\n".join(lines) + "\n"


__all__ = ["COUNTS", "LABELS", "agreement", "aggregates", "markdown", "run_scale"]
