"""Reinforcement-learning baselines: the facade over the modules of one job each.

The small API the ``dopcbf train`` and ``dopcbf benchmark`` commands are built on, and that
benchmarks a user's own agent with the same code::

    from dopcbf_gym.agents import rl

    cfg = rl.TrainConfig.resolve(layer="dopcbf", seed=0, timesteps=100_000)
    result = rl.train(cfg, run_dir="runs/ppo_dopcbf_s0")
    policy = rl.load_policy("runs/ppo_dopcbf_s0")          # or any SB3 model, or obs -> action
    report = rl.evaluate(policy, lambda: rl.make_env("dopcbf"), rl.heldout_roads(200))
    print(report.aggregate["violation_episodes_pct"], report.aggregate["speed_error"])

Where each part lives (as in stable-baselines3, one job per module):

- :mod:`~dopcbf_gym.agents.envs_factory`: :func:`make_env`, :func:`make_vec_env`, the seed ranges;
- :mod:`~dopcbf_gym.agents.config`: the hyperparameter file and :class:`TrainConfig`;
- :mod:`~dopcbf_gym.agents.callbacks`: safety log, checkpoints, progress (SB3 callbacks);
- :mod:`~dopcbf_gym.agents.runs`: run directories, checkpoints, resume, shipping;
- :mod:`~dopcbf_gym.agents.training`: :func:`train`, :func:`train_many`;
- :mod:`~dopcbf_gym.agents.policies`: :func:`load_policy`, the numpy actor;
- :mod:`~dopcbf_gym.agents.evaluation`: :func:`evaluate`;
- :mod:`~dopcbf_gym.agents.simple`: the random / full-throttle baselines.

**Security**: a saved SB3 model (``model.zip``) and VecNormalize statistics (``*.pkl``) are
pickles; loading one executes code stored in it. Load only files you made or trust.

Importing this module imports torch and stable-baselines3 (``import dopcbf_gym`` does not).
"""

from __future__ import annotations

from dopcbf_gym.agents.callbacks import LOG_COLUMNS, ProgressCallback, RolloutCheckpointCallback, SafetyLogCallback
from dopcbf_gym.agents.config import (
    ALGOS,
    SPECIAL_KEYS,
    TrainConfig,
    algo_class,
    check_hyperparam_keys,
    default_hyperparams_path,
    load_hyperparams,
)
from dopcbf_gym.agents.envs_factory import (
    ENGINES,
    ENV_ID,
    EVAL_SEED_BASE,
    MAX_EPISODE_STEPS,
    MAX_TRAIN_SEED,
    TRAIN_SEED_STRIDE,
    heldout_roads,
    make_env,
    make_vec_env,
)
from dopcbf_gym.agents.evaluation import EvalReport, evaluate
from dopcbf_gym.agents.policies import ObsNormalizer, SB3Policy, load_policy
from dopcbf_gym.agents.runs import (
    RUN_FILES,
    checkpoints,
    copy_run_for_shipping,
    latest_checkpoint,
    package_versions,
    read_training_log,
    run_algo,
    run_complete,
    run_layer,
    save_checkpoint,
    shipped_policies_dir,
)
from dopcbf_gym.agents.simple import RandomPolicy
from dopcbf_gym.agents.training import (
    TrainingInterrupted,
    TrainResult,
    configure_torch,
    default_run_dir,
    rounded_total,
    train,
    train_many,
)
from dopcbf_gym.layers import LAYERS

#: the safety layers training and evaluation accept (the project's one vocabulary, :mod:`dopcbf_gym.layers`)

__all__ = [
    "ALGOS",
    "ENGINES",
    "ENV_ID",
    "EVAL_SEED_BASE",
    "LAYERS",
    "LOG_COLUMNS",
    "MAX_EPISODE_STEPS",
    "MAX_TRAIN_SEED",
    "RUN_FILES",
    "SPECIAL_KEYS",
    "TRAIN_SEED_STRIDE",
    "EvalReport",
    "ObsNormalizer",
    "ProgressCallback",
    "RandomPolicy",
    "RolloutCheckpointCallback",
    "SB3Policy",
    "SafetyLogCallback",
    "TrainConfig",
    "TrainResult",
    "TrainingInterrupted",
    "algo_class",
    "check_hyperparam_keys",
    "checkpoints",
    "configure_torch",
    "copy_run_for_shipping",
    "default_hyperparams_path",
    "default_run_dir",
    "evaluate",
    "heldout_roads",
    "latest_checkpoint",
    "load_hyperparams",
    "load_policy",
    "make_env",
    "make_vec_env",
    "package_versions",
    "read_training_log",
    "rounded_total",
    "run_algo",
    "run_complete",
    "run_layer",
    "save_checkpoint",
    "shipped_policies_dir",
    "train",
    "train_many",
]
