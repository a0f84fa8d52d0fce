"""``dopcbf benchmark``: learned and classical agents, shielded and unshielded, on held-out scenarios (the main job).

A thin command over :mod:`dopcbf_gym.rl_benchmark`: with no arguments it evaluates the
shipped policies on 100 held-out random graded roads per leader kind (constant, braking
events, the HWFET schedule) and the three-section road, and writes ``table.md``,
``results.csv``, ``results.json``, ``episodes.csv`` and figures into ``results/benchmark/``.
``--retrain`` trains every learned variant for every seed first (resumable).
"""

from __future__ import annotations

import argparse
import os

from dopcbf_gym.commands._args import nonnegative_int, positive_int, removed_on_error
from dopcbf_gym.rl_benchmark.spec import ROWS, TRAIN_SEEDS

HELP = "learned and classical agents, shielded and unshielded, on held-out roads and leaders (the main job)"
DOCS = "docs/rl.md"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--roads",
        type=positive_int,
        default=100,
        help="held-out roads per leader kind and training seed",
    )
    parser.add_argument(
        "--seeds",
        type=nonnegative_int,
        nargs="+",
        default=list(TRAIN_SEEDS),
        help="training seeds of the learned rows",
    )
    parser.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1), help="processes")
    parser.add_argument("--out", default="results/benchmark", help="output directory")
    parser.add_argument("--policies", default=None, help="directory of run directories (default: the shipped policies)")
    parser.add_argument("--retrain", action="store_true", help="train every learned variant first (resumable)")
    parser.add_argument("--runs-dir", default=None, help="where --retrain trains (default: <out>/runs)")
    parser.add_argument(
        "--timesteps",
        type=positive_int,
        default=None,
        help="--retrain: env steps per run (default: the hyperparameter file's)",
    )
    parser.add_argument(
        "--rows",
        nargs="+",
        default=None,
        choices=[r.key for r in ROWS],
        metavar="ROW",
        help=f"subset of rows (default: all): {', '.join(r.key for r in ROWS)}",
    )
    parser.add_argument("--no-plots", action="store_true", help="do not write the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--docs", default=None, help="also write the tables into this Markdown file between its markers (default: no file)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.rl_benchmark import BenchmarkConfig, run_benchmark

    cfg = BenchmarkConfig(
        roads=args.roads, seeds=tuple(args.seeds), workers=args.workers, out=args.out, policies=args.policies,
        retrain=args.retrain, runs_dir=args.runs_dir, timesteps=args.timesteps,
        rows=tuple(args.rows) if args.rows else None, plots=not args.no_plots, docs=args.docs,
    )  # fmt: skip
    with removed_on_error(args.out, args.runs_dir):  # run_benchmark checks them before the work
        res = run_benchmark(cfg, progress=not args.no_progress)
    print(res["markdown"])
    print(f"wrote {', '.join(res['written'])} to {args.out}/ in {res['timing']['wall_s']:.0f} s")
    return 0
