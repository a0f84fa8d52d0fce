"""The disturbance observer, its ``p_d(x)``, the envelope monitor, the state bounds, the emergency input and the
constant ``l g2``."""

from __future__ import annotations

from dopcbf_gym.codegen.printer import Printer, args
from dopcbf_gym.derive import Derivation, lambda_min_expr


def observer_functions(pr: Printer, der: Derivation) -> list[str]:
    sp = pr.sp
    n, m, l = der.n, der.m, der.l
    ind = "    "
    xp = {pr.ren[s]: sp.Symbol(f"XP{i}", real=True) for i, s in enumerate(der.x)}
    xn = {pr.ren[s]: sp.Symbol(f"XN{i}", real=True) for i, s in enumerate(der.x)}
    U = sp.Matrix([pr.ren[s] for s in der.u])
    Dp = sp.Matrix([sp.Symbol(f"DP{i}", real=True) for i in range(l)])
    F, G1, G2 = (pr.sub(M) for M in (der.F, der.G1, der.G2))
    Lm, p = pr.sub(der.L), pr.sub(der.p)
    fmean = (F.xreplace(xp) + F.xreplace(xn)) / 2
    rhs = Lm.xreplace(xp) * (fmean + G1.xreplace(xp) * U + G2.xreplace(xp) * Dp)
    ix = pr.index

    def phi(i: int, j: int) -> str:
        return f"P[{ix[f'phi_{i}_{j}']}]"

    # observe
    named = [(f"pp{i}", p[i].xreplace(xp)) for i in range(l)]
    named += [(f"pn{i}", p[i].xreplace(xn)) for i in range(l)]
    named += [(f"r{i}", rhs[i]) for i in range(l)]
    named += [("omp", pr.sub(der.omega).xreplace(xp)), ("omn", pr.sub(der.omega).xreplace(xn))]
    if not der.lg_constant:
        named.append(("lam", pr.sub(lambda_min_expr(der.LG)).xreplace(xp)))
    rest = pr.sub(der.at_rest).xreplace(xn)
    body = []
    for i in range(l):
        body.append(f"{ind}DP{i} = Z{i} + " + " + ".join(f"{phi(i, j)} * pp{j}" for j in range(l)))
    body += pr.block(named[2 * l :], ind)  # r uses DP
    head = pr.block(named[: 2 * l], ind)
    dt = "Q_dt"
    rho = f"P[{ix['rho']}]" if der.lg_constant else f"math.exp(-lam * {dt})"
    obs = []
    for i in range(l):
        obs.append(f"{ind}ZN{i} = Z{i} - {dt} * (" + " + ".join(f"{phi(i, j)} * r{j}" for j in range(l)) + ")")
        obs.append(f"{ind}DN{i} = ZN{i} + " + " + ".join(f"{phi(i, j)} * pn{j}" for j in range(l)))
    obs.append(f"{ind}rho = {rho}")
    obs.append(f"{ind}EBN = rho * EB + 0.5 * (1.0 + rho) * max(omp, omn) * {dt}")
    rest_code = "False" if rest in (sp.false, False) else pr.code(rest)
    obs.append(f"{ind}if {rest_code}:  # at rest: the state carries no information on d; the estimate is held")
    for i in range(l):
        obs.append(f"{ind}    DN{i} = DP{i}")
        obs.append(f"{ind}    ZN{i} = DP{i} - (" + " + ".join(f"{phi(i, j)} * pn{j}" for j in range(l)) + ")")
    obs.append(f"{ind}    EBN = EB")
    reads = pr.reads_for(head + body + obs, ind, ["Q_dt"])
    sig = f"{args('XP', n)}, {args('XN', n)}, {args('U', m)}, {args('Z', l)}, EB, P"
    out = [
        "@jitable",
        f"def observe({sig}):",
        f'{ind}"""One period of the observer: u applied over it, XN measured at its end. Returns (z.., d_hat.., '
        'error_bound)."""',
        *reads,
        *head,
        *body,
        *obs,
        f"{ind}return ({args('ZN', l)}, {args('DN', l)}, EBN)",
        "",
    ]
    # p_d(x): the observer's p with its discretisation (to start z at an estimate)
    named = [(f"pp{i}", p[i]) for i in range(l)]
    blk = pr.block(named, ind)
    out += [
        "@jitable",
        f"def observer_p({args('X', n)}, P):",
        f'{ind}"""The observer\'s p_d(x) = phi p(x): z = d_hat - p_d(x)."""',
        *pr.reads_for(blk, ind),
        *blk,
        *[f"{ind}q{i} = " + " + ".join(f"{phi(i, j)} * pp{j}" for j in range(l)) for i in range(l)],
        f"{ind}return ({args('q', l)},)",
        "",
    ]
    # the envelope monitor
    G2p = G2.xreplace(xp)
    pinv = (G2p.T * G2p).inv() * G2p.T
    X_p = sp.Matrix([xp[pr.ren[s]] for s in der.x])
    X_n = sp.Matrix([xn[pr.ren[s]] for s in der.x])
    dmeas = pinv * ((X_n - X_p) / sp.Symbol("Q_dt", positive=True) - fmean - G1.xreplace(xp) * U)
    named = [(f"dm{i}", dmeas[i]) for i in range(l)]
    named += [("omp", pr.sub(der.omega).xreplace(xp)), ("omn", pr.sub(der.omega).xreplace(xn))]
    if not der.lg_constant:
        named.append(("lam", pr.sub(lambda_min_expr(der.LG)).xreplace(xp)))
    blk = pr.block(named, ind)
    restp = pr.sub(der.at_rest).xreplace(xp)
    rest_p = "False" if restp in (sp.false, False) else pr.code(restp)
    mon = [
        f"{ind}moving = not ({rest_p}) and not ({rest_code})",
        f"{ind}rate = abs(dm0 - MD0) / Q_dt"
        if l == 1
        else f"{ind}rate = math.sqrt("
        + " + ".join(f"(dm{i} - MD{i}) * (dm{i} - MD{i})" for i in range(l))
        + ") / Q_dt",
        f"{ind}bound = max(omp, omn)",
        f"{ind}allowed = bound * (1.0 + P[{ix['mon_rate_rel']}]) + P[{ix['mon_rate_abs']}]",
        f"{ind}known = moving and math.isfinite(rate)",
        f"{ind}over = max(rate - allowed, 0.0) if known else 0.0",
        f"{ind}rho = {rho}",
        f"{ind}EXN = rho * EXC + over * Q_dt",
        f"{ind}bound_ok = (not moving) or ("
        + " and ".join(f"abs(dm{i}) <= DB{i} + P[{ix['mon_bound_abs']}]" for i in range(l))
        + ")",
        f"{ind}state_ok = "
        + " and ".join(f"XN{i} >= P[{ix[f'x_lo_{i}']}] and XN{i} <= P[{ix[f'x_hi_{i}']}]" for i in range(n)),
        f"{ind}rate_ok = EXN <= P[{ix['mon_excess']}]",
        *[f"{ind}MN{i} = dm{i} if moving else math.nan" for i in range(l)],
        f"{ind}RN = rate if known else math.nan",
    ]
    mon_lines = blk + mon
    reads = pr.reads_for(mon_lines, ind, ["Q_dt"])
    reads += [f"{ind}DB{i} = P[{ix[f'd_bound_{i}']}]" for i in range(l) if f"DB{i} = " not in "".join(reads)]
    out += [
        "@jitable",
        f"def monitor({args('XP', n)}, {args('XN', n)}, {args('U', m)}, {args('MD', l)}, EXC, P):",
        f'{ind}"""One period of the envelope monitor. Returns (d_meas.., excess, rate, assumptions_hold)."""',
        *reads,
        *mon_lines,
        f"{ind}return ({args('MN', l)}, EXN, RN, rate_ok and state_ok and bound_ok)",
        "",
    ]
    out += [
        "@jitable",
        f"def in_state_bounds({args('X', n)}, P):",
        f'{ind}"""The state is inside the bounds the guarantee is claimed for."""',
        f"{ind}return "
        + " and ".join(f"X{i} >= P[{ix[f'x_lo_{i}']}] and X{i} <= P[{ix[f'x_hi_{i}']}]" for i in range(n)),
        "",
    ]
    if der.emergency is not None:
        named = [(f"e{j}", pr.sub(der.emergency[j])) for j in range(m)]
        blk = pr.block(named, ind)
        out += [
            "@jitable",
            f"def emergency({args('X', n)}, P):",
            f'{ind}"""The declared input when no input meets every row (clipped to the input box)."""',
            *pr.reads_for(blk, ind),
            *blk,
            *[f"{ind}e{j} = min(max(e{j}, P[{ix[f'u_lo_{j}']}]), P[{ix[f'u_hi_{j}']}])" for j in range(m)],
            f"{ind}return ({args('e', m)},)",
            "",
        ]
    # the constant l g2 (for alpha_d, rho and the exact discretisation), from the parameters
    named = [(f"lg_{i}_{j}", pr.sub(der.LG[i, j])) for i in range(l) for j in range(l)]
    blk = pr.block(named, ind)
    out += [
        f"def lg_matrix({args('X', n)}, P):",
        f'{ind}"""l(x) g2(x) at x (l x l, row-major), from the parameters (plain Python: set-up only)."""',
        *pr.reads_for(blk, ind),
        *blk,
        f"{ind}return ({', '.join(f'lg_{i}_{j}' for i in range(l) for j in range(l))},)",
        "",
    ]
    return out


__all__ = ["observer_functions"]
