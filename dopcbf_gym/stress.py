"""The stress suite: the filter's defaults against roads, agents, leaders and models it was not tuned on.

A *cell* is one road family x agent x leader x model mismatch x filter setting; each runs
``episodes`` episodes from random initial states inside the safe set, as the rows of one
:class:`~dopcbf_gym.vector.engine.BatchedACC` (the same formulas as the scalar wrapper, tested
against it). Per cell it records: episodes whose true barrier went below zero (violations),
the smallest ``h_true`` [m], collisions, infeasible QP steps, the share of time the envelope
monitor flagged (``assumptions_hold = False``), and violations that no flag preceded.

Road families (each draws its own random road per episode; grades stay in ``+-theta_max``):

| family | in the envelope? | what it is |
| --- | --- | --- |
| `ramp` | yes | linear grade ramps at exactly `kappa_max` between random grades |
| `sine` | yes | `theta = A sin(2 pi s / lambda)` with peak rate `kappa_max` |
| `crest` | yes | crests and sags: full-range grade reversals at `kappa_max` |
| `ramp_steep` | no | ramps at 3-10 x `kappa_max` |
| `sine_fast` | no | sinusoids at 2-6 x `kappa_max` |
| `crest_sharp` | no | grade reversals of `+-theta_max` within 2-10 m |
| `step` | no | grade steps (0.2 m transitions) between random grades |

Agents: `full_throttle`, `bang_bang` (+-1, switching every 0.5 s), `random` (uniform in
[-1, 1]), `tailgater` (full throttle unless the gap is below 3 m, then full braking).
Leaders: `constant` (20 m/s), `braking` (random hard braking), `hwfet` (the EPA trace),
`stop_and_go` (repeated stops to standstill). Mismatch (the plant against the filter's
model): `none`, `heavy` (mass +10 %, drag -20 %), `light` (mass -10 %, drag +20 %).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.envs.acc_config import GradedACCConfig
from dopcbf_gym.envs.leaders import LeaderConfig, draw_plan
from dopcbf_gym.io import markdown_table as md_table
from dopcbf_gym.model import ACCModel, VehicleParams
from dopcbf_gym.roads import KnotRoad, RoadProfile
from dopcbf_gym.systems.acc import DesignEnvelope
from dopcbf_gym.task import true_barrier
from dopcbf_gym.vector.engine import BatchedACC

ROAD_FAMILIES = ("ramp", "sine", "crest", "ramp_steep", "sine_fast", "crest_sharp", "step")
#: the families whose every road lies inside the default envelope (by construction)
INSIDE_FAMILIES = ("ramp", "sine", "crest")
AGENTS = ("full_throttle", "bang_bang", "random", "tailgater")
LEADERS = ("constant", "braking", "hwfet", "stop_and_go")
MISMATCHES = {"none": (1.0, 1.0), "heavy": (1.1, 0.8), "light": (0.9, 1.2)}  # plant (mass, drag) factors
#: filter settings: name -> (layer, gains, fallback, roads declared to the monitor)
SETTINGS = {
    "default": ("dopcbf", None, "auto", True),
    "undeclared": ("dopcbf", None, "auto", False),
    "no_fallback": ("dopcbf", None, None, True),
    "paper": ("dopcbf", "paper", None, True),
}
#: how the report names the settings
SETTING_LABELS = {
    "default": "default (certified, robust fallback)",
    "undeclared": "default, undeclared roads",
    "no_fallback": "certified, no fallback",
    "paper": "paper (omega = 0)",
}
#: the fields of one cell, in the order of ``cells.csv`` (a fresh and a resumed run write the same file)
CELL_COLUMNS = (
    "setting", "family", "inside", "agent", "leader", "mismatch", "episodes", "violations", "min_h_true_m",
    "collisions", "infeasible_steps", "flagged_share", "unflagged_violations",
)  # fmt: skip
#: a true barrier below this [m] counts as a violation (round-off is ~1e-12 m)
VIOLATION_TOL_M = 1e-6
#: the stop-and-go leader's speed schedule [s], [m/s]: repeated stops to standstill
STOP_AND_GO = ((0, 15, 22, 30, 40, 48, 55, 65, 75, 82, 90, 200), (15, 15, 0, 0, 12, 12, 0, 0, 18, 0, 0, 0))


def _road_length(horizon_s: float) -> float:
    return 45.0 * horizon_s + 100.0  # longer than any ego drives in the horizon


def make_road(family: str, rng: np.random.Generator, env: DesignEnvelope, length_m: float) -> RoadProfile:
    """One random road of ``family`` (:data:`ROAD_FAMILIES`) for ``env``; grades within ``+-theta_max``."""
    V.choice("road family", family, ROAD_FAMILIES)
    th_max, kappa = 0.98 * env.theta_max, env.kappa_max
    s, th = [0.0], [float(rng.uniform(-th_max, th_max))]
    if family in ("sine", "sine_fast"):
        rate = kappa * (1.0 if family == "sine" else rng.uniform(2.0, 6.0))
        amp = rng.uniform(0.3, 1.0) * th_max
        wavelength = 2.0 * math.pi * amp / rate
        ss = np.arange(0.0, length_m, wavelength / 64.0)
        # knots on the sine, linearly interpolated: the declared rate is the largest chord slope <= rate
        return KnotRoad(ss, amp * np.sin(2.0 * math.pi * ss / wavelength), interpolation="linear", name=family)
    while s[-1] < length_m:
        if family in ("ramp", "ramp_steep"):
            target = float(rng.uniform(-th_max, th_max))
            rate = kappa * (1.0 if family == "ramp" else rng.uniform(3.0, 10.0))
            run = abs(target - th[-1]) / rate
        elif family in ("crest", "crest_sharp"):
            target = -math.copysign(th_max, th[-1] if th[-1] != 0.0 else 1.0)
            run = abs(target - th[-1]) / kappa if family == "crest" else float(rng.uniform(2.0, 10.0))
        else:  # step
            target = float(rng.uniform(-th_max, th_max))
            run = 0.2
        hold = float(rng.uniform(20.0, 200.0))
        s += [s[-1] + hold, s[-1] + hold + max(run, 1e-3)]
        th += [th[-1], target]
    return KnotRoad(s, th, interpolation="linear", name=family)


class StressAgent:
    """The adversarial agents (:data:`AGENTS`) as batched policies ``obs (N, 5) -> (N, 1)``."""

    def __init__(self, kind: str, n: int, dt: float, rng: np.random.Generator) -> None:
        self.kind = V.choice("agent", kind, AGENTS)
        self.n, self.dt, self.rng = n, dt, rng
        self.phase = rng.integers(0, 5, n)  # bang-bang: steps into the 0.5 s period at t = 0
        self.k = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        kind, n = self.kind, self.n
        if kind == "full_throttle":
            a = np.ones(n)
        elif kind == "bang_bang":
            period = max(1, round(0.5 / self.dt))
            a = np.where(((self.k + self.phase) // period) % 2 == 0, 1.0, -1.0)
        elif kind == "random":
            a = self.rng.uniform(-1.0, 1.0, n)
        else:
            a = np.where(obs[:, 0] < 3.0, -1.0, 1.0)
        self.k += 1
        return a


def leader_config(kind: str) -> LeaderConfig:
    """The suite's leader of kind ``kind`` (:data:`LEADERS`; ``"stop_and_go"`` is the trace STOP_AND_GO)."""
    V.choice("leader", kind, LEADERS)
    if kind == "hwfet":
        return LeaderConfig.hwfet()
    if kind == "stop_and_go":
        return LeaderConfig(kind="trace", time=STOP_AND_GO[0], speed=STOP_AND_GO[1], offset=0.0)
    return LeaderConfig(kind=kind)


@dataclass(frozen=True)
class StressConfig:
    """What the suite runs (every combination of the listed names is a cell).

    | field | unit | meaning |
    | --- | --- | --- |
    | `episodes` | - | episodes per cell |
    | `horizon_s` | s | episode length |
    | `families`, `agents`, `leaders`, `mismatches`, `settings` | - | the names of the cells' axes |
    | `envelope` | - | the :class:`DesignEnvelope` the roads are drawn against and the filters hold |
    | `seed` | - | base seed (each job draws from `[seed, job index]`) |
    """

    episodes: int = 15
    horizon_s: float = 60.0
    families: tuple[str, ...] = ROAD_FAMILIES
    agents: tuple[str, ...] = AGENTS
    leaders: tuple[str, ...] = LEADERS
    mismatches: tuple[str, ...] = tuple(MISMATCHES)
    settings: tuple[str, ...] = tuple(SETTINGS)
    envelope: DesignEnvelope = field(default_factory=DesignEnvelope)
    seed: int = 0

    def __post_init__(self) -> None:
        V.positive_int("episodes", self.episodes)
        V.positive("horizon_s", self.horizon_s)
        for name, options in (
            ("families", ROAD_FAMILIES),
            ("agents", AGENTS),
            ("leaders", LEADERS),
            ("mismatches", tuple(MISMATCHES)),
            ("settings", tuple(SETTINGS)),
        ):
            values = tuple(getattr(self, name))
            if not values:
                raise ValueError(f"stress {name} must name at least one of {options}")
            for v in values:
                V.choice(f"stress {name[:-1] if name != 'mismatches' else 'mismatch'}", v, options)
            object.__setattr__(self, name, values)
        object.__setattr__(self, "envelope", V.from_mapping(DesignEnvelope, self.envelope, "envelope"))

    @property
    def n_episodes(self) -> int:
        return (
            self.episodes
            * len(self.families)
            * len(self.agents)
            * len(self.leaders)
            * len(self.mismatches)
            * len(self.settings)
        )

    def jobs(self) -> list[tuple[str, str, str]]:
        """One job per (setting, leader, mismatch): an engine of every family x agent x episode row."""
        return [(st, ld, mm) for st in self.settings for ld in self.leaders for mm in self.mismatches]

    def fingerprint(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("settings")
        d.pop("leaders")
        d.pop("mismatches")
        return d


def initial_states(
    rng: np.random.Generator, v_lead0: np.ndarray, model: ACCModel, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Random ``(D0, v0)`` inside every layer's safe set: the worst-decline safe distance plus the
    observer-error term ``sigma d_max^2 / 2`` (the initial estimate 0 may be off by ``d_max``)."""
    p = model.params
    n = len(v_lead0)
    v0 = np.clip(v_lead0 + rng.uniform(-5.0, 5.0, n), 0.0, 35.0)
    safe = p.reaction_time * v0 + v0 * v0 / (2.0 * (p.mu * p.g - p.d_max))
    return safe + 0.5 * sigma * p.d_max**2 + rng.uniform(1.0, 40.0, n), v0


def run_job(cfg: StressConfig, setting: str, leader: str, mismatch: str, job_index: int) -> list[dict[str, Any]]:
    """Run one engine: every family x agent x episode row for this setting, leader and mismatch."""
    layer, gains, fallback, declared = SETTINGS[setting]
    rng = np.random.default_rng([cfg.seed, job_index])
    env = cfg.envelope
    nominal = VehicleParams(theta_max=env.theta_max)
    fm, fd = MISMATCHES[mismatch]
    plant = replace(nominal, mass=nominal.mass * fm, drag=nominal.drag * fd)
    config = GradedACCConfig.for_preset("acc", params=plant, leader=leader_config(leader))
    cells = [(fam, ag) for ag in cfg.agents for fam in cfg.families]  # one agent's rows together
    E = cfg.episodes
    n = len(cells) * E
    length = _road_length(cfg.horizon_s)
    roads = [make_road(fam, rng, env, length) for fam, _ in cells for _ in range(E)]
    plans = [draw_plan(config.leader, rng) for _ in range(n)]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the paper preset's "not certified" warning: known here
        eng = BatchedACC(
            n, config, {"layer": layer, "gains": gains, "model": nominal, "envelope": env, "fallback": fallback},
            declared_roads=declared,
        )  # fmt: skip
    v_lead0 = np.array([p.speed0 for p in plans])
    if eng.filter is None:  # cannot happen: the engine was given a safety config
        raise RuntimeError("the stress engine has no filter")
    D0, v0 = initial_states(rng, v_lead0, eng.plant, eng.filter.gains.sigma)
    eng.set_rows(np.arange(n), D0, v0, v_lead0, roads, plans)
    per_agent = E * len(cfg.families)
    agents = [StressAgent(ag, per_agent, config.dt, rng) for ag in cfg.agents]
    steps = int(round(cfg.horizon_s / config.dt))
    alive = np.ones(n, dtype=bool)
    min_h = np.asarray(true_barrier(eng.D, eng.v, eng.roads.grade(eng.s), eng.plant))  # arrays in, an array out
    first_violation = np.full(n, -1)
    first_flag = np.where(eng.hold, -1, 0)  # -1: never flagged; step index (0 = at the start)
    flagged_steps = np.zeros(n)
    infeasible = np.zeros(n)
    collided = np.zeros(n, dtype=bool)
    counted = np.zeros(n)
    obs = eng.observation()
    for k in range(1, steps + 1):
        act = np.concatenate([a(obs[i * per_agent : (i + 1) * per_agent]) for i, a in enumerate(agents)])
        res = eng.step(np.clip(act, -1.0, 1.0))
        obs = eng.observation()
        live = alive
        counted += live
        h = np.where(live, res.h_true, np.inf)
        min_h = np.minimum(min_h, h)
        newly = live & (res.h_true < -VIOLATION_TOL_M) & (first_violation < 0)
        first_violation[newly] = k
        not_hold = live & ~res.assumptions_hold
        first_flag[not_hold & (first_flag < 0)] = k
        flagged_steps += not_hold
        infeasible += live & ~res.feasible
        collided |= live & res.collided
        alive = alive & ~res.collided  # the env terminates at a collision
    rows = []
    for c, (fam, ag) in enumerate(cells):
        sl = slice(c * E, (c + 1) * E)
        viol = first_violation[sl] >= 0
        ff = first_flag[sl]
        unflagged = viol & ((ff < 0) | (ff > first_violation[sl]))
        rows.append(
            {
                "setting": setting,
                "family": fam,
                "inside": fam in INSIDE_FAMILIES,
                "agent": ag,
                "leader": leader,
                "mismatch": mismatch,
                "episodes": E,
                "violations": int(viol.sum()),
                "min_h_true_m": float(min_h[sl].min()),
                "collisions": int(collided[sl].sum()),
                "infeasible_steps": int(infeasible[sl].sum()),
                "flagged_share": float(flagged_steps[sl].sum() / max(counted[sl].sum(), 1.0)),
                "unflagged_violations": int(unflagged.sum()),
            }
        )
    return rows


def run_stress(
    cfg: StressConfig,
    out_dir: Path | str,
    resume: bool = True,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) every job; one atomic JSON file per job in ``out_dir/jobs``. Returns all cells (dicts keyed
    by :data:`CELL_COLUMNS`, in that order, whether computed or read back)."""
    import json

    from dopcbf_gym.io import atomic_write_json, jsonable

    out = Path(out_dir)
    (out / "jobs").mkdir(parents=True, exist_ok=True)
    fp = cfg.fingerprint()
    rows: list[dict[str, Any]] = []
    jobs = cfg.jobs()
    t0 = time.perf_counter()
    for i, (st, ld, mm) in enumerate(jobs):
        path = out / "jobs" / f"{st}__{ld}__{mm}.json"
        try:
            done = json.loads(path.read_text()) if resume and path.exists() else None
        except (OSError, ValueError):
            done = None  # a damaged file is recomputed
        if done is not None and done.get("config") == jsonable(fp):
            rows += [{k: c[k] for k in CELL_COLUMNS} for c in done["cells"]]  # the file's keys are sorted
            if progress:
                progress(f"[{i + 1}/{len(jobs)}] {st} / {ld} / {mm}: cached")
            continue
        t1 = time.perf_counter()
        cells = run_job(cfg, st, ld, mm, job_index=_job_seed(st, ld, mm))
        atomic_write_json(path, {"config": jsonable(fp), "cells": cells})
        rows += cells
        if progress:
            v = sum(c["violations"] for c in cells)
            progress(
                f"[{i + 1}/{len(jobs)}] {st} / {ld} / {mm}: {sum(c['episodes'] for c in cells)} episodes, "
                f"{v} violations, {time.perf_counter() - t1:.1f} s (total {time.perf_counter() - t0:.0f} s)"
            )
    return rows


def _job_seed(setting: str, leader: str, mismatch: str) -> int:
    """The same roads, leaders and starts for every setting (the settings differ only in the filter)."""
    return LEADERS.index(leader) * 10 + list(MISMATCHES).index(mismatch)


# --- tables ---------------------------------------------------------------------------------


def aggregate(rows: Iterable[dict[str, Any]], keys: tuple[str, ...]) -> list[dict[str, Any]]:
    """Sum the cells over everything but ``keys`` (min of ``min_h_true_m``; time-weighted flag share)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for key, rs in groups.items():
        eps = sum(r["episodes"] for r in rs)
        out.append(
            {
                **dict(zip(keys, key, strict=True)),
                "episodes": eps,
                "violations": sum(r["violations"] for r in rs),
                "min_h_true_m": min(r["min_h_true_m"] for r in rs),
                "collisions": sum(r["collisions"] for r in rs),
                "infeasible_steps": sum(r["infeasible_steps"] for r in rs),
                "flagged_share": sum(r["flagged_share"] * r["episodes"] for r in rs) / eps,
                "unflagged_violations": sum(r["unflagged_violations"] for r in rs),
            }
        )
    return out


def markdown_table(rows: list[dict[str, Any]], keys: tuple[str, ...]) -> str:
    cols = (
        *keys,
        "episodes",
        "violations",
        "min_h_true_m",
        "collisions",
        "infeasible_steps",
        "flagged_share",
        "unflagged_violations",
    )
    head = {
        "min_h_true_m": "min h_true [m]",
        "infeasible_steps": "infeasible steps",
        "flagged_share": "time flagged",
        "unflagged_violations": "violations not flagged first",
    }

    def fmt(c, v):
        if c == "min_h_true_m":
            return f"{v:.3f}"
        if c == "flagged_share":
            return f"{100 * v:.1f} %"
        if isinstance(v, bool):
            return "inside" if v else "outside"
        if c == "setting":
            return SETTING_LABELS.get(v, v)
        return f"{v:,}" if isinstance(v, int) else str(v)

    return md_table(
        [head.get(c, c.replace("_", " ")) for c in cols], [[fmt(c, r[c]) for c in cols] for r in rows], right=False
    )


def report(rows: list[dict[str, Any]], cfg: StressConfig, wall_s: float | None = None) -> str:
    """The generated Markdown report: totals, then per family, per agent, per leader and per mismatch.

    A function of the cells and ``cfg`` alone unless ``wall_s`` is given (`dopcbf stress` does
    not: a resumed run's report is the fresh run's, byte for byte, and says its time on stderr).
    """
    env = cfg.envelope
    parts = [
        "# Stress suite",
        "",
        f"Generated by `dopcbf stress`: {sum(r['episodes'] for r in rows):,} episodes of {cfg.horizon_s:g} s "
        f"({cfg.episodes} per cell), envelope theta_max = {env.theta_max:g} rad, kappa_max = {env.kappa_max:g} rad/m, "
        f"v in [{env.v_min:g}, {env.v_max:g}] m/s"
        + ("" if wall_s is None else f"; wall time {wall_s:.0f} s")
        + ". A violation is an episode whose true barrier went below "
        f"{-VIOLATION_TOL_M:g} m; 'not flagged first' counts violations with no `assumptions_hold = False` "
        "at or before their first violating step.",
        "",
        "## Totals (inside / outside the envelope)",
        "",
        markdown_table(
            sorted(aggregate(rows, ("setting", "inside")), key=lambda r: (r["setting"], not r["inside"])),
            ("setting", "inside"),
        ),
    ]
    for key in ("family", "agent", "leader", "mismatch"):
        agg = sorted(aggregate(rows, ("setting", key)), key=lambda r: (r["setting"], str(r[key])))
        parts += ["", f"## By {key}", "", markdown_table(agg, ("setting", key))]
    return "\n".join(parts) + "\n"
