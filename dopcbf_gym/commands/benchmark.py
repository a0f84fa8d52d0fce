"""``dopcbf benchmark``: learned and classical agents, shielded and unshielded, on every task (the main job).

A thin command over :mod:`dopcbf_gym.rl_benchmark`: with no arguments it evaluates the shipped
policies of every task (the ACC on graded roads: 100 held-out roads per leader kind and the
three-section road; the quadrotor in wind: 100 held-out wind fields per kind) and writes, per task,
``table.md``, ``results.csv``, ``results.json``, ``episodes.csv``, the comfort trade-off and figures
into ``results/benchmark/<task>/``, and ``results/benchmark/summary.md`` across tasks. ``--retrain``
trains every learned variant for every seed first (resumable; ``--ray`` on a Ray cluster).
"""

from __future__ import annotations

import argparse
import os

from dopcbf_gym.commands._args import nonnegative_int, positive_int, removed_on_error
from dopcbf_gym.rl_benchmark.task import TASK_NAMES, get_task

HELP = "learned and classical agents, shielded and unshielded, on every task's held-out scenarios (the main job)"
DOCS = "docs/rl.md"


def configure(parser: argparse.ArgumentParser) -> None:
    rows = sorted({r.key for t in TASK_NAMES for r in get_task(t).rows})
    parser.add_argument(
        "--task",
        nargs="+",
        choices=TASK_NAMES,
        default=list(TASK_NAMES),
        metavar="TASK",
        help=f"the tasks (default: all): {', '.join(TASK_NAMES)}",
    )
    parser.add_argument(
        "--roads", type=positive_int, default=100, help="held-out episodes per scenario and training seed"
    )
    parser.add_argument(
        "--seeds",
        type=nonnegative_int,
        nargs="+",
        default=None,
        help="training seeds of the learned rows (default: each task's shipped seeds)",
    )
    parser.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1), help="processes")
    parser.add_argument("--out", default="results/benchmark", help="output directory")
    parser.add_argument(
        "--policies", default=None, help="directory of <task>/<run> directories (default: the shipped policies)"
    )
    parser.add_argument("--retrain", action="store_true", help="train every learned variant first (resumable)")
    parser.add_argument("--runs-dir", default=None, help="where --retrain trains (default: <out>/runs)")
    parser.add_argument(
        "--timesteps",
        type=positive_int,
        default=None,
        help="--retrain: env steps per run (default: the hyperparameter file's)",
    )
    parser.add_argument("--ray", action="store_true", help="--retrain: run the training runs as Ray tasks")
    parser.add_argument("--address", default=None, help="--ray: the cluster's address (default: a local Ray)")
    parser.add_argument(
        "--rows",
        nargs="+",
        default=None,
        choices=rows,
        metavar="ROW",
        help=f"subset of rows (default: all): {', '.join(rows)}",
    )
    parser.add_argument("--no-comfort", action="store_true", help="skip the smoothing (comfort) trade-off")
    parser.add_argument("--no-plots", action="store_true", help="do not write the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--docs",
        default=None,
        help="also write the tables into this Markdown file between its markers (default: no file)",
    )


def config(args: argparse.Namespace):
    """The :class:`~dopcbf_gym.rl_benchmark.BenchmarkConfig` of the command line."""
    from dopcbf_gym.rl_benchmark import BenchmarkConfig

    return BenchmarkConfig(
        tasks=tuple(args.task),
        roads=args.roads,
        seeds=None if args.seeds is None else tuple(args.seeds),
        workers=args.workers,
        out=args.out,
        policies=args.policies,
        retrain=args.retrain,
        runs_dir=args.runs_dir,
        timesteps=args.timesteps,
        backend="ray" if (args.ray or args.address) else "local",
        address=args.address,
        rows=tuple(args.rows) if args.rows else None,
        comfort=not args.no_comfort,
        plots=not args.no_plots,
        docs=args.docs,
    )


def docs_config(args: argparse.Namespace) -> dict:
    """What makes the numbers of the command line's docs sections (:func:`dopcbf_gym.rl_benchmark.docs_config`)."""
    from dopcbf_gym.rl_benchmark import docs_config

    return docs_config(config(args))


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.rl_benchmark import run_benchmark

    if (args.ray or args.address) and not args.retrain:
        raise ValueError("--ray and --address spread the training runs: they need --retrain")
    cfg = config(args)
    with removed_on_error(args.out, args.runs_dir):  # run_benchmark checks them before the work
        res = run_benchmark(cfg, progress=not args.no_progress)
    print(res["summary"])
    written = [w for t in res["tasks"].values() for w in t["written"]] + ["summary.md"]
    print(f"wrote {', '.join(written)} to {args.out}/ in {res['wall_s']:.0f} s")
    return 0
