"""Env factories for the RL agents: one env, or an SB3 ``VecEnv``, with the seed ranges they use.

:func:`make_env` stacks a registered env of the package (the graded-road ACC by default, the
quadrotor in wind, ...), the safety filter (``layer=``), the time limit and SB3's ``Monitor``, in that order (the filter sits *inside* the Monitor, so episode
statistics see the applied actions and the shaped reward).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.layers import LAYERS

ENV_ID = "dopcbf_gym/GradedACC-v0"
ENGINES = ("scalar", "batched")
MAX_EPISODE_STEPS = 1000  # 100 s at the default control period (as registered)
# Seeds: training env i of run seed k starts from TRAIN_SEED_STRIDE * k + i (then its own RNG
# stream); held-out evaluation roads use EVAL_SEED_BASE + j. The ranges never meet.
TRAIN_SEED_STRIDE = 1000
EVAL_SEED_BASE = 1_000_000
MAX_TRAIN_SEED = EVAL_SEED_BASE // TRAIN_SEED_STRIDE - 1


def _base_env(env_id: str, env_kwargs: Mapping[str, Any]) -> tuple[gym.Env, int]:
    """The registered id's env itself (no wrappers: its entry point with the registration's keyword arguments
    and ``env_kwargs``) and its registered episode length."""
    from gymnasium.envs.registration import load_env_creator

    import dopcbf_gym  # noqa: F401  (registers the ids)

    try:
        spec = gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"unknown env id {env_id!r}: {exc}") from None
    if not isinstance(spec.entry_point, str) or not spec.entry_point.startswith("dopcbf_gym.envs."):
        raise ValueError(f"{env_id} is not one of the package's own envs (entry point {spec.entry_point!r})")
    env = load_env_creator(spec.entry_point)(**{**spec.kwargs, **env_kwargs})
    if not isinstance(env, gym.Env):
        raise TypeError(f"{env_id}'s entry point made a {type(env).__name__}, not a gymnasium.Env")
    return env, int(spec.max_episode_steps or MAX_EPISODE_STEPS)


def make_env(
    layer: str | None = None,
    seed: int | None = None,
    *,
    env_id: str = ENV_ID,
    gains: Any = None,
    solver: str = "closed_form",
    intervention_penalty: float = 0.0,
    max_episode_steps: int | None = None,
    monitor: bool = True,
    **env_kwargs: Any,
) -> gym.Env:
    """A registered env of the package (``env_id``, default the graded-road ACC) behind the safety filter,
    a time limit and (optionally) ``Monitor``.

    ``layer``: one of :data:`~dopcbf_gym.layers.LAYERS` (default ``"none"``: the observer
    runs and ``info["safety_filter"]`` is reported, actions pass unchanged). ``seed``: seeds the env's
    RNG once (a first ``reset(seed=seed)``); later resets continue that stream unless given a seed.
    ``intervention_penalty`` >= 0: optional reward penalty per unit of the filter's change of
    the action (normalised units; default 0 = off). ``solver``: ``"closed_form"`` (default:
    fast, the same solution as OSQP) or ``"osqp"``. ``max_episode_steps``: default the registered one.
    Other keyword arguments go to the env (filter keys, e.g. ``smoothing``, to the filter).
    """
    from dopcbf_gym.filter import FilterConfig
    from dopcbf_gym.wrappers.safety_filter import SafetyFilter

    name = V.choice("layer", "none" if layer is None else layer, LAYERS)
    filter_kw, env_kw = FilterConfig.split(env_kwargs)
    env, registered = _base_env(env_id, env_kw)
    steps = registered if max_episode_steps is None else V.positive_int("max_episode_steps", max_episode_steps)
    env = SafetyFilter(
        env, layer=name, gains=gains, solver=solver, intervention_penalty=intervention_penalty, **filter_kw
    )
    env = gym.wrappers.TimeLimit(env, max_episode_steps=steps)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be an int or None, got {seed!r}")
        env.reset(seed=int(seed))
        env.action_space.seed(int(seed))
    return env


def make_vec_env(
    layer: str | None = None,
    n_envs: int = 4,
    seed: int = 0,
    *,
    env_id: str = ENV_ID,
    engine: str = "scalar",
    gains: Any = None,
    intervention_penalty: float = 0.0,
    env_kwargs: Mapping[str, Any] | None = None,
) -> Any:
    """An SB3 ``VecEnv`` of ``n_envs`` envs of ``env_id``: ``DummyVecEnv`` of :func:`make_env`
    (``engine="scalar"``) or the native batched engine ``dopcbf_gym.vector.make_sb3_vecenv``
    (``engine="batched"``).

    Both engines run the same layer and report the same ``info`` keys (``"none"``: observer only)."""
    name = V.choice("layer", "none" if layer is None else layer, LAYERS)
    V.choice("engine", engine, ENGINES)
    V.positive_int("n_envs", n_envs)
    kwargs = dict(env_kwargs or {})
    if engine == "batched":
        from dopcbf_gym.vector import make_sb3_vecenv

        if intervention_penalty:  # the batched engine applies it exactly as the wrapper does
            kwargs["intervention_penalty"] = float(intervention_penalty)
        return make_sb3_vecenv(
            n_envs, {"layer": name, "gains": gains}, seed=TRAIN_SEED_STRIDE * seed, env_kwargs=kwargs, env_id=env_id
        )
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory(i: int) -> Callable[[], gym.Env]:
        def _f() -> gym.Env:
            return make_env(
                name,
                seed=TRAIN_SEED_STRIDE * seed + i,
                env_id=env_id,
                gains=gains,
                intervention_penalty=intervention_penalty,
                **kwargs,
            )

        return _f

    return DummyVecEnv([factory(i) for i in range(n_envs)])


def heldout_roads(n: int, start: int = 0) -> list[int]:
    """Seeds of ``n`` held-out random roads (disjoint from every training seed)."""
    V.positive_int("n", n)
    return [EVAL_SEED_BASE + start + j for j in range(n)]


__all__ = [
    "ENGINES",
    "ENV_ID",
    "EVAL_SEED_BASE",
    "MAX_EPISODE_STEPS",
    "MAX_TRAIN_SEED",
    "TRAIN_SEED_STRIDE",
    "heldout_roads",
    "make_env",
    "make_vec_env",
]
