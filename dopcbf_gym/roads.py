"""Road-grade profiles ``theta(s)`` [rad] as functions of the position ``s`` [m] along the road.

Positive grades are uphill. Every profile reports its grade range and a bound on
``|dtheta/ds|`` [rad/m], from which :meth:`RoadProfile.disturbance_rate_bound` gives the bound
``omega`` on ``|d_dot|`` [m/s^3] that the DOp-CBF's ``iota`` needs (``d = -g sin theta``, so
``|d_dot| = g |cos theta| |dtheta/ds| v <= g max|dtheta/ds| v_max``).

``grade(s)`` accepts a float (fast scalar path) or a numpy array of positions.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V

_SMOOTHSTEP_MAX_SLOPE = 1.5  # max of d/dtau (3 tau^2 - 2 tau^3) on [0, 1]


class RoadProfile(ABC):
    """A grade profile ``theta(s)``; subclasses implement :meth:`grade`."""

    @abstractmethod
    def grade(self, s: float | np.ndarray) -> float | np.ndarray:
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

    def __call__(self, s: float | np.ndarray) -> float | np.ndarray:
        return self.grade(s)


class ConstantGrade(RoadProfile):
    """A road of constant grade ``theta`` [rad] (``ConstantGrade(0.0)`` is flat)."""

    def __init__(self, theta: float = 0.0) -> None:
        self.theta = V.finite("theta", theta)
        if abs(self.theta) >= math.pi / 2:
            raise ValueError(f"theta must be in (-pi/2, pi/2) rad, got {theta!r}")

    def grade(self, s):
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

    ``interpolation="smooth"`` blends consecutive knots with the C1 smoothstep
    ``3 tau^2 - 2 tau^3`` (so ``dtheta/ds`` is continuous and bounded by
    ``1.5 |dtheta_i| / ds_i``); ``"linear"`` interpolates linearly (``|dtheta_i| / ds_i``).
    """

    def __init__(
        self, s: Sequence[float], theta: Sequence[float], interpolation: str = "smooth", name: str = "table"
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
        self.interpolation = V.choice("interpolation", interpolation, ("smooth", "linear"))
        self.name = name
        self.s_knots = s_arr
        self.theta_knots = th_arr
        self._s = s_arr.tolist()
        self._th = th_arr.tolist()
        sk, tk = self._s, self._th
        inner = [(sk[i - 1], sk[i] - sk[i - 1], tk[i - 1], tk[i] - tk[i - 1]) for i in range(1, len(sk))]
        self._segments = [(sk[0], math.inf, tk[0], 0.0), *inner, (sk[-1], math.inf, tk[-1], 0.0)]
        self._smooth = self.interpolation == "smooth"
        if len(s_arr) > 1:
            slopes = np.abs(np.diff(th_arr)) / np.diff(s_arr)
            self._rate = float(slopes.max()) * (_SMOOTHSTEP_MAX_SLOPE if self._smooth else 1.0)
        else:
            self._rate = 0.0

    @classmethod
    def from_elevation(cls, s: Sequence[float], elevation: Sequence[float], interpolation: str = "smooth") -> KnotRoad:
        """Road from ``(s, elevation)`` points [m, m]: grade ``arctan(dz/ds)`` at the knots."""
        s_arr = np.asarray(s, dtype=float)
        z = np.asarray(elevation, dtype=float)
        if s_arr.ndim != 1 or z.shape != s_arr.shape or len(s_arr) < 2:
            raise ValueError("elevation table needs two 1-D sequences of equal length >= 2")
        if np.any(np.diff(s_arr) <= 0):
            raise ValueError("road positions must increase strictly")
        theta = np.arctan(np.gradient(z, s_arr))
        return cls(s_arr, theta, interpolation=interpolation, name="elevation-table")

    def grade(self, s):
        if isinstance(s, np.ndarray):
            return self._grade_array(s)
        # segment i-1 -> i as (s0, length, theta0, dtheta); the end segments have infinite
        # length and no change, so positions outside the knots get the end grades
        s0, length, th0, dth = self._segments[bisect.bisect_right(self._s, s)]
        tau = (s - s0) / length
        if self._smooth:
            tau = tau * tau * (3.0 - 2.0 * tau)
        return th0 + dth * tau

    def _grade_array(self, s: np.ndarray) -> np.ndarray:
        sk, tk = self.s_knots, self.theta_knots
        if len(sk) == 1:
            return np.full(s.shape, tk[0])
        i = np.clip(np.searchsorted(sk, s, side="right"), 1, len(sk) - 1)
        s0 = sk[i - 1]
        tau = np.clip((s - s0) / (sk[i] - s0), 0.0, 1.0)
        if self._smooth:
            tau = tau * tau * (3.0 - 2.0 * tau)
        return tk[i - 1] + (tk[i] - tk[i - 1]) * tau

    @property
    def theta_range(self):
        return (float(self.theta_knots.min()), float(self.theta_knots.max()))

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


TableRoad = KnotRoad  # a user's table of (s, theta) points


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
    road = KnotRoad([0.0, s1, s2, s3, s4], [0.0, 0.0, decline, decline, incline], name="three-section")
    road.sections = {"flat": (0.0, s1), "decline": (s2, s3), "incline": (s4, math.inf)}
    return road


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
    theta = np.empty(n)
    theta[0] = rng.uniform(-theta_max, theta_max) if start_grade is None else V.finite("start_grade", start_grade)
    if abs(theta[0]) > theta_max:
        raise ValueError(f"start_grade={start_grade!r} exceeds theta_max={theta_max!r}")
    u = rng.uniform(0.0, 1.0, size=n - 1)
    for i in range(1, n):
        lo = max(-theta_max, theta[i - 1] - jump)
        hi = min(theta_max, theta[i - 1] + jump)
        theta[i] = lo + (hi - lo) * u[i - 1]
    road = KnotRoad(np.arange(n) * seg, theta, name="random")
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

    Row ``i`` of the result is road ``i`` at ``s[i]``. Knot roads that share their knot
    positions (e.g. :func:`random_road` with equal ``length`` and ``segment_length``) and
    constant roads are evaluated in one vectorised lookup; anything else falls back to a loop
    over the roads (correct, slower). The formula is the same as :meth:`KnotRoad.grade`.
    """

    def __init__(self, roads: Sequence[RoadProfile]) -> None:
        roads = list(roads)
        if not roads:
            raise ValueError("RoadBatch needs at least one road")
        for i, r in enumerate(roads):
            if not isinstance(r, RoadProfile):
                raise TypeError(f"roads[{i}] is a {type(r).__name__}, not a RoadProfile")
        self.roads = roads
        self.n = len(roads)
        self._mode = "loop"
        if all(isinstance(r, ConstantGrade) for r in roads):
            self._mode = "constant"
            self._theta = np.array([r.theta for r in roads])
        elif all(isinstance(r, KnotRoad) for r in roads):
            s0 = roads[0].s_knots
            same = all(len(r.s_knots) == len(s0) and np.array_equal(r.s_knots, s0) for r in roads)
            smooth = {r.interpolation for r in roads}
            if same and len(s0) > 1 and len(smooth) == 1:
                self._mode = "shared_knots"
                self._s = s0
                self._th = np.stack([r.theta_knots for r in roads])
                self._smooth = smooth == {"smooth"}
                self._rows = np.arange(self.n)
                self._segments()
        if self._mode == "loop" and all(
            isinstance(r, ConstantGrade) or (isinstance(r, KnotRoad) and len(r.s_knots) > 1) for r in roads
        ):
            self._mode = "ragged"
            self._ragged_tables()

    def _ragged_tables(self) -> None:
        """Tables for roads of different knots: every row's knots in one sorted key array.

        Row ``i``'s position ``s`` (clipped to its knots) maps to the key ``i * span + s - base``,
        so one ``searchsorted`` over all rows' knot keys finds every row's segment; ``tau`` is
        then formed from the row's own knots, so the offsets cost no precision in the grade.
        """
        knots, grades, smooth = [], [], []
        for r in self.roads:
            if isinstance(r, ConstantGrade):
                knots.append(np.array([0.0, 1.0]))
                grades.append(np.array([r.theta, r.theta]))
                smooth.append(False)
            else:
                knots.append(r.s_knots)
                grades.append(r.theta_knots)
                smooth.append(r.interpolation == "smooth")
        lens = np.array([len(k) for k in knots])
        start = np.concatenate([[0], np.cumsum(lens)[:-1]])
        base = min(float(k[0]) for k in knots)
        span = max(float(k[-1]) for k in knots) - base + 1.0
        flat_s = np.concatenate(knots)
        flat_th = np.concatenate(grades)
        row = np.repeat(np.arange(self.n), lens)
        self._r_keys = row * span + (flat_s - base)
        self._r_first = np.array([k[0] for k in knots])
        self._r_last = np.array([k[-1] for k in knots])
        self._r_lo = start
        self._r_hi = start + lens - 2  # the last segment's start
        nxt = np.minimum(np.arange(len(flat_s)) + 1, len(flat_s) - 1)
        self._r_s0 = flat_s
        self._r_len = np.where(flat_s[nxt] > flat_s, flat_s[nxt] - flat_s, 1.0)
        self._r_t0 = flat_th
        self._r_dth = flat_th[nxt] - flat_th
        self._r_smooth = np.repeat(np.array(smooth), lens)
        self._r_offset = np.arange(self.n) * span - base

    def _segments(self) -> None:
        """Flat per-segment tables for the fast lookup: start grade, grade step, start, 1/length."""
        th = self._th
        k = th.shape[1]
        self._off = np.arange(self.n) * (k - 1)  # flat index of (row i, segment j) is off[i] + j
        self._s_inner = self._s[1:-1]  # searchsorted on the inner knots gives the clipped segment
        d = np.diff(self._s)
        # equally spaced knots (random roads): the segment is floor((s - s_0) / ds), clipped;
        # it differs from the search only within an ulp of a knot, where both neighbours give
        # the same grade (tau = 1 of one segment is tau = 0 of the next)
        self._uniform = bool(np.all(d == d[0]))
        self._ds = float(d[0])
        self._s_first = float(self._s[0])
        self._t0 = np.ascontiguousarray(th[:, :-1]).reshape(-1)
        self._dth = np.ascontiguousarray(th[:, 1:] - th[:, :-1]).reshape(-1)
        self._s_lo = self._s[:-1]
        self._s_len = np.diff(self._s)
        self._k = k

    def grade(self, s: np.ndarray) -> np.ndarray:
        if not (isinstance(s, np.ndarray) and s.dtype == np.float64):
            s = np.asarray(s, dtype=float)
        if s.shape != (self.n,):
            raise ValueError(f"positions must have shape ({self.n},), got {s.shape}")
        if self._mode == "constant":
            return self._theta.copy()
        if self._mode == "shared_knots":
            # the same arithmetic as KnotRoad.grade, on precomputed per-segment tables
            # segment j = clip(searchsorted(knots, s, "right"), 1, K - 1) - 1, in one call
            if self._uniform:
                j = ((s - self._s_first) / self._ds).astype(np.intp)  # truncation; clipped below
                np.minimum(np.maximum(j, 0, out=j), self._k - 2, out=j)
            else:
                j = np.searchsorted(self._s_inner, s, side="right")
            tau = (s - self._s_lo.take(j)) / self._s_len.take(j)
            np.minimum(np.maximum(tau, 0.0, out=tau), 1.0, out=tau)
            if self._smooth:
                tau = tau * tau * (3.0 - 2.0 * tau)
            j += self._off
            return self._t0.take(j) + self._dth.take(j) * tau
        if self._mode == "ragged":
            sc = np.minimum(np.maximum(s, self._r_first), self._r_last)
            j = np.searchsorted(self._r_keys, sc + self._r_offset, side="right") - 1
            np.minimum(np.maximum(j, self._r_lo, out=j), self._r_hi, out=j)
            tau = (s - self._r_s0.take(j)) / self._r_len.take(j)
            np.minimum(np.maximum(tau, 0.0, out=tau), 1.0, out=tau)
            tau = np.where(self._r_smooth.take(j), tau * tau * (3.0 - 2.0 * tau), tau)
            return self._r_t0.take(j) + self._r_dth.take(j) * tau
        return np.array([float(r.grade(float(x))) for r, x in zip(self.roads, s, strict=True)])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        return self.grade(s)

    def subset(self, index: np.ndarray | Sequence[int]) -> RoadBatch:
        return RoadBatch([self.roads[i] for i in np.asarray(index).reshape(-1)])

    def replace(self, i: int, road: RoadProfile) -> None:
        """Swap road ``i`` (e.g. at an autoreset); keeps the fast path when the knots match."""
        self.roads[i] = road
        if (
            self._mode == "shared_knots"
            and isinstance(road, KnotRoad)
            and np.array_equal(road.s_knots, self._s)
            and (road.interpolation == "smooth") == self._smooth
        ):
            self._th[i] = road.theta_knots
            k = self._k - 1
            self._t0[i * k : (i + 1) * k] = road.theta_knots[:-1]
            self._dth[i * k : (i + 1) * k] = road.theta_knots[1:] - road.theta_knots[:-1]
        elif self._mode == "constant" and isinstance(road, ConstantGrade):
            self._theta[i] = road.theta
        else:
            self.__init__(self.roads)
