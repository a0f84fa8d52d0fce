"""The layers' barrier rows: ``rows_<layer>`` (each barrier's ``h``, ``a``, ``b``, ``iota``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dopcbf_gym.codegen.printer import Printer, args
from dopcbf_gym.derive import Derivation, Row, lambda_min_expr
from dopcbf_gym.layers import LAYER_SPECS


def rows_function(pr: Printer, der: Derivation, layer: str) -> list[str]:
    """``rows_<layer>``: every barrier's (h, a.., b, iota) in that layer, as one flat tuple."""
    spec = next(s for s in LAYER_SPECS if s.name == layer)
    n, m, l = der.n, der.m, der.l
    ind = "    "
    named: list[tuple[str, Any]] = []
    rows: Sequence[Row] = der.rows[layer]
    for bi, r in enumerate(rows):
        named.append((f"h_{bi}", pr.sub(r.h)))
        named += [(f"a_{bi}_{j}", pr.sub(r.a[j])) for j in range(m)]
        named.append((f"lf_{bi}", pr.sub(r.drift)))
        named.append((f"dist_{bi}", pr.sub(r.disturbance)))
        if spec.observer_term:
            named += [(f"g_{bi}_{j}", pr.sub(r.lg2[j])) for j in range(l)]
            if spec.delta_rate and r.c is not None:
                named += [(f"c_{bi}_{i}", pr.sub(r.c[i])) for i in range(l)]
    if spec.observer_term:
        named.append(("om", pr.sub(der.omega)))
        named += [(f"lg_{i}_{j}", pr.sub(der.LG[i, j])) for i in range(l) for j in range(l)]
        if not der.lg_constant:
            named.append(("lam", pr.sub(lambda_min_expr(der.LG))))
    body = pr.block(named, ind)
    pre: list[str] = []
    if spec.delta == "estimate":
        for i in range(l):
            pre.append(f"{ind}S{i} = min(max(D{i}, -DB{i}), DB{i})")
            pre.append(f"{ind}sat_{i} = D{i} <= -DB{i} or D{i} >= DB{i}")
    post: list[str] = []
    if spec.observer_term:
        alpha_d = "lam - 0.5 * Q_nu" if not der.lg_constant else f"P[{pr.index['alpha_d']}]"
        post.append(f"{ind}den = 4.0 * Q_sigma * ({alpha_d} - 0.5 * Q_alpha)")
        post.append(f"{ind}obs = Q_sigma * om * om / (2.0 * Q_nu)")
    for bi, r in enumerate(rows):
        if spec.observer_term:
            if spec.delta_rate and r.c is not None:
                post += iota_max(bi, l, ind)
            else:
                post.append(f"{ind}bb_{bi} = " + " + ".join(f"g_{bi}_{j} * g_{bi}_{j}" for j in range(l)))
            post.append(f"{ind}io_{bi} = bb_{bi} / den + obs")
        else:
            post.append(f"{ind}io_{bi} = 0.0")
        post.append(f"{ind}b_{bi} = -Q_alpha * h_{bi} + io_{bi} - lf_{bi} - dist_{bi}")
    outs = []
    for bi in range(len(rows)):
        outs += [f"h_{bi}"] + [f"a_{bi}_{j}" for j in range(m)] + [f"b_{bi}", f"io_{bi}"]
    always = ["Q_alpha"] + (["Q_sigma", "Q_nu"] if spec.observer_term else [])
    reads = pr.reads_for(pre + body + post, ind, always)
    sig = ", ".join(filter(None, [args("X", n), args("D", l), "P"]))
    return [
        "@jitable",
        f"def rows_{layer}({sig}):",
        f'{ind}"""Layer {layer!r}: (h, a_0..a_{m - 1}, b, iota) of each barrier ({", ".join(der.barrier_names)})."""',
        *reads,
        *pre,
        *body,
        *post,
        f"{ind}return ({', '.join(outs)},)",
        "",
    ]


def iota_max(bi: int, l: int, ind: str) -> list[str]:
    """``bb_<bi>``: the largest ``|Lg2 h + (c s) l g2|^2`` over the clipped components' ``s`` in {0, 1}
    (the unclipped ones have ``s = 1``): the barrier's rate of change with the estimate is the
    derivative of ``delta`` at the clipped estimate, or 0 where the clip holds it (a kink: both)."""
    lines = [f"{ind}bb_{bi} = -1.0"]
    depth = ind
    for i in range(l):
        lines.append(f"{depth}for s{i} in (0.0, 1.0):")
        depth += "    "
        lines.append(f"{depth}if s{i} == 0.0 and not sat_{i}:")
        lines.append(f"{depth}    continue")
    terms = []
    for j in range(l):
        e = f"g_{bi}_{j}" + "".join(f" + s{i} * c_{bi}_{i} * lg_{i}_{j}" for i in range(l))
        lines.append(f"{depth}e{j} = {e}")
        terms.append(f"e{j} * e{j}")
    lines.append(f"{depth}bb_{bi} = max(bb_{bi}, {' + '.join(terms)})")
    return lines


__all__ = ["iota_max", "rows_function"]
