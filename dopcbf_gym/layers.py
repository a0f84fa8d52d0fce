"""The one vocabulary of safety layers, and the one-time deprecation warning.

Every module that takes a safety layer imports :data:`LAYERS` / :data:`Layer` from here
(the parameter is always called ``layer``):

- ``"dopcbf"``, ``"docbf"``, ``"cbf"``, ``"robust"``: the filter projects the action;
- ``"none"``: the filter's observer runs and its ``info`` is reported, nothing is projected
  (the unfiltered baseline with the same info keys);
- ``layer=None`` where a function accepts it: no filter at all (no observer, no filter info).
"""

from __future__ import annotations

import warnings
from typing import Literal

Layer = Literal["dopcbf", "docbf", "cbf", "robust", "none"]
#: every safety layer, in the project's order (the filters first, then the observer-only baseline)
LAYERS: tuple[Layer, ...] = ("dopcbf", "docbf", "cbf", "robust", "none")
#: the layers that project the action
PROJECTING_LAYERS: tuple[Layer, ...] = ("dopcbf", "docbf", "cbf", "robust")

_warned: set[str] = set()


def warn_deprecated(key: str, message: str, stacklevel: int = 3) -> None:
    """A ``DeprecationWarning`` the first time ``key`` is seen in this process, silence afterwards."""
    if key in _warned:
        return
    _warned.add(key)
    warnings.warn(message, DeprecationWarning, stacklevel=stacklevel)


def layer_argument(layer: str | None, filter: str | None, where: str, default: str | None = None) -> str | None:
    """``layer``, or the deprecated spelling ``filter=`` (warned once per ``where``); not both."""
    if filter is not None:
        if layer is not None:
            raise TypeError(f"{where}: pass layer= only (filter= is its deprecated spelling)")
        warn_deprecated(f"{where}:filter", f"{where}: filter= is deprecated, use layer=", stacklevel=4)
        return filter
    return default if layer is None else layer


__all__ = ["LAYERS", "PROJECTING_LAYERS", "Layer", "layer_argument", "warn_deprecated"]
