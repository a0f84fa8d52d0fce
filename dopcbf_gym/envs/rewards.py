"""The reward of the graded-road ACC task: efficiency, comfort, collisions; safety stays in ``cost``.

Per step (``tau = D / v`` the time headway [s], ``j = du/dt`` of the applied input [m/s^3])::

    r = alive + w_eff * max(H(tau), F(tau) S(v)) - w_jerk * (j / j_scale)^2 - w_coll * [D <= 0]

- **Headway** ``H(tau) = f(tau) / f(tau_m)`` with ``f(tau) = exp(-(ln tau - mu)^2 / (2 s^2)) / tau``
  and ``mu = ln tau_m + s^2`` is the lognormal density of the time headway normalised to 1 at its mode ``tau_m`` (the efficiency
  term of Zhu et al., "Safe, efficient, and comfortable velocity control based on
  reinforcement learning for autonomous driving", Transportation Research Part C 117, 2020).
  We keep their spread ``s = 0.4365``; their fitted mode, 1.26 s (human drivers in NGSIM),
  lies deep inside this model's unsafe set (reaction time 2 s plus the braking distance:
  ``h_true >= 0`` needs about 3.3 s at 20 m/s on the flat, 3.7 s on a 0.2 rad decline), so
  the default mode is ``tau_m = 3.5 s``: safe on the flat, unsafe on steep declines, so the
  reward's optimum crosses the safe set exactly where the hidden grade moves it, which is
  where a filter or a constraint has work to do.
- **Speed tracking** ``S(v) = exp(-((v - v_ref)/speed_scale)^2)`` pays when the road ahead is
  free: it is weighted by ``F(tau) = clip((tau - tau_m) / (tau_free - tau_m), 0, 1)``, 1 beyond
  the free-road headway ``tau_free`` (default ``2 tau_m``) and 0 at the mode. Taking the larger
  of the two terms means: cruise at ``v_ref`` when free, keep the headway when following;
  closing in on a slower leader stops paying before the headway reaches its mode.
- **Comfort** as Zhu et al.: ``(j / j_scale)^2`` with ``j_scale`` the largest jerk the input
  range allows, ``(u_max - u_min) / dt`` (108 m/s^3 at the defaults), so the term lies in
  ``[-w_jerk, 0]``.
- **Alive bonus**: ``alive`` defaults to ``w_jerk`` (0.2), so that **every step's reward is >= 0
  for any action**: ending an episode early by a crash can never pay, whatever the policy's
  exploration noise (:meth:`RewardConfig.min_step_reward`; the tests check it numerically).
  It is kept small next to the efficiency term (up to 1): a larger bonus made "stop and wait"
  a strong local optimum for PPO (measured: with weight 1 the first 600k steps of training
  stood still).
- **Collision**: a one-off ``-w_coll`` when the gap closes (the episode terminates).

Safety (``h_true < 0``) is not in the reward: it is ``info["cost"]`` (the safe-RL convention).

``RewardConfig.paper()`` is the reward of the paper's constant-leader task (speed tracking
to 25 m/s, jerk penalty, collision penalty; no headway term, no alive bonus).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import FloatOrArray
from dopcbf_gym.task import RewardTerms, headway_term, reward_value, reward_weights

#: Zhu et al. (2020)'s lognormal spread of the time headway
ZHU_SIGMA = 0.4365
#: speeds below this count as standstill for the headway [m/s]


@dataclass(frozen=True)
class RewardConfig:
    """Weights and shapes of the reward (see the module docstring for the formula).

    | field | unit | meaning |
    | --- | --- | --- |
    | `efficiency` | - | weight of `max(H(tau), S(v))` in `[0, 1]` per step |
    | `headway_mode_s` | s | mode `tau_m` of the headway term; `None`: speed tracking only (the paper) |
    | `headway_sigma` | - | lognormal spread `s` of the headway term (Zhu et al.: 0.4365) |
    | `free_headway_s` | s | headway beyond which the road counts as free (`F = 1`); `None`: `2 headway_mode_s` |
    | `speed_scale` | m/s | width of the speed-tracking term |
    | `jerk` | - | weight of the comfort penalty |
    | `jerk_scale` | m/s^3 | jerk that costs `jerk` per step; `None`: `(u_max - u_min)/dt`, the largest possible |
    | `collision` | - | one-off penalty when the gap closes |
    | `alive` | - | per-step bonus; `None`: equal to `jerk` (every step's reward >= 0) |
    """

    efficiency: float = 1.0
    headway_mode_s: float | None = 3.5
    headway_sigma: float = ZHU_SIGMA
    free_headway_s: float | None = None
    speed_scale: float = 5.0
    jerk: float = 0.2
    jerk_scale: float | None = None
    collision: float = 100.0
    alive: float | None = None

    def __post_init__(self) -> None:
        for name in ("efficiency", "jerk", "collision"):
            V.nonnegative(f"reward.{name}", getattr(self, name))
        for name in ("speed_scale", "headway_sigma"):
            V.positive(f"reward.{name}", getattr(self, name))
        for name in ("headway_mode_s", "jerk_scale", "free_headway_s"):
            if getattr(self, name) is not None:
                V.positive(f"reward.{name}", getattr(self, name))
        if self.alive is not None:
            V.nonnegative("reward.alive", self.alive)
        m, free = self.headway_mode_s, self.free_headway_s
        if m is not None and free is not None and free <= m:
            raise ValueError(
                f"reward.free_headway_s={self.free_headway_s!r} must exceed headway_mode_s={self.headway_mode_s!r}"
            )

    @classmethod
    def paper(cls) -> RewardConfig:
        """The paper task's reward: speed tracking, ``0.1 (j/10)^2`` jerk penalty, collision 200, no bonus."""
        return cls(headway_mode_s=None, jerk=0.1, jerk_scale=10.0, collision=200.0, alive=0.0)

    def _resolved(self, u_min: float, u_max: float, dt: float) -> tuple[float, float]:
        """``(jerk_scale, alive)`` with their defaults filled in for an input range and control period."""
        scale = (u_max - u_min) / dt if self.jerk_scale is None else self.jerk_scale
        alive = self.jerk if self.alive is None else self.alive
        return float(scale), float(alive)

    def resolve(self, u_min: float, u_max: float, dt: float) -> RewardConfig:
        """A copy with ``jerk_scale`` and ``alive`` made explicit for an input range and control period."""
        scale, alive = self._resolved(u_min, u_max, dt)
        return replace(self, jerk_scale=scale, alive=alive)

    def min_step_reward(self, u_min: float, u_max: float, dt: float) -> float:
        """The smallest reward a step without a collision can give, over all states and actions."""
        scale, alive = self._resolved(u_min, u_max, dt)
        j_max = (u_max - u_min) / dt
        return float(alive - self.jerk * (j_max / scale) ** 2)


def reward_terms(
    D: FloatOrArray,
    v: FloatOrArray,
    u: FloatOrArray,
    u_prev: FloatOrArray,
    dt: float,
    collided: bool | FloatOrArray,
    v_ref: float,
    w: RewardConfig,
) -> RewardTerms:
    """The reward and its parts for floats or arrays; ``w`` must be resolved (:meth:`RewardConfig.resolve`)."""
    arrays = any(isinstance(x, np.ndarray) for x in (D, v, u))
    if arrays:
        D, v, u = (np.asarray(x, dtype=float) for x in (D, v, u))
    w_eff, scale, m, sig, free, w_j, j_scale, w_c, alive = reward_weights(w)
    return reward_value(D, v, u, u_prev, dt, collided, v_ref, w_eff, scale, m, sig, free, w_j, j_scale, w_c, alive)


__all__ = ["ZHU_SIGMA", "RewardConfig", "RewardTerms", "headway_term", "reward_terms", "reward_value", "reward_weights"]
