"""The DOp-CBF filter of any declared system: one configuration, one set of constants, rows of state.

The modules: :mod:`~dopcbf_gym.filter.config` (the configuration), :mod:`~dopcbf_gym.filter.core` (the
constants), :mod:`~dopcbf_gym.filter.rows` (rows of state and their compiled loops),
:mod:`~dopcbf_gym.filter.info` (the info builder).

:class:`FilterConfig` is the one description of a filter that every constructor takes (the
wrapper, the batched engines, the vector envs, the SB3 adapter, the training configuration).
:class:`Filter` builds, from a declared :class:`~dopcbf_gym.system.DisturbedSystem` (the filter's
model) and a configuration, the constants of the generated formulas (:mod:`dopcbf_gym.codegen`):
the gains, the observer's rate ``alpha_d``, its exact discretisation, the bounds and the
tolerances, in the parameter vectors ``P`` (the filter's) and ``PM`` (the envelope monitor's).
:class:`FilterRows` holds the filter's state for ``N`` rows (``N = 1`` for one env): the observer
(``z``, ``d_hat``, its error bound), the monitor and ``assumptions_hold``; its :meth:`~FilterRows.decide`
and :meth:`~FilterRows.observe` run the compiled loops. :func:`filter_info` is the one builder of
``info["safety_filter"]``.
"""

from __future__ import annotations

from dopcbf_gym.filter.config import (
    AUTO_FALLBACK,
    MONITOR_TOLERANCES,
    SOLVERS,
    EnvelopeWarning,
    FilterConfig,
    FilterSetup,
    default_setup,
    resolve_fallback,
)
from dopcbf_gym.filter.core import Filter, lyapunov_error_bound
from dopcbf_gym.filter.info import filter_info
from dopcbf_gym.filter.rows import PARALLEL_MIN_ROWS, FilterRows
from dopcbf_gym.layers import FALLBACK_LAYERS

__all__ = [
    "AUTO_FALLBACK",
    "EnvelopeWarning",
    "FALLBACK_LAYERS",
    "Filter",
    "FilterConfig",
    "FilterRows",
    "FilterSetup",
    "MONITOR_TOLERANCES",
    "PARALLEL_MIN_ROWS",
    "SOLVERS",
    "default_setup",
    "filter_info",
    "lyapunov_error_bound",
    "resolve_fallback",
]
