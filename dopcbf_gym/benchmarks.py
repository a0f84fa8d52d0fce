"""Deprecated: the speed benchmarks are :mod:`dopcbf_gym.perf` (``dopcbf perf``).

Renamed so they cannot be confused with the RL benchmark (``dopcbf benchmark``,
:mod:`dopcbf_gym.rl_benchmark`). This alias goes away after one release; importing it warns.
"""

import warnings
from typing import Any

from dopcbf_gym import perf as _perf

warnings.warn(
    "dopcbf_gym.benchmarks is deprecated: the speed benchmarks are dopcbf_gym.perf", DeprecationWarning, stacklevel=2
)


def __getattr__(name: str) -> Any:
    return getattr(_perf, name)
