"""``dopcbf reproduce``: the paper's experiments in one command (see ``docs/reproduction.md``)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from dopcbf_gym.commands._args import nonnegative_int, positive_int, prepare_out, removed_on_error

HELP = "reproduce the paper: three-section road, sigma study, 1,000 random roads -> results/reproduce/"
DOCS = "docs/reproduction.md"


def _sigmas(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sigmas must be comma-separated numbers, got {text!r}") from None
    if not vals or any(v <= 0 for v in vals):
        raise argparse.ArgumentTypeError(f"--sigmas must be positive numbers, got {text!r}")
    return vals


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: 20 roads, closed-form QP, no OSQP cross-check, dt check, conservatism or comfort study",
    )
    parser.add_argument(
        "--roads", type=positive_int, default=None, help="number of random roads (default: 1000; --quick: 20)"
    )
    parser.add_argument(
        "--workers", type=positive_int, default=None, help="processes for the road study (default: all cores)"
    )
    parser.add_argument("--ray", action="store_true", help="run the road study's chunks as Ray tasks (dopcbf-gym[ray])")
    parser.add_argument("--address", default=None, help="Ray cluster address, e.g. 'auto' (default: a local Ray)")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the random roads")
    parser.add_argument("--out", default="results/reproduce", help="output directory")
    parser.add_argument(
        "--preset",
        choices=("paper", "certified", "certified_constant"),
        default="paper",
        help="paper: omega = 0 as in the paper; certified: omega(v) = g kappa v with the roads' grade rate kappa; "
        "certified_constant: omega = the roads' bound on |d_dot| at v_max",
    )
    parser.add_argument(
        "--sigmas", type=_sigmas, default="0.5,5,50", help="comma-separated sigma values of the sigma study"
    )
    parser.add_argument("--chunk-size", type=positive_int, default=200, help="roads per batch and checkpoint file")
    parser.add_argument(
        "--check-roads",
        type=nonnegative_int,
        default=None,
        help="roads re-run on the scalar OSQP path (default: 2; --quick: 0)",
    )
    parser.add_argument(
        "--solver",
        choices=("osqp", "closed_form"),
        default=None,
        help="QP solver of the three-section runs (default: osqp; --quick: closed_form)",
    )
    parser.add_argument(
        "--ablation-roads",
        type=nonnegative_int,
        default=None,
        help="random roads of the comfort ablation besides the three-section road",
    )
    parser.add_argument(
        "--study-roads",
        type=positive_int,
        default=None,
        help="run only the random-road study, on this many roads (e.g. 100000; both layers, 100 s each), and compare "
        "its first roads road by road with the --roads study (OUT/roads, shared with the full run); writes "
        "OUT/study_<N>.md and .json",
    )
    parser.add_argument(
        "--study-chunk-size",
        type=positive_int,
        default=1000,
        help="roads per batch and checkpoint file of the N-road study (OUT/roads_<N>/)",
    )
    parser.add_argument(
        "--docs",
        default=None,
        help="also write the generated tables into this Markdown file between its markers: the conservatism and "
        "comfort tables (docs/safety.md), with --study-roads the study's table (docs/reproduction.md)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def options_from_args(args: argparse.Namespace):
    from dopcbf_gym.experiments.reproduce import ReproduceOptions

    roads = args.roads if args.roads is not None else (20 if args.quick else 1000)
    check = args.check_roads if args.check_roads is not None else (0 if args.quick else 2)
    return ReproduceOptions(
        out=args.out,
        roads=roads,
        seed=args.seed,
        workers=args.workers,
        backend="ray" if args.ray else "local",
        address=args.address,
        preset=args.preset,
        sigmas=args.sigmas,
        chunk_size=min(args.chunk_size, roads),
        check_roads=check,
        solver=args.solver or ("closed_form" if args.quick else "osqp"),
        dt_check=not args.quick,
        progress=not args.no_progress,
        ablation_roads=args.ablation_roads if args.ablation_roads is not None else 50,
        studies=not args.quick,
    )


#: options that do not change a number of the tables (where the work runs, where it is written)
_NOT_RESULTS = ("out", "workers", "backend", "address", "progress", "chunk_size")


def results_config(opts, study_roads: int | None = None) -> dict:
    """What makes the numbers of the docs tables: the options without :data:`_NOT_RESULTS` (and the
    ``--study-roads``); the fingerprint of this is a block's ``config`` (:mod:`dopcbf_gym.provenance`)."""
    import dataclasses

    cfg = {k: v for k, v in dataclasses.asdict(opts).items() if k not in _NOT_RESULTS}
    if study_roads is not None:
        cfg["study_roads"] = study_roads
    return cfg


def docs_config(args: argparse.Namespace) -> dict:
    """:func:`results_config` of a command line."""
    return results_config(options_from_args(args), args.study_roads)


def _marker(name: str, how: str = "--docs docs/safety.md") -> str:
    return f"<!-- {name}-table:start (generated by `dopcbf reproduce {how}`; do not edit) -->"


#: the markers of the --study-roads table in docs/reproduction.md
SCALE_MARKERS = (_marker("scale", "--study-roads 100000 --docs docs/reproduction.md"), "<!-- scale-table:end -->")


def run_scale(args: argparse.Namespace, opts) -> int:
    """``--study-roads N``: the N-road study beside the --roads one, its table (and the docs section)."""
    from dopcbf_gym.experiments.scale import run_scale as scale

    if args.docs:
        from dopcbf_gym.io import check_markers

        check_markers(args.docs, *SCALE_MARKERS)
    with removed_on_error(opts.out):
        prepare_out(opts.out)
        res = scale(opts, args.study_roads, args.study_chunk_size)
    md = Path(opts.out, f"study_{args.study_roads}.md").read_text()
    if args.docs:
        from dopcbf_gym.provenance import write_block

        write_block(args.docs, *SCALE_MARKERS, "scale-table", results_config(opts, args.study_roads), md)
    sys.stdout.write(md)
    t = res["timing"]["study"]
    agree = {k: f"{v['identical_roads']}/{v['roads']}" for k, v in res["agreement"].items()}
    summary = {
        "out": opts.out,
        "roads": res["roads"],
        "wall_time_s": round(t["wall_time_s"], 1),
        "steps": t["steps"],
        "steps_per_s": None if t["steps_per_s"] is None else round(t["steps_per_s"]),
        "safe": {k: v["safe"] for k, v in res["study"]["layers"].items()},
        "identical_to_reference": agree,
    }
    print(json.dumps(summary))
    return 0


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.experiments.reproduce import reproduce

    opts = options_from_args(args)
    if args.study_roads is not None:
        return run_scale(args, opts)
    if args.docs:
        from dopcbf_gym.io import check_markers

        for name in ("conservatism", "comfort"):
            check_markers(args.docs, _marker(name), f"<!-- {name}-table:end -->")
    t0 = time.perf_counter()
    with removed_on_error(opts.out):
        prepare_out(opts.out)
        res = reproduce(opts)
    wall = time.perf_counter() - t0
    if args.docs:
        from dopcbf_gym.provenance import write_block

        for name in ("conservatism", "comfort"):
            body = Path(opts.out, f"{name}.md").read_text()
            cfg = results_config(opts)
            write_block(args.docs, _marker(name), f"<!-- {name}-table:end -->", f"{name}-table", cfg, body)
    with open(f"{opts.out}/paper_vs_measured.md") as fh:
        sys.stdout.write(fh.read())
    rr = res["random_roads"]
    print(
        json.dumps(
            {
                "out": opts.out,
                "wall_time_s": round(wall, 1),
                "roads": rr["roads"],
                "safe": {k: v["safe"] for k, v in rr["layers"].items()},
                "rms_improvement_pct": rr["rms_improvement_pct"],
            }
        )
    )
    return 0
