"""``GradedACCVectorEnv``: the native batched ``gymnasium.vector.VectorEnv`` of the graded-road ACC env."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from dopcbf_gym import _validate as V
from dopcbf_gym import kernel as K
from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.graded_acc import GradedACCEnv
from dopcbf_gym.filter import FilterConfig
from dopcbf_gym.vector.base import LazyInfo, RowsVectorEnv
from dopcbf_gym.vector.engine import BatchedACC, filter_config

#: the info's float and flag entries, by key (top level, ``reward_terms``, ``safety_filter``; lean)
_TOP_F = {
    k: getattr(K, n)
    for k, n in (
        ("cost", "COST"),
        ("h_true", "H_TRUE"),
        ("theta", "THETA"),
        ("D", "D_"),
        ("v", "V_"),
        ("v_lead", "V_LEAD"),
        ("s", "S_"),
        ("t", "T_"),
        ("u", "U_"),
        ("jerk", "JERK"),
        ("headway", "HEADWAY"),
    )
}
_TERMS = {"efficiency": K.EFFICIENCY, "jerk": K.JERK_TERM, "collision": K.COLLISION_TERM, "alive": K.ALIVE_TERM}
_SF_F = {
    "disturbance_rate": K.RATE,
    "u_agent": K.U_AGENT,
    "u_applied": K.U_FILTER,
    "h": K.H_,
    "iota": K.IOTA,
    "d_hat": K.D_HAT,
    "error_bound": K.ERROR_BOUND,
}
_SF_B = {
    "assumptions_hold": K.HOLD,
    "declared_in_envelope": K.DECLARED,
    "intervened": K.INTERVENED,
    "feasible": K.FEASIBLE,
}
_LEAN_F = {"cost": K.COST, "h_true": K.H_TRUE, "jerk": K.JERK}


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class GradedACCVectorEnv(RowsVectorEnv):
    """``num_envs`` graded-road ACC envs (optionally behind the safety filter) stepped as numpy arrays.

    Equivalent, step by step, to ``num_envs`` copies of ``gym.make("dopcbf_gym/GradedACC-v0")``
    (each wrapped in :class:`~dopcbf_gym.wrappers.SafetyFilter` when `layer` is set) in a
    :class:`gymnasium.vector.SyncVectorEnv`, seeded ``seed + i``; only faster.
    Made by ``gym.make_vec("dopcbf_gym/GradedACC-v0", num_envs=N, vectorization_mode="vector_entry_point", ...)``.

    ## Parameters
    `num_envs`; `safety`: the filter (a :class:`~dopcbf_gym.filter.FilterConfig` or dict), and/or its
    fields as keywords: `layer` (`None`, the default: no filter, no observer; or `"dopcbf"`,
    `"docbf"`, `"cbf"`, `"robust"`, `"none"`), `gains`, `envelope`, `fallback`, `solver`
    (`"closed_form"` default, `"osqp"` the reference), `model`, `intervention_penalty`, ...;
    `max_episode_steps` (default 1000 = 100 s; `None`: no limit); `autoreset_mode`: `"NextStep"`
    (default, Gymnasium's), `"SameStep"` or `"Disabled"`; `config` or the remaining keyword
    arguments: the scalar env's :class:`GradedACCConfig` keys (`dt` [s], `road`, `leader`,
    `reward`, `initial_gap` [m], ...).

    ## Spaces
    `single_action_space = Box(-1, 1, (1,))`, `action_space` its batch `(N, 1)`;
    observations `(N, 5)` float32 `[D [m], v [m/s], v_lead - v [m/s], headway [s], closing rate [1/s]]`.

    ## Autoreset (`NextStep`)
    A sub-env that terminated (collision) or was truncated (`max_episode_steps`) is reset on
    the next `step`, whose action for it is ignored; that step returns its reset observation,
    reward 0, `terminated = truncated = False` and its reset info.
    `SameStep`: reset within the step; the final observation is in `info["final_obs"]`
    (object array) and the final info in `info["final_info"]` (masks = done rows).

    ## Seeding
    `reset(seed=s)` seeds sub-env `i` with `s + i` (or a list of seeds): each sub-env owns a
    `GradedACCEnv` that draws its random road and leader schedule at every reset, exactly as
    the scalar env does; autoresets continue each sub-env's own generator.

    ## Info
    A dict of arrays with `_key` masks (Gymnasium's vector convention), the scalar env's keys:
    `cost`, `h_true` [m], `collision`, `theta` [rad], `d` [m/s^2], `D`, `v`, `v_lead`, `s`, `t`,
    `u` [m/s^2], `jerk` [m/s^3], `headway` [s], `leader`, `reward_terms` {`efficiency`, `jerk`, `collision`, `alive`}; with a filter
    `safety_filter` {`layer`, `action_agent` (N, 1), `action_applied` (N, 1), `u_agent`,
    `u_applied` [m/s^2], `intervened`, `feasible`, `h` [m], `iota`, `d_hat` [m/s^2],
    `theta_hat` [rad], `error_bound` [m/s^2], `solve_time` (NaN: not timed), `active_layer`,
    `assumptions_hold`, `declared_in_envelope`, `disturbance_rate` [m/s^3], `certified`}. On a row's reset step the agent/applied actions,
    `h` and `iota` are NaN (the scalar wrapper reports None/NaN there).
    `info="lean"` keeps only `cost`, `h_true`, `collision`, `jerk` and `safety_filter`
    {`intervened`}: what the SB3 adapter reads.

    ## Speed
    The kernel writes observations, rewards, flags and every info entry straight into preallocated arrays
    (:func:`~dopcbf_gym.kernel.buffers`); a step copies them (three array copies, whatever the number of
    keys) and hands out views of the copies in a dict whose layout (keys, `_key` masks, constant entries)
    is built once. What a step returns is never changed by later steps.
    """

    def __init__(
        self,
        num_envs: int = 1,
        safety: FilterConfig | dict[str, Any] | None = None,
        max_episode_steps: int | None = 1000,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        config: GradedACCConfig | dict[str, Any] | None = None,
        env_preset: str | None = None,
        info: str = "full",
        **kwargs: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"GradedACCVectorEnv does not render; got render_mode={render_mode!r}")
        super().__init__(num_envs, max_episode_steps, autoreset_mode)
        self.info_mode = V.choice("info", info, ("full", "lean"))
        filter_kw, env_kwargs = FilterConfig.split(kwargs)
        self.config = GradedACCConfig.build(config, env_preset, **env_kwargs)
        self.safety = filter_config(safety, filter_kw)
        self.layer = None if self.safety is None else self.safety.layer
        # one scalar env per sub-env: it owns the sub-env's np_random and draws its roads,
        # initial state and leader schedule at reset (one source of truth for resets)
        self._envs = [GradedACCEnv(config=self.config) for _ in range(self.num_envs)]
        self.engine = BatchedACC(self.num_envs, self.config, self.safety, max_steps=self.max_episode_steps)
        self.single_action_space = self._envs[0].action_space
        self.single_observation_space = self._envs[0].observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._pending: np.ndarray | None = None  # rows done in the last step, not reset yet
        if self.info_mode == "full":
            self._layout()

    def _layout(self) -> None:
        """What every info shares, built once: a maker of each entry from what a step reported, ``src =
        (F, B, C, mask)`` (copies of the kernel's arrays and the ``_key`` mask), for :class:`LazyInfo` (the full
        info; the lean one is :meth:`_lean_info`)."""
        n, eng = self.num_envs, self.engine
        flt = eng.filter

        def rows(idx: dict[str, int], part: int) -> dict[str, Any]:
            return {k: (lambda src, i=i: src[part][i]) for k, i in idx.items()}

        def masked(layout: dict[str, Any]) -> dict[str, Any]:
            return {**layout, **{f"_{k}": (lambda src: src[3]) for k in layout}}

        top = rows(_TOP_F, 0) | rows({"collision": K.COLLISION}, 1)
        terms = rows(_TERMS, 0)
        top["d"] = lambda src: eng.plant.disturbance(src[0][K.THETA])
        top["leader"] = lambda src: np.array([*eng.leader_kinds, ""], dtype=object)[src[2][K.LEADER]]
        sf: dict[str, Any] = {}
        if flt is not None:
            const = {
                "layer": _frozen(np.full(n, flt.layer, dtype=object)),
                "certified": _frozen(np.full(n, flt.certified)),
                "solve_time": _frozen(np.full(n, np.nan)),
            }
            barriers = np.array([*flt.module.BARRIERS, None], dtype=object)  # code -1: none (no decision)
            sf = rows(_SF_F, 0) | rows(_SF_B, 1) | {k: (lambda src, v=v: v) for k, v in const.items()}
            if flt.fallback is None:
                sf["active_layer"] = lambda src: const["layer"]
            else:
                sf["active_layer"] = lambda src: np.where(src[1][K.FALLBACK_ACTIVE], flt.fallback, const["layer"])
            sf["action_agent"] = lambda src: src[0][K.ACTION_AGENT][:, None]
            sf["action_applied"] = lambda src: src[0][K.ACTION_APPLIED][:, None]
            sf["barrier"] = lambda src: barriers[src[2][K.BARRIER]]
            for key in flt.system.info_extras(np.zeros((n, flt.l)), flt.setup):
                sf[key] = lambda src, key=key: flt.system.info_extras(src[0][K.D_HAT][:, None], flt.setup)[key]
        self._layouts: dict[bool, dict[str, Any]] = {}
        for with_masks in (False, True):
            wrap = masked if with_masks else (lambda layout: layout)
            lay_terms, lay_sf = wrap(terms), wrap(sf)
            lay = dict(top)
            lay["reward_terms"] = lambda src, lt=lay_terms: LazyInfo(lt, src)
            if flt is not None:
                lay["safety_filter"] = lambda src, ls=lay_sf: LazyInfo(ls, src)
            self._layouts[with_masks] = wrap(lay)

    # --- the rows (RowsVectorEnv) ----------------------------------------------------------
    def _reset_rows(self, index: np.ndarray, seeds, options) -> None:
        D, v, vl, roads, plans = [], [], [], [], []
        for i, sd in zip(index.tolist(), seeds, strict=True):
            env = self._envs[i]
            env.draw_episode(seed=sd, options=options)
            D.append(env.D)
            v.append(env.v)
            vl.append(env.v_lead)
            roads.append(env.road)
            plans.append(env.plan)
        self.engine.set_rows(index, np.array(D), np.array(v), np.array(vl), roads, plans)
        if self._pending is not None:  # (np.isin costs some 50 us; these are a few rows)
            restarted = set(index.tolist())
            left = [i for i in self._pending.tolist() if i not in restarted]
            self._pending = np.array(left, dtype=np.int64) if left else None

    def _step_rows(self, actions: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        raise NotImplementedError("GradedACCVectorEnv steps in step()")  # pragma: no cover

    def _observation(self) -> np.ndarray:
        return self.engine.observation()

    # --- the Gymnasium API: one step ---------------------------------------------------------
    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One kernel call for every row; the autoreset of the mode (see :class:`RowsVectorEnv`)."""
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        n, eng, mode = self.num_envs, self.engine, self.autoreset_mode
        a = np.ascontiguousarray(actions, dtype=np.float64)
        if a.shape != (n, 1) and a.shape != (n,):
            raise ValueError(f"actions must have shape {(n, 1)}, got shape {a.shape}")
        pending = self._pending
        if pending is not None and mode == AutoresetMode.DISABLED:
            raise RuntimeError(
                f"sub-envs {pending.tolist()} are done; with autoreset disabled "
                "reset them with reset(options={'reset_mask': ...}) before stepping"
            )
        done = eng.advance(a)  # rows pending a NextStep autoreset are not stepped: their action is ignored
        if pending is not None:
            self._restart(pending, [None] * len(pending), None)
        extra: dict[str, Any] = {}
        step_out: tuple[np.ndarray, np.ndarray] | None = None  # SameStep: the step's reward and flags, before the reset
        self._pending = None
        if done:
            idx = np.flatnonzero(eng.B[K.TERMINATED] | eng.B[K.TRUNCATED])
            if mode == AutoresetMode.SAME_STEP:
                mask = np.zeros(n, dtype=bool)
                mask[idx] = True
                final_obs = np.full(n, None, dtype=object)
                final_obs[idx] = list(eng.OB[idx].copy())
                final_info, F0, B0 = self._full_info(mask)
                step_out = F0, B0
                self._restart(idx, [None] * len(idx), None)
                extra = {
                    "final_obs": final_obs,
                    "_final_obs": mask,
                    "final_info": final_info,
                    "_final_info": mask.copy(),
                }
            else:
                self._pending = idx
                if mode == AutoresetMode.NEXT_STEP:
                    eng.rows["pending"][idx] = True
        info, F, B = self._full_info(self._all)
        if extra:
            info.update(extra)
        if step_out is not None:
            F, B = step_out
        return eng.OB.copy(), F[K.REWARD], B[K.TERMINATED], B[K.TRUNCATED], info

    # --- info ----------------------------------------------------------------------------
    def _reset_info(self, index: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
        """The info of a reset, as a step's (made when read, the masks in its layout): the reset rows' entries are
        their reset values, the others' their last step's."""
        return self._full_info(mask)[0]

    def _full_info(self, mask: np.ndarray | None) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
        """The info of the kernel's last report (a copy; a :class:`LazyInfo`), with ``mask`` as every ``_key``
        mask (``None``: no masks); also the copied float and flag arrays."""
        eng = self.engine
        F, B = eng.F.copy(), eng.B.copy()
        if self.info_mode == "lean":
            return self._lean_info(F, B, mask), F, B
        return LazyInfo(self._layouts[mask is not None], (F, B, eng.C.copy(), mask)), F, B

    def _lean_info(self, F: np.ndarray, B: np.ndarray, mask: np.ndarray | None) -> dict[str, Any]:
        """The lean info, a plain dict of views of the copies ``F``, ``B`` (a handful of keys: made at once, with
        no lookups through a layout, for the SB3 adapter that reads every one of them each step)."""
        info: dict[str, Any] = {k: F[i] for k, i in _LEAN_F.items()}
        info["collision"] = B[K.COLLISION]
        if self.layer is not None:
            sf = info["safety_filter"] = {"intervened": B[K.INTERVENED]}
            if mask is not None:
                sf["_intervened"] = mask
        if mask is not None:
            info.update({f"_{k}": mask for k in list(info)})
        return info

    def sub_env(self, i: int) -> GradedACCEnv:
        return self._envs[i]

    def close_extras(self, **kwargs: Any) -> None:
        for env in self._envs:
            env.close()


def make_graded_acc_vector_env(num_envs: int = 1, **kwargs: Any) -> GradedACCVectorEnv:
    """Same as ``GradedACCVectorEnv(num_envs, **kwargs)`` (a plain function entry point)."""
    return GradedACCVectorEnv(num_envs=num_envs, **kwargs)


__all__ = ["GradedACCVectorEnv", "make_graded_acc_vector_env"]
