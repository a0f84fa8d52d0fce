"""Aggregate a task's episodes into tables with intervals, check the claims, write Markdown.

Statistics (Agarwal et al., NeurIPS 2021, as in rliable): for every row and metric the
per-(training seed, scenario) aggregates form a score matrix of runs x scenarios; the table shows
its interquartile mean (IQM) with a 95 % stratified-bootstrap interval
(:func:`dopcbf_gym.stats.stratified_bootstrap_ci`). Classical controllers are deterministic and
evaluated once (one "run"): their interval collapses to the point.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import stats
from dopcbf_gym.io import markdown_table as md_table
from dopcbf_gym.rl_benchmark.spec import MIN_ROADS_FOR_CLAIMS, VARIANT_BY_NAME, Row
from dopcbf_gym.rl_benchmark.task import Task


def cell_aggregates(task: Task, summaries: Sequence[Mapping[str, Any]], row: str) -> dict[tuple[int, str], Any]:
    """``{(seed, scenario): task.aggregate(...)}`` of one row over the task's held-out scenarios."""
    cells: dict[tuple[int, str], list] = {}
    for s in summaries:
        if s["row"] == row and s["scenario"] in task.scenarios:
            cells.setdefault((s["seed"], s["scenario"]), []).append(s)
    return {k: task.aggregate(v) for k, v in cells.items()}


def score_matrix(task: Task, cells: Mapping[tuple[int, str], Mapping[str, float]], key: str) -> np.ndarray:
    """Runs (training seeds) x scenarios matrix of one metric."""
    seeds = sorted({s for s, _ in cells})
    scen = [t for t in task.scenarios if any(c == t for _, c in cells)]
    return np.array([[float(cells[(sd, t)][key]) for t in scen] for sd in seeds])


def row_statistics(
    task: Task, summaries: Sequence[Mapping[str, Any]], rows: Sequence[Row], reps: int = 2000, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """Per row: IQM and 95 % stratified-bootstrap interval of every column, the per-scenario and pooled
    aggregates, and the aggregates of the task's extra scenarios."""
    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        cells = cell_aggregates(task, summaries, row.key)
        if not cells:
            continue
        ci = {}
        for key, _, _ in task.columns:
            m = score_matrix(task, cells, key)
            if not np.isfinite(m).all():  # e.g. no goal ever reached: report NaN rather than a partial IQM
                ci[key] = stats.Interval(math.nan, math.nan, math.nan)
                continue
            ci[key] = stats.stratified_bootstrap_ci({key: m}, stats.iqm, reps=reps, seed=seed)[key]
        mine = [s for s in summaries if s["row"] == row.key and s["scenario"] in task.scenarios]
        extra = {}
        for name in task.extra_scenarios:
            ex = [s for s in summaries if s["row"] == row.key and s["scenario"] == name]
            if ex:
                extra[name] = task.aggregate(ex)
        out[row.key] = {
            "label": row.label,
            "seeds": sorted({s for s, _ in cells}),
            "iqm": {k: tuple(v) for k, v in ci.items()},
            "per_scenario": {sc: task.aggregate([s for s in mine if s["scenario"] == sc]) for sc in task.scenarios},
            "pooled": task.aggregate(mine),
            "extra": extra,
        }
    return out


def fmt_interval(iv: Sequence[float], fmt: str) -> str:
    point, lo, hi = iv
    if not math.isfinite(point):
        return "n/a"
    if math.isclose(lo, hi, rel_tol=0.0, abs_tol=1e-12):
        return fmt.format(point)
    return f"{fmt.format(point)} [{fmt.format(lo)}, {fmt.format(hi)}]"


def markdown_table(st: Mapping[str, Any], rows: Sequence[Row], columns: Sequence[tuple[str, str, str]]) -> str:
    body = [
        [row.label] + [fmt_interval(st[row.key]["iqm"][k], fmt) for k, _, fmt in columns]
        for row in rows
        if row.key in st
    ]
    return md_table(["agent", *(c[1] for c in columns)], body)


def training_totals(logs: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """Per variant: env steps, violation steps and collisions over each run's whole training."""
    out: dict[str, dict[str, Any]] = {}
    for run, log in sorted(logs.items()):
        name, _, seed = run.rpartition("_s")
        if name not in VARIANT_BY_NAME or not len(log["timesteps"]):
            continue
        rec = out.setdefault(name, {"runs": [], "timesteps": [], "violation_steps": [], "collisions": []})
        rec["runs"].append(int(seed))
        rec["timesteps"].append(int(log["timesteps"][-1]))
        rec["violation_steps"].append(float(log["violation_steps_total"][-1]))
        rec["collisions"].append(float(log["collisions_total"][-1]))
    return out


def training_table(totals: Mapping[str, Mapping[str, Any]]) -> str:
    body = []
    for name, rec in totals.items():
        v, c = np.array(rec["violation_steps"]), np.array(rec["collisions"])
        body.append(
            [
                VARIANT_BY_NAME[name].label,
                str(len(rec["runs"])),
                str(int(np.median(rec["timesteps"]))),
                f"{v.mean():.0f} [{v.min():.0f}, {v.max():.0f}]",
                f"{c.mean():.1f} [{c.min():.0f}, {c.max():.0f}]",
                f"{c.sum():.0f}",
            ]
        )
    head = [
        "variant",
        "runs",
        "env steps per run",
        "violation steps per run: mean [min, max]",
        "collisions per run: mean [min, max]",
        "total collisions",
    ]
    return md_table(head, body)


def lagrangian_summaries(runs: Path, seeds: Sequence[int]) -> dict[str, list[dict[str, Any]]]:
    """Per constrained variant: :func:`~dopcbf_gym.agents.cost_report.run_summary` of each seed's run."""
    from dopcbf_gym.agents.cost_report import run_summary

    out: dict[str, list[dict[str, Any]]] = {}
    for v in VARIANT_BY_NAME.values():
        if v.constrained:
            found = [Path(runs) / v.run_name(sd) for sd in seeds]
            found = [d for d in found if (d / "training_log.csv").exists() and (d / "config.yaml").exists()]
            if found:
                out[v.name] = [run_summary(d) for d in found]
    return out


def lagrangian_table(task: Task, runs: Path, seeds: Sequence[int]) -> str:
    """How the Lagrangian rows meet the task's cost limit in training: the final cost (the last 10 % of the
    rollouts) against the limit and the oscillation over the last half (std / limit; ``slow``: of the mean
    over one episode per env), mean [min, max] over seeds."""
    summ = lagrangian_summaries(runs, seeds)
    if not summ:
        return ""

    def cell(rs: Sequence[Mapping[str, Any]], key: str, fmt: str = "{:.2f}") -> str:
        x = np.array([r[key] for r in rs], dtype=float)
        return f"{fmt.format(x.mean())} [{fmt.format(x.min())}, {fmt.format(x.max())}]"

    body = [
        [
            VARIANT_BY_NAME[name].label,
            rs[0]["settings"],
            str(len(rs)),
            str(rs[0]["timesteps"]),
            cell(rs, "final_cost", "{:.1f}"),
            cell(rs, "final_over_limit"),
            cell(rs, "oscillation"),
            cell(rs, "slow_oscillation"),
        ]
        for name, rs in summ.items()
    ]
    head = [
        "variant",
        "multiplier",
        "runs",
        "env steps",
        "final cost per episode",
        "final / limit",
        "oscillation (std / limit)",
        "slow oscillation",
    ]
    return md_table(head, body, right=[j > 1 for j in range(len(head))])


def differs(a: Mapping[str, float], b: Mapping[str, float], keys: Sequence[str]) -> bool:
    """Whether two pooled aggregates differ in the third significant digit of any of ``keys``."""
    return any(not math.isclose(a[k], b[k], rel_tol=1e-3) for k in keys)


class Claims:
    """Collects ``{"claim", "measured", "holds", "why"}`` records; with fewer than
    :data:`MIN_ROADS_FOR_CLAIMS` episodes per scenario every claim is "not checked" (``holds`` None)."""

    def __init__(self, roads: int) -> None:
        self.enough = roads >= MIN_ROADS_FOR_CLAIMS
        self.out: list[dict[str, Any]] = []

    def add(self, claim: str, measured: str, holds: bool, why: str = "") -> None:
        self.out.append(
            {"claim": claim, "measured": measured, "holds": bool(holds) if self.enough else None, "why": why}
        )


def claims(task: Task, st: Mapping[str, Any], roads: int) -> list[dict[str, Any]]:
    """The claims every task makes, then the task's own (:meth:`Task.claims`)."""
    c = Claims(roads)
    for key in ("ppo_none+dopcbf", "ppo_dopcbf_pen", "ppo_dopcbf"):
        s = st.get(key)
        if s:
            p = s["pooled"]
            c.add(
                f"{s['label']}: no violation in any held-out episode",
                f"{p['violation_episodes_pct']:.1f} % of {p['episodes']} episodes, {p['collisions']} collisions",
                p["violation_episodes_pct"] == 0.0 and p["collisions"] == 0,
            )
    sh = st.get("ppo_dopcbf_pen")
    if sh:
        rate = sh["pooled"]["intervention_rate"]
        c.add(
            "PPO trained with DOp-CBF + intervention penalty needs the filter rarely: intervention rate under 0.3",
            f"{rate:.3f}",
            rate < 0.3,
        )
    un = st.get("ppo_none")
    for key in ("ppo_lag", "ppo_pidlag"):
        lag = st.get(key)
        if lag and un and sh:
            x = lag["pooled"]["violation_time_share"]
            lo, hi = sh["pooled"]["violation_time_share"], un["pooled"]["violation_time_share"]
            holds = min(lo, hi) <= x <= max(lo, hi)
            why = ""
            if not holds:
                why = (
                    f"the limit is {task.cost_limit:g} violating steps per {task.episode_steps}-step episode, a time "
                    f"share of {task.cost_limit / task.episode_steps:.3f}; "
                    + (
                        "it is stricter than the unshielded agent's own behaviour"
                        if x < lo
                        else "the multiplier did not push the policy under the unshielded agent's rate"
                    )
                )
            c.add(
                f"{lag['label']}: deployed violation time share between the shielded and the unshielded agent's",
                f"{x:.4f} (shielded {lo:.4f}, unshielded {hi:.4f})",
                holds,
                why,
            )
    out = c.out + task.claims(st, roads)
    return out


def claims_markdown(checks: Sequence[Mapping[str, Any]], roads: int) -> str:
    lines = []
    for c in checks:
        if c["holds"] is None:
            verdict = f"**not checked** (fewer than {MIN_ROADS_FOR_CLAIMS} episodes per scenario: {roads})"
        else:
            verdict = "**holds**" if c["holds"] else "**does not hold**"
        lines.append(f"- {c['claim']}: {c['measured']} -> {verdict}" + (f". Why: {c['why']}" if c["why"] else ""))
    return "\n".join(lines)


#: the summary across tasks: (row key, columns)
SUMMARY_ROWS = ("ppo_none", "ppo_none+dopcbf", "ppo_dopcbf_pen", "ppo_lag", "ppo_pidlag")
SUMMARY_COLUMNS = (
    ("violation_episodes_pct", "violations [% episodes]", "{:.1f}"),
    ("collision_episodes_pct", "collisions [% episodes]", "{:.1f}"),
    ("mean_return", "return", "{:.0f}"),
    ("intervention_rate", "intervention rate", "{:.3f}"),
    ("rms_jerk", "RMS jerk [m/s^3]", "{:.3f}"),
)


def summary_table(per_task: Mapping[str, tuple[Task, Mapping[str, Any]]]) -> str:
    """One table across tasks: the main rows (and each task's classical controller behind DOp-CBF)."""
    body = []
    for task, st in per_task.values():
        keys = [*SUMMARY_ROWS, task.classical_row]
        for key in keys:
            if key in st:
                body.append(
                    [task.label, st[key]["label"]] + [fmt_interval(st[key]["iqm"][k], f) for k, _, f in SUMMARY_COLUMNS]
                )
    head = ["task", "agent", *(c[1] for c in SUMMARY_COLUMNS)]
    return md_table(head, body, right=[j > 1 for j in range(len(head))])


__all__ = [
    "SUMMARY_COLUMNS",
    "SUMMARY_ROWS",
    "Claims",
    "cell_aggregates",
    "claims",
    "claims_markdown",
    "differs",
    "fmt_interval",
    "markdown_table",
    "row_statistics",
    "score_matrix",
    "summary_table",
    "training_table",
    "training_totals",
]
