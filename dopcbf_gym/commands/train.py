"""``dopcbf train``: PPO on the graded-road ACC env, with or without a safety filter."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dopcbf_gym.commands._args import (
    add_trust_note,
    nonnegative_float,
    nonnegative_int,
    positive_int,
    prepare_out,
    removed_on_error,
)

HELP = "train PPO with or without the safety filter (run directory with model, logs, checkpoints)"
DOCS = "docs/rl.md"


def _kv(text: str):
    """``key=value`` with a YAML value (``n_steps=256``, ``policy_kwargs={net_arch: [16]}``); a number in
    exponent notation without a dot (``learning_rate=1e-4``, a string to YAML 1.1) is read as a number."""
    import re

    import yaml

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    k, v = text.split("=", 1)
    value = yaml.safe_load(v)
    if isinstance(value, str) and re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+", value.strip()):
        value = float(value)
    return k.strip(), value


def configure(parser: argparse.ArgumentParser) -> None:
    # light imports only: building the CLI parser must not import torch
    from dopcbf_gym.layers import LAYERS

    ENGINES = ("scalar", "batched")
    parser.add_argument("--layer", choices=LAYERS, default="dopcbf", help="safety layer during training")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="training seed (0..999)")
    parser.add_argument(
        "--timesteps", type=positive_int, default=None, help="env steps (default: the hyperparameter file's)"
    )
    parser.add_argument(
        "--n-envs", type=positive_int, default=None, help="parallel envs (default: the hyperparameter file's)"
    )
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default=None,
        help="DummyVecEnv of envs, or the batched engine (default: the hyperparameter file's, else scalar)",
    )
    parser.add_argument(
        "--hyperparams", default=None, help="YAML keyed by env id (default: dopcbf_gym/hyperparams/ppo.yml)"
    )
    parser.add_argument("--env-id", default="dopcbf_gym/GradedACC-v0", help="key in the hyperparameter file")
    parser.add_argument(
        "--hp",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a hyperparameter, e.g. n_steps=256 (repeatable; default: none)",
    )
    parser.add_argument(
        "--intervention-penalty",
        type=nonnegative_float,
        default=0.0,
        help="reward penalty per unit of the filter's action change (normalised units; default: %(default)s = off)",
    )
    parser.add_argument(
        "--leader",
        choices=("mixed", "constant", "braking", "hwfet"),
        default=None,
        help="leader kind (default: the task's, 'mixed': constant, braking or the HWFET schedule per episode)",
    )
    parser.add_argument(
        "--env-preset",
        choices=("acc", "paper"),  # dopcbf_gym.envs.ENV_PRESETS (the parser does not import the env)
        default=None,
        help="the env's named preset (default: 'acc'; 'paper': the paper's); not benchmark --task",
    )
    parser.add_argument(
        "--algo",
        choices=("ppo", "ppo_lag", "ppo_pidlag"),
        default="ppo",
        help="PPO, PPO-Lagrangian or PID-Lagrangian (both need --cost-limit; PID gains: --hp pid_kp=...)",
    )
    parser.add_argument(
        "--cost-limit",
        type=nonnegative_float,
        default=None,
        help="ppo_lag, ppo_pidlag: limit on the expected episode cost (>= 0)",
    )
    parser.add_argument(
        "--checkpoint-freq",
        type=positive_int,
        default=None,
        help="env steps between checkpoints (default: the hyperparameter file's, else 20000)",
    )
    parser.add_argument("--run-dir", default=None, help="output directory (default: runs/ppo_<layer>_s<seed>)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --run-dir from its newest complete checkpoint (newer incomplete ones are skipped)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard event files")
    add_trust_note(parser, "the checkpoints --resume loads (model_<n>_steps.zip, vecnormalize_<n>_steps.pkl)", "resume")


def run(args: argparse.Namespace) -> int:
    from dopcbf_gym.agents import rl

    env_kwargs = {}
    if args.leader:
        env_kwargs["leader"] = args.leader
    if args.env_preset:
        env_kwargs["env_preset"] = args.env_preset
    cfg = rl.TrainConfig.resolve(
        layer=args.layer,
        seed=args.seed,
        timesteps=args.timesteps,
        n_envs=args.n_envs,
        engine=args.engine,
        intervention_penalty=args.intervention_penalty,
        hyperparams_file=args.hyperparams,
        env_id=args.env_id,
        env_kwargs=env_kwargs or None,
        algo=args.algo,
        cost_limit=args.cost_limit,
        checkpoint_freq=args.checkpoint_freq,
        overrides=dict(args.hp),
    )  # a bad configuration fails here, before the run directory is created
    run_dir = Path(args.run_dir) if args.run_dir else rl.default_run_dir(cfg)
    with removed_on_error(run_dir):  # a run that fails leaves no half-written directory (Ctrl-C keeps it)
        prepare_out(run_dir)
        return _train(args, rl, run_dir, cfg)


def _train(args, rl, run_dir, cfg) -> int:
    # with --resume, train() says on stderr which checkpoint it resumes (and why newer ones were skipped)
    res = rl.train(
        cfg,
        run_dir,
        resume=args.resume,
        progress_bar=not args.no_progress,
        tensorboard=not args.no_tensorboard,
    )
    log = rl.read_training_log(res.run_dir / "training_log.csv")
    summary = {
        "run_dir": str(res.run_dir),
        "timesteps": int(res.model.num_timesteps),
        "steps_per_s": round(res.steps_per_s, 1),
        # NaN (null) when the env does not report a quantity
        "violation_steps_total": _last(log["violation_steps_total"]),
        "collisions_total": _last(log["collisions_total"]),
    }
    print(json.dumps(summary))
    return 0


def _last(col) -> int | None:
    import math

    if not len(col) or not math.isfinite(col[-1]):
        return None
    return int(col[-1])
