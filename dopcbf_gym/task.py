"""The ACC task's per-step formulas: the reward and the leader's speed limits (floats or rows).

They are the env's (:mod:`dopcbf_gym.envs.rewards`, :mod:`dopcbf_gym.envs.leaders`, which
document them and hold their configs) and the compiled kernel's (:mod:`dopcbf_gym.kernel`), so
they live below both: :func:`~dopcbf_gym._jit.jitable`, like the model's.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dopcbf_gym._jit import clip, exp, jitable, log, maximum, minimum, sin, where

_V_EPS = 0.1
SWITCH_TOL_S = 1e-9


class RewardTerms(NamedTuple):
    """The reward and its parts (floats or arrays); ``reward = alive + efficiency + jerk + collision``."""

    reward: float | np.ndarray
    efficiency: float | np.ndarray
    jerk: float | np.ndarray
    collision: float | np.ndarray
    alive: float | np.ndarray


@jitable
def headway_term(D, v, mode_s: float, sigma: float):
    """Zhu et al.'s lognormal time-headway term, normalised to 1 at its mode ``mode_s`` [s].

    ``tau = D / v``; at standstill (``v < 0.1 m/s``) or with ``D <= 0`` the term is 0.
    """
    mu = log(mode_s) + sigma * sigma  # the lognormal's mode is exp(mu - sigma^2)
    z = log(mode_s) - mu
    peak = exp(-(z * z) / (2 * sigma * sigma)) / mode_s
    ok = (v >= _V_EPS) & (D > 0.0)
    tau = where(ok, D / where(ok, v, 1.0), 1.0)
    lt = log(tau) - mu
    return where(ok, exp(-lt * lt / (2 * sigma * sigma)) / tau / peak, 0.0)


@jitable
def reward_value(
    D,
    v,
    u,
    u_prev,
    dt,
    collided,
    v_ref,
    w_eff,
    speed_scale,
    headway_mode_s,
    headway_sigma,
    free_headway_s,
    w_jerk,
    jerk_scale,
    w_coll,
    alive,
) -> RewardTerms:
    """The reward's formula (:func:`reward_terms` with the weights spelt out); ``headway_mode_s``
    is NaN for "no headway term", and ``free_headway_s`` is resolved (``2 headway_mode_s`` by default)."""
    ev = (v - v_ref) / speed_scale
    speed = exp(-ev * ev)
    if headway_mode_s > 0.0:  # a scalar weight: the same branch for every row
        m = headway_mode_s
        hw = headway_term(D, v, m, headway_sigma)
        fast = v >= _V_EPS
        tau = where(fast, D / where(fast, v, 1.0), math.inf)
        speed = maximum(hw, speed * clip((tau - m) / (free_headway_s - m), 0.0, 1.0))
    efficiency = w_eff * speed
    j = (u - u_prev) / dt / jerk_scale
    jerk_term = -w_jerk * j * j
    collision_term = -w_coll * collided
    alive_term = alive + 0.0 * efficiency
    return RewardTerms(
        alive_term + efficiency + jerk_term + collision_term, efficiency, jerk_term, collision_term, alive_term
    )


@jitable
def leader_speed_limit(a, v_lead, dt: float, min_speed, max_speed):
    """The leader's scheduled acceleration ``a`` [m/s^2] limited so its speed stays in ``[min_speed, max_speed]``.

    Floats or arrays (the batched engine passes one range per row).
    """
    nxt = v_lead + a * dt
    a_lo = where(v_lead > min_speed, minimum(0.0, (min_speed - v_lead) / dt), maximum(a, 0.0))
    a_hi = maximum(0.0, (max_speed - v_lead) / dt)
    return where(nxt < min_speed, a_lo, where(nxt > max_speed, a_hi, a))


@jitable
def true_barrier_value(D, v, theta, reaction_time: float, mu: float, g: float):
    """The true safe set: ``h_true = D - T v - v^2 / (2 g (mu + sin theta))`` [m] with the true grade ``theta``
    (a violation is ``h_true < 0``; floats or arrays)."""
    return D - reaction_time * v - v * v / (2.0 * (mu * g + g * sin(theta)))


def true_barrier(D, v, theta, model) -> float | np.ndarray:
    """:func:`true_barrier_value` with an :class:`~dopcbf_gym.model.ACCModel`'s parameters."""
    p = model.params
    return true_barrier_value(D, v, theta, p.reaction_time, p.mu, p.g)


def reward_weights(w) -> tuple[float, ...]:
    """A resolved :class:`~dopcbf_gym.envs.rewards.RewardConfig`'s weights in :func:`reward_value`'s order (NaN headway mode: none)."""
    if w.jerk_scale is None or w.alive is None:
        raise ValueError("reward_terms needs a resolved RewardConfig (call RewardConfig.resolve(u_min, u_max, dt))")
    m = math.nan if w.headway_mode_s is None else float(w.headway_mode_s)
    free = math.nan if w.headway_mode_s is None else (2.0 * m if w.free_headway_s is None else w.free_headway_s)
    return (
        float(w.efficiency),
        float(w.speed_scale),
        m,
        float(w.headway_sigma),
        float(free),
        float(w.jerk),
        float(w.jerk_scale),
        float(w.collision),
        float(w.alive),
    )


__all__ = [
    "SWITCH_TOL_S",
    "RewardTerms",
    "headway_term",
    "leader_speed_limit",
    "reward_value",
    "reward_weights",
    "true_barrier",
    "true_barrier_value",
]
