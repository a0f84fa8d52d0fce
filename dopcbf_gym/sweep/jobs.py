"""Job kinds of :mod:`dopcbf_gym.sweep`: top-level functions ``(params, job_dir) -> metrics``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V

_ROLLOUT_KEYS = {"layer", "policy", "roads", "road_seed", "seed", "env", "gains", "solver", "warmup_s"}
POLICIES = ("random", "full_throttle", "zero")


def _check_keys(kind: str, params: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError(f"unknown {kind} job parameter(s) {unknown}; valid: {sorted(allowed)}")


class _SeededPolicy:
    """A simple built-in agent (``random``: uniform actions; ``full_throttle``; ``zero``)."""

    def __init__(self, name: str, seed: int) -> None:
        self.name = V.choice("policy", name, POLICIES)
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.name == "random":
            return self.rng.uniform(-1.0, 1.0, 1).astype(np.float32)
        return np.full(1, 1.0 if self.name == "full_throttle" else 0.0, dtype=np.float32)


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
    policy = _SeededPolicy(params.get("policy", "random"), seed)
    warmup = float(params.get("warmup_s", 5.0))
    summaries = [summarize(rollout(env, policy, seed=road_seed + i), warmup_s=warmup) for i in range(roads)]
    return aggregate(summaries)
