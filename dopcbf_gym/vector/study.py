"""Many-road studies on the batched engine (e.g. 1,000 random roads x 100 s at dt = 0.01 s).

:func:`batched_road_study` runs one safety layer on ``n_roads`` seeded random roads at once
with a simple nominal controller and returns per-road summaries; the timing in
:mod:`dopcbf_gym.perf` takes any such study function.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.interface import piecewise_accel_to_action
from dopcbf_gym.roads import random_road
from dopcbf_gym.vector.engine import BatchedACC


def p_controller(gain: float = 0.5) -> Callable[[BatchedACC], np.ndarray]:
    """Nominal policy ``u = gain (v_ref - v)`` [m/s^2] (clipped to the input bounds), as actions."""
    gain = V.positive("gain", gain)

    def policy(eng: BatchedACC) -> np.ndarray:
        u = np.clip(gain * (eng.config.v_ref - eng.v), eng._u_min, eng._u_max)
        return np.asarray(piecewise_accel_to_action(u, eng._u_min, eng._u_max))

    return policy


def full_throttle(eng: BatchedACC) -> np.ndarray:
    """Nominal policy: constant full throttle (action +1)."""
    return np.ones(eng.n)


def batched_road_study(
    n_roads: int = 1000,
    steps: int = 10_000,
    layer: str = "dopcbf",
    dt: float = 0.01,
    seed: int = 0,
    policy: Callable[[BatchedACC], np.ndarray] | None = None,
    gains=None,
    config: dict[str, Any] | None = None,
) -> dict[str, np.ndarray]:
    """Run ``layer`` on ``n_roads`` random roads (road ``i`` drawn from seed ``seed + i``) for ``steps`` periods.

    Every road starts from the config's initial state; collided rows keep integrating (the
    study records them). Returns per-road arrays: ``min_h_true`` [m], ``collided``,
    ``cost_fraction`` (share of steps with ``h_true < 0``), ``interventions``, ``final_s`` [m].
    """
    n = V.positive_int("n_roads", n_roads)
    steps = V.positive_int("steps", steps)
    cfg = GradedACCConfig.for_preset("paper", **{"dt": dt, **(config or {})})  # the paper's constant leader
    eng = BatchedACC(n, cfg, layer=layer, gains=gains, solver="closed_form")
    roads = [random_road(np.random.default_rng(seed + i)) for i in range(n)]
    eng.set_rows(
        np.arange(n),
        np.full(n, cfg.initial_gap),
        np.full(n, cfg.initial_speed),
        np.full(n, cfg.leader.speed),
        roads,
    )
    policy = p_controller() if policy is None else policy
    min_h = np.full(n, np.inf)
    collided = np.zeros(n, dtype=bool)
    cost = np.zeros(n)
    interventions = np.zeros(n, dtype=np.int64)
    for _ in range(steps):
        res = eng.step(policy(eng))
        np.minimum(min_h, res.h_true, out=min_h)
        collided |= res.collided
        cost += res.h_true < 0.0
        if res.intervened is not None:
            interventions += res.intervened
    return {
        "min_h_true": min_h,
        "collided": collided,
        "cost_fraction": cost / steps,
        "interventions": interventions,
        "final_s": eng.s.copy(),
    }
