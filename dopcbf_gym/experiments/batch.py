"""The same experiment as :func:`dopcbf_gym.experiments.runner.run_experiment`, on ``N`` roads at once.

A small loop over time on arrays with a leading road axis: the paper's nominal controller
(:func:`clf_unconstrained`, bounded), the filter's step (:func:`~dopcbf_gym.filter_step.decide`
and :func:`~dopcbf_gym.filter_step.observe`, as the wrapper and the batched engine), the
plant (:meth:`ACCModel.step`, RK4 on :meth:`RoadBatch.grade`), :func:`true_barrier` and
:func:`reward_terms`. The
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

from dopcbf_gym.agents.nominal import clf_unconstrained
from dopcbf_gym.barriers import ACCBarrier, CBFGains, true_barrier
from dopcbf_gym.envs.rewards import RewardConfig, reward_terms
from dopcbf_gym.experiments.runner import ExperimentConfig, effective_gains
from dopcbf_gym.filter_step import closed_form, decide, observe
from dopcbf_gym.model import ACCModel
from dopcbf_gym.observer import RoadGradeObserver, theta_from_disturbance
from dopcbf_gym.roads import RoadBatch, RoadProfile
from dopcbf_gym.rollout import Trajectory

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
        raise ValueError("simulate_batch needs a safety layer (cbf, docbf, dopcbf, robust), got 'none'")
    batch = roads if isinstance(roads, RoadBatch) else RoadBatch(roads)
    if gains is None:  # one set of gains for the batch: the preset's for its fastest-changing road
        worst = max(batch.roads, key=lambda r: r.max_grade_rate)
        gains = effective_gains(cfg.gains, cfg.preset, worst, cfg.v_max, cfg.params.g)
    model = ACCModel(cfg.params)
    p = model.params
    barrier = ACCBarrier(cfg.layer, model, gains)
    informed = barrier.uses_observer
    n, steps, dt = batch.n, cfg.steps, cfg.dt
    u_min, u_max = float(p.u_min), float(p.u_max)
    D = np.full(n, float(cfg.initial_gap))
    v = np.full(n, float(cfg.initial_speed))
    s = np.zeros(n)
    v_lead = np.full(n, float(cfg.leader_speed))
    observer = RoadGradeObserver(model, gains.observer_gain, dt, omega=gains.omega, kappa_max=gains.kappa_max)
    observer.reset(v)
    project = closed_form(u_min, u_max)
    zero = np.zeros(n)

    names = CORE + (EXTRA if full else ())
    rec = {k: np.empty((n, steps)) for k in names}
    intervened = np.empty((n, steps), dtype=bool)
    feasible = np.empty((n, steps), dtype=bool)
    for k in range(steps):
        # the paper's nominal controller (CLF minimiser, bounded), then the filter's step
        u_nom = np.clip(clf_unconstrained(v, observer.d_hat if informed else zero, model, cfg.clf), u_min, u_max)
        dec = decide(cfg.layer, barrier, None, D, v, v_lead, observer.d_hat, u_nom, True, project, 1e-6)
        u, terms = dec.u, dec.terms
        D, v, s, v_lead = model.step(D, v, s, v_lead, u, dt, batch.grade, cfg.substeps)
        observe(observer, None, None, u, v, True)
        d_hat = observer.d_hat
        theta = batch.grade(s)
        rec["D"][:, k] = D
        rec["v"][:, k] = v
        rec["u"][:, k] = u
        rec["h_true"][:, k] = true_barrier(D, v, theta, model)
        intervened[:, k] = dec.intervened
        feasible[:, k] = dec.feasible
        if full:
            rec["s"][:, k] = s
            rec["u_agent"][:, k] = u_nom
            rec["theta"][:, k] = theta
            rec["d_hat"][:, k] = d_hat
            rec["h"][:, k] = terms.h
            rec["iota"][:, k] = terms.iota

    t = dt * np.arange(1, steps + 1)
    solve_time = np.full(steps, math.nan)
    w = RewardConfig.paper().resolve(float(p.u_min), float(p.u_max), dt)  # as the runner's env (task "paper")
    out = []
    for i in range(n):
        hit = np.flatnonzero(rec["D"][i] <= 0.0)
        end = int(hit[0]) + 1 if len(hit) else steps
        data = {key: rec[key][i, :end] for key in names}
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
    """:func:`simulate_batch` then :func:`~dopcbf_gym.metrics.summarize` of each road (the study's summaries)."""
    from dopcbf_gym.metrics import summarize

    return [summarize(tr, cfg.warmup_s, g=cfg.params.g) for tr in simulate_batch(cfg, roads, gains=gains)]


__all__ = ["CORE", "EXTRA", "simulate_batch", "summarize_batch"]
