"""Declare a disturbed control-affine system; the library derives its DOp-CBF safety filter.

A system is ``x' = f(x) + g1(x) u + g2(x) d`` with state ``x`` in R^n, input ``u`` in a box of
R^m and an unknown, slowly varying disturbance ``d`` in R^l (``|d'| <= omega(x)``). Declare it by
subclassing :class:`DisturbedSystem` and writing its pieces as sympy expressions::

    import sympy as sp
    from dopcbf_gym import Barrier, DisturbedSystem

    class Cart(DisturbedSystem):
        name = "cart"
        states, inputs, disturbances = ("p", "v"), ("a",), ("w",)
        params = {"wall": 10.0, "a_max": 2.0, "w_max": 0.5, "gain": 3.0, "rate": 0.2}

        def f(self, x, k): return [x.v, 0]
        def g1(self, x, k): return [[0], [1]]
        def g2(self, x, k): return [[0], [1]]
        def observer(self, x, k): return [k.gain * x.v]           # p(x); l(x) = dp/dx is derived
        def barriers(self, x, d, k):                               # h(x) + delta(x, d_hat) >= 0
            return [Barrier("wall", h=k.wall - x.p, delta=-x.v * sp.Abs(x.v) / (2 * (k.a_max - d.w)),
                            d_worst=[k.w_max])]
        def omega(self, x, k): return k.rate                      # |d'| <= omega(x)
        def input_bounds(self, k): return [-k.a_max], [k.a_max]
        def disturbance_bound(self, k): return [k.w_max]

The symbolic methods get ``x`` (and ``d``, the estimate ``d_hat`` where a barrier uses it) as
namespaces of sympy symbols, read by name (``x.v``) or position (``x[1]``), and ``k``, the
parameters as symbols, so that one derivation serves every parameter value (a mismatched model
is other values). The numeric methods (:meth:`~DisturbedSystem.input_bounds`,
:meth:`~DisturbedSystem.disturbance_bound`, :meth:`~DisturbedSystem.state_bounds`) get the
parameter values. :mod:`dopcbf_gym.derive` differentiates the declaration exactly (sympy: Lie
derivatives, ``d delta / d d_hat``, ``l = dp/dx``, ``iota``, the observer update) and validates it;
:mod:`dopcbf_gym.codegen` writes the result as plain Python that numba compiles.

This module imports nothing above the bottom layer and never imports sympy at import time.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from dopcbf_gym import _validate as V


class Symbols:
    """A namespace of named symbols: ``s.name`` or ``s[i]`` (what the declaration's methods receive)."""

    __slots__ = ("_names", "_values")

    def __init__(self, names: Sequence[str], values: Sequence[Any]) -> None:
        object.__setattr__(self, "_names", tuple(names))
        object.__setattr__(self, "_values", tuple(values))

    def __getattr__(self, name: str) -> Any:
        try:
            return self._values[self._names.index(name)]
        except ValueError:
            raise AttributeError(f"no symbol {name!r}; declared: {', '.join(self._names)}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("symbols are read-only")

    def __getitem__(self, i: int) -> Any:
        return self._values[i]

    def __iter__(self) -> Iterator[Any]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return "Symbols(" + ", ".join(self._names) + ")"


@dataclass(frozen=True)
class Barrier:
    """One safety condition ``h(x) + delta(x, d_hat) >= 0`` of a declared system.

    | field | meaning |
    | --- | --- |
    | `name` | how the barrier is reported (`info["safety_filter"]["barrier"]`) |
    | `h` | the disturbance-free part `h(x)` (a sympy expression of the states and parameters) |
    | `delta` | the disturbance-dependent part `delta(x, d)` of the safe set (0: DO-CBF only) |
    | `d_worst` | the constant disturbance (one value per component) the fixed safe sets of DO-CBF and the robust layer plan for; needed when `delta` depends on `d` |

    The DOp-CBF layer evaluates ``delta`` at the estimate ``d_hat`` clipped to the declared
    disturbance bound; DO-CBF and the robust layer at ``d_worst``; the plain CBF at ``d = 0``.
    """

    name: str
    h: Any
    delta: Any = 0
    d_worst: Sequence[Any] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"a barrier's name must be an identifier, got {self.name!r}")


@dataclass(frozen=True)
class Gains:
    """The DOp-CBF design gains of any system (the theorem's constants).

    | field | unit | meaning |
    | --- | --- | --- |
    | `alpha` | 1/s | class-K gain: `h_dot >= -alpha h + iota` |
    | `sigma` | [h] s^4/[d]^2 | weight of the observer-error term `sigma V_e` in `h - sigma V_e` |
    | `nu` | 1/s | Young's-inequality weight, `0 < nu < 2 lambda_min(l g2)` |

    The observer's rate ``alpha_d = lambda_min(sym(l g2)) - nu/2`` follows from the observer the
    system declares; the filter checks ``2 alpha_d > alpha`` when it is built.
    """

    alpha: float = 1.0
    sigma: float = 5.0
    nu: float = 1.0

    def __post_init__(self) -> None:
        for name in ("alpha", "sigma", "nu"):
            object.__setattr__(self, name, V.positive(name, getattr(self, name)))


class DisturbedSystem:
    """A disturbed control-affine system, declared (subclass it; see the module docstring).

    ## Class attributes
    `name` (an identifier), `states`, `inputs`, `disturbances` (names), `params` (name ->
    default value; units in the subclass's docstring).

    ## Symbolic methods (return sympy expressions or nested lists of them)
    `f(x, k)` (n), `g1(x, k)` (n x m), `g2(x, k)` (n x l), `observer(x, k)`: the observer's
    `p(x)` (l), `barriers(x, d, k)`: a list of :class:`Barrier`; optional: `omega(x, k)` (the bound
    on `|d'|`, default 0), `at_rest(x, k)` (a sympy relation; while it holds at the end of a period
    the state carries no information on `d`, so the estimate is held: default never),
    `emergency(x, k)` (the input applied when no input meets every barrier row; default: the input
    in the box that violates the rows least).

    ## Numeric methods (get the parameter values ``k``)
    `input_bounds(k) -> (lo, hi)` (m each, finite), `disturbance_bound(k)` (l, the box
    `|d_i| <= bound_i` the estimate is clipped to and the robust layer plans for), optional
    `state_bounds(k) -> (lo, hi)` (the states the guarantee is claimed for; the envelope monitor
    flags outside; default unbounded).

    Optional: `default_gains`, the :class:`Gains` a filter uses when given none.

    An instance holds parameter values: ``Cart(wall=12.0)``; unknown names and non-finite values
    are errors. :attr:`values` is the record of all of them.
    """

    name: ClassVar[str] = ""
    states: ClassVar[tuple[str, ...]] = ()
    inputs: ClassVar[tuple[str, ...]] = ()
    disturbances: ClassVar[tuple[str, ...]] = ()
    params: ClassVar[Mapping[str, float]] = {}
    #: the gains the filter uses when it is given none (:class:`Gains`' defaults unless the system says)
    default_gains: ClassVar[Gains | None] = None

    def __init__(self, **values: Any) -> None:
        cls = type(self)
        _check_names(cls)
        unknown = sorted(set(values) - set(cls.params))
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown parameter(s) {unknown}; declared: {sorted(cls.params)}")
        merged = {**cls.params, **values}
        self.values: Mapping[str, float] = {k: V.finite(f"{cls.__name__}.{k}", v) for k, v in merged.items()}

    # --- the declaration (override) -----------------------------------------------------------
    def f(self, x: Symbols, k: Symbols) -> Any:
        raise NotImplementedError(f"{type(self).__name__} must declare f(x, k)")

    def g1(self, x: Symbols, k: Symbols) -> Any:
        raise NotImplementedError(f"{type(self).__name__} must declare g1(x, k)")

    def g2(self, x: Symbols, k: Symbols) -> Any:
        raise NotImplementedError(f"{type(self).__name__} must declare g2(x, k)")

    def observer(self, x: Symbols, k: Symbols) -> Any:
        raise NotImplementedError(f"{type(self).__name__} must declare observer(x, k): the observer's p(x)")

    def barriers(self, x: Symbols, d: Symbols, k: Symbols) -> list[Barrier]:
        raise NotImplementedError(f"{type(self).__name__} must declare barriers(x, d, k)")

    def omega(self, x: Symbols, k: Symbols) -> Any:
        return 0

    def at_rest(self, x: Symbols, k: Symbols) -> Any:
        return False

    def emergency(self, x: Symbols, k: Symbols) -> Any:
        return None

    def input_bounds(self, k: Mapping[str, float]) -> tuple[Sequence[float], Sequence[float]]:
        raise NotImplementedError(f"{type(self).__name__} must declare input_bounds(k) -> (lo, hi)")

    def disturbance_bound(self, k: Mapping[str, float]) -> Sequence[float]:
        raise NotImplementedError(f"{type(self).__name__} must declare disturbance_bound(k)")

    def state_bounds(self, k: Mapping[str, float]) -> tuple[Sequence[float], Sequence[float]]:
        n = len(self.states)
        return [-math.inf] * n, [math.inf] * n

    # --- hooks a system may override (the filter's set-up in the system's own terms) -------------
    def filter_setup(self, config: Any) -> Any:
        """What a :class:`~dopcbf_gym.filter.FilterConfig` means for this system (its gain presets and
        envelope): a :class:`~dopcbf_gym.filter.FilterSetup`, or ``None`` for the default (``Gains``, this
        instance's parameter values for the filter and the monitor alike)."""
        return None

    def coerce_model(self, model: Any) -> DisturbedSystem:
        """The filter's model from a configuration's ``model`` (``None``: this system)."""
        if model is None:
            return self
        if not isinstance(model, type(self)):
            raise TypeError(f"model must be a {type(self).__name__}, got {type(model).__name__}")
        return model

    def info_extras(self, d_hat: Any, setup: Any) -> dict[str, Any]:
        """Keys the system adds to ``info["safety_filter"]`` (e.g. the ACC's grade estimate)."""
        return {}

    # --- sizes and the numbers the filter needs -------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.inputs)

    @property
    def l(self) -> int:  # noqa: E743 (the paper's name)
        return len(self.disturbances)

    def replace(self, **values: Any) -> DisturbedSystem:
        """The same system with other parameter values."""
        return type(self)(**{**self.values, **values})

    def bounds(self, values: Mapping[str, float] | None = None) -> SystemBounds:
        """The numeric bounds at ``values`` (default: this instance's), validated: finite input
        bounds ``lo < hi``, a positive disturbance bound, ``lo <= hi`` state bounds."""
        k = _Values(self.values if values is None else values)
        lo, hi = (tuple(V.finite("input bound", b) for b in side) for side in self.input_bounds(k))
        if len(lo) != self.m or len(hi) != self.m:
            raise ValueError(f"{type(self).__name__}.input_bounds must give {self.m} lower and upper bounds")
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if not a < b:
                raise ValueError(f"{type(self).__name__}: input {self.inputs[i]!r} needs lo < hi, got {a!r}, {b!r}")
        db = tuple(
            V.positive(f"disturbance bound of {self.disturbances[i]!r}", b)
            for i, b in enumerate(self.disturbance_bound(k))
        )
        if len(db) != self.l:
            raise ValueError(f"{type(self).__name__}.disturbance_bound must give {self.l} values")
        slo, shi = (tuple(float(b) for b in side) for side in self.state_bounds(k))
        if len(slo) != self.n or len(shi) != self.n or any(not a <= b for a, b in zip(slo, shi, strict=True)):
            raise ValueError(f"{type(self).__name__}.state_bounds must give {self.n} ordered (lo, hi) pairs")
        return SystemBounds(lo, hi, db, slo, shi)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(" + ", ".join(f"{k}={v!r}" for k, v in self.values.items()) + ")"


@dataclass(frozen=True)
class SystemBounds:
    """A system's numeric bounds at one set of parameter values (:meth:`DisturbedSystem.bounds`)."""

    u_lo: tuple[float, ...]
    u_hi: tuple[float, ...]
    d_bound: tuple[float, ...]
    x_lo: tuple[float, ...]
    x_hi: tuple[float, ...]


class _Values(Mapping[str, float]):
    """Parameter values read as ``k.name`` or ``k["name"]`` (what the numeric methods receive)."""

    def __init__(self, values: Mapping[str, float]) -> None:
        self._v = dict(values)

    def __getattr__(self, name: str) -> float:
        try:
            return self._v[name]
        except KeyError:
            raise AttributeError(f"no parameter {name!r}") from None

    def __getitem__(self, name: str) -> float:
        return self._v[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._v)

    def __len__(self) -> int:
        return len(self._v)


def values_namespace(values: Mapping[str, float]) -> _Values:
    """Parameter values as the numeric methods receive them (``k.name``)."""
    return _Values(values)


def _check_names(cls: type[DisturbedSystem]) -> None:
    """The class attributes of a declaration: an identifier name, identifiers everywhere, no clash."""
    if not isinstance(cls.name, str) or not cls.name.isidentifier():
        raise ValueError(f"{cls.__name__}.name must be an identifier, got {cls.name!r}")
    groups = {"states": cls.states, "inputs": cls.inputs, "disturbances": cls.disturbances, "params": tuple(cls.params)}
    seen: dict[str, str] = {}
    for group, names in groups.items():
        if group != "params" and not names:
            raise ValueError(f"{cls.__name__}.{group} must name at least one")
        for nm in names:
            if not isinstance(nm, str) or not nm.isidentifier() or nm.startswith("_"):
                raise ValueError(f"{cls.__name__}.{group}: {nm!r} is not a valid name (an identifier, no leading _)")
            if nm in seen:
                raise ValueError(f"{cls.__name__}: the name {nm!r} is used twice ({seen[nm]} and {group})")
            seen[nm] = group


__all__ = ["Barrier", "DisturbedSystem", "Gains", "Symbols", "SystemBounds", "values_namespace"]
