"""Road-grade profiles ``theta(s)`` [rad] as functions of the position ``s`` [m] along the road.

Positive grades are uphill. Every profile reports its grade range and a bound on
``|dtheta/ds|`` [rad/m], from which :meth:`RoadProfile.disturbance_rate_bound` gives the bound
``omega`` on ``|d_dot|`` [m/s^3] that the DOp-CBF's ``iota`` needs (``d = -g sin theta``, so
``|d_dot| = g |cos theta| |dtheta/ds| v <= g max|dtheta/ds| v_max``).

``grade(s)`` accepts a float (fast scalar path) or a numpy array of positions.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numba import types
from numba.extending import overload

from dopcbf_gym import _validate as V
from dopcbf_gym._jit import FloatOrArray, compiled, jitable

_SMOOTHSTEP_MAX_SLOPE = 1.5  # max of d/dtau (3 tau^2 - 2 tau^3) on [0, 1]


@jitable
def knot_grade(s_knots, theta_knots, smooth: bool, s: float) -> float:
    """The grade [rad] at ``s`` [m] of a knot table (the one formula of :class:`KnotRoad`).

    Segment ``i-1 -> i`` with ``s_{i-1} <= s < s_i`` (binary search); ``tau`` is the position
    in it, clipped to ``[0, 1]`` so that the grade is held beyond the end knots, and smoothed
    by ``3 tau^2 - 2 tau^3`` when ``smooth``. One knot: a constant grade.
    """
    n = len(s_knots)
    if n == 1 or s <= s_knots[0]:
        return theta_knots[0]
    if s >= s_knots[n - 1]:
        return theta_knots[n - 1]
    lo, hi = 0, n
    while lo < hi:  # the first knot beyond s (searchsorted "right")
        mid = (lo + hi) // 2
        if s_knots[mid] <= s:
            lo = mid + 1
        else:
            hi = mid
    i = min(max(lo, 1), n - 1)
    s0 = s_knots[i - 1]
    tau = min(max((s - s0) / (s_knots[i] - s0), 0.0), 1.0)
    if smooth:
        tau = tau * tau * (3.0 - 2.0 * tau)
    return theta_knots[i - 1] + (theta_knots[i] - theta_knots[i - 1]) * tau


def grade_at(road, s):
    """``road(s)``: the grade [rad] of a road at ``s`` [m]. In Python ``road`` is any callable
    (a :class:`RoadProfile`, :meth:`RoadBatch.grade`); in a compiled kernel it is a knot table
    ``(s_knots, theta_knots, smooth)``, evaluated by :func:`knot_grade` (as it is in Python: the
    kernel's loops also run interpreted, :func:`dopcbf_gym._jit.compiled`)."""
    if type(road) is tuple:
        return knot_grade(road[0], road[1], road[2], s)
    return road(s)


def _knot_grade_many(s_knots, theta_knots, smooth, s, out):
    for i in range(s.shape[0]):
        out[i] = knot_grade(s_knots, theta_knots, smooth, s[i])


def _grade_rows(knot_s, knot_th, knot_lo, knot_n, knot_smooth, s, out):
    for i in range(s.shape[0]):
        lo, n = knot_lo[i], knot_n[i]
        out[i] = knot_grade(knot_s[lo : lo + n], knot_th[lo : lo + n], knot_smooth[i], s[i])


#: :func:`knot_grade` compiled over many positions of one road, and over one position per row of a :class:`RoadBatch`
knot_grade_many = compiled(_knot_grade_many)
grade_rows = compiled(_grade_rows)


@overload(grade_at)
def _grade_at(road, s):
    if isinstance(road, types.BaseTuple):
        return lambda road, s: knot_grade(road[0], road[1], road[2], s)
    return None


class RoadProfile(ABC):
    """A grade profile ``theta(s)``; subclasses implement :meth:`grade`."""

    @abstractmethod
    def grade(self, s: FloatOrArray) -> FloatOrArray:
        """Road grade [rad] at position ``s`` [m]."""

    @property
    @abstractmethod
    def theta_range(self) -> tuple[float, float]:
        """Smallest and largest grade [rad] anywhere on the road."""

    @property
    @abstractmethod
    def max_grade_rate(self) -> float:
        """Bound on ``|dtheta/ds|`` [rad/m]."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """JSON-serialisable description (kind and parameters)."""

    def bounds(self) -> tuple[float, float, float]:
        """``(theta_lo, theta_hi, grade_rate)``: the grade range [rad] and the largest ``abs(dtheta/ds)`` [rad/m]."""
        lo, hi = self.theta_range
        return float(lo), float(hi), float(self.max_grade_rate)

    def disturbance_rate_bound(self, v_max: float, g: float = 9.81) -> float:
        """Bound ``omega`` [m/s^3] on ``|d_dot|`` for speeds up to ``v_max`` [m/s]."""
        return g * self.max_grade_rate * V.nonnegative("v_max", v_max)

    def elevation(self, s: np.ndarray, s0: float = 0.0) -> np.ndarray:
        """Elevation [m] relative to ``s0`` at the sorted positions ``s`` (for plots)."""
        s = np.asarray(s, dtype=float)
        grid = np.linspace(min(s0, float(s.min())), float(s.max()), 4 * len(s) + 2)
        dz = np.sin(self.grade(grid))
        z = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]) * np.diff(grid))])
        return np.interp(s, grid, z) - np.interp(s0, grid, z)

    def __call__(self, s: FloatOrArray) -> FloatOrArray:
        return self.grade(s)


class ConstantGrade(RoadProfile):
    """A road of constant grade ``theta`` [rad] (``ConstantGrade(0.0)`` is flat)."""

    def __init__(self, theta: float = 0.0) -> None:
        self.theta = V.finite("theta", theta)
        if abs(self.theta) >= math.pi / 2:
            raise ValueError(f"theta must be in (-pi/2, pi/2) rad, got {theta!r}")

    def grade(self, s: FloatOrArray) -> FloatOrArray:
        if isinstance(s, np.ndarray):
            return np.full(s.shape, self.theta)
        return self.theta

    @property
    def theta_range(self):
        return (self.theta, self.theta)

    @property
    def max_grade_rate(self):
        return 0.0

    def describe(self):
        return {"kind": "constant", "theta": self.theta}

    def __repr__(self) -> str:
        return f"ConstantGrade(theta={self.theta!r})"


def FlatRoad() -> ConstantGrade:  # noqa: N802 (reads as a class)
    """A flat road (grade 0)."""
    return ConstantGrade(0.0)


class KnotRoad(RoadProfile):
    """Grade interpolated between knots ``(s_i, theta_i)``, held constant outside them.

    ``interpolation="smooth"`` (the default) blends consecutive knots with the C1 smoothstep
    ``3 tau^2 - 2 tau^3`` (so ``dtheta/ds`` is continuous and bounded by
    ``1.5 |dtheta_i| / ds_i``); ``"linear"`` interpolates linearly (``|dtheta_i| / ds_i``).
    Before the first knot the grade is ``theta_0``, from the last one on ``theta_n``
    (``docs/model.md#roads``). ``make_road({"kind": "table", ..., "interpolation": "linear"})`` passes it.
    """

    def __init__(
        self,
        s: Sequence[float] | np.ndarray,
        theta: Sequence[float] | np.ndarray,
        interpolation: str = "smooth",
        name: str = "table",
        sections: Mapping[str, tuple[float, float]] | None = None,
    ) -> None:
        s_arr = np.asarray(s, dtype=float)
        th_arr = np.asarray(theta, dtype=float)
        if s_arr.ndim != 1 or th_arr.shape != s_arr.shape or len(s_arr) < 1:
            raise ValueError(
                f"road table needs two 1-D sequences of equal length >= 1, got shapes {s_arr.shape} and {th_arr.shape}"
            )
        if not (np.all(np.isfinite(s_arr)) and np.all(np.isfinite(th_arr))):
            raise ValueError("road table contains NaN or inf")
        if len(s_arr) > 1 and np.any(np.diff(s_arr) <= 0):
            i = int(np.argmax(np.diff(s_arr) <= 0))
            raise ValueError(
                f"road positions must increase strictly; s[{i}]={s_arr[i]!r} >= s[{i + 1}]={s_arr[i + 1]!r}"
            )
        if np.any(np.abs(th_arr) >= math.pi / 2):
            raise ValueError(
                f"road grades must be in (-pi/2, pi/2) rad, got {th_arr[np.abs(th_arr) >= math.pi / 2][0]!r}"
            )
        self._set(s_arr, th_arr, V.choice("interpolation", interpolation, ("smooth", "linear")), name, sections)

    def _set(self, s_arr: np.ndarray, th_arr: np.ndarray, interpolation: str, name: str, sections: Any) -> None:
        self.interpolation = interpolation
        self.name = name
        #: named stretches ``{name: (s_start, s_end)}`` [m] (the metrics report them apart)
        self.sections: dict[str, tuple[float, float]] = dict(sections or {})
        self.s_knots = s_arr
        self.theta_knots = th_arr
        self._s = s_arr.tolist()
        self._th = th_arr.tolist()
        self._range = (min(self._th), max(self._th))
        self._smooth = self.interpolation == "smooth"
        if len(s_arr) > 1:
            slopes = np.abs(np.diff(th_arr)) / np.diff(s_arr)
            self._rate = float(slopes.max()) * (_SMOOTHSTEP_MAX_SLOPE if self._smooth else 1.0)
        else:
            self._rate = 0.0

    @classmethod
    def _trusted(cls, s_arr: np.ndarray, th_arr: np.ndarray, name: str) -> KnotRoad:
        """A smooth road from knots its maker built valid (float64 1-D, ``s`` increasing, ``abs(theta) < pi/2``):
        the constructor without its checks (a reset draws one)."""
        road = cls.__new__(cls)
        road._set(s_arr, th_arr, "smooth", name, None)
        return road

    @classmethod
    def from_elevation(
        cls, s: Sequence[float] | np.ndarray, elevation: Sequence[float] | np.ndarray, interpolation: str = "smooth"
    ) -> KnotRoad:
        """Road from ``(s, elevation)`` points [m, m]: grade ``arctan(dz/ds)`` at the knots."""
        s_arr = np.asarray(s, dtype=float)
        z = np.asarray(elevation, dtype=float)
        if s_arr.ndim != 1 or z.shape != s_arr.shape or len(s_arr) < 2:
            raise ValueError("elevation table needs two 1-D sequences of equal length >= 2")
        if np.any(np.diff(s_arr) <= 0):
            raise ValueError("road positions must increase strictly")
        theta = np.arctan(np.gradient(z, s_arr))
        return cls(s_arr, theta, interpolation=interpolation, name="elevation-table")

    def grade(self, s: FloatOrArray) -> FloatOrArray:
        if isinstance(s, np.ndarray):
            out = np.empty(s.shape)
            knot_grade_many(self.s_knots, self.theta_knots, self._smooth, s.reshape(-1), out.reshape(-1))
            return out
        return knot_grade(self._s, self._th, self._smooth, s)

    @property
    def theta_range(self):
        return self._range

    @property
    def max_grade_rate(self):
        return self._rate

    def describe(self):
        return {
            "kind": self.name,
            "interpolation": self.interpolation,
            "s": self.s_knots.tolist(),
            "theta": self.theta_knots.tolist(),
        }

    def __repr__(self) -> str:
        return f"KnotRoad(name={self.name!r}, knots={len(self._s)}, theta_range={self.theta_range})"


def three_section_road(
    flat_length: float = 500.0,
    decline: float = -0.15,
    decline_length: float = 600.0,
    incline: float = 0.15,
    ramp_length: float = 100.0,
) -> KnotRoad:
    """The paper's three-section road: flat, then a decline, then an incline [m, rad].

    Sections are joined by smooth ramps of ``ramp_length`` [m], so ``|dtheta/ds|`` is bounded
    by ``1.5 |delta theta| / ramp_length``. The incline lasts to the end of the road.
    """
    for name, val in (("flat_length", flat_length), ("decline_length", decline_length), ("ramp_length", ramp_length)):
        V.positive(name, val)
    s1 = float(flat_length)
    s2 = s1 + ramp_length
    s3 = s2 + float(decline_length)
    s4 = s3 + ramp_length
    sections = {"flat": (0.0, s1), "decline": (s2, s3), "incline": (s4, math.inf)}
    return KnotRoad(
        [0.0, s1, s2, s3, s4], [0.0, 0.0, decline, decline, incline], name="three-section", sections=sections
    )


def random_road(
    rng: np.random.Generator,
    length: float = 4000.0,
    segment_length: float = 100.0,
    theta_max: float = 0.2,
    max_grade_rate: float = 0.004,
    start_grade: float | None = 0.0,
) -> KnotRoad:
    """A seeded random smooth road.

    Knots every ``segment_length`` [m] up to ``length`` [m]; each knot's grade is drawn
    uniformly within ``[-theta_max, theta_max]`` and within reach of the previous one, so that
    the smoothstep blend keeps ``|dtheta/ds| <= max_grade_rate`` [rad/m]. The first knot is
    ``start_grade`` [rad] (flat by default, so a run starts with a known grade), or random if
    ``None``. Draws only from ``rng`` (pass ``env.np_random`` for Gymnasium seeding).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    length = V.positive("length", length)
    seg = V.positive("segment_length", segment_length)
    theta_max = V.positive("theta_max", theta_max)
    rate = V.positive("max_grade_rate", max_grade_rate)
    if theta_max >= math.pi / 2:
        raise ValueError(f"theta_max must be < pi/2 rad, got {theta_max!r}")
    n = int(math.ceil(length / seg)) + 1
    jump = rate * seg / _SMOOTHSTEP_MAX_SLOPE
    th = float(rng.uniform(-theta_max, theta_max)) if start_grade is None else V.finite("start_grade", start_grade)
    if abs(th) > theta_max:
        raise ValueError(f"start_grade={start_grade!r} exceeds theta_max={theta_max!r}")
    theta = [th]
    floor = -theta_max
    for x in rng.uniform(0.0, 1.0, size=n - 1).tolist():  # Python floats: the same doubles, faster than numpy's
        lo, hi = th - jump, th + jump  # within reach of the previous knot, clipped to +-theta_max
        if lo < floor:
            lo = floor
        if hi > theta_max:
            hi = theta_max
        th = lo + (hi - lo) * x
        theta.append(th)
    road = KnotRoad._trusted(np.arange(n) * seg, np.array(theta), "random")
    road._rate = min(road._rate, rate)  # exact by construction; avoid float round-up
    return road


ROAD_KINDS = ("flat", "constant", "three_section", "random", "table")


def make_road(spec: RoadProfile | str | dict[str, Any], rng: np.random.Generator | None = None) -> RoadProfile:
    """Build a road from a profile, a kind name or ``{"kind": ..., **kwargs}``.

    ``"random"`` needs ``rng``; ``"table"`` takes ``s`` and ``theta`` (or ``elevation``).
    """
    if isinstance(spec, RoadProfile):
        return spec
    if isinstance(spec, str):
        spec = {"kind": spec}
    if not isinstance(spec, dict) or "kind" not in spec:
        raise TypeError(f"road must be a RoadProfile, a kind name {ROAD_KINDS} or a dict with 'kind', got {spec!r}")
    kwargs = dict(spec)
    kind = V.choice("road kind", kwargs.pop("kind"), ROAD_KINDS)
    try:
        if kind == "flat":
            if kwargs:
                raise TypeError(f"unexpected keys {sorted(kwargs)}")
            return FlatRoad()
        if kind == "constant":
            return ConstantGrade(**kwargs)
        if kind == "three_section":
            return three_section_road(**kwargs)
        if kind == "table":
            if "elevation" in kwargs:
                return KnotRoad.from_elevation(**kwargs)
            return KnotRoad(**kwargs)
        if rng is None:
            raise ValueError("a random road needs a numpy Generator (rng)")
        return random_road(rng, **kwargs)
    except TypeError as exc:  # misspelt keyword
        raise ValueError(f"bad parameters for road kind {kind!r}: {exc}") from None


class RoadBatch:
    """``N`` roads evaluated together: ``grade(s)`` takes positions of shape ``(N,)``.

    Row ``i`` of the result is road ``i`` at ``s[i]``. Knot roads and constant roads (any mix,
    any knots) are held as one knot table (:meth:`tables`) that the compiled kernel evaluates
    with :func:`knot_grade`, the formula of :meth:`KnotRoad.grade`; other :class:`RoadProfile`
    subclasses fall back to a loop over the roads (correct, slower, not compilable:
    :attr:`compiled` is False).
    """

    def __init__(self, roads: Sequence[RoadProfile]) -> None:
        self._set(list(roads))

    def _set(self, roads: list[RoadProfile]) -> None:
        if not roads:
            raise ValueError("RoadBatch needs at least one road")
        for i, r in enumerate(roads):
            if not isinstance(r, RoadProfile):
                raise TypeError(f"roads[{i}] is a {type(r).__name__}, not a RoadProfile")
        self.roads = roads
        self.n = len(roads)
        self.compiled = all(isinstance(r, (ConstantGrade, KnotRoad)) for r in roads)
        if self.compiled:
            self._build()

    @staticmethod
    def _knots(road: RoadProfile) -> tuple[np.ndarray, np.ndarray, bool]:
        if isinstance(road, ConstantGrade):
            return np.zeros(1), np.array([road.theta]), False
        assert isinstance(road, KnotRoad)
        return road.s_knots, road.theta_knots, road.interpolation == "smooth"

    def _build(self) -> None:
        parts = [self._knots(r) for r in self.roads]
        lens = np.array([len(k[0]) for k in parts], dtype=np.int64)
        self.knot_n = lens
        self.knot_lo = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        self.knot_s = np.concatenate([k[0] for k in parts]).astype(float)
        self.knot_theta = np.concatenate([k[1] for k in parts]).astype(float)
        self.knot_smooth = np.array([k[2] for k in parts], dtype=np.bool_)

    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(knot_s, knot_theta, knot_lo, knot_n, knot_smooth)``: row ``i``'s knots are
        ``knot_s[knot_lo[i] : knot_lo[i] + knot_n[i]]`` (the compiled kernel's road input)."""
        if not self.compiled:
            raise ValueError(
                "these roads have no knot table (a RoadProfile that is neither KnotRoad nor ConstantGrade)"
            )
        return self.knot_s, self.knot_theta, self.knot_lo, self.knot_n, self.knot_smooth

    def grade(self, s: np.ndarray) -> np.ndarray:
        if not (isinstance(s, np.ndarray) and s.dtype == np.float64):
            s = np.asarray(s, dtype=float)
        if s.shape != (self.n,):
            raise ValueError(f"positions must have shape ({self.n},), got {s.shape}")
        if self.compiled:
            out = np.empty(self.n)
            grade_rows(*self.tables(), s, out)
            return out
        return np.array([float(r.grade(float(x))) for r, x in zip(self.roads, s, strict=True)])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        return self.grade(s)

    def subset(self, index: np.ndarray | Sequence[int]) -> RoadBatch:
        return RoadBatch([self.roads[i] for i in np.asarray(index).reshape(-1)])

    def replace(self, i: int, road: RoadProfile) -> None:
        """Swap road ``i`` (e.g. at an autoreset); in place when its knot count is the row's."""
        self.roads[i] = road
        if self.compiled and isinstance(road, (ConstantGrade, KnotRoad)):
            sk, tk, smooth = self._knots(road)
            if len(sk) == self.knot_n[i]:
                lo = self.knot_lo[i]
                self.knot_s[lo : lo + len(sk)] = sk
                self.knot_theta[lo : lo + len(sk)] = tk
                self.knot_smooth[i] = smooth
                return
        self._set(self.roads)
