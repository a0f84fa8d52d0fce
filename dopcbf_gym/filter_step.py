"""The filtered step, written once: :func:`decide` before the plant moves, :func:`observe` after.

One filtered step is ``u_ref -> barrier terms (+ the fallback's row while the assumptions fail)
-> projection -> intervention -> plant -> observer update -> envelope monitor``. The three
paths that filter -- :class:`~dopcbf_gym.wrappers.SafetyFilter` (one env, floats),
:class:`~dopcbf_gym.vector.engine.BatchedACC` (``N`` envs, arrays) and the road study's
:func:`~dopcbf_gym.experiments.batch.simulate_batch` (``N`` roads, the paper's controller) --
call these two functions and, between them, step their own plant (the env's ``step`` or
:meth:`ACCModel.step`). Each formula lives in the bottom layer (:mod:`dopcbf_gym.barriers`,
:mod:`dopcbf_gym.qp`, :mod:`dopcbf_gym.observer`, :mod:`dopcbf_gym.envelope`); this module
only fixes their order. Floats or arrays with a leading batch axis throughout.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from dopcbf_gym.barriers import ACCBarrier, BarrierTerms, more_restrictive
from dopcbf_gym.envelope import EnvelopeMonitor, MonitorState
from dopcbf_gym.model import ArrayLike
from dopcbf_gym.observer import RoadGradeObserver
from dopcbf_gym.qp import project_1d

#: ``project(u_ref, a, b) -> (u, feasible, solve_time [s])``: the filter's QP
Projector = Callable[[ArrayLike, ArrayLike, ArrayLike], tuple[ArrayLike, ArrayLike, float]]


class Decision(NamedTuple):
    """What :func:`decide` found (floats, or arrays of shape ``(N,)``)."""

    u: ArrayLike  # the filter's solution [m/s^2]: what the plant is commanded
    feasible: ArrayLike  # the barrier row was satisfiable within the input bounds
    intervened: ArrayLike  # |u - u_ref| > tol
    terms: BarrierTerms  # the row the projection used (the layer's, or the tighter of it and the fallback's)
    fallback_active: ArrayLike  # the fallback's row was added (the assumptions did not hold)
    solve_time: float  # [s] the projection's wall time (0 for the closed form)


def closed_form(u_min: float, u_max: float) -> Projector:
    """The one-input projection in closed form (:func:`~dopcbf_gym.qp.project_1d`) as a :data:`Projector`."""

    def project(u_ref, a, b):
        u, feasible = project_1d(u_ref, a, b, u_min, u_max)
        return u, feasible, 0.0

    return project


def decide(
    layer: str,
    barrier: ACCBarrier,
    fallback: ACCBarrier | None,
    D: ArrayLike,
    v: ArrayLike,
    v_lead: ArrayLike,
    d_hat: ArrayLike,
    u_ref: ArrayLike,
    hold: ArrayLike,
    project: Projector,
    tol: float,
) -> Decision:
    """Barrier terms at the measured ``(D, v, v_lead)`` and estimate ``d_hat``, then the projection of ``u_ref``.

    ``layer == "none"`` projects nothing (the terms are still evaluated and reported), except
    where a ``fallback`` acts: while ``hold`` is False its row is added to the layer's
    (:func:`~dopcbf_gym.barriers.more_restrictive`) and projected on.
    """
    terms = barrier.terms(D, v, v_lead, d_hat)
    batch = isinstance(terms.a, np.ndarray)
    if batch:
        fb = np.zeros(np.shape(terms.a), dtype=bool) if fallback is None else ~np.asarray(hold, dtype=bool)
        if fb.any():
            both = more_restrictive(terms, fallback.terms(D, v, v_lead, d_hat))
            terms = BarrierTerms(*(np.where(fb, x, y) for x, y in zip(both, terms, strict=True)))
        if layer == "none":
            u, feasible, solve_time = u_ref, terms.a * u_ref >= terms.b, 0.0
            if fb.any():
                u_p, ok_p, solve_time = project(u_ref, terms.a, terms.b)
                u, feasible = np.where(fb, u_p, u_ref), np.where(fb, ok_p, feasible)
        else:
            u, feasible, solve_time = project(u_ref, terms.a, terms.b)
        return Decision(u, feasible, np.abs(u - u_ref) > tol, terms, fb, solve_time)
    fb = fallback is not None and not hold
    if fb:
        terms = more_restrictive(terms, fallback.terms(D, v, v_lead, d_hat))
    if layer == "none" and not fb:
        u, feasible, solve_time = u_ref, bool(terms.a * u_ref >= terms.b), 0.0
    else:
        u, feasible, solve_time = project(u_ref, terms.a, terms.b)
        u, feasible = float(u), bool(feasible)
    return Decision(u, feasible, abs(u - u_ref) > tol, terms, fb, solve_time)


def observe(
    observer: RoadGradeObserver,
    monitor: EnvelopeMonitor | None,
    mon: MonitorState | None,
    u: ArrayLike,
    v_new: ArrayLike,
    road_ok: ArrayLike,
) -> tuple[MonitorState | None, ArrayLike]:
    """After the plant moved: advance the observer with the applied ``u`` [m/s^2] and the measured
    ``v_new`` [m/s], then the envelope monitor. Returns the monitor's state and ``assumptions_hold``.

    ``monitor=None`` skips the monitor (the road study, which does not report it): ``(None, road_ok)``.
    """
    v_prev = observer.v
    observer.update(u, v_new)
    if monitor is None:
        return None, road_ok
    mon, flags = monitor.step(mon, v_prev, v_new, u)
    if isinstance(flags.hold, np.ndarray):
        return mon, flags.hold & road_ok
    return mon, bool(flags.hold) and bool(road_ok)


__all__ = ["Decision", "Projector", "closed_form", "decide", "observe"]
