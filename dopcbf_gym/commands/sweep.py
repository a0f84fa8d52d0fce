"""``dopcbf sweep CONFIG.yaml``: run a grid of jobs locally (process pool) or on Ray."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dopcbf_gym.commands._args import positive_int, prepare_out, removed_on_error

HELP = "run a sweep of jobs (grid over seeds, filters, ...) locally or on Ray; reruns skip finished jobs"
DOCS = "docs/sweep.md"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, help="sweep YAML file (format: docs/sweep.md)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: results/sweeps/<name>)")
    p.add_argument("--workers", type=positive_int, default=None, help="local processes (default: all cores)")
    p.add_argument("--ray", action="store_true", help="run the jobs as Ray tasks (needs dopcbf-gym[ray])")
    p.add_argument("--address", default=None, help="Ray cluster address, e.g. 'auto' (default: start a local Ray)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="do not write the summary figure aggregate.png")


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.sweep import SweepConfig, run_sweep

    cfg = SweepConfig.load(args.config)
    cfg.validate()  # every job's parameters, before any job runs
    out = args.out or Path("results") / "sweeps" / cfg.name
    with removed_on_error(out):
        prepare_out(out)
        status = run_sweep(
            cfg,
            out,
            backend="ray" if args.ray else "local",
            workers=args.workers,
            address=args.address,
            progress=not args.no_progress,
            plots=not args.no_plots,
        )
    print(json.dumps(status, indent=2))
    print(f"aggregate table: {out / 'aggregate.md'}")
    if (out / "aggregate.png").exists() and not args.no_plots:
        print(f"summary figure: {out / 'aggregate.png'}")
    return 1 if status["failed"] else 0
