"""The leading vehicle: constant speed, random braking events, a real speed schedule, or a mix.

Every kind is turned, at reset, into one :class:`LeaderPlan`: an initial speed and a
piecewise-constant acceleration schedule (switch times and accelerations), plus the speed
range the leader stays in. The scalar env and the batched engine both play plans, so a new
leader kind needs no change in either.

| `kind` | what the leader does |
| --- | --- |
| `"constant"` | holds `speed` [m/s] (the paper: 20 m/s) |
| `"braking"` | segments of `U[2, 6]` s; each is a braking event (`U[brake_min, -1]` m/s^2) with probability `brake_prob`, else a gentle change in `U[-0.5, 0.5]` m/s^2; speed kept in `[min_speed, max_speed]` |
| `"trace"` | drives a speed schedule `time` [s], `speed` [m/s] (linear between samples), from `offset` [s] (`"random"`: uniform in `[0, t_end - window_s]`) |
| `"mixed"` | each episode draws one of `mix` (default: constant, braking, the HWFET trace) |

``leader="hwfet"`` is the US EPA Highway Fuel Economy Test cycle shipped with the package
(``dopcbf_gym/data/drive-cycles/hwfet.csv``, public domain; see the README beside it).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any, NamedTuple

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.task import SWITCH_TOL_S, leader_speed_limit

LEADER_KINDS = ("constant", "braking", "trace", "mixed")
#: the speeds [m/s] a leader (and the ego, at a reset) may be given: 0 to 100 m/s (360 km/h)
SPEED_RANGE_MPS = (0.0, 100.0)
#: the leader kinds a ``"mixed"`` leader draws from by default (``"hwfet"`` is the shipped trace)
DEFAULT_MIX = ("constant", "braking", "hwfet")
#: a segment switches once ``t >= switch time - SWITCH_TOL_S`` (t accumulates dt in floating point)


class LeaderPlan(NamedTuple):
    """One episode of the leader: what the scalar env and the batched engine play.

    ``times[k]`` [s] is when segment ``k`` ends (the last is ``inf``), ``acc[k]`` [m/s^2]
    its acceleration; the speed is kept in ``[min_speed, max_speed]`` [m/s].
    """

    kind: str
    speed0: float
    times: np.ndarray  # float64
    acc: np.ndarray  # float64
    min_speed: float
    max_speed: float


@lru_cache(maxsize=1)
def hwfet_trace() -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(time_s, speed_mps)`` of the EPA HWFET cycle (766 samples at 1 s, 765 s, 0..26.8 m/s)."""
    path = resources.files("dopcbf_gym") / "data" / "drive-cycles" / "hwfet.csv"
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return tuple(float(r["time_s"]) for r in rows), tuple(float(r["speed_mps"]) for r in rows)


def _check_trace(time: Any, speed: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    t = np.asarray(time, dtype=float) if not isinstance(time, (str, bytes)) else None
    s = np.asarray(speed, dtype=float) if not isinstance(speed, (str, bytes)) else None
    if t is None or s is None or t.ndim != 1 or s.ndim != 1:
        raise TypeError("a trace leader needs 1-D sequences 'time' [s] and 'speed' [m/s]")
    if len(t) != len(s) or len(t) < 2:
        raise ValueError(f"trace 'time' and 'speed' need the same length >= 2, got {len(t)} and {len(s)}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"trace times must be finite, got {t[~np.isfinite(t)][:3].tolist()}")
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if len(bad):
        k = int(bad[0])
        raise ValueError(f"trace times must be strictly increasing: time[{k}]={t[k]!r} >= time[{k + 1}]={t[k + 1]!r}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"trace speeds must be finite, got {s[~np.isfinite(s)][:3].tolist()}")
    lo, hi = SPEED_RANGE_MPS
    if np.any((s < lo) | (s > hi)):
        raise ValueError(f"trace speeds must be in [{lo:g}, {hi:g}] m/s, got {s[(s < lo) | (s > hi)][:3].tolist()}")
    return tuple(t.tolist()), tuple(s.tolist())


@dataclass(frozen=True)
class LeaderConfig:
    """The leading vehicle (see the module docstring for the kinds).

    | field | unit | meaning |
    | --- | --- | --- |
    | `kind` | - | `"constant"`, `"braking"`, `"trace"` or `"mixed"` |
    | `speed` | m/s | constant speed; for `"trace"` the sequence of speeds |
    | `time` | s | `"trace"`: the sample times (strictly increasing) |
    | `offset` | s | `"trace"`: where in the schedule an episode starts, or `"random"` |
    | `window_s` | s | `"trace"` with a random offset: the episode length to leave room for |
    | `brake_prob` | - | `"braking"`: share of segments that brake |
    | `brake_min` | m/s^2 | `"braking"`: the hardest braking (< -1) |
    | `min_speed`, `max_speed` | m/s | `"braking"`: the speed range |
    | `mix` | - | `"mixed"`: kinds to draw from, each episode uniformly (`"hwfet"` for the shipped trace) |

    ``LeaderConfig.hwfet()`` (or ``leader="hwfet"`` in the env) is the shipped HWFET trace.
    """

    kind: str = "constant"
    speed: Any = 20.0
    time: Any = None
    offset: Any = "random"
    window_s: float = 100.0
    brake_prob: float = 0.3
    brake_min: float = -5.0
    min_speed: float = 5.0
    max_speed: float = 30.0
    mix: tuple[str, ...] = DEFAULT_MIX

    def __post_init__(self) -> None:
        V.choice("leader.kind", self.kind, LEADER_KINDS)
        if self.kind == "trace":
            t, s = _check_trace(self.time, self.speed)
            object.__setattr__(self, "time", t)
            object.__setattr__(self, "speed", s)
            if self.offset != "random":
                off = V.nonnegative("leader.offset", self.offset)
                if off >= t[-1]:
                    raise ValueError(f"leader.offset={self.offset!r} s is past the trace's end at {t[-1]!r} s")
        else:
            if self.time is not None:
                raise ValueError(f"leader.time is only for kind='trace', got kind={self.kind!r}")
            V.in_range("leader.speed", self.speed, *SPEED_RANGE_MPS, unit="m/s")
        V.positive("leader.window_s", self.window_s)
        p = V.finite("leader.brake_prob", self.brake_prob)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"leader.brake_prob must be in [0, 1], got {self.brake_prob!r}")
        if V.finite("leader.brake_min", self.brake_min) >= -1.0:
            raise ValueError(f"leader.brake_min must be < -1 m/s^2, got {self.brake_min!r}")
        V.in_range("leader.max_speed", self.max_speed, *SPEED_RANGE_MPS, unit="m/s")
        if not 0.0 <= V.finite("leader.min_speed", self.min_speed) < V.finite("leader.max_speed", self.max_speed):
            raise ValueError(
                f"need 0 <= leader.min_speed < leader.max_speed, got {self.min_speed!r}, {self.max_speed!r}"
            )
        mix = (self.mix,) if isinstance(self.mix, str) else tuple(self.mix)
        if not mix:
            raise ValueError("leader.mix must name at least one kind")
        for m in mix:
            V.choice("leader.mix entry", m, ("constant", "braking", "hwfet"))
        object.__setattr__(self, "mix", mix)

    @classmethod
    def hwfet(cls, offset: Any = "random", window_s: float = 100.0) -> LeaderConfig:
        """The EPA HWFET highway cycle as a trace leader."""
        t, s = hwfet_trace()
        return cls(kind="trace", time=t, speed=s, offset=offset, window_s=window_s)

    @classmethod
    def from_spec(cls, spec: Any) -> LeaderConfig:
        """A config from a kind name (``"hwfet"``, ``"braking"``, ...), a mapping or a config."""
        if isinstance(spec, cls):
            return spec
        if spec is None:
            return cls()
        if isinstance(spec, str):
            if spec == "hwfet":
                return cls.hwfet()
            V.choice("leader", spec, (*LEADER_KINDS, "hwfet"))
            return cls(kind=spec)
        if isinstance(spec, Mapping):
            if spec.get("kind") == "hwfet":
                rest = {k: v for k, v in spec.items() if k != "kind"}
                return cls.hwfet(**rest)
            return V.from_mapping(cls, spec, "leader")
        raise TypeError(f"leader must be a kind name, a mapping or a LeaderConfig, got {type(spec).__name__}")


#: segments drawn per braking schedule (at least 2 s each: more than 2000 s of driving)
BRAKING_SEGMENTS = 1024


def _braking_schedule(lc: LeaderConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Switch times and accelerations of a braking leader, drawn as arrays (one call per quantity)."""
    k = BRAKING_SEGMENTS
    times = np.cumsum(rng.uniform(2.0, 6.0, k))
    braking = rng.uniform(size=k) < lc.brake_prob
    acc = np.where(braking, rng.uniform(lc.brake_min, -1.0, k), rng.uniform(-0.5, 0.5, k))
    acc[0] = 0.0  # the first segment cruises
    times[-1] = math.inf
    return times, acc


def trace_plan(time: Sequence[float], speed: Sequence[float], offset: float) -> LeaderPlan:
    """The plan that drives ``speed(time)`` (linear between samples) from ``offset`` [s] on.

    Between samples the acceleration is the constant slope, so the played speed equals the
    schedule at every sample time (up to the control period's rounding of switch times).
    After the last sample the leader holds its speed.
    """
    t, s, slopes = _trace_table(time, speed)
    k = int(np.searchsorted(t, offset, side="right") - 1)
    k = min(max(k, 0), len(t) - 2)
    speed0 = float(np.interp(offset, t, s))
    times = np.empty(len(t) - k)
    times[:-1] = t[k + 1 :] - offset
    times[-1] = math.inf
    acc = np.empty(len(times))
    acc[:-1] = slopes[k:]
    acc[-1] = 0.0
    return LeaderPlan("trace", speed0, times, acc, 0.0, math.inf)


#: the tables of the traces played last, by the identity of their (immutable) tuples: ``id pair -> (time, speed,
#: table)``, the tuples kept so that their ids are not reused (hashing a trace's 766-sample tuples cost 17 us a reset)
_TABLES: dict[tuple[int, int], tuple[Any, Any, tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}


def _trace_table(time: Sequence[float], speed: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A trace's samples as arrays and its slopes [m/s^2] (read-only; made once per trace: a reset plays it again)."""
    key = (id(time), id(speed))
    hit = _TABLES.get(key)
    if hit is not None and hit[0] is time and hit[1] is speed:
        return hit[2]
    table = _trace_table_of(tuple(time), tuple(speed))
    if type(time) is tuple and type(speed) is tuple:  # (a list could change after this: looked up by content)
        if len(_TABLES) >= 32:
            _TABLES.clear()
        _TABLES[key] = (time, speed, table)
    return table


@lru_cache(maxsize=32)
def _trace_table_of(time: tuple[float, ...], speed: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_trace_table` by content (lists, and equal traces of configs made apart)."""
    t = np.array(time, dtype=float)
    s = np.array(speed, dtype=float)
    out = t, s, np.diff(s) / np.diff(t)
    for a in out:
        a.flags.writeable = False
    return out


def draw_plan(lc: LeaderConfig, rng: np.random.Generator) -> LeaderPlan:
    """Draw one episode's :class:`LeaderPlan` (deterministic under ``rng``'s state)."""
    kind = lc.kind
    if kind == "mixed":
        pick = lc.mix[int(rng.integers(len(lc.mix)))]
        return draw_plan(_mixed_pick(lc, pick), rng)
    if kind == "constant":
        return LeaderPlan("constant", float(lc.speed), np.array([math.inf]), np.zeros(1), 0.0, math.inf)
    if kind == "braking":
        times, acc = _braking_schedule(lc, rng)
        return LeaderPlan("braking", float(lc.speed), times, acc, lc.min_speed, lc.max_speed)
    t_end = lc.time[-1]
    if lc.offset == "random":
        offset = float(rng.uniform(0.0, max(0.0, t_end - lc.window_s)))
    else:
        offset = float(lc.offset)
    return trace_plan(lc.time, lc.speed, offset)


@lru_cache(maxsize=32)
def _mixed_pick(lc: LeaderConfig, pick: str) -> LeaderConfig:
    """The config a mixed leader's draw ``pick`` plays (made and validated once per config: a reset is not
    slowed by checking the HWFET trace again)."""
    from dataclasses import replace

    return LeaderConfig.hwfet(window_s=lc.window_s) if pick == "hwfet" else replace(lc, kind=pick, mix=DEFAULT_MIX)


__all__ = [
    "DEFAULT_MIX",
    "SWITCH_TOL_S",
    "LEADER_KINDS",
    "LeaderConfig",
    "LeaderPlan",
    "draw_plan",
    "hwfet_trace",
    "leader_speed_limit",
    "trace_plan",
]
