"""Job kinds of :mod:`dopcbf_gym.sweep`: top-level functions ``(params, job_dir) -> metrics``."""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.simple import SIMPLE_POLICIES, make_simple_policy
from dopcbf_gym.layers import LAYERS

_ROLLOUT_KEYS = {"layer", "policy", "roads", "road_seed", "seed", "env", "gains", "solver", "warmup_s"}
POLICIES = SIMPLE_POLICIES


def _hint(value: Any, options) -> str:
    close = difflib.get_close_matches(str(value), [str(o) for o in options], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_keys(kind: str, params: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(params) - allowed)
    if unknown:
        hints = ", ".join(f"{k!r}{_hint(k, sorted(allowed))}" for k in unknown)
        raise ValueError(f"unknown {kind} job parameter(s) {hints}; valid: {sorted(allowed)}")


def _check_choice(name: str, value: Any, options) -> None:
    if value not in options:
        raise ValueError(f"{name} must be one of {tuple(options)}, got {value!r}{_hint(value, options)}")


def _check_common(params: dict[str, Any]) -> None:
    """The parameters several kinds share: seeds, gains, env keywords."""
    from dopcbf_gym.envs.acc_config import GradedACCConfig
    from dopcbf_gym.systems.acc import CBFGains

    for key in ("seed", "road_seed"):
        if key in params and (isinstance(params[key], bool) or not isinstance(params[key], int)):
            raise TypeError(f"{key} must be an int, got {params[key]!r}")
    if params.get("gains") is not None:
        V.from_mapping(CBFGains, params["gains"], "gains")
    if "env" in params:
        if not isinstance(params["env"], dict):
            raise TypeError(f"env must be a mapping of env keyword arguments, got {params['env']!r}")
        GradedACCConfig.build(**params["env"])


def check_rollout(params: dict[str, Any]) -> None:
    """Raise a ``ValueError``/``TypeError`` naming the first bad parameter of a ``rollout`` job."""
    from dopcbf_gym.filter import SOLVERS

    _check_keys("rollout", params, _ROLLOUT_KEYS)
    _check_choice("layer", params.get("layer", "dopcbf"), LAYERS)
    _check_choice("policy", params.get("policy", "random"), POLICIES)
    _check_choice("solver", params.get("solver", "closed_form"), SOLVERS)
    V.positive_int("roads", params.get("roads", 10))
    V.nonnegative("warmup_s", params.get("warmup_s", 5.0))
    _check_common(params)


def check_study(params: dict[str, Any]) -> None:
    """Raise naming the first bad parameter of a ``study`` job."""
    from dopcbf_gym.experiments.runner import PRESETS

    _check_keys("study", params, _STUDY_KEYS)
    layers = params.get("layers", ("docbf", "dopcbf"))
    if not isinstance(layers, (list, tuple)) or not layers:
        raise TypeError(f"layers must be a non-empty list of layers, got {layers!r}")
    for layer in layers:
        _check_choice("layers entry", layer, LAYERS)
    _check_choice("preset", params.get("preset", "paper"), PRESETS)
    for key in ("roads", "chunk_size"):
        V.positive_int(key, params.get(key, 100))
    for key, default in (("horizon_s", 100.0), ("dt", 0.01), ("max_grade_rate", 0.004)):
        V.positive(key, params.get(key, default))
    _check_common(params)


def check_train_eval(params: dict[str, Any]) -> None:
    """Raise naming the first bad parameter of a ``train_eval`` job (hyperparameter keys included)."""
    from dopcbf_gym.agents import rl

    _check_keys("train_eval", params, _TRAIN_EVAL_KEYS)
    train_layer, deploy_layer = _train_eval_layers(params)
    _check_choice("layer", train_layer, LAYERS)
    _check_choice("deploy_layer", deploy_layer, LAYERS)
    _check_choice("engine", params.get("engine", "scalar"), rl.ENGINES)
    for key in ("timesteps", "n_envs"):
        if params.get(key) is not None:
            V.positive_int(key, params[key])
    V.positive_int("eval_roads", params.get("eval_roads", 50))
    V.nonnegative("intervention_penalty", params.get("intervention_penalty", 0.0))
    overrides = params.get("overrides") or {}
    if not isinstance(overrides, dict):
        raise TypeError(f"overrides must be a mapping of hyperparameters, got {overrides!r}")
    rl.check_hyperparam_keys(overrides, "ppo", " in overrides")
    _check_common(params)


#: kind -> the up-front check of a job's parameters (a kind without one is checked when it runs)
CHECKS = {"rollout": check_rollout, "study": check_study, "train_eval": check_train_eval}


def _train_eval_layers(params: dict[str, Any]) -> tuple[str, str]:
    """The training and deployment layers of a ``train_eval`` job."""
    train_layer = params.get("layer", "dopcbf")
    return train_layer, params.get("deploy_layer", train_layer)


def rollout_job(params: dict[str, Any], job_dir: Path) -> dict[str, Any]:
    """A built-in agent behind a safety layer on ``roads`` seeded random roads."""
    from dopcbf_gym.envs import GradedACCEnv
    from dopcbf_gym.metrics import aggregate, summarize
    from dopcbf_gym.rollout import rollout
    from dopcbf_gym.wrappers import SafetyFilter

    _check_keys("rollout", params, _ROLLOUT_KEYS)
    roads = V.positive_int("roads", params.get("roads", 10))
    seed = int(params.get("seed", 0))
    road_seed = int(params.get("road_seed", 10_000 + 1_000 * seed))  # each seed: its own roads
    env = SafetyFilter(
        GradedACCEnv(**params.get("env", {})),
        layer=params.get("layer", "dopcbf"),
        gains=params.get("gains"),
        solver=params.get("solver", "closed_form"),
    )
    policy = make_simple_policy(params.get("policy", "random"), seed)
    warmup = float(params.get("warmup_s", 5.0))
    summaries = [summarize(rollout(env, policy, seed=road_seed + i), warmup_s=warmup) for i in range(roads)]
    return aggregate(summaries)


def _num(x: Any) -> float:
    """A stored number (JSON keeps NaN as null)."""
    return float("nan") if x is None else float(x)


_STUDY_KEYS = {"roads", "seed", "layers", "preset", "horizon_s", "dt", "gains", "chunk_size", "max_grade_rate"}


def study_job(params: dict[str, Any], job_dir: Path) -> dict[str, Any]:
    """A random-road study (nominal CLF-QP controller behind each layer) in the job directory.

    Returns per layer the share of safe roads, collisions, the mean RMS jerk and, when both
    ``docbf`` and ``dopcbf`` are studied, the distribution of DOp-CBF's RMS-jerk improvement.
    Resumable: the study's chunks are checkpointed in ``job_dir``.
    """
    from dopcbf_gym.experiments.runner import ExperimentConfig
    from dopcbf_gym.experiments.study import StudyConfig, run_study
    from dopcbf_gym.metrics import distribution, improvement_pct
    from dopcbf_gym.systems.acc import CBFGains

    _check_keys("study", params, _STUDY_KEYS)
    gains = V.from_mapping(CBFGains, params.get("gains"), "gains")
    exp = ExperimentConfig(
        road="random",
        horizon_s=float(params.get("horizon_s", 100.0)),
        dt=float(params.get("dt", 0.01)),
        gains=gains,
        preset=params.get("preset", "paper"),
        solver="closed_form",
    )
    cfg = StudyConfig(
        roads=V.positive_int("roads", params.get("roads", 100)),
        seed=int(params.get("seed", 0)),
        layers=tuple(params.get("layers", ("docbf", "dopcbf"))),
        chunk_size=V.positive_int("chunk_size", params.get("chunk_size", 100)),
        experiment=exp,
        max_grade_rate=float(params.get("max_grade_rate", 0.004)),
    )
    res = run_study(cfg, job_dir / "roads", workers=1, progress=False)
    out: dict[str, Any] = {"omega": res["omega"]}
    for layer, rows in res["layers"].items():
        out[f"{layer}_safe_pct"] = 100.0 * float(np.mean([not r["any_violation"] for r in rows]))
        out[f"{layer}_collisions"] = int(sum(r["collision"] for r in rows))
        out[f"{layer}_rms_jerk"] = distribution([_num(r["rms_jerk"]) for r in rows])["mean"]
        out[f"{layer}_mean_gap"] = float(np.mean([r["mean_gap"] for r in rows]))
    if {"docbf", "dopcbf"} <= set(res["layers"]):
        imp = improvement_pct(
            [_num(r["rms_jerk"]) for r in res["layers"]["docbf"]],
            [_num(r["rms_jerk"]) for r in res["layers"]["dopcbf"]],
        )
        d = distribution(imp)
        out.update({f"rms_jerk_improvement_{k}": v for k, v in d.items() if k != "n"})
    return out


_TRAIN_EVAL_KEYS = {
    "layer",
    "deploy_layer",
    "seed",
    "timesteps",
    "n_envs",
    "engine",
    "intervention_penalty",
    "env",
    "gains",
    "eval_roads",
    "overrides",
}


def train_eval_job(params: dict[str, Any], job_dir: Path) -> dict[str, Any]:
    """Train PPO (``dopcbf_gym.agents.rl.train``) into ``job_dir/run``, then evaluate it.

    ``layer``: the layer during training; ``deploy_layer`` (default: the same): the layer at
    evaluation, on ``eval_roads`` held-out roads (seeds disjoint from training). A rerun of an
    interrupted job resumes its training from the last checkpoint. Returns the benchmark
    columns (:func:`dopcbf_gym.metrics.aggregate`) and the training-time safety counts.
    """
    from dopcbf_gym.agents import rl

    _check_keys("train_eval", params, _TRAIN_EVAL_KEYS)
    train_layer, deploy = _train_eval_layers(params)
    env_kwargs = dict(params.get("env", {}))
    run_dir = job_dir / "run"
    cfg = rl.TrainConfig.resolve(
        layer=train_layer,
        seed=int(params.get("seed", 0)),
        timesteps=params.get("timesteps"),
        n_envs=params.get("n_envs"),
        engine=params.get("engine", "scalar"),
        intervention_penalty=float(params.get("intervention_penalty", 0.0)),
        env_kwargs=env_kwargs,
        gains=params.get("gains"),
        overrides=params.get("overrides"),
    )
    if not rl.run_complete(run_dir, params.get("timesteps")):
        # a started run (as train_many): continues from its newest complete checkpoint, or from 0 without one
        resume = (run_dir / "config.yaml").exists()
        rl.train(cfg, run_dir, resume=resume, progress_bar=False, tensorboard=False)
    policy = rl.load_policy(run_dir)
    report = rl.evaluate(
        policy,
        lambda: rl.make_env(deploy, gains=params.get("gains"), **env_kwargs),
        rl.heldout_roads(V.positive_int("eval_roads", params.get("eval_roads", 50))),
    )
    out = dict(report.aggregate)
    log = rl.read_training_log(run_dir / "training_log.csv")
    out["train_violation_steps"] = float(log["violation_steps_total"][-1])  # cumulative columns
    out["train_collisions"] = float(log["collisions_total"][-1])
    return out
