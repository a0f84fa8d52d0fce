"""``dopcbf highway``: the DOp-CBF filter on highway-env traffic with a graded road.

The command parses its options into a :class:`~dopcbf_gym.experiments.highway.HighwayOptions`
and runs :func:`~dopcbf_gym.experiments.highway.run_highway` (the library module holds the
study: scenarios, agents, episodes, tables, figure, resume cache).
"""

from __future__ import annotations

import argparse

from dopcbf_gym.commands._args import (
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
    prepare_out,
    removed_on_error,
)
from dopcbf_gym.layer_sets import BASELINE_FIRST

HELP = "DOp-CBF filter on highway-env traffic with a graded road: violations, collisions, jerk per agent"
DOCS = "docs/highway.md"

# light constants of the study (the parser must not import highway-env)
SCENARIOS = ("single", "multi")
AGENTS = ("random", "idm", "linear", "full_throttle")
LAYERS = BASELINE_FIRST


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=positive_int, default=100, help="seeded episodes per row")
    parser.add_argument("--workers", type=positive_int, default=1, help="worker processes")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="first seed (seeds seed .. seed+episodes-1)")
    parser.add_argument("--duration", type=positive_float, default=20.0, help="episode length [s]")
    parser.add_argument("--scenarios", default="single,multi", help=f"comma list of {{{','.join(SCENARIOS)}}}")
    parser.add_argument("--agents", default=",".join(AGENTS), help=f"comma list of {{{','.join(AGENTS)}}}")
    parser.add_argument("--layers", default="none,dopcbf", help=f"comma list of {{{','.join(LAYERS)}}}")
    parser.add_argument("--solver", default="osqp", choices=("osqp", "closed_form"), help="filter QP solver")
    parser.add_argument(
        "--omega",
        type=nonnegative_float,
        default=0.0,
        help="constant bound on |d_dot| [m/s^3] added to the certified omega(v) = g kappa_max v in the filter's iota",
    )
    parser.add_argument(
        "--timing-steps", type=nonnegative_int, default=2000, help="steps timed per variant (0: skip timing)"
    )
    parser.add_argument("--out", default="results/highway", help="output directory")
    parser.add_argument("--fresh", action="store_true", help="ignore finished episodes of an earlier run")
    parser.add_argument("--no-plots", action="store_true", help="do not write the summary figure highway.png")


def _split(text: str, valid, what: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in valid]
    if bad or not items:
        raise ValueError(f"--{what} must be a comma list of {tuple(valid)}, got {text!r}")
    return items


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.experiments.highway import HighwayOptions, run_highway

    opts = HighwayOptions(
        out=args.out,
        episodes=args.episodes,
        seed=args.seed,
        duration=args.duration,
        scenarios=_split(args.scenarios, SCENARIOS, "scenarios"),
        agents=_split(args.agents, AGENTS, "agents"),
        layers=_split(args.layers, LAYERS, "layers"),
        solver=args.solver,
        omega=args.omega,
        timing_steps=args.timing_steps,
        workers=args.workers,
        fresh=args.fresh,
        plots=not args.no_plots,
    )
    with removed_on_error(args.out):
        prepare_out(args.out)
        print(run_highway(opts))
    return 0
