"""The ``dopcbf`` command line: one subcommand per module in :mod:`dopcbf_gym.commands`.

Each command module defines ``HELP`` (one line), ``configure(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "benchmark": "dopcbf_gym.commands.benchmark",  # shielded vs unshielded agents (the main job)
    "train": "dopcbf_gym.commands.train",  # PPO with or without the filter
    "reproduce": "dopcbf_gym.commands.reproduce",  # the paper's experiments
    "bench": "dopcbf_gym.commands.bench",  # speed benchmarks
    "highway": "dopcbf_gym.commands.highway",  # the filter on highway-env traffic
    "sweep": "dopcbf_gym.commands.sweep",  # grids of jobs, locally or on Ray
}


def _available() -> dict[str, object]:
    mods = {}
    for name, path in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(path)
        except ModuleNotFoundError as exc:
            if exc.name != path:  # a real missing dependency inside the module
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dopcbf", description="dopcbf-gym: DOp-CBF safety filter for Gymnasium")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _available().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.configure(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
