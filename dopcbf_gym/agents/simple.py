"""The trivial baseline agents, in one place: uniform random, full throttle and zero action.

Each is a callable ``obs -> action`` in ``[-1, 1]`` that also takes a batch ``(N, obs_dim)``
(one row of actions per observation) and has a ``reset()``. :func:`make_simple_policy` builds
one by name (:data:`SIMPLE_POLICIES`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dopcbf_gym import _validate as V

SIMPLE_POLICIES = ("random", "full_throttle", "zero")


def _out_shape(obs: Any, shape: tuple[int, ...]) -> tuple[int, ...]:
    o = np.asarray(obs)
    return (o.shape[0], *shape) if o.ndim == 2 else shape


class RandomPolicy:
    """Uniform random actions in ``[-1, 1]`` from its own seeded generator (a baseline agent).

    ``seed``: anything :func:`numpy.random.default_rng` takes (an int, or a list of ints).
    """

    def __init__(self, seed: Any = 0, shape: tuple[int, ...] = (1,)):
        self.rng = np.random.default_rng(seed)
        self.shape = tuple(shape)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, _out_shape(obs, self.shape)).astype(np.float32)

    def reset(self) -> None:
        """The generator's stream continues across episodes."""


class ConstantPolicy:
    """The same action at every step (``value`` in ``[-1, 1]``)."""

    def __init__(self, value: float, shape: tuple[int, ...] = (1,)):
        self.value = float(value)
        if not -1.0 <= self.value <= 1.0:
            raise ValueError(f"value must be in [-1, 1], got {value!r}")
        self.shape = tuple(shape)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.full(_out_shape(obs, self.shape), self.value, dtype=np.float32)

    def reset(self) -> None:
        """Stateless."""


class FullThrottle(ConstantPolicy):
    """The saturating agent: action +1 at every step (a trivial baseline)."""

    def __init__(self, shape: tuple[int, ...] = (1,)):
        super().__init__(1.0, shape)


def make_simple_policy(name: str, seed: Any = 0, shape: tuple[int, ...] = (1,)) -> RandomPolicy | ConstantPolicy:
    """The simple agent ``name`` (:data:`SIMPLE_POLICIES`); ``seed`` only matters for ``random``."""
    V.choice("policy", name, SIMPLE_POLICIES)
    if name == "random":
        return RandomPolicy(seed, shape)
    if name == "full_throttle":
        return FullThrottle(shape)
    return ConstantPolicy(0.0, shape)


__all__ = ["SIMPLE_POLICIES", "ConstantPolicy", "FullThrottle", "RandomPolicy", "make_simple_policy"]
