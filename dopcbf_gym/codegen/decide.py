"""The decision: ``settle`` (the projection of the agent's input on the rows) and ``decide`` (the layer's rows by
its code, then ``settle``)."""

from __future__ import annotations

from dopcbf_gym.codegen.printer import Printer, args
from dopcbf_gym.derive import Derivation
from dopcbf_gym.layers import LAYER_CODES, LAYER_SPECS


def decide_functions(pr: Printer, der: Derivation) -> list[str]:
    """``settle`` (the projection of the agent's input on the rows), ``decide`` (the rows by the layer's
    code, then ``settle``: what compiled code with a run-time layer calls)."""
    n, m, l = der.n, der.m, der.l
    K = len(der.barrier_names)
    ind = "    "
    width = m + 3
    ix = pr.index
    lines = [
        "@jitable",
        f"def settle(project, fb, r, f, {args('X', n)}, {args('R', m)}, P, A, B, W):",
        f"{ind}\"\"\"The decision for the agent's input R from the layer's rows r and (``fb``) the fallback's f.",
        f"{ind}Returns (u_0..u_{m - 1}, feasible, intervened, h, iota, barrier, fallback_active): h and iota of the",
        f'{ind}layer\'s tightest barrier (its index)."""',
        f"{ind}tol = P[{ix['tol']}]",
        f"{ind}hmin = r[0]",
        f"{ind}imin = 0",
    ]
    for bi in range(1, K):
        lines += [f"{ind}if r[{bi * width}] < hmin:", f"{ind}    hmin = r[{bi * width}]", f"{ind}    imin = {bi}"]
    lines.append(f"{ind}iota = r[imin * {width} + {m + 2}]")
    if m == 1:
        lines += [
            f"{ind}lo = P[{ix['u_lo_0']}]",
            f"{ind}hi = P[{ix['u_hi_0']}]",
            f"{ind}ok = True",
            f"{ind}if project or fb:",
        ]
        for src in ("r", "f"):
            pad = ind + "    "
            if src == "f":
                lines.append(f"{ind}if fb:")
            for bi in range(K):
                a, b = f"{src}[{bi * width + 1}]", f"{src}[{bi * width + 2}]"
                lines += [
                    f"{pad}if {a} > 0.0:",
                    f"{pad}    lo = max({b} / {a}, lo)",
                    f"{pad}elif {a} < 0.0:",
                    f"{pad}    hi = min({b} / {a}, hi)",
                    f"{pad}elif {b} > 0.0:",
                    f"{pad}    ok = False",
                ]
        lines += [
            f"{ind}feasible = ok and lo <= hi",
            f"{ind}if feasible:",
            f"{ind}    u0 = min(max(R0, lo), hi)",
            f"{ind}else:",
        ]
        if der.emergency is not None:
            lines.append(f"{ind}    u0 = emergency({args('X', n)}, P)[0]")
        else:
            lines += fill_rows(K, m, width, ind + "    ")
            lines += [
                f"{ind}    W[0, 0] = R0",
                f"{ind}    W[1, 0] = P[{ix['u_lo_0']}]",
                f"{ind}    W[2, 0] = P[{ix['u_hi_0']}]",
            ]
            lines += [f"{ind}    least_violation(A, B, nrow, W)", f"{ind}    u0 = W[3, 0]"]
        lines += [
            f"{ind}if not project and not fb:",
            f"{ind}    u0 = R0",
            f"{ind}    feasible = "
            + " and ".join(f"r[{bi * width + 1}] * R0 >= r[{bi * width + 2}]" for bi in range(K)),
            f"{ind}intervened = abs(u0 - R0) > tol",
        ]
    else:
        lines += fill_rows(K, m, width, ind)
        for j in range(m):
            lines += [
                f"{ind}W[0, {j}] = R{j}",
                f"{ind}W[1, {j}] = P[{ix[f'u_lo_{j}']}]",
                f"{ind}W[2, {j}] = P[{ix[f'u_hi_{j}']}]",
            ]
        lines.append(f"{ind}feasible = project_rows(A, B, nrow, W)")
        lines.append(f"{ind}if not feasible:")
        if der.emergency is not None:
            lines.append(f"{ind}    e = emergency({args('X', n)}, P)")
            lines += [f"{ind}    W[3, {j}] = e[{j}]" for j in range(m)]
        else:
            lines.append(f"{ind}    least_violation(A, B, nrow, W)")
        lines.append(f"{ind}if not project and not fb:")
        lines += [f"{ind}    W[3, {j}] = R{j}" for j in range(m)]
        lines.append(
            f"{ind}    feasible = "
            + " and ".join(
                "(" + " + ".join(f"r[{bi * width + 1 + j}] * R{j}" for j in range(m)) + f") >= r[{bi * width + m + 1}]"
                for bi in range(K)
            )
        )
        lines += [f"{ind}u{j} = W[3, {j}]" for j in range(m)]
        lines.append(f"{ind}intervened = " + " or ".join(f"abs(u{j} - R{j}) > tol" for j in range(m)))
    lines.append(f"{ind}return ({args('u', m)}, feasible, intervened, hmin, iota, imin, fb)")
    lines.append("")
    # decide: the rows by the layer's code (what compiled code with a run-time layer calls)
    call = f"({args('X', n)}, {args('D', l)}, P)"

    def pick(var: str, code: str, default_none: bool) -> list[str]:
        out = []
        first = True
        for spec in LAYER_SPECS:
            if spec.name == "none":
                continue
            c = LAYER_CODES[spec.name]
            kw = "if" if first else "elif"
            cond = f"{code} == {c}" + (
                f" or {code} == {LAYER_CODES['none']}" if default_none and spec.name == "dopcbf" else ""
            )
            out.append(f"{ind}{kw} {cond}:")
            out.append(f"{ind}    {var} = rows_{spec.name}{call}")
            first = False
        out.append(f"{ind}else:")
        out.append(f"{ind}    {var} = rows_dopcbf{call}")
        return out

    lines += [
        "@jitable",
        f"def decide(kind, fb_kind, hold, {args('X', n)}, {args('D', l)}, {args('R', m)}, P, A, B, W):",
        f'{ind}"""The filter\'s decision (:func:`settle`) with the layer and the fallback given by their codes (-1: none)."""',
    ]
    lines += pick("r", "kind", True)
    lines += [f"{ind}fb = fb_kind >= 0 and not hold", f"{ind}f = r", f"{ind}if fb:"]
    lines += ["    " + ln for ln in pick("f", "fb_kind", False)]
    lines.append(
        f"{ind}return settle(kind != {LAYER_CODES['none']}, fb, r, f, {args('X', n)}, {args('R', m)}, P, A, B, W)"
    )
    lines.append("")
    return lines


def fill_rows(K: int, m: int, width: int, ind: str) -> list[str]:
    """Write the projected rows (the layer's unless it passes through, the fallback's while it acts) into A, B."""
    lines = [f"{ind}nrow = 0"]
    for src, cond in (("r", "project or fb"), ("f", "fb")):
        lines.append(f"{ind}if {cond}:")
        for bi in range(K):
            for j in range(m):
                lines.append(f"{ind}    A[nrow, {j}] = {src}[{bi * width + 1 + j}]")
            lines.append(f"{ind}    B[nrow] = {src}[{bi * width + m + 1}]")
            lines.append(f"{ind}    nrow += 1")
    return lines


__all__ = ["decide_functions", "fill_rows"]
