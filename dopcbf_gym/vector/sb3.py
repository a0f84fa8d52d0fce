"""A stable-baselines3 ``VecEnv`` over any of the package's batched vector envs
(:class:`~dopcbf_gym.vector.base.RowsVectorEnv`: same-step autoreset, Monitor-style episode info)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator
from stable_baselines3.common.vec_env import VecEnv

from dopcbf_gym.vector.base import RowsVectorEnv

#: per-step info keys handed to SB3 callbacks (as the scalar env's info has them; ``step_wait`` writes them out)
_STEP_KEYS = ("cost", "collision", "jerk")


class SB3VecEnv(VecEnv):
    """SB3 view of a batched vector env (a :class:`~dopcbf_gym.vector.base.RowsVectorEnv` run in ``SameStep``
    autoreset mode).

    SB3 semantics, as ``DummyVecEnv`` of ``Monitor``-wrapped envs gives them: ``step`` returns
    ``(obs, rewards, dones, infos)`` with ``dones = terminated | truncated``; a done sub-env
    is reset at once and its last observation is in ``infos[i]["terminal_observation"]``,
    ``infos[i]["TimeLimit.truncated"] = truncated and not terminated``, and
    ``infos[i]["episode"] = {"r": return, "l": length, "t": seconds since creation}`` (so SB3
    logs ``rollout/ep_rew_mean``). Every info also has ``cost`` (1.0 when ``h_true < 0``) and,
    with a filter, ``intervened``. Seeds set by :meth:`seed` (``seed + i``) and options by
    :meth:`set_options` are used at the next :meth:`reset`.
    """

    def __init__(self, venv: RowsVectorEnv) -> None:
        if not isinstance(venv, RowsVectorEnv):
            raise TypeError(
                f"venv must be a RowsVectorEnv (the package's batched vector envs), got {type(venv).__name__}"
            )
        if venv.autoreset_mode != gym.vector.AutoresetMode.SAME_STEP:
            raise ValueError(f"the SB3 adapter needs a {type(venv).__name__} with autoreset_mode='SameStep'")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        n = venv.num_envs
        self._ep_ret = np.zeros(n)
        self._ep_len = np.zeros(n, dtype=np.int64)
        self._t0 = time.time()
        self._actions: np.ndarray | None = None

    def reset(self):
        n = self.num_envs
        seeds = self._seeds if any(s is not None for s in self._seeds) else None
        opts = self._options[0] if self._options and self._options[0] else None
        if any(o != self._options[0] for o in self._options):
            raise ValueError("the batched engine takes one options dict for all sub-envs")
        obs, info = self.venv.reset(seed=seeds, options=opts)
        self._ep_ret[:] = 0.0
        self._ep_len[:] = 0
        self.reset_infos = [{} for _ in range(n)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        obs, reward, terminated, truncated, info = self.venv.step(np.asarray(self._actions).reshape(self.num_envs, -1))
        self._actions = None
        done = terminated | truncated
        self._ep_ret += reward
        self._ep_len += 1
        sf = info.get("safety_filter")
        cost, collision, jerk = (info[k].tolist() for k in _STEP_KEYS)
        infos: list[dict[str, Any]]  # dict displays: some 3x faster than building them from the keys
        if sf is None:
            infos = [{"cost": c, "collision": b, "jerk": j} for c, b, j in zip(cost, collision, jerk, strict=False)]
        else:
            intervened = sf["intervened"].tolist()
            infos = [
                {"cost": c, "collision": b, "jerk": j, "intervened": i}
                for c, b, j, i in zip(cost, collision, jerk, intervened, strict=False)
            ]
        if done.any():
            final_obs = info["final_obs"]
            final_info = info["final_info"]
            final_sf = info["final_info"].get("safety_filter")
            elapsed = round(time.time() - self._t0, 6)
            for i in np.flatnonzero(done):
                d = infos[i]
                for k in _STEP_KEYS:  # the step that ended the episode, not the reset
                    d[k] = final_info[k][i].item()
                if final_sf is not None:
                    d["intervened"] = bool(final_sf["intervened"][i])
                d["terminal_observation"] = final_obs[i]
                d["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                d["episode"] = {"r": round(float(self._ep_ret[i]), 6), "l": int(self._ep_len[i]), "t": elapsed}
                self._ep_ret[i] = 0.0
                self._ep_len[i] = 0
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    # --- attribute access (per sub-env: what :meth:`RowsVectorEnv.sub_env` gives) ---------------
    def _targets(self, indices) -> list:
        return [self.venv.sub_env(i) for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(e, attr_name) for e in self._targets(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"cannot set {attr_name!r} on the batched engine's sub-envs (their state is batched)")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(e, method_name)(*method_args, **method_kwargs) for e in self._targets(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def native_vector_env(env_id: str, num_envs: int, **kwargs: Any) -> RowsVectorEnv:
    """The registered id's native batched vector env (its ``vector_entry_point``) with the registration's
    keyword arguments and episode length, overridden by ``kwargs``; an error naming the id if it has none."""
    import dopcbf_gym  # noqa: F401  (registers the ids)

    try:
        spec = gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"unknown env id {env_id!r}: {exc}") from None
    if not spec.vector_entry_point:
        raise ValueError(f"{env_id} has no native batched engine (no vector_entry_point)")
    entry = spec.vector_entry_point
    creator = load_env_creator(entry) if isinstance(entry, str) else entry
    kw = {**spec.kwargs, "max_episode_steps": spec.max_episode_steps, **kwargs}
    venv = creator(num_envs=num_envs, **kw)
    if not isinstance(venv, RowsVectorEnv):
        raise TypeError(f"{env_id}'s vector env {type(venv).__name__} is not a RowsVectorEnv")
    return venv


def make_sb3_vecenv(
    num_envs: int,
    safety: Any = None,
    seed: int | None = None,
    env_kwargs: dict | None = None,
    env_id: str = "dopcbf_gym/GradedACC-v0",
) -> SB3VecEnv:
    """SB3 ``VecEnv`` of ``num_envs`` batched envs of the registered ``env_id`` (its native vector env:
    ``dopcbf_gym/GradedACC-v0``, ``dopcbf_gym/QuadrotorWind-v0``, ...) behind the filter ``safety``.

    ``safety``: a :class:`~dopcbf_gym.filter.FilterConfig` or dict (``{"layer": "none"}``: the
    observer runs and ``info["safety_filter"]`` is reported, nothing is projected, exactly as the
    scalar :class:`~dopcbf_gym.wrappers.SafetyFilter`), or ``None``: no filter at all; ``seed``:
    sub-env ``i`` is seeded ``seed + i`` at the first reset (as ``make_vec_env(..., seed=seed)``
    does for a ``DummyVecEnv``); ``env_kwargs``: the scalar env's config keys plus
    ``max_episode_steps`` (default: the registered episode length) and filter keys
    (``intervention_penalty``, ...).
    """
    venv = native_vector_env(
        env_id, num_envs, safety=safety, autoreset_mode="SameStep", info="lean", **dict(env_kwargs or {})
    )
    vec = SB3VecEnv(venv)
    if seed is not None:
        vec.seed(int(seed))
    return vec
