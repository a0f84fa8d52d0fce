"""The filter of a declared system under a configuration: the constants of its generated formulas
(:class:`Filter`: the parameter vectors ``P`` and ``PM``, the theorem's conditions checked on them)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.compile import load
from dopcbf_gym.filter.config import MONITOR_TOLERANCES, FilterConfig, default_setup
from dopcbf_gym.layers import LAYER_CODES, LAYERS
from dopcbf_gym.system import DisturbedSystem

if TYPE_CHECKING:
    from dopcbf_gym.filter.rows import FilterRows


class Filter:
    """The filter of ``system`` (the filter's model) under ``config``, with period ``dt`` [s].

    Builds the constant parameter vectors of the generated module and checks the theorem's
    conditions on them: ``l g2`` positive definite, ``0 < nu < 2 lambda_min``, ``2 alpha_d > alpha``.
    """

    def __init__(self, system: DisturbedSystem, config: FilterConfig | None = None, dt: float = 0.1) -> None:
        if not isinstance(system, DisturbedSystem):
            raise TypeError(f"system must be a DisturbedSystem, got {type(system).__name__}")
        self.config = FilterConfig() if config is None else config
        model = system.coerce_model(self.config.model)
        self.system = model
        self.dt = V.positive("dt", dt)
        self.module = F = load(type(model))
        setup = model.filter_setup(self.config) or default_setup(model, self.config)
        self.setup = setup
        self.gains = setup.gains
        self.certified = setup.certified
        self.layer = self.config.layer
        self.fallback = self.config.resolved_fallback
        self.kind = LAYER_CODES[self.layer]
        self.fb_kind = -1 if self.fallback is None else LAYER_CODES[self.fallback]
        self.n, self.m, self.l, self.k = F.N_X, F.N_U, F.N_D, F.N_B
        bounds = model.bounds(setup.values)
        mbounds = model.bounds(setup.monitor_values)
        self.bounds, self.monitor_bounds = bounds, mbounds
        self.P = self._pack(setup.values, bounds)
        self.PM = self._pack(setup.monitor_values, mbounds)
        self.e0_bound = 2.0 * math.sqrt(sum(b * b for b in bounds.d_bound))
        self.rows_max = 2 * self.k  # the layer's rows and the fallback's

    def _pack(self, values: Mapping[str, float], bounds: Any) -> np.ndarray:
        F, g, dt, l = self.module, self.gains, self.dt, self.module.N_D
        vals: dict[str, float] = dict(values)
        vals.update(
            alpha=g.alpha, sigma=g.sigma, nu=g.nu, dt=dt, tol=self.config.intervention_tol, **MONITOR_TOLERANCES
        )
        for j in range(F.N_U):
            vals[f"u_lo_{j}"], vals[f"u_hi_{j}"] = bounds.u_lo[j], bounds.u_hi[j]
        for i in range(l):
            vals[f"d_bound_{i}"] = bounds.d_bound[i]
        for i in range(F.N_X):
            vals[f"x_lo_{i}"], vals[f"x_hi_{i}"] = bounds.x_lo[i], bounds.x_hi[i]
        vals.update({f"phi_{i}_{j}": float(i == j) for i in range(l) for j in range(l)})
        vals["alpha_d"] = vals["rho"] = math.nan
        P = np.array([vals[name] for name in F.PARAMS], dtype=np.float64)
        if F.LG_CONSTANT:
            LG = np.array(F.lg_matrix(*([0.0] * F.N_X), P), dtype=float).reshape(l, l)
            lam = float(np.linalg.eigvalsh(0.5 * (LG + LG.T)).min())
            if not lam > 0.0:
                raise ValueError(
                    f"l g2 is not positive definite (lambda_min {lam:.4g}): the observer does not converge"
                )
            if not g.nu < 2.0 * lam:
                raise ValueError(f"nu={g.nu!r} must be < 2 lambda_min(l g2) = {2 * lam!r} (so that alpha_d > 0)")
            alpha_d = lam - 0.5 * g.nu
            if not 2.0 * alpha_d > g.alpha:
                raise ValueError(
                    f"need 2 alpha_d > alpha with alpha_d = lambda_min(l g2) - nu/2 = {alpha_d!r}; got alpha={g.alpha!r}"
                )
            if self.config.observer_discretization == "exact":
                from scipy.linalg import expm

                phi = (np.eye(l) - expm(-LG * dt)) @ np.linalg.inv(LG) / dt
                if not np.all(np.abs(np.linalg.eigvals(np.eye(l) - dt * phi @ LG)) < 1.0):
                    raise ValueError("the discretised observer is unstable at this period")
            else:
                phi = np.eye(l)
                if not np.all(np.abs(np.linalg.eigvals(np.eye(l) - dt * LG)) < 1.0):
                    raise ValueError(f"the observer's gain is unstable at dt={dt!r} s (euler): lower it or use 'exact'")
            for i in range(l):
                for j in range(l):
                    P[F.PARAMS.index(f"phi_{i}_{j}")] = phi[i, j]
            P[F.PARAMS.index("alpha_d")] = alpha_d
            P[F.PARAMS.index("rho")] = math.exp(-lam * dt)
        return P

    # --- the parts the tests and studies read ---------------------------------------------------
    def param(self, name: str, monitor: bool = False) -> float:
        """An entry of the parameter vector by name."""
        return float((self.PM if monitor else self.P)[self.module.PARAMS.index(name)])

    def rows(self, layer: str, x: Any, d_hat: Any) -> list[dict[str, Any]]:
        """Every barrier's ``h``, ``a`` (m), ``b`` and ``iota`` in ``layer`` at one ``x``, ``d_hat`` (the reference path)."""
        t = self.terms(layer, np.asarray(x, float).reshape(1, self.n), np.asarray(d_hat, float).reshape(1, self.l))
        return [{"barrier": name, **{key: t[name][key][0] for key in ("h", "a", "b", "iota")}} for name in t]

    def terms(self, layer: str, x: np.ndarray, d_hat: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """Every barrier's row in ``layer`` at states ``x`` (N, n) and estimates ``d_hat`` (N, l), compiled:
        ``{barrier: {"h": (N,), "a": (N, m), "b": (N,), "iota": (N,)}}``."""
        F = self.module
        kind = LAYER_CODES[V.choice("layer", layer, LAYERS)]
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, self.n)
        d_hat = np.ascontiguousarray(d_hat, dtype=np.float64).reshape(len(x), self.l)
        w = self.m + 3
        out = np.empty((len(x), self.k * w))
        F.layer_rows(kind, x, d_hat, self.P, out)
        return {
            F.BARRIERS[i]: {
                "h": out[:, i * w],
                "a": out[:, i * w + 1 : i * w + 1 + self.m],
                "b": out[:, i * w + self.m + 1],
                "iota": out[:, i * w + self.m + 2],
            }
            for i in range(self.k)
        }

    def new_rows(self, n: int) -> FilterRows:
        """:class:`~dopcbf_gym.filter.rows.FilterRows` of ``n`` rows of this filter."""
        from dopcbf_gym.filter.rows import FilterRows

        return FilterRows(self, n)


def lyapunov_error_bound(t: Any, v0: float, alpha_d: float, omega: float, nu: float) -> Any:
    """Solution of the comparison equation ``V' = -2 alpha_d V + omega^2/(2 nu)``, ``V(0) = v0``: it bounds
    ``V_e = |e|^2 / 2`` along trajectories when ``|d'| <= omega`` and ``alpha_d = lambda_min(l g2) - nu/2``
    (see :mod:`dopcbf_gym.derive` for why ``nu/2`` and not the paper's ``nu/4``)."""
    decay = np.exp(-2.0 * alpha_d * np.asarray(t, dtype=float))
    return v0 * decay + omega**2 / (4.0 * alpha_d * nu) * (1.0 - decay)


__all__ = ["Filter", "lyapunov_error_bound"]
