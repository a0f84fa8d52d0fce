"""``dopcbf perf``: speed benchmarks (scalar env, wrapper, batched engine, PPO, kernel compile
time, many-road study), each against a CartPole-v1 step timed in the same run, and the targets.

Speed only; the RL benchmark (shielded vs unshielded agents) is ``dopcbf benchmark``.
"""

from __future__ import annotations

import argparse
import os

from dopcbf_gym.commands._args import positive_int, prepare_out_file, removed_on_error

HELP = "speed benchmarks vs a CartPole-v1 step: env, filter, batched engine, PPO, kernel compile, 1000-road study"
DOCS = "docs/vector-bench.md"


def configure(parser: argparse.ArgumentParser) -> None:
    from dopcbf_gym.perf import DEFAULT_FIGURES, FIGURES

    parser.add_argument(
        "--figures",
        nargs="+",
        default=list(DEFAULT_FIGURES),
        choices=FIGURES,
        help="which figures to measure (curves: the PPO learning curves, also --curves)",
    )
    parser.add_argument("--curves", action="store_true", help="also train PPO on both engines and save the curves")
    parser.add_argument("--repeats", type=positive_int, default=5, help="repeats per figure (median, min, max)")
    parser.add_argument(
        "--quick", action="store_true", help="tiny sizes, at most 2 repeats: a smoke run, not the figures"
    )
    parser.add_argument(
        "--out",
        default="results/perf/perf.json",
        help="JSON output (written atomically); its directory gets the figures' files",
    )
    parser.add_argument(
        "--table",
        default=None,
        help="also write the Markdown tables here, e.g. docs/vector-bench.md (default: not written)",
    )
    parser.add_argument(
        "--study-fn",
        default=None,
        help="time this study function, module:function, for figure (e) (default: the built-in one)",
    )
    parser.add_argument("--study-kwargs", default="{}", help="JSON keyword arguments for --study-fn")
    parser.add_argument(
        "--from-json",
        default=None,
        help="measure nothing: print (and --table) the table of this JSON (default: measure)",
    )


def docs_config(args: argparse.Namespace) -> dict:
    """What the measurement of the command line measures (not where it writes): the fingerprint of this is the
    table's ``config`` (:mod:`dopcbf_gym.provenance`)."""
    figures = list(dict.fromkeys(list(args.figures) + (["curves"] if args.curves else [])))
    return {
        "figures": figures,
        "repeats": args.repeats,
        "quick": args.quick,
        "study_fn": args.study_fn,
        "study_kwargs": args.study_kwargs,
    }


def run(args: argparse.Namespace) -> int:
    outputs = ([] if args.from_json else [args.out]) + ([args.table] if args.table else [])
    with removed_on_error(*(os.path.dirname(os.path.abspath(p)) for p in outputs)):
        for path in outputs:  # before measuring: an unwritable --out fails now, not after the work
            prepare_out_file(path)
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from dopcbf_gym.perf import format_table, run_benchmarks, write_json_atomic
    from dopcbf_gym.provenance import fingerprint_of, stamp_line

    if args.from_json:
        import json

        with open(args.from_json) as fh:
            res = json.load(fh)
    else:
        figures = list(dict.fromkeys(list(args.figures) + (["curves"] if args.curves else [])))
        import json

        from dopcbf_gym.perf import load_study

        study = load_study(args.study_fn) if args.study_fn else None
        try:
            study_kwargs = json.loads(args.study_kwargs)
        except json.JSONDecodeError as exc:
            raise SystemExit(f"--study-kwargs is not valid JSON: {exc}") from None
        res = run_benchmarks(
            figures,
            repeats=args.repeats,
            quick=args.quick,
            out_dir=os.path.dirname(args.out) or ".",
            study=study,
            study_kwargs=study_kwargs,
        )
        res["fingerprint"] = fingerprint_of("docs/vector-bench.md", docs_config(args))  # what made these numbers
        write_json_atomic(args.out, res)
        print(f"wrote {args.out}")
    table = format_table(res)
    print(table)
    if args.table:
        import sys

        from dopcbf_gym.io import atomic_write_text

        # the fingerprint of the run that measured (with --from-json: the one its JSON recorded, if any)
        fp = res.get("fingerprint")
        if fp is None:
            print(f"{args.from_json} records no fingerprint: {args.table} is written without one", file=sys.stderr)
        atomic_write_text(args.table, ("" if fp is None else stamp_line(fp) + "\n") + table + "\n")
    return 0
