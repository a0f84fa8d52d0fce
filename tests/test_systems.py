"""The general method on three declared systems: the ACC, the quadrotor in wind, and a unicycle in a current.

Everything the theorem needs is derived symbolically; here it is checked against central finite
differences of the generated barrier and observer, a declaration's errors are named, and the theorem
itself (``h_dhat - sigma V_e >= 0`` along trajectories) is checked numerically.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from dopcbf_gym.derive import DeclarationError, derive
from dopcbf_gym.filter import Filter, FilterConfig
from dopcbf_gym.system import Barrier, DisturbedSystem, Gains
from dopcbf_gym.systems.acc import ACCSystem
from dopcbf_gym.systems.quadrotor import PlanarQuadrotor


class Unicycle(DisturbedSystem):
    """A unicycle (speed and turn rate) pushed by a water current, kept off a round rock at the origin.

    Its input direction depends on the state (``g1`` turns with the heading), it has two inputs (the exact
    enumeration of the projection) and its DO-CBF worst case depends on the state.
    """

    name = "unicycle"
    states = ("px", "py", "th")
    inputs = ("v", "w")
    disturbances = ("cx", "cy")
    params = {"R": 1.0, "T_c": 0.5, "c_max": 0.3, "gain": 2.0, "rate": 0.2, "v_max": 2.0}
    default_gains = Gains(alpha=1.0, sigma=2.0, nu=1.0)

    def f(self, x, k):
        return [0, 0, 0]

    def g1(self, x, k):
        return [[sp.cos(x.th), 0], [sp.sin(x.th), 0], [0, 1]]

    def g2(self, x, k):
        return [[1, 0], [0, 1], [0, 0]]

    def observer(self, x, k):
        return [k.gain * x.px, k.gain * x.py]

    def barriers(self, x, d, k):
        r = sp.sqrt(x.px**2 + x.py**2)
        return [
            Barrier(
                "rock",
                h=r - k.R,
                delta=k.T_c * (x.px * d.cx + x.py * d.cy) / r,
                d_worst=[-math.sqrt(2) * k.c_max * x.px / r, -math.sqrt(2) * k.c_max * x.py / r],
            )
        ]

    def omega(self, x, k):
        return k.rate

    def input_bounds(self, k):
        return [-0.5, -2.0], [k.v_max, 2.0]

    def disturbance_bound(self, k):
        return [k.c_max, k.c_max]

    def state_bounds(self, k):
        return [-8.0, -8.0, -math.pi], [8.0, 8.0, math.pi]


SYSTEMS = {"acc": ACCSystem, "quadrotor": PlanarQuadrotor, "unicycle": Unicycle}


def _states(cls, rng, n):
    sys_ = cls()
    b = sys_.bounds()
    lo, hi = np.array(b.x_lo), np.array(b.x_hi)
    x = rng.normal(0, 3, (n, sys_.n))
    fin = np.isfinite(lo) & np.isfinite(hi)
    x[:, fin] = rng.uniform(lo[fin] + 0.05 * (hi - lo)[fin], hi[fin] - 0.05 * (hi - lo)[fin], (n, int(fin.sum())))
    if cls is ACCSystem:
        x[:, 0] = rng.uniform(5, 120, n)
    if cls is Unicycle:  # away from the rock's centre
        ang = rng.uniform(-np.pi, np.pi, n)
        x[:, 0], x[:, 1] = 3 * np.cos(ang), 3 * np.sin(ang)
    return x, np.array(b.d_bound)


def _numeric(cls, expr_matrix):
    der = derive(cls)
    vals = cls().values
    return sp.lambdify([*der.x], sp.Matrix(expr_matrix).subs({s: vals[str(s)] for s in der.k}), modules="numpy")


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b)) / (1.0 + np.abs(np.asarray(b))))


@pytest.mark.parametrize("name", SYSTEMS)
def test_derived_lie_derivatives_and_iota_equal_central_finite_differences(name):
    """h, Lf h, Lg1 h, Lg2 h, d delta/d d_hat and l = dp/dx of the generated code against central differences
    of the generated barrier and observer; iota recomputed from the differences (euler observer: p_d = p)."""
    cls = SYSTEMS[name]
    rng = np.random.default_rng(3)
    flt = Filter(cls(), FilterConfig(observer_discretization="euler", fallback=None), 0.05)
    F = flt.module
    der = derive(cls)
    f_num, g1_num, g2_num = (_numeric(cls, M) for M in (der.F, der.G1, der.G2))
    xs, db = _states(cls, rng, 25)
    eps = 1e-6
    g = flt.gains
    alpha_d = flt.param("alpha_d")
    for x in xs:
        dh = rng.uniform(-0.7, 0.7, flt.l) * db  # inside the bound: no clip
        n, m, l = flt.n, flt.m, flt.l

        def h(layer, xv, dv):
            return np.array([r["h"] for r in flt.rows(layer, xv, dv)])

        def grad(fn, v, step):
            cols = []
            for j in range(len(v)):
                e = np.zeros(len(v))
                e[j] = step
                cols.append((fn(v + e) - fn(v - e)) / (2 * step))
            return np.stack(cols, axis=-1)

        for layer in ("dopcbf", "cbf"):
            rows = flt.rows(layer, x, dh)
            G = grad(lambda xv, layer=layer, dh=dh: h(layer, xv, dh), x, eps)  # (K, n): dh/dx
            fx = np.asarray(f_num(*x), dtype=float).reshape(n)
            G1 = np.asarray(g1_num(*x), dtype=float).reshape(n, m)
            G2 = np.asarray(g2_num(*x), dtype=float).reshape(n, l)
            for i, r in enumerate(rows):
                assert _rel(r["a"], G[i] @ G1) < 1e-6, (name, layer, r["barrier"], "Lg1 h")
                lf = G[i] @ fx
                if layer == "cbf":  # b = -alpha h - Lf h (no iota, no disturbance)
                    assert _rel(r["b"], -g.alpha * r["h"] - lf) < 1e-6, (name, r["barrier"], "Lf h")
                else:
                    lg2 = G[i] @ G2
                    c = grad(lambda dv, x=x: h("dopcbf", x, dv), dh, eps)[i]  # d delta / d d_hat
                    L = grad(lambda xv: np.asarray(F.observer_p(*xv, flt.P), dtype=float), x, eps)  # dp/dx (l, n)
                    b_err = lg2 + c @ (L @ G2)
                    om = float(_numeric(cls, [der.omega])(*x)[0, 0])
                    iota = b_err @ b_err / (4 * g.sigma * (alpha_d - 0.5 * g.alpha)) + g.sigma * om**2 / (2 * g.nu)
                    assert _rel(r["iota"], iota) < 1e-6, (name, r["barrier"], "iota")
                    b = -g.alpha * r["h"] + iota - lf - lg2 @ dh
                    assert _rel(r["b"], b) < 1e-6, (name, r["barrier"], "b")


@pytest.mark.parametrize("name", SYSTEMS)
def test_a_declared_system_gets_every_layer_and_the_theorems_constants(name):
    cls = SYSTEMS[name]
    flt = Filter(cls(), FilterConfig(), 0.1)
    lam = np.linalg.eigvalsh(np.array(flt.module.lg_matrix(*np.zeros(flt.n), flt.P)).reshape(flt.l, flt.l)).min()
    assert flt.param("alpha_d") == pytest.approx(lam - 0.5 * flt.gains.nu)
    assert flt.param("rho") == pytest.approx(math.exp(-lam * 0.1))
    assert tuple(b.name for b in cls().barriers(*_symbols(cls))) == flt.module.BARRIERS


def _symbols(cls):
    der = derive(cls)
    from dopcbf_gym.system import Symbols

    return (Symbols(cls.states, der.x), Symbols(cls.disturbances, der.d), Symbols(tuple(cls.params), der.k))


def _bad(**overrides):
    """A variant of the unicycle with some methods replaced."""
    return type("Bad", (Unicycle,), {"name": "bad", **overrides})


@pytest.mark.parametrize(
    ("cls", "match"),
    [
        (_bad(f=lambda self, x, k: [0, 0]), r"f\(x, k\) must have shape \(3, 1\)"),
        (
            _bad(g1=lambda self, x, k: [[sp.cos(x.th), sp.cos(x.th)], [sp.sin(x.th), sp.sin(x.th)], [0, 0]]),
            "g1 is not of full rank 2",
        ),
        (_bad(observer=lambda self, x, k: [-k.gain * x.px, k.gain * x.py]), "not positive definite"),
        (_bad(observer=lambda self, x, k: [k.gain, k.gain]), "does not depend on the state"),
        (_bad(barriers=lambda self, x, d, k: [Barrier("rock", h=1 / (x.px - x.px) + x.py)]), "not finite"),
        (_bad(barriers=lambda self, x, d, k: [Barrier("rock", h=x.px + sp.Symbol("q"))]), r"uses \['q'\]"),
        (_bad(barriers=lambda self, x, d, k: [Barrier("rock", h=x.px, delta=d.cx * x.px)]), "no d_worst"),
        (
            type(
                "Bad",
                (PlanarQuadrotor,),
                {"name": "bad", "barriers": lambda self, x, d, k: [Barrier("floor", h=x.pz - 1)]},
            ),
            "relative degree",
        ),
        (_bad(barriers=lambda self, x, d, k: []), "non-empty list"),
        (_bad(omega=lambda self, x, k: sp.log(x.px - x.px)), "omega is not finite"),
    ],
)
def test_bad_declarations_are_rejected_naming_what_is_wrong(cls, match):
    with pytest.raises(DeclarationError, match=match):
        derive(cls)


def test_bad_names_and_values_are_rejected_at_construction():
    with pytest.raises(ValueError, match="used twice"):
        type("Twice", (Unicycle,), {"name": "twice", "inputs": ("v", "px")})()
    with pytest.raises(ValueError, match="unknown parameter"):
        Unicycle(radius=2.0)
    with pytest.raises(ValueError, match="must be finite"):
        Unicycle(R=math.inf)
    with pytest.raises(ValueError, match="lo < hi"):
        type("Box", (Unicycle,), {"name": "box", "input_bounds": lambda self, k: ([1.0, 0.0], [0.0, 1.0])})().bounds()
    with pytest.raises(ValueError, match="2 alpha_d > alpha"):
        Filter(Unicycle(), FilterConfig(gains={"alpha": 5.0}), 0.1)
    with pytest.raises(ValueError, match="nu"):
        Filter(Unicycle(), FilterConfig(gains={"nu": 5.0}), 0.1)
    with pytest.raises(ValueError, match="defines no gain presets"):
        Filter(Unicycle(), FilterConfig(gains="paper"), 0.1)


def _current(t, p, phase):
    """A smooth current, |c| <= 0.3 per component and |c'| <= 0.2 m/s^2 (time-varying only)."""
    w = 0.2 / 0.3  # rate 0.3 * w * sqrt(2)... kept under the bound below
    c = 0.21 * np.stack([np.cos(w * t + phase), np.sin(0.7 * w * t + phase)], axis=-1)
    return c


def test_unicycle_theorem_h_minus_sigma_ve_stays_nonnegative_under_adversarial_inputs():
    """The theorem, numerically: every barrier's h_dhat - sigma |d - d_hat|^2 / 2 >= 0 along trajectories driven
    straight at the rock (and at random) while the true current obeys |d'| <= omega."""
    n, dt, steps = 64, 0.02, 1500
    rng = np.random.default_rng(0)
    flt = Filter(Unicycle(), FilterConfig(fallback=None), dt)
    rows = flt.new_rows(n)
    ang = rng.uniform(-np.pi, np.pi, n)
    x = np.stack([4 * np.cos(ang), 4 * np.sin(ang), ang + np.pi + rng.normal(0, 0.3, n)], axis=1)  # facing the rock
    rows.reset(slice(None), x)
    phase = rng.uniform(0, 2 * np.pi, n)
    sigma = flt.gains.sigma
    worst, hit = np.inf, 0
    for k in range(steps):
        t = k * dt
        greedy = np.stack([np.full(n, 2.0), rng.uniform(-0.2, 0.2, n)], axis=1)
        u_ref = np.where((np.arange(n) % 2 == 0)[:, None], greedy, rng.uniform([-0.5, -2.0], [2.0, 2.0], (n, 2)))
        rows.decide(x, u_ref)
        u = rows.u.copy()
        hit += int(rows.out[:, 1].sum())
        for j in range(10):  # the plant: fine Euler steps with the true current
            tt = t + j * dt / 10
            d = _current(tt, x[:, :2], phase)
            x = x + dt / 10 * np.stack(
                [u[:, 0] * np.cos(x[:, 2]) + d[:, 0], u[:, 0] * np.sin(x[:, 2]) + d[:, 1], u[:, 1]], axis=1
            )
        rows.observe(x, u)
        d = _current(t + dt, x[:, :2], phase)
        e = d - rows.d_hat
        h = flt.terms("dopcbf", x, rows.d_hat)["rock"]["h"]
        worst = min(worst, float(np.min(h - 0.5 * sigma * np.sum(e * e, axis=1))))
    print(f"smallest h_dhat - sigma V_e: {worst:.4f}")
    assert worst >= -1e-6, worst
    assert hit > 0.2 * n * steps  # the filter kept the greedy agents off the rock


def test_quadrotor_theorem_h_minus_sigma_ve_stays_nonnegative_under_adversarial_inputs():
    """The same on the quadrotor in wind (fields inside the envelope: |d'| <= omega_t + k_s |v|), for the
    full-throttle and random agents, every barrier."""
    from dopcbf_gym.vector.quadrotor import BatchedQuadrotor

    n = 200
    eng = BatchedQuadrotor(n, None, {"layer": "dopcbf", "fallback": None})
    rng = np.random.default_rng(1)
    eng.set_rows(slice(None), [np.random.default_rng([7, j]) for j in range(n)])
    sigma = eng.filter.gains.sigma
    worst = np.inf
    direction = rng.choice([-1.0, 1.0], (n, 2))
    for _ in range(600):
        a = np.where((np.arange(n) % 2 == 0)[:, None], direction, rng.uniform(-1, 1, (n, 2)))
        eng.step(a)
        d = eng.wind(eng.t, eng.p[:, 1])
        e = d - eng.rows.d_hat
        terms = eng.filter.terms("dopcbf", eng.x, eng.rows.d_hat)
        h = np.min(np.stack([t["h"] for t in terms.values()], axis=1), axis=1)
        worst = min(worst, float(np.min(h - 0.5 * sigma * np.sum(e * e, axis=1))))
    print(f"smallest h_dhat - sigma V_e: {worst:.4f}")
    assert worst >= -1e-6, worst
