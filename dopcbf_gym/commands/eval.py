"""``dopcbf eval RUN_DIR``: evaluate one trained run with the benchmark's metrics on held-out scenarios."""

from __future__ import annotations

import argparse

from dopcbf_gym.commands._args import add_trust_note, positive_float, positive_int, prepare_out_file, removed_on_error

HELP = "evaluate one run directory (or its model.zip) on held-out scenarios with the benchmark's metrics"
DOCS = "docs/rl.md"


def configure(parser: argparse.ArgumentParser) -> None:
    from dopcbf_gym.layers import LAYERS  # light: no torch

    parser.add_argument("run_dir", help="a run directory of `dopcbf train` (or the path of its model.zip)")
    parser.add_argument(
        "--layer",
        choices=("trained", *LAYERS),
        default="trained",
        help="safety layer at deployment (default: %(default)s, the one it was trained with)",
    )
    parser.add_argument("--roads", type=positive_int, default=100, help="held-out episodes per scenario")
    parser.add_argument(
        "--scenario",
        nargs="+",
        default=None,
        help="the benchmark task's held-out scenarios (ACC: leaders constant braking hwfet; quadrotor: winds "
        "mixed gusts shear); default: all of the run's task",
    )
    parser.add_argument("--json", default=None, help="also write the aggregates to this JSON file")
    parser.add_argument(
        "--video",
        default=None,
        metavar="OUT.mp4",
        help="also write a video of the policy (an ACC run) on the first held-out road with the first --scenario: "
        "unshielded on top, shielded below (the deployment layer, or DOp-CBF when that is none); needs the video "
        "extra",
    )
    parser.add_argument(
        "--video-seconds", type=positive_float, default=30.0, help="how much of that episode the video shows [s]"
    )
    add_trust_note(parser, "RUN_DIR's model.zip, and its vecnormalize.pkl when there is no obs_norm.json,", "evaluate")


def run(args: argparse.Namespace) -> int:
    import os

    outputs = [p for p in (args.json, args.video) if p]
    with removed_on_error(*(os.path.dirname(os.path.abspath(p)) for p in outputs)):
        for p in outputs:
            prepare_out_file(p)  # before the evaluation
        if args.video:
            from dopcbf_gym.video import _writer

            _writer()  # the video extra is there, before the evaluation
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import yaml

    from dopcbf_gym.agents import rl
    from dopcbf_gym.agents.config import ENV_ID
    from dopcbf_gym.io import markdown_row, markdown_table
    from dopcbf_gym.rl_benchmark.run import heldout_seeds
    from dopcbf_gym.rl_benchmark.task import task_for_env

    path = Path(args.run_dir)
    run_dir = path.parent if path.suffix == ".zip" else path
    policy = rl.load_policy(path)  # a clear FileNotFoundError for a wrong path
    cfg_file = run_dir / "config.yaml"
    trained = yaml.safe_load(cfg_file.read_text()) if cfg_file.exists() else {}
    task = task_for_env(trained.get("env_id") or ENV_ID)
    scenarios = list(args.scenario or task.scenarios)
    bad = [sc for sc in scenarios if sc not in task.scenarios]
    if bad:
        raise ValueError(f"--scenario {bad} is not a scenario of the {task.name} task; valid: {list(task.scenarios)}")
    if args.video and task.name != "acc":
        raise ValueError(f"--video records ACC runs; {run_dir} is a {task.name} run")
    layer = rl.run_layer(run_dir) if args.layer == "trained" else args.layer
    seeds = heldout_seeds(args.roads)
    shown = ["episodes", *dict.fromkeys(k for k, _, _ in task.columns)]
    out = {}
    print(f"{run_dir}: {task.label}, deployed with layer {layer!r}, {args.roads} held-out episodes per scenario")
    print(markdown_table(["scenario", *shown], []))  # the header; a row is printed as soon as it is measured
    for sc in scenarios:
        agg = task.aggregate(task.evaluate(policy, seeds, layer, sc))
        out[sc] = agg
        cells = [f"{agg[k]:.3f}" if isinstance(agg.get(k), float) else str(agg.get(k, "n/a")) for k in shown]
        print(markdown_row([sc, *cells]))
    if args.json:
        from dopcbf_gym.io import atomic_write_json

        atomic_write_json(
            args.json,
            {"run_dir": str(run_dir), "task": task.name, "layer": layer, "roads": args.roads, "scenarios": out},
        )
        print(f"wrote {args.json}")
    if args.video:
        from dopcbf_gym.video import record_comparison

        shielded = layer if layer != "none" else "dopcbf"
        gains = trained.get("gains") or task.filter_gains()
        res = record_comparison(
            policy,
            args.video,
            ("none", shielded),
            seed=seeds[0],
            env_kwargs={"leader": scenarios[0]},
            gains=gains,
            seconds=args.video_seconds,
            title=run_dir.name,
        )
        what = "; ".join(
            f"{k}: {e['steps']} steps, {e['violation_steps']} in violation, "
            f"{'a collision' if e['collision'] else 'no collision'}, {e['interventions']} interventions"
            for k, e in res.episodes.items()
        )
        print(
            f"wrote {res.path} ({res.frames} frames at {res.fps:g} fps, {res.width}x{res.height}, "
            f"{res.bytes / 1e6:.2f} MB; road seed {seeds[0]}, leader {scenarios[0]}; {what})"
        )
    return 0


__all__ = ["HELP", "configure", "run"]
