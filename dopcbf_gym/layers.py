"""The one vocabulary of safety layers.

Every module that takes a safety layer imports :data:`LAYERS` / :data:`Layer` from here
(the parameter is always called ``layer``):

- ``"dopcbf"``, ``"docbf"``, ``"cbf"``, ``"robust"``: the filter projects the action;
- ``"none"``: the filter's observer runs and its ``info`` is reported, nothing is projected
  (the unfiltered baseline with the same info keys);
- ``layer=None`` where a function accepts it: no filter at all (no observer, no filter info).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, cast

Layer = Literal["dopcbf", "docbf", "cbf", "robust", "none"]
#: where a layer evaluates a barrier's ``delta(x, .)``, and what stands for ``d`` in its row
Source = Literal["estimate", "worst", "zero"]


@dataclass(frozen=True)
class LayerSpec:
    """How a layer makes its rows from a declared barrier ``h(x) + delta(x, d)`` (one entry per layer).

    | field | meaning |
    | --- | --- |
    | `delta` | `"estimate"`: the safe set moves with `d_hat` (clipped to the disturbance bound); `"worst"`: `d_worst`; `"zero"`: `d = 0` |
    | `disturbance` | what stands for `d` in `Lg2 h d`: the estimate, the worst case over the disturbance box, or 0 |
    | `observer_term` | the row carries `iota` (observer-error mitigation) |
    | `delta_rate` | `iota` includes `d delta / d d_hat l g2` (the safe set moves with the estimate) |
    | `projects` | the layer projects the action (`"none"` evaluates DOp-CBF's rows and passes the action) |
    """

    name: str
    delta: Source
    disturbance: Source
    observer_term: bool
    delta_rate: bool
    projects: bool = True


#: the layers, in the project's order (the filters first, then the observer-only baseline); a new
#: layer is one entry here, and every system's filter gets its rows (:mod:`dopcbf_gym.codegen`)
LAYER_SPECS: tuple[LayerSpec, ...] = (
    LayerSpec("dopcbf", "estimate", "estimate", observer_term=True, delta_rate=True),  # the paper's DOp-CBF
    LayerSpec("docbf", "worst", "estimate", observer_term=True, delta_rate=False),  # DO-CBF (Remark 2)
    LayerSpec("cbf", "zero", "zero", observer_term=False, delta_rate=False),  # ignores the disturbance
    LayerSpec("robust", "worst", "worst", observer_term=False, delta_rate=False),  # worst case, no observer
    LayerSpec("none", "estimate", "estimate", observer_term=True, delta_rate=True, projects=False),
)
#: every safety layer's name, in the project's order
LAYERS = cast("tuple[Layer, ...]", tuple(s.name for s in LAYER_SPECS))
#: the layers that project the action
PROJECTING_LAYERS = cast("tuple[Layer, ...]", tuple(s.name for s in LAYER_SPECS if s.projects))
#: the layers whose rows use the observer's estimate ``d_hat`` (a nominal controller behind them may too)
ESTIMATE_LAYERS = cast("tuple[Layer, ...]", tuple(s.name for s in LAYER_SPECS if s.disturbance == "estimate"))
#: the projecting layers that account for the disturbance (its estimate or its worst case): the ones that
#: keep the true barrier; ``cbf`` ignores the disturbance
DISTURBANCE_LAYERS = cast(
    "tuple[Layer, ...]", tuple(s.name for s in LAYER_SPECS if s.projects and s.disturbance != "zero")
)


def ordered(*first: Layer, among: tuple[Layer, ...] = PROJECTING_LAYERS) -> tuple[Layer, ...]:
    """``among`` (layers of the table) reordered: ``first`` in that order, then the others in the table's order.

    The one way a study, table or figure orders layers differently from the table: the set stays the table's
    (a new layer is appended), only the order is the caller's.
    """
    unknown = [n for n in first if n not in among]
    if unknown or len(set(first)) != len(first):
        raise ValueError(f"{first} must name distinct layers of {among}")
    return (*first, *(n for n in among if n not in first))


#: the layers a filter's ``fallback=`` may name (they project; ``robust`` first: it needs no rate assumption)
FALLBACK_LAYERS = ordered("robust", "docbf", "dopcbf", "cbf")
#: the three layers the paper compares (the regular CBF, DO-CBF, DOp-CBF), in its order
PAPER_LAYERS: tuple[Layer, ...] = ("cbf", "docbf", "dopcbf")
#: the reproduction's order (its three-section runs, table and figures): the paper's three, then the
#: others that project (the robust worst-case baseline)
PAPER_ORDER = ordered(*PAPER_LAYERS)
#: the quadrotor study's order (its table and figure): DOp-CBF first, the CBF that ignores the wind last
QUADROTOR_ORDER = ordered("dopcbf", "docbf", "robust", "cbf")
#: the highway study's order: the unfiltered baseline first, then the filters in the table's order
BASELINE_FIRST = ordered("none", among=LAYERS)
#: a layer's code in compiled code (its index in :data:`LAYER_SPECS`)
LAYER_CODES: dict[str, int] = {s.name: i for i, s in enumerate(LAYER_SPECS)}


__all__ = [
    "BASELINE_FIRST", "DISTURBANCE_LAYERS", "ESTIMATE_LAYERS", "FALLBACK_LAYERS", "LAYERS", "LAYER_CODES",
    "LAYER_SPECS", "PAPER_LAYERS", "PAPER_ORDER", "PROJECTING_LAYERS", "QUADROTOR_ORDER", "Layer", "LayerSpec",
    "ordered",
]  # fmt: skip
