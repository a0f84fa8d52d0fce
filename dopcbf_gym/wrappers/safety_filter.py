"""The safety-filter wrapper: a disturbance observer plus the DOp-CBF projection of any agent's action,
for any env that declares its system (:class:`~dopcbf_gym.interface.SafetyInterface`)."""

from __future__ import annotations

import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from dopcbf_gym.filter import EnvelopeWarning, Filter, FilterConfig, filter_info
from dopcbf_gym.filter.info import row_info
from dopcbf_gym.interface import DeclaresDisturbance, SafetyInterface

#: wrappers that pass actions to the env unchanged (a fused filter may sit above them)
_PASS_THROUGH = (
    gym.wrappers.TimeLimit,
    gym.wrappers.OrderEnforcing,
    gym.wrappers.PassiveEnvChecker,
    gym.wrappers.RecordEpisodeStatistics,
)


class SafetyFilter(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Project any agent's action through the DOp-CBF quadratic program of the env's declared system.

    Each step the wrapper reads the state ``x`` through the env's
    :class:`~dopcbf_gym.interface.SafetyInterface`, builds every barrier's row with the disturbance
    observer's current estimate ``d_hat`` (the rows are derived from the declaration,
    :mod:`dopcbf_gym.derive`), solves ``min |u - u_ref|^2  s.t.  A u >= b,  u_lo <= u <= u_hi``,
    steps the env with the action that commands the solution, then advances the observer with that
    input and the newly measured state, and checks the design envelope.

    ## Configuration
    A :class:`~dopcbf_gym.filter.FilterConfig` (``config=``, an object or a dict) and/or its fields as
    keywords: ``layer`` (one of :data:`~dopcbf_gym.layers.LAYERS`, `"dopcbf"` default; `"none"`: the
    observer runs and everything is reported, but the action passes), ``gains``, ``envelope``,
    ``fallback`` (default `"auto"`: the robust layer's rows are added while the assumptions fail),
    ``solver`` (`"closed_form"` default, `"osqp"` the reference), ``model`` (the system the filter
    believes; default the env's), ``intervention_penalty``, ``intervention_tol``,
    ``observer_discretization``, ``timing``. For the ACC: ``gains`` is a preset name
    (`"certified"`, the default: `omega(v) = g kappa_max v`; `"certified_constant"`; `"paper"`, the
    paper's `omega = 0`, which warns), a :class:`~dopcbf_gym.systems.acc.CBFGains` or a dict of its
    fields; ``envelope`` a :class:`~dopcbf_gym.systems.acc.DesignEnvelope` or dict.

    ``interface``: an :class:`~dopcbf_gym.interface.EnvInterface` for an env that does not implement
    the interface itself. The agent's action space is kept; the caller's action is never modified.

    ``fused`` (default True): where the env can run this filter inside its own compiled step (it has
    ``fuse_filter``, as the graded-road ACC env does for the closed-form projection) and every wrapper in
    between passes actions through unchanged (``TimeLimit``, ``OrderEnforcing``, ``PassiveEnvChecker``,
    ``RecordEpisodeStatistics``), the step is the env's: the same decision, observer and info bit for bit,
    without the wrapper's Python round trips (not with rendering or ``timing=True``). ``False``: always the
    wrapper's own path.

    ## Assumptions
    `info["safety_filter"]["assumptions_hold"]` is False while the envelope is exceeded: the env
    declares its disturbance outside it (:class:`~dopcbf_gym.interface.DeclaresDisturbance`; this also
    warns at reset), the state is outside the system's state bounds, or the disturbance the
    measurements imply changes faster than ``omega(x)`` or exceeds its bound (an exceedance is seen
    one period after it happens).

    ## Info
    `info["safety_filter"]` (:func:`~dopcbf_gym.filter.filter_info`): `layer`, `active_layer` (the
    fallback's name while it acts), `assumptions_hold`, `declared_in_envelope`, `disturbance_rate`
    (the last measured `abs(d_dot)`, None when unknown), `certified`, `action_agent`,
    `action_applied` (what the env applied), `u_agent`, `u_applied` (the input's units), `intervened`,
    `feasible`, `h` and `iota` (the layer's tightest barrier at the decision), `barrier` (its name),
    `d_hat`, `error_bound`, `solve_time` (None unless `timing=True`), and the system's own keys (the
    ACC: `theta_hat` [rad]).
    """

    def __init__(
        self,
        env: gym.Env,
        config: FilterConfig | dict[str, Any] | None = None,
        interface: Any = None,
        fused: bool = True,
        **overrides: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, config=config, interface=interface, fused=fused, **overrides)
        super().__init__(env)
        iface = env.unwrapped if interface is None else interface.bind(env)
        if not isinstance(iface, SafetyInterface):
            raise TypeError(
                f"{type(iface).__name__} does not implement dopcbf_gym.interface.SafetyInterface (safety_system, "
                "control_period, safety_state, action_to_input, input_to_action); pass interface=EnvInterface(...)"
            )
        self.iface = iface
        self.config = FilterConfig.build(config, **overrides)
        self.filter = Filter(iface.safety_system, self.config, iface.control_period)
        self.rows = self.filter.new_rows(1)
        self.layer = self.config.layer
        self._needs_reset = True
        self._ended: str | None = None  # how the last episode ended ("terminated" / "truncated"), None before one
        box = self.action_space if isinstance(self.action_space, gym.spaces.Box) else None
        self._bounds = (box.low, box.high) if box is not None else None
        # where the env's frame reads the filter's last decision: an attribute gym.Env does not declare
        self._base: Any = env.unwrapped
        #: a one-dimensional Box: its bounds as floats (the pass-through action is clipped without numpy)
        self._bounds1 = (float(box.low[0]), float(box.high[0])) if box is not None and box.shape == (1,) else None
        #: the env that runs this filter in its own step (see ``fused``), or None; ``_fused`` what it needs
        self.fused_env: Any = None
        self._fused: Any = None
        if fused and interface is None:
            self._fuse()

    def _fuse(self) -> None:
        """Take the fused path if the unwrapped env can run this filter and every wrapper between passes actions."""
        if self.config.timing or self.env.render_mode is not None:
            return
        inner = self.env
        while isinstance(inner, gym.Wrapper):
            if type(inner) not in _PASS_THROUGH:
                return
            inner = inner.env
        fuse = getattr(inner, "fuse_filter", None)
        self._fused = None if fuse is None else fuse(self.filter)
        self.fused_env = None if self._fused is None else inner

    # --- what studies read --------------------------------------------------------------------------
    @property
    def d_hat(self) -> np.ndarray:
        """The observer's estimate now (l,)."""
        if self.fused_env is not None:
            return self.fused_env.filter_report()[0].d_hat.copy()
        return self.rows.d_hat[0].copy()

    @property
    def certified(self) -> bool:
        return self.filter.certified

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._base.render_filter_state = {"layer": self.layer}  # a frame drawn during the reset: no decision yet
        u0 = 0.0 if self.filter.m == 1 else np.zeros(self.filter.m)
        fused = self.fused_env
        if fused is None:
            obs, info = self.env.reset(seed=seed, options=options)
            self.rows.reset(0, self.iface.safety_state()[None], self._declared_ok())
            info["safety_filter"] = filter_info(self.filter, self.rows, 0, None, None, u0, fresh=True)
        else:  # the env starts the filter in its row
            obs, info = self._fused_call(self.env.reset, seed=seed, options=options)
            rep = fused.filter_report()[0]
            if not rep.declared_ok:
                self._declared_ok()  # warns, as the wrapper's own path does
            info["safety_filter"] = row_info(self.filter, rep, None, None, u0, fresh=True)
        self._needs_reset = False
        self._ended = None
        self._base.render_filter_state = info["safety_filter"]  # what the env's frame shows
        return obs, info

    def _fused_call(self, call: Any, *args: Any, **kwargs: Any) -> Any:
        """``call`` (the inner env's ``reset`` or ``step``) while the env runs this filter: it is set on the env
        for this call only, so that another wrapper of the same env, or the env stepped by itself, runs its own."""
        env = self.fused_env
        env.fused = self._fused
        try:
            return call(*args, **kwargs)
        finally:
            env.fused = None

    def _declared_ok(self) -> bool:
        """Is the disturbance the env declares inside the envelope? Warns at reset when it is not."""
        if not isinstance(self.iface, DeclaresDisturbance):
            return True
        reasons = self.iface.disturbance_violations(self.filter.setup)
        if not reasons:
            return True
        fb = self.filter.fallback
        warnings.warn(
            "SafetyFilter: the episode is outside the design envelope (" + "; ".join(reasons) + "); "
            "the guarantee does not cover it" + ("" if fb is None else f", fallback {fb!r} acts"),
            EnvelopeWarning,
            stacklevel=3,
        )
        return False

    def step(self, action):
        if self._needs_reset:
            if self._ended is not None:
                raise RuntimeError(
                    f"SafetyFilter.step() called after the episode ended (it was {self._ended}); "
                    "call reset() to start a new episode"
                )
            raise RuntimeError("SafetyFilter.step() called before reset()")
        if self.fused_env is not None:
            return self._fused_step(action)
        iface, rows = self.iface, self.rows
        action_agent = np.array(action, dtype=np.float64, copy=True)  # never touch the caller's array
        u_ref = iface.action_to_input(action_agent)  # validates shape and finiteness
        t0 = time.perf_counter()
        rows.decide(iface.safety_state(), u_ref)
        solve_time = time.perf_counter() - t0
        intervened = bool(rows.out[0, 1])
        u = rows.u[0]
        smoothed = self.config.smoothing > 0.0 and self.layer != "none"  # the smoothed decision is always applied
        action_applied = iface.input_to_action(u) if intervened or smoothed else self._clip(action_agent)
        m = self.filter.m
        u_agent = float(u_ref[0]) if m == 1 else u_ref
        if self.env.render_mode is not None:  # the frame shows this decision (a "human" env draws during its step)
            self._base.render_filter_state = filter_info(
                self.filter, rows, 0, action_agent, action_applied, u_agent, solve_time=solve_time
            )
        obs, reward, terminated, truncated, info = self.env.step(action_applied)
        rows.observe(iface.safety_state())
        if self.config.smoothing > 0.0:  # the smoothing's u_prev: the input the env applied
            rows.u_prev[0] = iface.action_to_input(action_applied)
        penalty = self.config.intervention_penalty
        if penalty > 0.0 and intervened:
            agent = action_agent if self._bounds is None else np.clip(action_agent, *self._bounds)
            reward = float(reward) - penalty * float(np.abs(np.asarray(action_applied) - agent).sum())
        info["safety_filter"] = filter_info(
            self.filter, rows, 0, action_agent, action_applied, u_agent, solve_time=solve_time
        )
        if terminated or truncated:
            self._needs_reset = True
            self._ended = "terminated" if terminated else "truncated"
        return obs, reward, terminated, truncated, info

    def _fused_step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """The step when the env runs the filter (``fused``): the agent's action goes to the env unchanged."""
        action_agent = np.array(action, dtype=np.float64, copy=True)  # never touch the caller's array
        env = self.fused_env
        env.fused = self._fused  # _fused_call's, written out: this is the hot path
        try:
            obs, reward, terminated, truncated, info = self.env.step(action_agent)
        finally:
            env.fused = None
        rep, applied, u_agent = env.filter_report()
        info["safety_filter"] = row_info(self.filter, rep, action_agent, applied, u_agent)
        if terminated or truncated:
            self._needs_reset = True
            self._ended = "terminated" if terminated else "truncated"
        return obs, reward, terminated, truncated, info

    def _clip(self, action: np.ndarray) -> np.ndarray:
        """The action the env applies when the filter passes the agent's through (its space's bounds)."""
        if self._bounds1 is not None and action.shape == (1,):
            lo, hi = self._bounds1
            a = action[0]
            return action if lo <= a <= hi else np.array([min(max(a, lo), hi)])
        if self._bounds is None:
            return action
        return np.minimum(np.maximum(action, self._bounds[0]), self._bounds[1])


class ShieldedEnv(gym.Env):
    """A filtered env as an ``Env`` of its own (what ``GradedACCShielded-v0`` makes).

    Delegates to a :class:`SafetyFilter` around the inner env, so that it is its own
    ``unwrapped`` (Gymnasium's checker then sees no wrapper). ``self.filter`` is the wrapper.
    """

    def __init__(self, filter_wrapper: SafetyFilter) -> None:
        self.filter = filter_wrapper
        self.action_space = filter_wrapper.action_space
        self.observation_space = filter_wrapper.observation_space
        self.metadata = filter_wrapper.env.unwrapped.metadata
        self.render_mode = filter_wrapper.render_mode

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self.filter.reset(seed=seed, options=options)

    def step(self, action):
        return self.filter.step(action)

    def render(self):
        return self.filter.render()

    def close(self):
        self.filter.close()


def make_shielded_env(render_mode: str | None = None, **kwargs: Any) -> ShieldedEnv:
    """Entry point of ``dopcbf_gym/GradedACCShielded-v0``: the env behind a :class:`SafetyFilter`.

    The keywords that are :class:`~dopcbf_gym.filter.FilterConfig` fields (``layer``, ``gains``,
    ``fallback``, ...) configure the filter; the others the env.
    """
    from dopcbf_gym.envs._keys import check_env_keys
    from dopcbf_gym.envs.acc_config import ENV_KEYS, SHIELDED_ID
    from dopcbf_gym.envs.graded_acc import GradedACCEnv

    check_env_keys("GradedACCShielded-v0", kwargs, ENV_KEYS, SHIELDED_ID, shielded=True)
    filter_kw, env_kw = FilterConfig.split(kwargs)
    return ShieldedEnv(SafetyFilter(GradedACCEnv(render_mode=render_mode, **env_kw), **filter_kw))


def make_shielded_quadrotor(render_mode: str | None = None, **kwargs: Any) -> ShieldedEnv:
    """Entry point of ``dopcbf_gym/QuadrotorWindShielded-v0``: the quadrotor env behind a :class:`SafetyFilter`
    (filter keywords configure the filter, the others the env)."""
    from dopcbf_gym.envs._keys import check_env_keys
    from dopcbf_gym.envs.quadrotor import ENV_KEYS, SHIELDED_ID, QuadrotorWindEnv

    check_env_keys("QuadrotorWindShielded-v0", kwargs, ENV_KEYS, SHIELDED_ID, shielded=True)
    filter_kw, env_kw = FilterConfig.split(kwargs)
    return ShieldedEnv(SafetyFilter(QuadrotorWindEnv(render_mode=render_mode, **env_kw), **filter_kw))


__all__ = ["SafetyFilter", "ShieldedEnv", "make_shielded_env", "make_shielded_quadrotor"]
