"""The lists of safety layers a study, a table or a controller uses, each derived from the one table.

:data:`~dopcbf_gym.layers.LAYER_SPECS` is the table (with :data:`~dopcbf_gym.layers.LAYERS`,
:data:`~dopcbf_gym.layers.PROJECTING_LAYERS` and :data:`~dopcbf_gym.layers.FALLBACK_LAYERS`, what the
filter's generator reads). Here: the named subsets, filtered from the table by what a layer does, and the
orders of the published tables and figures, each the table's set in its own order (:func:`ordered`: a
new layer is appended). They live apart from ``layers.py`` because its source is part of the digest of
the generated filters (:func:`dopcbf_gym.codegen.source_digest`): a list here changes no generated code.
"""

from __future__ import annotations

from typing import cast

from dopcbf_gym.layers import LAYER_SPECS, LAYERS, PROJECTING_LAYERS, Layer

#: the layers whose rows use the observer's estimate ``d_hat`` (a nominal controller behind them may too)
ESTIMATE_LAYERS = cast("tuple[Layer, ...]", tuple(s.name for s in LAYER_SPECS if s.disturbance == "estimate"))
#: the projecting layers that account for the disturbance (its estimate or its worst case): the ones that
#: keep the true barrier; ``cbf`` ignores the disturbance
DISTURBANCE_LAYERS = cast(
    "tuple[Layer, ...]", tuple(s.name for s in LAYER_SPECS if s.projects and s.disturbance != "zero")
)


def ordered(*first: Layer, among: tuple[Layer, ...] = PROJECTING_LAYERS) -> tuple[Layer, ...]:
    """``among`` (layers of the table) reordered: ``first`` in that order, then the others in the table's order.

    The one way a study, table or figure orders layers differently from the table: the set stays the table's,
    only the order is the caller's.
    """
    unknown = [n for n in first if n not in among]
    if unknown or len(set(first)) != len(first):
        raise ValueError(f"{first} must name distinct layers of {among}")
    return (*first, *(n for n in among if n not in first))


#: the three layers the paper compares (the regular CBF, DO-CBF, DOp-CBF), in its order
PAPER_LAYERS: tuple[Layer, ...] = ("cbf", "docbf", "dopcbf")
#: the reproduction's order (its three-section runs, table and figures): the paper's three, then the
#: others that project (the robust worst-case baseline)
PAPER_ORDER = ordered(*PAPER_LAYERS)
#: the quadrotor study's order (its table and figure): DOp-CBF first, the CBF that ignores the wind last
QUADROTOR_ORDER = ordered("dopcbf", "docbf", "robust", "cbf")
#: the highway study's order: the unfiltered baseline first, then the filters in the table's order
BASELINE_FIRST = ordered("none", among=LAYERS)


__all__ = [
    "BASELINE_FIRST",
    "DISTURBANCE_LAYERS",
    "ESTIMATE_LAYERS",
    "PAPER_LAYERS",
    "PAPER_ORDER",
    "QUADROTOR_ORDER",
    "ordered",
]
