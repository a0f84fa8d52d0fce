"""``dopcbf bench``: deprecated alias of ``dopcbf perf`` (the speed benchmarks), for one release."""

from __future__ import annotations

import argparse
import sys

from dopcbf_gym.commands import perf

HELP = "deprecated alias of 'dopcbf perf' (speed benchmarks)"
DOCS = perf.DOCS


def configure(parser: argparse.ArgumentParser) -> None:
    perf.configure(parser)


def run(args: argparse.Namespace) -> int:
    print("dopcbf bench: deprecated, use 'dopcbf perf' (same options)", file=sys.stderr)
    return perf.run(args)
