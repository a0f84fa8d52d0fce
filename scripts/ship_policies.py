#!/usr/bin/env python
"""Train the shipped policies with ``dopcbf train``'s code and the repo's hyperparameters, and copy
their small files into ``dopcbf_gym/data/policies/`` (run from the repository root).

    nice -n 10 python scripts/ship_policies.py --runs-dir runs/shipped --workers 2
"""

from __future__ import annotations

import argparse
import sys

from dopcbf_gym.agents import rl
from dopcbf_gym.commands.benchmark import TRAIN_FILTERS, TRAIN_SEEDS, policy_name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-dir", default="runs/shipped")
    ap.add_argument("--dest", default=None, help="default: dopcbf_gym/data/policies of the package")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--filters", nargs="+", default=list(TRAIN_FILTERS))
    ap.add_argument("--seeds", nargs="+", type=int, default=list(TRAIN_SEEDS))
    args = ap.parse_args(argv)
    jobs = [
        {"filter": f, "seed": s, "run_dir": f"{args.runs_dir}/{policy_name(f, s)}"}
        for f in args.filters
        for s in args.seeds
    ]
    for r in rl.train_many(jobs, workers=args.workers):
        print(r)
    dest = args.dest or str(rl.shipped_policies_dir())
    for j in jobs:
        out = rl.copy_run_for_shipping(j["run_dir"], f"{dest}/{policy_name(j['filter'], j['seed'])}")
        print("shipped", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
