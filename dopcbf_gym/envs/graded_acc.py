"""Gymnasium environment: adaptive cruise control on a road whose grade varies with position."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dopcbf_gym import _validate as V
from dopcbf_gym.barriers import true_barrier
from dopcbf_gym.interface import piecewise_accel_to_action, piecewise_action_to_accel
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.roads import RoadProfile, make_road

LEADER_KINDS = ("constant", "braking")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward (each term is in ``info["reward_terms"]``).

    ``r = speed * exp(-((v - v_ref)/speed_scale)^2) - jerk * (jerk_mps3/jerk_scale)^2
    - collision * [D <= 0]``

    | field | unit | meaning |
    | --- | --- | --- |
    | `speed` | - | weight of the speed-tracking bonus in `[0, 1]` per step |
    | `speed_scale` | m/s | width of the tracking bonus |
    | `jerk` | - | weight of the comfort penalty on `du/dt` |
    | `jerk_scale` | m/s^3 | jerk that costs `jerk` per step |
    | `collision` | - | one-off penalty when the gap closes (the episode terminates) |

    The bonus is positive so that ending an episode early by a crash is never attractive.
    Safety is not in the reward: it is reported as ``info["cost"]`` (safe-RL convention).
    """

    speed: float = 1.0
    speed_scale: float = 5.0
    jerk: float = 0.1
    jerk_scale: float = 10.0
    collision: float = 200.0

    def __post_init__(self) -> None:
        for name in ("speed", "jerk", "collision"):
            V.nonnegative(f"reward.{name}", getattr(self, name))
        for name in ("speed_scale", "jerk_scale"):
            V.positive(f"reward.{name}", getattr(self, name))


@dataclass(frozen=True)
class LeaderConfig:
    """The leading vehicle.

    ``kind="constant"``: constant speed ``speed`` [m/s] (the paper). ``kind="braking"``: a
    piecewise-constant acceleration schedule drawn at reset from ``np_random``; every segment
    lasts ``U[2, 6]`` s and is a braking event (``U[brake_min, -1]`` m/s^2) with probability
    ``brake_prob``, else a gentle change in ``U[-0.5, 0.5]`` m/s^2; the speed stays within
    ``[min_speed, max_speed]`` [m/s].
    """

    kind: str = "constant"
    speed: float = 20.0
    brake_prob: float = 0.3
    brake_min: float = -5.0
    min_speed: float = 5.0
    max_speed: float = 30.0

    def __post_init__(self) -> None:
        V.choice("leader.kind", self.kind, LEADER_KINDS)
        V.nonnegative("leader.speed", self.speed)
        p = V.finite("leader.brake_prob", self.brake_prob)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"leader.brake_prob must be in [0, 1], got {self.brake_prob!r}")
        if V.finite("leader.brake_min", self.brake_min) >= -1.0:
            raise ValueError(f"leader.brake_min must be < -1 m/s^2, got {self.brake_min!r}")
        if not 0.0 <= V.finite("leader.min_speed", self.min_speed) < V.finite("leader.max_speed", self.max_speed):
            raise ValueError(
                f"need 0 <= leader.min_speed < leader.max_speed, got {self.min_speed!r}, {self.max_speed!r}"
            )


@dataclass(frozen=True)
class GradedACCConfig:
    """Configuration of :class:`GradedACCEnv` (a misspelt key is an error).

    | field | unit | meaning |
    | --- | --- | --- |
    | `params` | - | :class:`VehicleParams` (or a dict of its fields) |
    | `dt` | s | control period |
    | `substeps` | - | RK4 sub-steps per period |
    | `v_ref` | m/s | desired cruise speed |
    | `initial_gap` | m | `D(0)` |
    | `initial_speed` | m/s | `v(0)` |
    | `road` | - | `"random"`, `"three_section"`, `"flat"`, a dict `{"kind": ..., ...}` or a `RoadProfile` |
    | `leader` | - | :class:`LeaderConfig` (or a dict) |
    | `reward` | - | :class:`RewardConfig` (or a dict) |
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    dt: float = 0.1
    substeps: int = 2
    v_ref: float = 25.0
    initial_gap: float = 70.0
    initial_speed: float = 20.0
    road: Any = "random"
    leader: LeaderConfig = field(default_factory=LeaderConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", V.from_mapping(VehicleParams, self.params, "params"))
        object.__setattr__(self, "leader", V.from_mapping(LeaderConfig, self.leader, "leader"))
        object.__setattr__(self, "reward", V.from_mapping(RewardConfig, self.reward, "reward"))
        V.positive("dt", self.dt)
        V.positive_int("substeps", self.substeps)
        V.positive("v_ref", self.v_ref)
        V.positive("initial_gap", self.initial_gap)
        V.nonnegative("initial_speed", self.initial_speed)
        if not isinstance(self.road, (str, dict, RoadProfile)):
            raise TypeError(f"road must be a kind name, a dict or a RoadProfile, got {type(self.road).__name__}")


def reward_terms(v, u, u_prev, dt: float, collided, v_ref: float, w: RewardConfig):
    """The reward and its parts (floats or arrays): ``(reward, speed, jerk, collision)``."""
    ev = (v - v_ref) / w.speed_scale
    jerk = (u - u_prev) / dt / w.jerk_scale
    speed_term = w.speed * (np.exp(-ev * ev) if isinstance(ev, np.ndarray) else math.exp(-ev * ev))
    jerk_term = -w.jerk * jerk * jerk
    collision_term = -w.collision * collided
    return speed_term + jerk_term + collision_term, speed_term, jerk_term, collision_term


def leader_speed_limit(a, v_lead, dt: float, min_speed: float, max_speed: float):
    """The leader's scheduled acceleration ``a`` [m/s^2] limited so its speed stays in ``[min_speed, max_speed]``.

    Floats or arrays (the batched engine uses the same formula).
    """
    if isinstance(a, np.ndarray) or isinstance(v_lead, np.ndarray):
        nxt = v_lead + a * dt
        a_lo = np.where(v_lead > min_speed, np.minimum(0.0, (min_speed - v_lead) / dt), np.maximum(a, 0.0))
        a_hi = np.maximum(0.0, (max_speed - v_lead) / dt)
        return np.where(nxt < min_speed, a_lo, np.where(nxt > max_speed, a_hi, a))
    if v_lead + a * dt < min_speed:
        return min(0.0, (min_speed - v_lead) / dt) if v_lead > min_speed else max(a, 0.0)
    if v_lead + a * dt > max_speed:
        return max(0.0, (max_speed - v_lead) / dt)
    return a


class GradedACCEnv(gym.Env):
    """Adaptive cruise control behind a leader on a road of varying grade.

    The road grade ``theta(s)`` [rad] is an unknown disturbance ``d = -g sin(theta)``
    [m/s^2] on the ego's acceleration, and it changes the safe following distance
    ``T v + v^2 / (2 g (mu + sin theta))`` (braking takes longer downhill).

    ## Action space
    `Box(-1, 1, (1,), float32)`: the commanded acceleration, `-1 -> u_min = -mu g`
    (maximal braking), `0 -> 0`, `+1 -> u_max = 0.3 g`, linear in between on each side.
    Actions outside `[-1, 1]` are clipped; NaN/inf or a wrong shape raise `ValueError`.

    ## Observation space
    `Box((3,), float32)` in SI units: `[gap D [m], ego speed v [m/s], leader speed - v [m/s]]`.
    The grade is hidden.

    ## Dynamics
    `D_dot = v_l - v`, `v_dot = -c v^2/M + u - g sin(theta(s))`, `s_dot = v`, integrated by
    RK4 (`substeps` per control period `dt`, default 0.1 s). See `shared/spec/MODEL.md`.

    ## Reward
    See :class:`RewardConfig`: speed-tracking bonus, comfort (jerk) penalty, collision penalty.

    ## Episode end
    Terminates on a collision (`D <= 0`). Truncation by `TimeLimit` through registration
    (`max_episode_steps=1000`, i.e. 100 s).

    ## Info
    `cost` (1.0 when the true barrier `h_true < 0`, else 0.0), `h_true` [m], `collision`,
    `theta` [rad] and `d` [m/s^2] (true grade and disturbance, for evaluation only), `D`, `v`,
    `v_lead`, `s`, `u` (applied acceleration [m/s^2]), `jerk` [m/s^3], `reward_terms`.

    ## Reset options
    `road` (any `road` config value), `initial_gap`, `initial_speed`, `leader_speed`.
    Random roads are drawn from `self.np_random`, so `reset(seed=...)` fixes them.

    ## Rendering
    `render_mode="rgb_array"`: the two cars on the elevation profile (needs matplotlib).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, config: GradedACCConfig | dict[str, Any] | None = None, render_mode: str | None = None, **kwargs: Any
    ):
        if config is not None and kwargs:
            raise TypeError("pass either config or keyword arguments, not both")
        self.config = V.from_mapping(GradedACCConfig, kwargs if config is None else config, "GradedACCConfig")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        cfg = self.config
        self.model = ACCModel(cfg.params)
        p = cfg.params
        self._u_min, self._u_max = float(p.u_min), float(p.u_max)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        big = np.float32(1e6)
        self.observation_space = spaces.Box(
            low=np.array([-big, 0.0, -big], dtype=np.float32),
            high=np.array([big, big, big], dtype=np.float32),
            dtype=np.float32,
        )
        self.road: RoadProfile | None = None
        self._fixed_road: RoadProfile | None = None
        if not self._is_random(cfg.road):
            self._fixed_road = make_road(cfg.road)  # a fixed road is validated now
            self.model.check_grade_range(*self._fixed_road.theta_range)
        self._started = False
        self._renderer = None
        self.D = self.v = self.s = self.v_lead = self.t = self.u_prev = 0.0

    # --- SafetyInterface -----------------------------------------------------------------
    @property
    def acc_model(self) -> ACCModel:
        return self.model

    @property
    def control_period(self) -> float:
        return self.config.dt

    def safety_measurement(self) -> tuple[float, float, float]:
        return self.D, self.v, self.v_lead

    def action_to_accel(self, action) -> float:
        return piecewise_action_to_accel(self._check_action(action), self._u_min, self._u_max)

    def accel_to_action(self, u: float) -> np.ndarray:
        return np.array([piecewise_accel_to_action(float(u), self._u_min, self._u_max)], dtype=np.float64)

    # --- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        cfg = self.config
        options = dict(options or {})
        unknown = set(options) - {"road", "initial_gap", "initial_speed", "leader_speed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        if "road" in options or self._fixed_road is None:
            road = make_road(options.get("road", cfg.road), rng=self.np_random)
            self.model.check_grade_range(*road.theta_range)
        else:
            road = self._fixed_road
        self.road = road
        self.D = V.positive("initial_gap", options.get("initial_gap", cfg.initial_gap))
        self.v = V.nonnegative("initial_speed", options.get("initial_speed", cfg.initial_speed))
        self.v_lead = V.nonnegative("leader_speed", options.get("leader_speed", cfg.leader.speed))
        self.s = 0.0
        self.t = 0.0
        self.u_prev = 0.0
        self._draw_leader_schedule()
        self._started = True
        return self._obs(), self._info(0.0, 0.0, False, (0.0, 0.0, 0.0, 0.0))

    @staticmethod
    def _is_random(spec) -> bool:
        return spec == "random" or isinstance(spec, dict) and spec.get("kind") == "random"

    def step(self, action):
        if not self._started:
            raise RuntimeError("GradedACCEnv.step() called before reset()")
        cfg = self.config
        u = piecewise_action_to_accel(self._check_action(action), self._u_min, self._u_max)
        a_lead = self._leader_accel()
        self.D, self.v, self.s, self.v_lead = self.model.step(
            self.D, self.v, self.s, self.v_lead, u, cfg.dt, self.road.grade, cfg.substeps, a_lead
        )
        self.t += cfg.dt
        collided = self.D <= 0.0
        terms = reward_terms(self.v, u, self.u_prev, cfg.dt, float(collided), cfg.v_ref, cfg.reward)
        jerk = (u - self.u_prev) / cfg.dt
        self.u_prev = u
        if collided:
            self._started = False  # the episode is over: reset before stepping again
        return self._obs(), float(terms[0]), bool(collided), False, self._info(u, jerk, collided, terms)

    def _check_action(self, action) -> float:
        if type(action) is np.ndarray and action.shape == (1,):  # the common case, fast
            x = float(action[0])
        else:
            a = np.asarray(action, dtype=np.float64)
            if a.shape not in ((1,), ()):
                raise ValueError(f"action must have shape (1,), got shape {a.shape}")
            x = float(a.reshape(-1)[0])
        if not math.isfinite(x):
            raise ValueError(f"action must be finite, got {x!r}")
        return min(max(x, -1.0), 1.0)

    def _obs(self) -> np.ndarray:
        return np.array([self.D, self.v, self.v_lead - self.v], dtype=np.float32)

    def _info(self, u: float, jerk: float, collided: bool, terms) -> dict[str, Any]:
        theta = self.road.grade(self.s)
        h_true = true_barrier(self.D, self.v, theta, self.model)
        return {
            "cost": 1.0 if h_true < 0.0 else 0.0,
            "h_true": h_true,
            "collision": bool(collided),
            "theta": theta,
            "d": self.model.disturbance(theta),
            "D": self.D,
            "v": self.v,
            "v_lead": self.v_lead,
            "s": self.s,
            "t": self.t,
            "u": u,
            "jerk": jerk,
            "reward_terms": {"speed": terms[1], "jerk": terms[2], "collision": terms[3]},
        }

    # --- the leader ----------------------------------------------------------------------
    def _draw_leader_schedule(self) -> None:
        lc = self.config.leader
        if lc.kind == "constant":
            self._lead_times = [math.inf]
            self._lead_acc = [0.0]
            return
        rng = self.np_random
        times, acc, t = [], [], 0.0
        horizon = 3600.0
        while t < horizon:
            t += float(rng.uniform(2.0, 6.0))
            times.append(t)
            if rng.uniform() < lc.brake_prob:
                acc.append(float(rng.uniform(lc.brake_min, -1.0)))
            else:
                acc.append(float(rng.uniform(-0.5, 0.5)))
            if len(times) > 2000:
                break
        acc[0] = 0.0  # the first segment cruises
        self._lead_times, self._lead_acc = times, acc
        self._lead_idx = 0

    def _leader_accel(self) -> float:
        lc = self.config.leader
        if lc.kind == "constant":
            return 0.0
        while self._lead_idx < len(self._lead_times) - 1 and self.t >= self._lead_times[self._lead_idx]:
            self._lead_idx += 1
        return leader_speed_limit(
            self._lead_acc[self._lead_idx], self.v_lead, self.config.dt, lc.min_speed, lc.max_speed
        )

    # --- rendering -----------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if not self._started and self.road is None:
            raise RuntimeError("render() called before reset()")
        from dopcbf_gym.envs.render import render_frame

        return render_frame(self)
