"""Record a trajectory of any policy on a (filtered or unfiltered) graded-road env.

:func:`rollout` steps an env with a policy (any callable ``obs -> action``, an SB3 model, or
an object with ``predict``) and returns a :class:`Trajectory` of numpy arrays, the input of
:mod:`dopcbf_gym.metrics`. Works with the bare env, with :class:`SafetyFilter` around it, and
with anything that returns the same ``info`` keys.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FIELDS = (
    "t",
    "s",
    "D",
    "v",
    "v_lead",
    "u",
    "u_agent",
    "theta",
    "d",
    "theta_hat",
    "d_hat",
    "h",
    "h_true",
    "iota",
    "intervened",
    "feasible",
    "reward",
    "cost",
    "solve_time",
)


# columns copied from the env's info, and (with a filter) from info["safety_filter"]
_ENV_COLUMNS = ("t", "s", "D", "v", "v_lead", "theta", "d", "h_true", "cost")
_FILTER_COLUMNS = {
    "u": "u_applied",
    "u_agent": "u_agent",
    "theta_hat": "theta_hat",
    "d_hat": "d_hat",
    "h": "h",
    "iota": "iota",
}


@dataclass
class Trajectory:
    """Time series of one episode (arrays of equal length, one entry per step).

    Units: ``t`` [s], ``s``/``D`` [m], speeds [m/s], ``u``/``u_agent``/``d``/``d_hat`` [m/s^2],
    ``theta``/``theta_hat`` [rad], ``h``/``h_true`` [m], ``solve_time`` [s] (NaN if not timed).
    ``h`` is the filter layer's barrier at the decision (NaN without a filter).
    """

    dt: float
    v_ref: float
    data: dict[str, np.ndarray]
    collided: bool = False
    terminated: bool = False
    truncated: bool = False
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.data[key]

    def __len__(self) -> int:
        return len(self.data["t"])

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.data["reward"]))


def as_policy(agent: Any) -> Callable[[np.ndarray], np.ndarray]:
    """Turn an SB3 model, an object with ``predict`` or ``act``, or a callable into ``obs -> action``."""
    if hasattr(agent, "predict"):
        return lambda obs: agent.predict(obs, deterministic=True)[0]
    if hasattr(agent, "act"):
        return agent.act
    if callable(agent):
        return agent
    raise TypeError(f"cannot use {type(agent).__name__} as a policy: need predict(), act() or a callable")


def rollout(
    env,
    policy: Any,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    extra_keys: Sequence[str] = (),
) -> Trajectory:
    """Run one episode (until termination, truncation or ``max_steps``) and record it.

    ``max_steps`` defaults to the env's registered ``max_episode_steps`` and, for an env made
    without ``gym.make`` (no ``TimeLimit``), to :data:`dopcbf_gym.MAX_EPISODE_STEPS`.
    ``extra_keys``: further ``info`` keys to record as float arrays in ``data`` (for example
    ``("cut_in", "side_collision")`` of the highway env, which :mod:`dopcbf_gym.metrics` reads).
    """
    if max_steps is None:
        from dopcbf_gym import MAX_EPISODE_STEPS

        spec = getattr(env, "spec", None)
        max_steps = getattr(spec, "max_episode_steps", None) or MAX_EPISODE_STEPS
    act = as_policy(policy)
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset") and not hasattr(policy, "predict"):
        policy.reset()
    base = env.unwrapped
    dt = float(base.control_period)
    exposed = getattr(base, "v_ref", None)  # an env may expose it directly (its config may be a dict)
    if exposed is None:
        v_ref = float(getattr(getattr(base, "config", None), "v_ref", math.nan))
    else:
        v_ref = float(exposed)
    extra_keys = tuple(extra_keys)
    clash = set(extra_keys) & set(FIELDS)
    if clash:
        raise ValueError(f"extra_keys {sorted(clash)} are recorded anyway; pass only other info keys")
    cols: dict[str, list] = {k: [] for k in FIELDS + extra_keys}
    terminated = truncated = collided = False
    n = 0
    while n < max_steps:
        action = act(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        n += 1
        sf = info.get("safety_filter")
        for k in _ENV_COLUMNS:
            cols[k].append(info[k])
        cols["reward"].append(float(reward))
        if sf is not None:
            for k, key in _FILTER_COLUMNS.items():
                cols[k].append(sf[key])
            cols["intervened"].append(sf["intervened"] and sf["layer"] != "none")
            cols["feasible"].append(sf["feasible"] or sf["layer"] == "none")  # only a filter can be infeasible
            cols["solve_time"].append(math.nan if sf["solve_time"] is None else sf["solve_time"])
        else:
            for k in ("theta_hat", "d_hat", "h", "iota", "solve_time"):
                cols[k].append(math.nan)
            cols["u"].append(info["u"])
            cols["u_agent"].append(info["u"])
            cols["intervened"].append(False)
            cols["feasible"].append(True)
        for k in extra_keys:
            cols[k].append(float(info[k]))
        collided = collided or bool(info.get("collision", False))
        if terminated or truncated:
            break
    data = {k: np.asarray(v, dtype=bool if k in ("intervened", "feasible") else float) for k, v in cols.items()}
    return Trajectory(dt, v_ref, data, collided=collided, terminated=terminated, truncated=truncated)
