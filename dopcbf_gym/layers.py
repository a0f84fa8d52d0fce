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
#: the layers a filter's ``fallback=`` may name (they project; ``robust`` needs no rate assumption)
FALLBACK_LAYERS: tuple[Layer, ...] = ("robust", "docbf", "dopcbf", "cbf")
#: a layer's code in compiled code (its index in :data:`LAYER_SPECS`)
LAYER_CODES: dict[str, int] = {s.name: i for i, s in enumerate(LAYER_SPECS)}


__all__ = ["FALLBACK_LAYERS", "LAYERS", "LAYER_CODES", "LAYER_SPECS", "PROJECTING_LAYERS", "Layer", "LayerSpec"]
