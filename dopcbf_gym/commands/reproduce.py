"""``dopcbf reproduce``: the paper's experiments in one command (see ``docs/reproduction.md``)."""

from __future__ import annotations

import argparse
import json
import sys
import time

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
        help="smoke run: 20 roads, closed-form QP, no OSQP cross-check or dt check (< 1 min)",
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
    )


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.experiments.reproduce import reproduce

    opts = options_from_args(args)
    t0 = time.perf_counter()
    with removed_on_error(opts.out):
        prepare_out(opts.out)
        res = reproduce(opts)
    wall = time.perf_counter() - t0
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
