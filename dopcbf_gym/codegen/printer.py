"""How the generated module is printed: the parameter vector's layout and the sympy printer over renamed symbols."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dopcbf_gym.derive import RUNTIME_PARAMS, Derivation

#: the monitor's tolerances and the decision's, read from P (defaults in :mod:`dopcbf_gym.filter`)
TOLERANCE_PARAMS = ("tol", "mon_rate_rel", "mon_rate_abs", "mon_bound_abs", "mon_excess")


def param_layout(der: Derivation) -> tuple[str, ...]:
    """The names of the parameter vector's entries, in order: the system's parameters, the gains and
    period, the observer's constants, the bounds, the tolerances."""
    n, m, l = der.n, der.m, der.l
    names = [str(s) for s in der.k]
    names += list(RUNTIME_PARAMS)
    names += ["alpha_d", "rho"]
    names += [f"phi_{i}_{j}" for i in range(l) for j in range(l)]
    names += [f"u_lo_{j}" for j in range(m)] + [f"u_hi_{j}" for j in range(m)]
    names += [f"d_bound_{i}" for i in range(l)]
    names += [f"x_lo_{i}" for i in range(n)] + [f"x_hi_{i}" for i in range(n)]
    names += list(TOLERANCE_PARAMS)
    return tuple(names)


class Printer:
    """sympy -> Python source over renamed symbols (``X0``, ``D0``, ``K3``, ...), with ``math``."""

    def __init__(self, der: Derivation) -> None:
        import sympy as sp
        from sympy.printing.precedence import precedence
        from sympy.printing.pycode import PythonCodePrinter

        class _Printer(PythonCodePrinter):
            def _print_Pow(self, expr: Any, rational: bool = False) -> str:  # noqa: N802 (sympy's hook)
                # a square as a product: numba compiles ``x**2`` as ``x*x``, while Python's ``x**2`` is C's pow(),
                # which differs from it in the last bit for about 1 double in 1,000; written as a product, the
                # generated code computes the same floats interpreted and compiled (dopcbf_gym._compiling)
                if expr.exp == 2:
                    base = self.parenthesize(expr.base, precedence(expr), strict=False)
                    return f"({base}*{base})"
                return super()._print_Pow(expr, rational=rational)

        self.sp = sp
        self.printer = _Printer({"fully_qualified_modules": True, "standard": "python3"})
        n, m, l = der.n, der.m, der.l
        ren: dict[Any, Any] = {}
        ren.update({s: sp.Symbol(f"X{i}", real=True) for i, s in enumerate(der.x)})
        ren.update({s: sp.Symbol(f"U{i}", real=True) for i, s in enumerate(der.u)})
        ren.update({s: sp.Symbol(f"D{i}", real=True) for i, s in enumerate(der.d)})
        ren.update({s: sp.Symbol(f"S{i}", real=True) for i, s in enumerate(der.ds)})
        ren.update({s: sp.Symbol(f"DB{i}", positive=True) for i, s in enumerate(der.db)})
        ren.update({s: sp.Symbol(f"K{i}", real=True) for i, s in enumerate(der.k)})
        ren.update({s: sp.Symbol(f"Q_{nm}", positive=True) for nm, s in der.runtime.items()})
        self.ren = ren
        self.layout = param_layout(der)
        self.index = {name: i for i, name in enumerate(self.layout)}
        # what each renamed parameter symbol is read from
        self.reads = {f"K{i}": self.index[str(s)] for i, s in enumerate(der.k)}
        self.reads.update({f"Q_{nm}": self.index[nm] for nm in RUNTIME_PARAMS})
        self.reads.update({f"DB{i}": self.index[f"d_bound_{i}"] for i in range(l)})
        self.n, self.m, self.l = n, m, l
        self.counter = 0

    def sub(self, expr: Any, extra: dict | None = None) -> Any:
        e = self.sp.sympify(expr).xreplace(self.ren)
        return e.xreplace(extra) if extra else e

    def code(self, expr: Any) -> str:
        e = self.sp.sympify(expr)
        if e.is_Number:
            return repr(float(e))
        return self.printer.doprint(e)

    def block(self, named: Sequence[tuple[str, Any]], indent: str) -> list[str]:
        """``name = expr`` lines for ``named`` (renamed expressions), common subexpressions first."""
        sp = self.sp
        exprs = [e for _, e in named]
        self.counter += 1
        syms = sp.numbered_symbols(f"t{self.counter}_")
        reps, reduced = sp.cse(exprs, symbols=syms)
        lines = [f"{indent}{s} = {self.code(v)}" for s, v in reps]
        for (name, _), e in zip(named, reduced, strict=True):
            c = self.code(e)
            lines.append(f"{indent}{name} = {c}" if self.sp.sympify(e).is_Number else f"{indent}{name} = float({c})")
        return lines

    def reads_for(self, lines: Sequence[str], indent: str, always: Sequence[str] = ()) -> list[str]:
        """``K3 = P[3]`` for every parameter symbol the lines use (and ``always``)."""
        import re

        used = set(always)
        text = "\n".join(lines)
        for name in self.reads:
            if re.search(rf"\b{re.escape(name)}\b", text):
                used.add(name)
        return [f"{indent}{name} = P[{self.reads[name]}]" for name in sorted(used, key=lambda s: self.reads[s])]


def args(prefix: str, count: int) -> str:
    return ", ".join(f"{prefix}{i}" for i in range(count))


__all__ = ["Printer", "TOLERANCE_PARAMS", "args", "param_layout"]
