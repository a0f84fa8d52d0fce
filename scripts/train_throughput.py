#!/usr/bin/env python
"""PPO training throughput (env steps/s) with and without the safety filter, side by side.

Alternates short ``rl.train`` runs (same hyperparameters, same seed) for each filter and
reports the median steps/s per filter and the filter's cost relative to ``none``. Timing is
noisy on a shared machine: the runs interleave so both see the same load.

    nice -n 10 python scripts/train_throughput.py --timesteps 8192 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

from dopcbf_gym.agents import rl


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=8192)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--filters", nargs="+", default=["none", "dopcbf"])
    ap.add_argument("--engine", choices=rl.ENGINES, default="scalar")
    ap.add_argument("--out", default="results/train_throughput.json")
    args = ap.parse_args(argv)
    fps: dict[str, list[float]] = {f: [] for f in args.filters}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for f in args.filters:
                res = rl.train(
                    layer=f,
                    seed=0,
                    timesteps=args.timesteps,
                    run_dir=Path(tmp) / f"{f}_{rep}",
                    engine=args.engine,
                    progress_bar=False,
                    tensorboard=False,
                    checkpoint_freq=10**9,
                )
                fps[f].append(res.steps_per_s)
                print(f"repeat {rep} {f:7s} {res.steps_per_s:8.0f} env steps/s", flush=True)
    med = {f: statistics.median(v) for f, v in fps.items()}
    base = med.get("none")
    report = {
        "timesteps_per_run": args.timesteps,
        "repeats": args.repeats,
        "engine": args.engine,
        "steps_per_s": fps,
        "median_steps_per_s": med,
        "cost_vs_none_pct": {f: 100.0 * (1.0 - m / base) for f, m in med.items()} if base else {},
        "versions": rl.package_versions(),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")
    for f, m in med.items():
        extra = f"  ({report['cost_vs_none_pct'][f]:+.1f} % vs none)" if base and f != "none" else ""
        print(f"median {f:7s} {m:8.0f} env steps/s{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
