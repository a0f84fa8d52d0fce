"""Evaluate any policy on a list of roads with the scalar env: :func:`dopcbf_gym.rollout.rollout`
on each road and :mod:`dopcbf_gym.metrics` for every number.

(The batched counterpart, same numbers at a fraction of the cost, is
:func:`dopcbf_gym.evaluation.evaluate_batched`.)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from dopcbf_gym import metrics
from dopcbf_gym.rollout import as_policy, rollout


@dataclass
class EvalReport:
    """Per-episode summaries (:func:`metrics.summarize`) and their aggregate (:func:`metrics.aggregate`)."""

    summaries: list[dict[str, Any]]
    aggregate: dict[str, float]
    roads: list[Any]


def evaluate(
    policy: Any,
    env_fn: Callable[[], gym.Env],
    roads: Iterable[Any],
    *,
    warmup_s: float = 5.0,
    sections: Mapping[str, tuple[float, float]] | None = None,
    max_steps: int | None = None,
) -> EvalReport:
    """Evaluate a policy on a list of roads with :func:`rollout` and :mod:`metrics`.

    ``policy``: an SB3 model, an :class:`~dopcbf_gym.agents.policies.SB3Policy`, an object with
    ``predict``/``act`` or any callable ``obs -> action``. ``env_fn()`` builds the env (e.g.
    ``lambda: make_env("dopcbf")``; called once, reused for every road). ``roads``: seeds
    (``int``: a random road drawn from that seed) or road specs (``"three_section"``, a dict
    or a ``RoadProfile``: reset with ``options={"road": spec}`` and seed 0). Same policy
    state, env and roads give the same numbers.
    """
    roads = list(roads)
    if not roads:
        raise ValueError("roads must not be empty")
    as_policy(policy)  # a clear TypeError now for something that is not a policy
    env = env_fn()
    summaries = []
    try:
        for road in roads:
            if isinstance(road, (int, np.integer)) and not isinstance(road, bool):
                traj = rollout(env, policy, seed=int(road), max_steps=max_steps)
            else:
                traj = rollout(env, policy, seed=0, options={"road": road}, max_steps=max_steps)
            s = metrics.summarize(traj, warmup_s=warmup_s, sections=sections)
            s["road"] = road if isinstance(road, (int, str)) else repr(road)
            summaries.append(s)
    finally:
        env.close()
    return EvalReport(summaries, metrics.aggregate(summaries), roads)


__all__ = ["EvalReport", "evaluate"]
