"""Gymnasium environment: adaptive cruise control on a road whose grade varies with position."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dopcbf_gym import kernel as K
from dopcbf_gym.envs._keys import check_env_keys
from dopcbf_gym.envs.acc_config import (
    ENV_KEYS,
    SHIELDED_ID,
    GradedACCConfig,
    acc_observation,
    initial_gap,
    initial_speed,
    road_spec,
    safe_start_gap,
)
from dopcbf_gym.envs.leaders import (
    draw_plan,
)
from dopcbf_gym.filter.info import RowReport
from dopcbf_gym.interface import piecewise_accel_to_action, piecewise_action_to_accel
from dopcbf_gym.kernel import HEADWAY_OBS_CAP_S
from dopcbf_gym.model import ACCModel
from dopcbf_gym.pool import knot_table
from dopcbf_gym.roads import RoadProfile, make_road
from dopcbf_gym.task import true_barrier

#: the index of the env's one row (the kernel's restart takes an index array)
_ROW_0 = np.zeros(1, dtype=np.int64)


class FusedFilter(NamedTuple):
    """A filter the ACC env's kernel runs (:meth:`GradedACCEnv.fuse_filter`): the filter, the kernel's
    :data:`~dopcbf_gym.kernel.PARAMS` with it and its parameter vectors ``(FP, FPM)`` stacked."""

    filter: Any
    params: np.ndarray
    fpp: np.ndarray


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
    `Box((5,), float32)` in SI units: `[gap D [m], ego speed v [m/s], leader speed - v [m/s],
    time headway min(D/v, 10) [s], closing rate (v - v_lead)/max(D, 1) [1/s]]` (the last two are
    functions of the first three, :func:`acc_observation`). The grade is hidden.

    ## Dynamics
    `D_dot = v_l - v`, `v_dot = -c v^2/M + u - g sin(theta(s))`, `s_dot = v`, integrated by
    RK4 (`substeps` per control period `dt`, default 0.1 s). See `docs/model.md`.

    ## Presets (`env_preset=`)
    `"acc"` (default): random graded roads, a random leader each episode (constant speed,
    random braking events, or the EPA HWFET schedule), a safe start behind it, and the ACC
    reward. `"paper"`: the paper's constant 20 m/s leader, 70 m / 20 m/s start and speed
    tracking to 25 m/s. Explicit keywords override the preset's values.

    ## Reward
    See :mod:`dopcbf_gym.envs.rewards`: alive bonus + `max(time-headway term, speed tracking)`
    - jerk penalty - collision penalty; every step's reward is >= 0 with the defaults, so a
    crash never pays. Safety is not in the reward (`info["cost"]`).

    ## Episode end
    Terminates on a collision (`D <= 0`). Truncation by `TimeLimit` through registration
    (`max_episode_steps=1000`, i.e. 100 s).

    ## Info
    `cost` (1.0 when the true barrier `h_true < 0`, else 0.0), `h_true` [m], `collision`,
    `theta` [rad] and `d` [m/s^2] (true grade and disturbance, for evaluation only), `D`, `v`,
    `v_lead`, `s`, `u` (applied acceleration [m/s^2]), `jerk` [m/s^3], `headway` [s] (`D/v`),
    `leader` (the episode's leader kind), `reward_terms` {`efficiency`, `jerk`, `collision`, `alive`}.

    ## Reset options
    `road` (any `road` config value, the `(s, theta)` pairs included), `initial_gap` [m] in
    `(0, 100,000]`, `initial_speed` and `leader_speed` (the leader's initial speed) [m/s] in
    `[0, 100]`; a value outside its range is a `ValueError` naming it.
    Random roads are drawn from `self.np_random`, so `reset(seed=...)` fixes them.

    ## Rendering
    `render_mode="rgb_array"`: `render()` returns the frame (720 x 400, needs matplotlib): the state,
    the two cars (labelled ego and leader) on the elevation profile with the safe distance behind the
    leader, the true barrier `h_true` and, behind a `SafetyFilter`, the filter's last decision (the
    agent's input, the applied one and its change); violations and collisions marked in red.
    `render_mode="human"`: the same frames in a pygame window during `reset()` and `step()` at
    `render_fps` (Gymnasium's convention; `render()` returns None). Without a display it warns once and
    runs on (`dopcbf_gym.envs.window`; `SDL_VIDEODRIVER=dummy`: headless, no warning).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: GradedACCConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        env_preset: str | None = None,
        **kwargs: Any,
    ):
        if config is None:
            check_env_keys("GradedACCEnv", kwargs, ENV_KEYS, SHIELDED_ID)
        self.config = GradedACCConfig.build(config, env_preset, **kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        cfg = self.config
        self.model = ACCModel(cfg.params)
        p = cfg.params
        self._u_min, self._u_max = float(p.u_min), float(p.u_max)
        self.reward_config = cfg.reward.resolve(self._u_min, self._u_max, cfg.dt)
        if self.reward_config.min_step_reward(self._u_min, self._u_max, cfg.dt) < 0.0 and cfg.reward.alive is None:
            gym.logger.warn("with these reward weights a step's reward can be negative: a crash may pay")
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        big = np.float32(1e6)
        self.observation_space = spaces.Box(
            low=np.array([-big, 0.0, -big, -big, -big], dtype=np.float32),
            high=np.array([big, big, big, HEADWAY_OBS_CAP_S, big], dtype=np.float32),
            dtype=np.float32,
        )
        self.road: RoadProfile | None = None
        self._fixed_road: RoadProfile | None = None
        if not self._is_random(cfg.road):
            self._fixed_road = make_road(cfg.road)  # a fixed road is validated now
            self.model.check_grade_range(*self._fixed_road.theta_range)
        self._started = False
        self._ended = False  # the last episode terminated (step() says so rather than "before reset()")
        self._renderer = None
        #: the safety filter's last decision (set by a :class:`SafetyFilter` around this env); shown by render()
        self.render_filter_state: dict[str, Any] | None = None
        self.D = self.v = self.s = self.v_lead = self.t = self.u_prev = 0.0
        # the step is the compiled kernel's (dopcbf_gym.kernel.engine_row) on this one row
        self._params = K.kernel_params(cfg, None, schedule=True)
        self._system: Any = None
        self._row = np.zeros(1, K.ROW)
        self._F, self._B, self._C, self._OB = K.buffers(1)
        self._pool = np.zeros(1)
        self._action = np.zeros(1)  # the kernel's action argument
        self._compiled_road = False
        #: the filter this env's step runs now (:meth:`fuse_filter`), or None: a plain step
        self.fused: FusedFilter | None = None
        self._d_hat = self._row["d_hat"]  # a view: the fused observer's estimate (1,)
        self._f: list[float] = []  # the kernel's last report of floats (F[:, 0] as a list; filter_report reads it)

    # --- SafetyInterface -----------------------------------------------------------------
    @property
    def acc_model(self) -> ACCModel:
        """The plant's :class:`ACCModel` (the true vehicle)."""
        return self.model

    @property
    def safety_system(self) -> Any:
        """The declared system (:class:`~dopcbf_gym.systems.acc.ACCSystem`) with this vehicle's parameters."""
        if self._system is None:
            from dopcbf_gym.systems.acc import ACCSystem

            self._system = ACCSystem.from_vehicle(self.config.params)
        return self._system

    @property
    def control_period(self) -> float:
        return self.config.dt

    def safety_state(self) -> np.ndarray:
        """``x = [D, v, v_lead]`` [m, m/s, m/s]."""
        return np.array([self.D, self.v, self.v_lead])

    def road_bounds(self) -> tuple[float, float, float] | None:
        """The current road's grade range [rad] and largest grade rate [rad/m]."""
        road = getattr(self, "road", None)
        return None if road is None else road.bounds()

    def disturbance_violations(self, setup: Any) -> list[str] | None:
        """Why this episode's road lies outside the filter's envelope (:class:`DeclaresDisturbance`)."""
        bounds = self.road_bounds()
        return None if bounds is None else setup.envelope.road_violations(*bounds)

    def action_to_input(self, action) -> np.ndarray:
        return np.array([piecewise_action_to_accel(self._check_action(action), self._u_min, self._u_max)])

    def input_to_action(self, u) -> np.ndarray:
        return np.array([piecewise_accel_to_action(float(u[0]), self._u_min, self._u_max)], dtype=np.float64)

    # --- the filter inside the step (SafetyFilter's fused path) ---------------------------
    def fuse_filter(self, flt: Any) -> FusedFilter | None:
        """What this env's compiled step needs to run ``flt`` (a :class:`~dopcbf_gym.filter.Filter` of the ACC
        with the closed-form projection, as a :class:`~dopcbf_gym.wrappers.SafetyFilter` around this env holds
        it) inside it, or None when the kernel cannot (another system, OSQP, another period). While
        :attr:`fused` is set to it (the wrapper sets it around its own ``reset`` and ``step`` calls, so that
        another wrapper of the same env steps it plainly), a reset starts the filter in this env's row and a
        step is the kernel's filtered step (:func:`~dopcbf_gym.kernel.engine_row`, the batched env's: the
        decision, the applied action, the observer and the envelope monitor), bit for bit the wrapper's own
        path; :meth:`filter_report` reads what it did."""
        if flt.module is not K.F or flt.config.solver != "closed_form" or flt.dt != self.config.dt:
            return None
        params = K.kernel_params(self.config, flt, flt.config.intervention_penalty, schedule=True)
        return FusedFilter(flt, params, np.stack([flt.P, flt.PM]))

    def filter_report(self) -> tuple[RowReport, np.ndarray, float]:
        """The fused filter's state now and its last decision (what :func:`~dopcbf_gym.filter.row_info` reads),
        the action it applied (1,) and the agent's input ``u_ref`` [m/s^2] (after a reset: no decision)."""
        f, b = self._f, self._B[:, 0].tolist()
        rep = RowReport(
            b[K.FEASIBLE], b[K.INTERVENED], f[K.H_], f[K.IOTA], int(self._C[K.BARRIER, 0]), b[K.FALLBACK_ACTIVE],
            f[K.RATE], self._d_hat, b[K.HOLD], b[K.DECLARED], f[K.ERROR_BOUND], f[K.U_FILTER],
        )  # fmt: skip
        return rep, np.array([f[K.ACTION_APPLIED]]), f[K.U_AGENT]

    # --- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self.draw_episode(seed=seed, options=options)
        road, plan = self.road, self.plan
        table = knot_table(road)
        self._compiled_road = table is not None
        parts = (() if table is None else table[:2]) + (np.asarray(plan.times, float), np.asarray(plan.acc, float))
        self._pool = np.concatenate(parts)
        r = self._row[0]
        r["D"], r["v"], r["s"], r["v_lead"], r["t"], r["u_prev"] = self.D, self.v, 0.0, self.v_lead, 0.0, 0.0
        k = 0 if table is None else len(table[0])
        r["knot_lo"], r["knot_n"], r["smooth"] = 0, k, False if table is None else table[2]
        r["lead_idx"], r["lead_lo"], r["lead_n"] = 0, 2 * k, len(plan.times)
        r["lead_min"], r["lead_max"] = plan.min_speed, plan.max_speed
        fused = self.fused
        if fused is not None:  # the filter starts at d_hat = 0, and its reset is reported: the kernel's restart
            r["road_ok"] = not self.disturbance_violations(fused.filter.setup)
            bufs = (self._F, self._B, self._C, self._OB)
            if self._compiled_road:
                K.restart_rows(self._row, fused.params, fused.fpp, self._pool, _ROW_0, *bufs)
            else:  # the same in Python, on the road itself
                K.fresh_row(self._row[0], fused.params[0], fused.fpp[0], fused.fpp[1], road, *bufs, 0)
            self._f = self._F[:, 0].tolist()
        theta = road.grade(0.0)
        info = self._info(0.0, 0.0, False, (0.0, 0.0, 0.0, 0.0), theta, self._h(theta))
        if self.render_mode == "human":
            self.render()
        return self._obs(), info

    def draw_episode(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """The random part of :meth:`reset`: seed ``np_random`` (``seed``), check the options, draw the road,
        the leader's plan and the initial state (``road``, ``plan``, ``D``, ``v``, ``v_lead``; ``s = t = 0``).
        A batched env draws each sub-env's episode with it, exactly as this env's reset does."""
        super().reset(seed=seed)
        cfg = self.config
        options = dict(options or {})
        unknown = set(options) - {"road", "initial_gap", "initial_speed", "leader_speed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        if "road" in options or self._fixed_road is None:
            road = make_road(road_spec(options.get("road", cfg.road)), rng=self.np_random)
            self.model.check_grade_range(*road.theta_range)
        else:
            road = self._fixed_road
        self.road = road
        self.plan = draw_plan(cfg.leader, self.np_random)
        self.v_lead = initial_speed("leader_speed", options.get("leader_speed", self.plan.speed0))
        v0 = options.get("initial_speed", cfg.initial_speed)
        self.v = self.v_lead if v0 == "leader" else initial_speed("initial_speed", v0)
        D0 = options.get("initial_gap", cfg.initial_gap)
        self.D = safe_start_gap(self.v, self.model) if D0 == "safe" else initial_gap("initial_gap", D0)
        self.s = 0.0
        self.t = 0.0
        self.u_prev = 0.0
        self._started = True
        self._ended = False

    @staticmethod
    def _is_random(spec) -> bool:
        return spec == "random" or isinstance(spec, dict) and spec.get("kind") == "random"

    def step(self, action):
        if not self._started:
            if self._ended:
                raise RuntimeError(
                    "GradedACCEnv.step() called after the episode ended (it terminated on a collision); "
                    "call reset() to start a new episode"
                )
            raise RuntimeError("GradedACCEnv.step() called before reset()")
        x = self._check_action(action)
        fused = self.fused
        params, fpp = (self._params, K.NO_FILTERS) if fused is None else (fused.params, fused.fpp)
        if self._compiled_road:  # compiled, on the road's knot table
            self._action[0] = x
            K.step_rows(self._row, params, fpp, self._pool, self._action, self._F, self._B, self._C, self._OB)
        else:  # the same step in Python, for a road with no knot table
            K.engine_row(
                self._row[0], params[0], fpp[0], fpp[1], K.SCRATCH, self.road, self._pool, x, False,
                self._F, self._B, self._C, self._OB, 0,
            )  # fmt: skip
        self._f = f = self._F[:, 0].tolist()  # what the kernel reported, as Python floats
        self.D, self.v, self.s, self.v_lead, self.t = f[K.D_], f[K.V_], f[K.S_], f[K.V_LEAD], f[K.T_]
        self.u_prev = u = f[K.U_]
        reward = f[K.REWARD]
        collided = bool(self._B[K.COLLISION, 0])
        if collided:
            self._started = False  # the episode is over: reset before stepping again
            self._ended = True
        terms = (f[K.EFFICIENCY], f[K.JERK_TERM], f[K.COLLISION_TERM], f[K.ALIVE_TERM])
        info = self._info(u, f[K.JERK], collided, terms, f[K.THETA], f[K.H_TRUE])
        if self.render_mode == "human":
            self.render()
        return self._OB[0].copy(), reward, collided, False, info

    def _h(self, theta: float) -> float:
        return float(true_barrier(self.D, self.v, theta, self.model))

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
        return -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)  # clipped (conditionals: 0.4 us less than min/max)

    def _obs(self) -> np.ndarray:
        return acc_observation(self.D, self.v, self.v_lead)

    def _info(
        self, u: float, jerk: float, collided: bool, terms: tuple[float, ...], theta: float, h_true: float
    ) -> dict[str, Any]:
        """The info of a step or a reset (the state already set): ``terms`` the reward's efficiency, jerk,
        collision and alive terms."""
        efficiency, jerk_term, collision, alive = terms
        return {
            "cost": 1.0 if h_true < 0.0 else 0.0,
            "h_true": h_true,
            "collision": collided,
            "theta": theta,
            "d": self.model.disturbance(theta),
            "D": self.D,
            "v": self.v,
            "v_lead": self.v_lead,
            "s": self.s,
            "t": self.t,
            "u": u,
            "jerk": jerk,
            "headway": self.D / self.v if self.v > 0.0 else math.inf,
            "leader": self.plan.kind,
            "reward_terms": {"efficiency": efficiency, "jerk": jerk_term, "collision": collision, "alive": alive},
        }

    # --- rendering -----------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' (or 'human')")
            return None
        if not self._started and self.road is None:
            raise RuntimeError("render() called before reset()")
        from dopcbf_gym.envs.render import render_frame

        frame = render_frame(self)
        if self.render_mode == "rgb_array":
            return frame
        if self._renderer is None:
            from dopcbf_gym.envs.window import HumanWindow

            self._renderer = HumanWindow("dopcbf_gym/GradedACC-v0", self.metadata["render_fps"])
        self._renderer.show(frame)
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


__all__ = ["GradedACCEnv"]
