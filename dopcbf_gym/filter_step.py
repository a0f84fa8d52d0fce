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
from dataclasses import replace
from typing import Any, NamedTuple

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.barriers import ACCBarrier, BarrierTerms, CBFGains, more_restrictive
from dopcbf_gym.envelope import (
    FALLBACK_LAYERS,
    DesignEnvelope,
    EnvelopeMonitor,
    MonitorState,
    resolve_gains,
    warn_if_uncertified,
)
from dopcbf_gym.model import ACCModel, ArrayLike
from dopcbf_gym.observer import RoadGradeObserver
from dopcbf_gym.qp import project_1d

#: ``project(u_ref, a, b) -> (u, feasible, solve_time [s])``: the filter's QP
Projector = Callable[[ArrayLike, ArrayLike, ArrayLike], tuple[ArrayLike, ArrayLike, float]]


class FilterParts(NamedTuple):
    """One filter's fixed parts, built once by :func:`build_filter` (the wrapper and the engine alike)."""

    envelope: DesignEnvelope
    model: ACCModel  # the filter's model, with the envelope's theta_max
    gains: CBFGains
    certified: bool  # the gains cover the envelope
    barrier: ACCBarrier
    fallback: str | None
    fallback_barrier: ACCBarrier | None
    observer: RoadGradeObserver
    monitor: EnvelopeMonitor


def build_filter(
    layer: str,
    model: ACCModel,
    gains: CBFGains | dict[str, Any] | str | None,
    envelope: DesignEnvelope | dict[str, Any] | None,
    fallback: str | None,
    dt: float,
    discretization: str = "exact",
    who: str = "SafetyFilter",
    warn: bool = True,
) -> FilterParts:
    """Validate and build a filter's parts: the envelope (default: the model's ``theta_max``; its
    ``theta_max`` is the grade the barriers plan for), the gains (:func:`resolve_gains`; a warning
    when they do not cover the envelope, unless ``warn=False``), the layer's and the fallback's
    barriers, the observer and the envelope monitor."""
    if not isinstance(model, ACCModel):
        raise TypeError(f"model must be an ACCModel, got {type(model).__name__}")
    env = V.from_mapping(DesignEnvelope, DesignEnvelope.for_model(model) if envelope is None else envelope, "envelope")
    env.check_grip(model.params)
    if env.theta_max != model.params.theta_max:
        model = ACCModel(replace(model.params, theta_max=env.theta_max))
    g = model.params.g
    gains = resolve_gains(gains, env, g)
    certified = warn_if_uncertified(gains, env, g, who, stacklevel=4) if warn else True
    fallback = None if fallback is None else V.choice("fallback", fallback, FALLBACK_LAYERS)
    observer = RoadGradeObserver(
        model, gains.observer_gain, dt, omega=gains.omega, discretization=discretization, kappa_max=gains.kappa_max
    )
    return FilterParts(
        env,
        model,
        gains,
        certified,
        ACCBarrier("dopcbf" if layer == "none" else layer, model, gains),
        fallback,
        None if fallback is None else ACCBarrier(fallback, model, gains),
        observer,
        EnvelopeMonitor(env, model, dt, gains.observer_gain),
    )


def initial_hold(envelope: DesignEnvelope, road_ok: ArrayLike, v0: ArrayLike) -> ArrayLike:
    """``assumptions_hold`` at a reset: the declared road is inside and the speed ``v0`` [m/s] in range."""
    speed_ok = (v0 >= envelope.v_min) & (v0 <= envelope.v_max)
    return road_ok & speed_ok if isinstance(speed_ok, np.ndarray) else bool(road_ok) and bool(speed_ok)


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


__all__ = ["Decision", "FilterParts", "Projector", "build_filter", "closed_form", "decide", "initial_hold", "observe"]
