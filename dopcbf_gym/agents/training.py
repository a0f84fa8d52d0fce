"""PPO / PPO-Lagrangian / PID-Lagrangian training of one :class:`~dopcbf_gym.agents.config.TrainConfig` into a run directory.

:func:`train` builds the envs (:mod:`~dopcbf_gym.agents.envs_factory`), the model, the
callbacks (:mod:`~dopcbf_gym.agents.callbacks`) and writes the run
(:mod:`~dopcbf_gym.agents.runs`); :func:`train_many` runs several in processes.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.config import LAGRANGIAN_ALGOS, TrainConfig, algo_class
from dopcbf_gym.agents.envs_factory import make_vec_env
from dopcbf_gym.agents.runs import (
    check_new_or_resumable,
    checkpoints,
    load_model,
    run_complete,
    save_checkpoint,
    write_final_model,
    write_run_header,
)


def configure_torch() -> None:
    """The torch settings the package trains with (process-wide, as ``torch.set_num_threads`` is): one thread
    (the 64x64 MLPs on minibatches of 1,024 train fastest on one; more only add synchronisation) and no
    argument checks in ``torch.distributions`` (every Gaussian's mean and std checked on each forward pass:
    some 5 % of PPO's ``learn()`` here; the floats are the same). A policy that has become NaN still fails
    at once: the envs refuse a non-finite action, naming it."""
    import torch

    torch.set_num_threads(1)
    torch.distributions.Distribution.set_default_validate_args(False)


# the keyword arguments of TrainConfig.resolve that train(**kwargs) accepts (the compatibility layer)
_RESOLVE_KEYS = (
    "layer",
    "seed",
    "timesteps",
    "n_envs",
    "engine",
    "intervention_penalty",
    "hyperparams_file",
    "env_id",
    "env_kwargs",
    "gains",
    "checkpoint_freq",
    "overrides",
    "algo",
    "cost_limit",
)


@dataclass
class TrainResult:
    run_dir: Path
    model: Any
    config: TrainConfig
    steps_per_s: float
    wall_s: float
    resumed_from: int | None


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`: a checkpoint was saved; ``resume=True`` continues from it."""

    def __init__(self, run_dir: Path, steps: int) -> None:
        self.run_dir, self.steps = Path(run_dir), steps
        super().__init__(f"saved a checkpoint at {steps} env steps in {run_dir}; continue with --resume")


def rounded_total(done: int, remaining: int, n_steps: int, n_envs: int) -> int:
    """The env steps PPO ends at: it learns in whole rollouts of ``n_envs * n_steps`` transitions."""
    if remaining <= 0:
        return done
    rollout = n_steps * n_envs
    return done + -(-remaining // rollout) * rollout


def default_run_dir(cfg: TrainConfig) -> Path:
    return Path("runs") / f"ppo_{cfg.layer}_s{cfg.seed}"


def train(
    config: TrainConfig | None = None,
    run_dir: str | os.PathLike | None = None,
    *,
    resume: bool = False,
    progress_bar: bool = True,
    tensorboard: bool = True,
    verbose: int = 0,
    **kwargs: Any,
) -> TrainResult:
    """Train PPO on the graded-road ACC env with (or without) a safety filter.

    ``config``: a :class:`TrainConfig`; without one, the keyword arguments of
    :meth:`TrainConfig.resolve` (``layer=``, ``seed=``, ``timesteps=``, ``overrides=``, ...) build it
    from the hyperparameter file.

    Writes into ``run_dir`` (default ``runs/ppo_<layer>_s<seed>``): ``config.yaml`` (the
    resolved configuration), ``versions.json``, ``training_log.csv`` (safety log, one row per
    rollout), ``tb/`` (TensorBoard), ``checkpoints/``, and at the end ``model.zip``,
    ``vecnormalize.pkl`` and ``obs_norm.json`` (if observations are normalised) and
    ``train_info.json`` (wall time, env steps/s). ``resume=True`` continues from the newest
    complete checkpoint of ``run_dir`` (one line on stderr names it and why newer ones were
    skipped) up to the configured total (the new segment is not bit-identical
    to an uninterrupted run: env RNG streams restart from their seeds).
    """
    cfg = _config(config, kwargs)
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from dopcbf_gym.agents.callbacks import ProgressCallback, RolloutCheckpointCallback, SafetyLogCallback

    configure_torch()
    run_dir = Path(run_dir) if run_dir is not None else default_run_dir(cfg)
    algo_cls = algo_class(cfg.algo)
    algo_kwargs: dict[str, Any] = {}
    if cfg.algo in LAGRANGIAN_ALGOS:
        algo_kwargs = {"cost_limit": cfg.cost_limit, "multiplier": LAGRANGIAN_ALGOS[cfg.algo]}
    hp = dict(cfg.hyperparams)
    policy_name = hp.pop("policy", "MlpPolicy")
    normalize = bool(hp.pop("normalize", False))
    norm_kwargs = dict(hp.pop("normalize_kwargs", None) or {})

    check_new_or_resumable(run_dir, cfg, resume)
    # the envs first: a configuration that cannot build its envs or model leaves no run behind
    venv = make_vec_env(
        cfg.layer,
        cfg.n_envs,
        cfg.seed,
        env_id=cfg.env_id,
        engine=cfg.engine,
        gains=cfg.gains,
        intervention_penalty=cfg.intervention_penalty,
        env_kwargs=cfg.env_kwargs,
    )
    vecnorm = None
    try:
        loaded = _load_checkpoint(run_dir, cfg.algo, venv, normalize) if resume else None
    except BaseException:
        venv.close()
        raise
    if loaded is not None:
        model, vecnorm, steps = loaded
        if vecnorm is not None:
            venv = vecnorm
        resumed_from: int | None = steps
    else:
        if normalize:
            vecnorm = VecNormalize(venv, **norm_kwargs)
            venv = vecnorm
        # seed torch/numpy here rather than through PPO(seed=): that would re-seed env i with
        # seed + i and make the road streams of runs with neighbouring seeds overlap
        set_random_seed(cfg.seed)
        try:
            model = algo_cls(policy_name, venv, device="cpu", verbose=verbose, **algo_kwargs, **hp)
        except AssertionError as exc:  # SB3 checks hyperparameter values with assert
            venv.close()
            raise ValueError(f"invalid hyperparameters for {cfg.algo}: {exc}") from exc
        model.action_space.seed(cfg.seed)
        resumed_from = 0 if resume else None
    write_run_header(run_dir, cfg)
    formats = ["tensorboard"] if tensorboard else []
    if verbose:
        formats.append("stdout")
    model.set_logger(configure(str(run_dir / "tb"), formats))
    remaining = cfg.timesteps - int(model.num_timesteps)
    total = rounded_total(int(model.num_timesteps), remaining, model.n_steps, model.n_envs)
    if progress_bar and total != cfg.timesteps:
        print(
            f"training {total:,} steps: {cfg.timesteps:,} rounded up to whole rollouts of "
            f"{model.n_envs}x{model.n_steps}",
            file=sys.stderr,
        )
    callbacks: list[BaseCallback] = [
        SafetyLogCallback(run_dir / "training_log.csv", resume_from=int(model.num_timesteps)),
        RolloutCheckpointCallback(run_dir, cfg.checkpoint_freq, vecnorm),
    ]
    if progress_bar:
        callbacks.append(ProgressCallback(total))
    t0 = time.perf_counter()
    steps0 = int(model.num_timesteps)
    if remaining > 0:
        try:
            model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=False)
        except KeyboardInterrupt:
            save_checkpoint(model, run_dir, vecnorm)
            venv.close()
            raise TrainingInterrupted(run_dir, int(model.num_timesteps)) from None
    wall = time.perf_counter() - t0
    done = int(model.num_timesteps) - steps0
    save_checkpoint(model, run_dir, vecnorm)
    steps_per_s = done / wall if wall > 0 else math.nan
    info: dict[str, Any] = {
        "num_timesteps": int(model.num_timesteps),
        "steps_this_segment": done,
        "wall_s": wall,
        "steps_per_s": steps_per_s,
        "resumed_from": resumed_from,
    }
    if hasattr(model, "lagrange"):  # a constrained run: its multiplier law and settings, as plain JSON
        from dopcbf_gym.agents.cost_report import describe_law

        info["multiplier"] = describe_law(model.lagrange, model.cost_estimate)
    write_final_model(run_dir, model, vecnorm, info)
    venv.close()
    return TrainResult(run_dir, model, cfg, steps_per_s, wall, resumed_from)


def _load_checkpoint(run_dir: Path, algo: str, venv: Any, normalize: bool) -> tuple[Any, Any, int] | None:
    """The newest checkpoint of ``run_dir`` that is complete and loads: ``(model, VecNormalize or None, steps)``.

    Newer ones that are incomplete (a run stopped while writing one) or damaged are skipped;
    one line on stderr says which checkpoint is resumed and why newer ones were skipped. None
    (train from 0 steps) if there is no complete checkpoint; a ``ValueError`` if complete ones
    exist but none loads (something else is wrong: nothing is overwritten).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    skipped, failed = [], []
    loaded = None
    for steps, path, problem in checkpoints(run_dir, normalize):
        if problem is None:
            try:
                vecnorm = None
                if normalize:
                    vecnorm = VecNormalize.load(str(path.parent / f"vecnormalize_{steps}_steps.pkl"), venv)
                    vecnorm.training = True
                model = load_model(algo, path, env=vecnorm if vecnorm is not None else venv)
                loaded = (model, vecnorm, steps)
                break
            except Exception as exc:  # e.g. an older version's checkpoint (no manifest) damaged since
                problem = f"cannot be loaded ({_first_line(exc)})"
                failed.append(f"{steps} steps: {problem}")
        skipped.append(f"{steps} steps: {problem}")
    if loaded is None and failed:
        raise ValueError(f"--resume: no checkpoint of {run_dir} can be loaded: {'; '.join(failed)}")
    where = f"from its checkpoint at {loaded[2]} env steps" if loaded else "from 0 steps: no complete checkpoint"
    why = f"; skipped newer checkpoint(s): {'; '.join(skipped)}" if skipped else ""
    print(f"resuming {run_dir} {where}{why}", file=sys.stderr)
    return loaded


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _config(config: TrainConfig | None, kwargs: dict[str, Any]) -> TrainConfig:
    """The :class:`TrainConfig` of :func:`train`'s arguments (a config, or :meth:`TrainConfig.resolve`'s keywords)."""
    unknown = sorted(set(kwargs) - set(_RESOLVE_KEYS))
    if unknown:
        raise TypeError(f"train() got unexpected keyword argument(s) {unknown}")
    if isinstance(config, TrainConfig):
        if kwargs:
            raise TypeError(f"train(config): pass the configuration's values in the config, not {sorted(kwargs)}")
        return config
    if config is not None:
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    return TrainConfig.resolve(**{"layer": "dopcbf", **kwargs})


def _train_job(job: dict[str, Any]) -> dict[str, Any]:
    d = Path(job["run_dir"])
    cfg = job["config"]
    if run_complete(d, cfg.timesteps):
        return {"run_dir": str(d), "skipped": True}
    resume = (d / "config.yaml").exists()
    res = train(cfg, d, resume=resume, progress_bar=job["progress_bar"], tensorboard=job.get("tensorboard", True))
    return {"run_dir": str(d), "skipped": False, "steps_per_s": res.steps_per_s, "resumed_from": res.resumed_from}


def train_many(
    jobs: Sequence[Mapping[str, Any]], workers: int = 1, backend: str = "local", address: str | None = None
) -> list[dict[str, Any]]:
    """Run :func:`train` for each job, in ``workers`` local processes or as Ray tasks (``backend="ray"``, on
    the cluster at ``address``): :func:`dopcbf_gym.parallel.map_jobs`, the executor of ``dopcbf sweep``.

    A job is ``{"run_dir": ..., "config": TrainConfig}`` (or ``run_dir`` and :func:`train`'s keyword
    arguments); optional ``progress_bar``/``tensorboard``. A finished run is skipped; an interrupted one
    (a ``config.yaml`` without a final model) is resumed from its newest checkpoint, so a rerun repeats no
    finished run. With more than one worker no process shows a progress bar. A failed run is reported
    after the others have finished (``RuntimeError`` naming it).
    """
    from dopcbf_gym.parallel import map_jobs

    V.positive_int("workers", workers)
    todo = []
    for j in jobs:
        j = dict(j)
        if "run_dir" not in j:
            raise ValueError(f"every job needs a run_dir, got {j}")
        out: dict[str, Any] = {k: j.pop(k) for k in ("run_dir", "progress_bar", "tensorboard") if k in j}
        out.setdefault("progress_bar", workers == 1 and backend == "local")
        out["config"] = j.pop("config") if "config" in j else _config(None, j)
        todo.append(out)
    outcomes = map_jobs(_train_job, todo, backend=backend, workers=workers, address=address)
    failed = [(todo[o.index]["run_dir"], o.error) for o in outcomes if not o.ok]
    if failed:
        raise RuntimeError("training failed: " + "; ".join(f"{d}: {str(e).splitlines()[0]}" for d, e in failed))
    return [o.value for o in outcomes]


__all__ = [
    "TrainResult",
    "TrainingInterrupted",
    "configure_torch",
    "default_run_dir",
    "rounded_total",
    "train",
    "train_many",
]
