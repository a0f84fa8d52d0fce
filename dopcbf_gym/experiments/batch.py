"""The same experiment as :func:`dopcbf_gym.experiments.runner.run_experiment`, on ``N`` roads at once.

One call of the compiled kernel (:func:`dopcbf_gym.kernel.study_rows`, in parallel over the
roads): on each road, the paper's nominal controller (:func:`clf_minimiser`, bounded), the
filter's decision and observer (the wrapper's and the batched engine's formulas), the plant
(RK4 on the road's knots) and ``h_true``; the reward is :func:`reward_terms` on the records. The
recording convention is that of :func:`dopcbf_gym.rollout.rollout` (state after the step,
input applied during it, barrier at the decision), so each road's record is a
:class:`Trajectory` that :func:`dopcbf_gym.metrics.summarize` reads like any other. Roads are
cut at a collision, as the env terminates there. The tests cross-check this against the
scalar OSQP path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.rewards import RewardConfig, reward_terms
from dopcbf_gym.experiments.runner import ExperimentConfig, effective_gains
from dopcbf_gym.filter import EnvelopeWarning, Filter, FilterConfig
from dopcbf_gym.kernel import ROW, kernel_params, start_filter, study_rows
from dopcbf_gym.layers import PROJECTING_LAYERS
from dopcbf_gym.model import ACCModel
from dopcbf_gym.roads import RoadBatch, RoadProfile
from dopcbf_gym.rollout import Trajectory
from dopcbf_gym.systems.acc import ACCSystem, CBFGains, theta_from_disturbance

#: what the batch records per step (float unless noted); ``full=True`` adds :data:`EXTRA`
CORE = ("D", "v", "u", "h_true")
EXTRA = ("s", "u_agent", "theta", "d_hat", "h", "iota")


def simulate_batch(
    cfg: ExperimentConfig,
    roads: Sequence[RoadProfile] | RoadBatch,
    gains: CBFGains | None = None,
    full: bool = False,
) -> list[Trajectory]:
    """Run ``cfg`` (its ``layer``, ``dt``, horizon, gains, CLF) on every road; one trajectory each.

    ``gains`` overrides the preset's gains (default: :func:`effective_gains` of ``cfg.preset`` for
    the batch's fastest-changing road, which is the road's own on a batch of one). ``full`` records
    the extra columns :data:`EXTRA` as well (more memory: 8 bytes per road, step and column).
    Uses the closed-form QP (the same solution as OSQP, see the tests).
    """
    if not isinstance(cfg, ExperimentConfig):
        raise TypeError(f"cfg must be an ExperimentConfig, got {type(cfg).__name__}")
    if cfg.layer == "none":
        raise ValueError(f"simulate_batch needs a safety layer ({', '.join(PROJECTING_LAYERS)}), got 'none'")
    batch = roads if isinstance(roads, RoadBatch) else RoadBatch(roads)
    if gains is None:  # one set of gains for the batch: the preset's for its fastest-changing road
        worst = max(batch.roads, key=lambda r: r.max_grade_rate)
        gains = effective_gains(cfg.gains, cfg.preset, worst, cfg.v_max, cfg.params.g)
    model = ACCModel(cfg.params)
    p = model.params
    n, steps, dt = batch.n, cfg.steps, cfg.dt
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EnvelopeWarning)  # the study chooses its gains on purpose
        flt = Filter(
            ACCSystem.from_vehicle(model), FilterConfig(layer=cfg.layer, gains=gains, fallback=cfg.fallback), dt
        )
    env_cfg = GradedACCConfig(params=cfg.params, dt=dt, substeps=cfg.substeps, reward=RewardConfig.paper())
    # the monitor runs only where a fallback can act on its flags (the study does not report it otherwise)
    monitored = flt.fallback is not None
    params = kernel_params(env_cfg, flt, clf=cfg.clf, monitor=monitored)
    rows = np.zeros(n, ROW)
    rows["D"], rows["v"], rows["v_lead"] = cfg.initial_gap, cfg.initial_speed, cfg.leader_speed
    env = flt.setup.envelope
    declared = [not env.road_violations(*r.bounds()) for r in batch.roads] if monitored else True
    start_filter(rows, slice(None), flt, cfg.initial_speed, declared)
    if not monitored:
        rows["hold"] = rows["road_ok"] = True
    rows["lead_n"], rows["lead_max"] = 1, np.inf
    names = CORE + (EXTRA if full else ())
    rec = np.empty((n, steps, 4))
    flags = np.empty((n, steps, 2), dtype=bool)
    extra = np.empty((n, steps, len(EXTRA)) if full else (n, 1, len(EXTRA)))
    study_rows(rows, params, flt.P, flt.PM, batch.tables(), steps, rec, flags, extra, full)
    columns = {name: rec[:, :, k] for k, name in enumerate(CORE)}
    if full:
        columns.update({name: extra[:, :, k] for k, name in enumerate(EXTRA)})
    intervened, feasible = flags[:, :, 0], flags[:, :, 1]

    t = dt * np.arange(1, steps + 1)
    solve_time = np.full(steps, math.nan)
    w = RewardConfig.paper().resolve(float(p.u_min), float(p.u_max), dt)  # as the runner's env (env preset "paper")
    out = []
    for i in range(n):
        hit = np.flatnonzero(columns["D"][i] <= 0.0)
        end = int(hit[0]) + 1 if len(hit) else steps
        data = {key: columns[key][i, :end] for key in names}
        data["t"] = t[:end]
        data["intervened"] = intervened[i, :end]
        data["feasible"] = feasible[i, :end]
        data["solve_time"] = solve_time[:end]
        u_i = data["u"]
        u_prev = np.concatenate([[0.0], u_i[:-1]])
        collided = np.zeros(end)
        collided[-1] = float(len(hit) > 0)
        data["reward"] = reward_terms(data["D"], data["v"], u_i, u_prev, dt, collided, cfg.clf.v_ref, w)[0]
        if full:
            data["theta_hat"] = theta_from_disturbance(data["d_hat"], p.g, p.theta_max)
        out.append(Trajectory(dt, cfg.clf.v_ref, data, collided=bool(len(hit)), terminated=bool(len(hit))))
    return out


def summarize_batch(cfg: ExperimentConfig, roads: Sequence[RoadProfile] | RoadBatch, gains: CBFGains | None = None):
    """:func:`simulate_batch` then :func:`~dopcbf_gym.metrics.summarize` of each road (the study's summaries).

    The summaries are computed by :func:`~dopcbf_gym.metrics.summarize_many` (the same code and dicts,
    scratch buffers shared by the roads).
    """
    from dopcbf_gym.metrics import summarize_many

    return summarize_many(simulate_batch(cfg, roads, gains=gains), cfg.warmup_s, g=cfg.params.g)


__all__ = ["CORE", "EXTRA", "simulate_batch", "summarize_batch"]
