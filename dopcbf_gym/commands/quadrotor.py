"""``dopcbf quadrotor``: the four safety layers on the quadrotor in wind (the paper's motivating case).

The command parses its options into a :class:`~dopcbf_gym.experiments.quadrotor.QuadrotorStudyConfig`
and runs :func:`~dopcbf_gym.experiments.quadrotor.run_study` (the library module holds the study).
"""

from __future__ import annotations

import argparse

from dopcbf_gym.commands._args import nonnegative_int, positive_float, positive_int, prepare_out, removed_on_error
from dopcbf_gym.layer_sets import QUADROTOR_ORDER

HELP = "the four safety layers on the planar quadrotor in wind: violations, time to goal, comfort"
DOCS = "docs/systems.md"
DOCS_START, DOCS_END = "<!-- quadrotor-study:start -->", "<!-- quadrotor-study:end -->"
LAYERS = (*QUADROTOR_ORDER, "none")  # the study's layers, or no filter


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fields", type=positive_int, default=1000, help="seeded wind fields (episodes) per layer")
    parser.add_argument("--horizon", type=positive_float, default=30.0, help="episode length [s]")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="first generator's seed")
    parser.add_argument("--layers", nargs="+", choices=LAYERS, default=list(QUADROTOR_ORDER),
                        help="the layers compared")  # fmt: skip
    parser.add_argument("--out", default="results/quadrotor", help="output directory")
    parser.add_argument("--docs", default=None, help="also write the table into this Markdown file between its markers, "
                        "and the figure to quadrotor/trajectories.png beside it")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from dopcbf_gym.experiments.quadrotor import QuadrotorStudyConfig, figure, markdown, run_study, write_results
    from dopcbf_gym.io import check_markers, replace_between_markers

    cfg = QuadrotorStudyConfig(fields=args.fields, horizon_s=args.horizon, seed=args.seed, layers=tuple(args.layers))
    out = Path(args.out)
    if args.docs:
        check_markers(args.docs, DOCS_START, DOCS_END)  # before the work
    t0 = time.perf_counter()
    with removed_on_error(out):
        prepare_out(out)
        result = run_study(cfg, progress=lambda m: print(m, file=sys.stderr))
        written = write_results(result, cfg, out)
    md = markdown(result, cfg)
    if args.docs:
        replace_between_markers(args.docs, DOCS_START, DOCS_END, md)
        figure(result, cfg, Path(args.docs).parent / "quadrotor" / "trajectories.png")
    print(md)
    print(f"wrote {', '.join(p.name for p in written)} to {out}/ in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


__all__ = ["DOCS", "HELP", "configure", "run"]
