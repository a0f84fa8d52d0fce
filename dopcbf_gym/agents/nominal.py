"""The paper's nominal cruise controller: a CLF-CBF quadratic program.

Decision variables ``(u, slack)``; with ``V = (v - v_r)^2``::

    minimise   u^2 + p slack^2
    subject to dV/dv (f_v(v) + u + d_hat) <= -gamma V + slack        (CLF, soft)
               a u >= b                                               (the layer's CBF row, hard)
               u_min <= u <= u_max

``a``, ``b`` come from the ACC's derived filter (:meth:`dopcbf_gym.filter.Filter.rows`, no second
copy of the barrier maths); ``f_v`` from :class:`dopcbf_gym.model.ACCModel`.

**Closed form.** For a given ``u`` the best slack is ``max(0, w u + c)`` with ``w = dV/dv =
2 (v - v_r)`` and ``c = w (f_v + d_hat) + gamma V``, so the QP is the one-dimensional convex
piecewise-quadratic problem ``min_u u^2 + p max(0, w u + c)^2`` on the interval that the CBF
row and the bounds leave. Its unconstrained minimiser is ``0`` if ``c <= 0`` and
``-p w c / (1 + p w^2)`` otherwise (:func:`clf_unconstrained`), and a convex function of one
variable is minimised on an interval by clipping: the solution is
``project_1d(clf_unconstrained(...), a, b, u_min, u_max)`` (:func:`clf_cbf_closed_form`).
The same clip is what :class:`~dopcbf_gym.wrappers.SafetyFilter` does to its nominal input,
so **the CLF-only controller behind the filter gives exactly the joint CLF-CBF-QP's input**
(same ``d_hat``); the tests check both facts against OSQP.

Parameters (:class:`CLFParams`):

| field | unit | meaning |
| --- | --- | --- |
| `v_ref` | m/s | cruise speed `v_r` |
| `gamma` | 1/s | CLF rate: `dV/dt <= -gamma V` (speed error decays at `gamma/2`) |
| `p` | s^2/m^2 | weight of the CLF slack (`slack` is in m^2/s^3) |

The paper lists ``gamma = 0.006`` without units or a slack weight; with ``u`` an
acceleration that is a 330 s time constant and, with ``p = 1``, a steady speed deficit
``e = (q / (2 p gamma))^(1/3)`` of several m/s (``q = -(f_v + d)`` the acceleration that
holds the speed). The shipped defaults ``gamma = 1 1/s``, ``p = 1000 s^2/m^2`` give a 2 s
time constant and ``e`` of about 0.06 m/s on flat road and 0.1 m/s on 0.15 rad inclines (see
``docs/reproduction.md`` and the tests).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import FloatOrArray
from dopcbf_gym.clf import clf_minimiser, clf_row
from dopcbf_gym.filter import SOLVERS, Filter, FilterConfig
from dopcbf_gym.interface import piecewise_accel_to_action
from dopcbf_gym.layer_sets import ESTIMATE_LAYERS
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.model import ACCModel
from dopcbf_gym.qp import make_osqp, project_1d, reset_osqp
from dopcbf_gym.systems.acc import ACCSystem, CBFGains


@dataclass(frozen=True)
class CLFParams:
    """Cruise objective of the nominal controller (see the module docstring for units)."""

    v_ref: float = 25.0
    gamma: float = 1.0
    p: float = 1000.0

    def __post_init__(self) -> None:
        for name in ("v_ref", "gamma", "p"):
            object.__setattr__(self, name, V.positive(name, getattr(self, name)))


def clf_terms(v: FloatOrArray, d_hat: FloatOrArray, model: ACCModel, clf: CLFParams):
    """:func:`clf_row` with the model's drag and the CLF's parameters."""
    return clf_row(v, d_hat, model.drag_per_mass, clf.v_ref, clf.gamma)


def clf_unconstrained(v: FloatOrArray, d_hat: FloatOrArray, model: ACCModel, clf: CLFParams) -> FloatOrArray:
    """:func:`clf_minimiser` with the model's drag and the CLF's parameters (scalar or batch)."""
    return clf_minimiser(v, d_hat, model.drag_per_mass, clf.v_ref, clf.gamma, clf.p)


def clf_cbf_closed_form(v, d_hat, a, b, model: ACCModel, clf: CLFParams, u_min: float, u_max: float):
    """Closed-form CLF-CBF-QP: ``(u, feasible)`` for the CBF row ``a u >= b`` (scalar or batch).

    ``a = 0, b = -1`` (a row that always holds) gives the CLF-only controller. Infeasible CBF
    rows give ``u_min`` and ``feasible=False``, as the filter does.
    """
    return project_1d(clf_unconstrained(v, d_hat, model, clf), a, b, u_min, u_max)


class CLFCBFQP:
    """The CLF-CBF-QP with OSQP, set up once and updated (and warm-started) each call.

    Rows: CLF ``w u - slack <= -c``; CBF ``a u >= b`` (both normalised to unit norm); bound
    ``u_min <= u <= u_max``. Returns ``(u, slack, feasible)``; infeasible -> ``(u_min, nan, False)``.
    """

    def __init__(self, clf: CLFParams, u_min: float, u_max: float, eps: float = 1e-10, max_iter: int = 20000):
        self.clf = clf
        self.u_min, self.u_max = float(u_min), float(u_max)
        # objective 1/2 x^T P x with P = diag(2, 2p) -> u^2 + p slack^2
        P = sp.csc_matrix(np.diag([2.0, 2.0 * clf.p]))
        # CSC with a fixed pattern: column u has rows (CLF, CBF, bound), column slack has (CLF)
        self._Ax = np.array([1.0, 1.0, 1.0, -1.0])
        A = sp.csc_matrix((self._Ax.copy(), np.array([0, 1, 2, 0]), np.array([0, 3, 4])), shape=(3, 2))
        self._l = np.array([-np.inf, 0.0, self.u_min])
        self._u = np.array([0.0, np.inf, self.u_max])
        self._solver = make_osqp(P, np.zeros(2), A, self._l.copy(), self._u.copy(), eps=eps, max_iter=max_iter)

    def reset(self) -> None:
        reset_osqp(self._solver, 2, 3)

    def solve(self, w: float, c: float, a: float, b: float) -> tuple[float, float, bool]:
        if a == 0.0 and b > 0.0:
            return self.u_min, math.nan, False
        nc = math.sqrt(w * w + 1.0)
        na = abs(a) if a != 0.0 else 1.0
        Ax = self._Ax
        Ax[0], Ax[1], Ax[3] = w / nc, a / na, -1.0 / nc
        self._u[0] = -c / nc
        self._l[1] = b / na
        s = self._solver
        s.update(Ax=Ax, l=self._l, u=self._u)
        res = s.solve(raise_error=False)
        status = res.info.status
        if status in ("primal infeasible", "primal infeasible inaccurate"):
            return self.u_min, math.nan, False
        if status not in ("solved", "solved inaccurate"):
            raise RuntimeError(f"OSQP failed on the CLF-CBF-QP: status {status!r}")
        u = min(max(float(res.x[0]), self.u_min), self.u_max)
        return u, float(res.x[1]), True


class NominalController:
    """The paper's CLF-CBF-QP cruise controller as a policy (observation in, action out).

    ## Call shape
    ``controller(obs) -> action``: ``obs = [D [m], v [m/s], v_lead - v [m/s]]`` (the
    :class:`~dopcbf_gym.envs.GradedACCEnv` observation), ``action`` of shape ``(1,)`` in
    ``[-1, 1]`` (piecewise map of ``[u_min, u_max]``, float64 so that the map is exact).
    ``reset()`` starts an episode (:func:`dopcbf_gym.rollout.rollout` calls it). ``last`` holds the last decision (``u``, ``slack``,
    ``feasible``, ``h``, ``d_hat``).

    ## Layers
    ``layer`` a projecting layer (:data:`~dopcbf_gym.layers.PROJECTING_LAYERS`) puts that barrier's row in the QP
    (the paper's controllers); ``layer="none"`` is the CLF-only controller, the nominal source
    for :class:`~dopcbf_gym.wrappers.SafetyFilter` (the filter then adds the barrier).

    ## Disturbance estimate
    By default the controller keeps its own :class:`RoadGradeObserver`, fed from the measured
    speed and its own last command (right when nobody modifies the command). Pass
    ``d_hat_source`` (a callable returning ``d_hat`` [m/s^2]), e.g. the filter's observer,
    to use another estimate, or ``use_observer=False`` to assume ``d_hat = 0`` (the default
    for the layers outside :data:`~dopcbf_gym.layer_sets.ESTIMATE_LAYERS`, e.g. ``cbf`` and ``robust``,
    which have no disturbance knowledge). ``state_source`` (a callable returning ``(D, v, v_lead)``)
    replaces the float32 observation by exact measurements.

    ## Parameters
    ``clf``: :class:`CLFParams` (``v_ref`` [m/s], ``gamma`` [1/s], ``p`` [s^2/m^2]);
    ``gains``: :class:`CBFGains`; ``dt`` [s]: the control period (for the observer);
    ``solver``: ``"osqp"`` or ``"closed_form"`` (same solution).
    """

    def __init__(
        self,
        model: ACCModel | None = None,
        clf: CLFParams | dict | None = None,
        layer: str = "none",
        gains: CBFGains | dict | None = None,
        dt: float = 0.1,
        solver: str = "osqp",
        use_observer: bool | None = None,
        d_hat_source: Callable[[], float] | None = None,
        state_source: Callable[[], tuple[float, float, float]] | None = None,
    ) -> None:
        self.model = ACCModel() if model is None else model
        if not isinstance(self.model, ACCModel):
            raise TypeError(f"model must be an ACCModel, got {type(self.model).__name__}")
        self.clf = V.from_mapping(CLFParams, clf, "clf")
        self.layer = V.choice("layer", layer, LAYERS)
        self.gains = V.from_mapping(CBFGains, gains, "gains")
        self.solver = V.choice("solver", solver, SOLVERS)
        self.dt = V.positive("dt", dt)
        if d_hat_source is not None and not callable(d_hat_source):
            raise TypeError("d_hat_source must be callable")
        if state_source is not None and not callable(state_source):
            raise TypeError("state_source must be callable")
        # the layer's rows and the controller's own observer: the ACC's derived filter (the gains as given)
        import warnings

        from dopcbf_gym.filter import EnvelopeWarning

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EnvelopeWarning)  # the controller reports no certificate
            self.filter = Filter(
                ACCSystem.from_vehicle(self.model),
                FilterConfig(layer=self.layer, gains=self.gains, fallback=None),
                self.dt,
            )
        self._observer = self.filter.new_rows(1)
        if use_observer is None:
            use_observer = self.layer in ESTIMATE_LAYERS
        self.use_observer = bool(use_observer)
        self.d_hat_source = d_hat_source
        self.state_source = state_source
        p = self.model.params
        self.u_min, self.u_max = p.accel_bounds
        self._qp = CLFCBFQP(self.clf, self.u_min, self.u_max) if self.solver == "osqp" else None
        self._fresh = True
        self._u_last = 0.0
        self.last: dict = {}

    @classmethod
    def behind(cls, safety_filter, clf: CLFParams | dict | None = None) -> NominalController:
        """The CLF-only nominal for a :class:`~dopcbf_gym.wrappers.SafetyFilter` of the ACC, wired to it.

        Reads the exact measurements of the filtered env and, for the layers that use the estimate
        (:data:`~dopcbf_gym.layer_sets.ESTIMATE_LAYERS`), the filter's ``d_hat``; the others get ``d_hat = 0``
        (no disturbance knowledge). The pair computes the paper's joint CLF-CBF-QP of the filter's layer.
        """
        iface = safety_filter.iface
        flt = safety_filter.filter
        informed = safety_filter.layer in ESTIMATE_LAYERS
        v = flt.setup.values
        return cls(
            ACCModel(_vehicle(v)),
            clf,
            layer="none",
            gains=flt.setup.extra["cbf_gains"],
            dt=iface.control_period,
            solver="closed_form",
            use_observer=informed,
            d_hat_source=(lambda: float(safety_filter.d_hat[0])) if informed else None,
            state_source=lambda: tuple(iface.safety_state()),
        )

    def reset(self) -> None:
        self._fresh = True
        self._u_last = 0.0
        if self._qp is not None:
            self._qp.reset()

    @property
    def d_hat(self) -> float:
        """The controller's own observer's estimate now [m/s^2] (not used with ``use_observer=False`` or a
        ``d_hat_source``)."""
        return float(self._observer.d_hat[0, 0])

    def _d_hat(self, x: np.ndarray) -> float:
        if not self.use_observer:
            return 0.0
        if self.d_hat_source is not None:
            return float(self.d_hat_source())
        if self._fresh:
            self._observer.reset(0, x[None])
        else:
            self._observer.observe(x[None], np.array([[self._u_last]]), check=False)
        return float(self._observer.d_hat[0, 0])

    def accel(self, D: float, v: float, v_lead: float) -> float:
        """The commanded acceleration [m/s^2] at the measured state (advances the observer)."""
        x = np.array([D, v, v_lead])
        d_hat = self._d_hat(x)
        self._fresh = False
        if self.layer == "none":
            a, b, h = 0.0, -1.0, math.nan
        else:
            t = self.filter.rows(self.layer, x, [d_hat])[0]
            a, b, h = float(t["a"][0]), float(t["b"]), float(t["h"])
        if self._qp is None:
            u, feasible = clf_cbf_closed_form(v, d_hat, a, b, self.model, self.clf, self.u_min, self.u_max)
            w, c = clf_terms(v, d_hat, self.model, self.clf)
            slack = max(0.0, w * u + c) if feasible else math.nan
        else:
            w, c = clf_terms(v, d_hat, self.model, self.clf)
            u, slack, feasible = self._qp.solve(w, c, a, b)
        self._u_last = float(u)
        self.last = {"u": float(u), "slack": slack, "feasible": bool(feasible), "h": h, "d_hat": d_hat}
        return float(u)

    def __call__(self, obs) -> np.ndarray:
        if self.state_source is not None:
            D, v, v_lead = self.state_source()
        else:
            o = np.asarray(obs, dtype=np.float64).reshape(-1)
            if o.ndim != 1 or len(o) < 3 or not np.all(np.isfinite(o)):
                raise ValueError(f"observation must be finite and start [D, v, v_lead - v], got {obs!r}")
            D, v, v_lead = float(o[0]), float(o[1]), float(o[1] + o[2])
        u = self.accel(D, v, v_lead)
        return np.array([piecewise_accel_to_action(u, self.u_min, self.u_max)], dtype=np.float64)

    act = __call__  # no ``predict``: rollout() then calls reset() at each episode start


class BatchedNominalPolicy:
    """The CLF-only nominal controller for the batched engine (one row per episode).

    ``policy(obs, engine) -> actions (N, 1)``: reads the exact speeds and the observer's
    ``d_hat`` of a :class:`~dopcbf_gym.vector.BatchedACC` that runs an observer (any layer,
    ``"none"`` included), exactly as :meth:`NominalController.behind` reads the scalar
    filter's. Behind a projecting layer the pair is the paper's joint CLF-CBF-QP.
    """

    uses_engine = True

    def __init__(self, model: ACCModel | None = None, clf: CLFParams | dict | None = None) -> None:
        self.model = ACCModel() if model is None else model
        self.clf = V.from_mapping(CLFParams, clf, "clf")
        p = self.model.params
        self.u_min, self.u_max = p.accel_bounds

    def reset(self) -> None:
        """Stateless: the estimate lives in the engine."""

    def __call__(self, obs, engine) -> np.ndarray:
        d_hat = getattr(engine, "d_hat", None)
        if d_hat is None:
            raise ValueError("BatchedNominalPolicy needs an engine that runs the observer (layer 'none' or a filter)")
        u = np.clip(clf_unconstrained(engine.v, d_hat, self.model, self.clf), self.u_min, self.u_max)
        return np.asarray(piecewise_accel_to_action(u, self.u_min, self.u_max))[:, None]  # an array for array u


def _vehicle(values) -> Any:
    """The vehicle parameters of an :class:`ACCSystem`'s values (mass 1: ``drag`` is ``c/M``)."""
    from dopcbf_gym.model import VehicleParams

    g = values["g"]
    return VehicleParams(
        mass=1.0,
        g=g,
        drag=values["drag"],
        mu=values["mu_g"] / g,
        reaction_time=values["T"],
        u_min=values["u_min"],
        u_max=values["u_max"],
        theta_max=values["theta_max"],
    )


__all__ = [
    "BatchedNominalPolicy",
    "CLFCBFQP",
    "CLFParams",
    "NominalController",
    "clf_cbf_closed_form",
    "clf_terms",
    "clf_unconstrained",
]
