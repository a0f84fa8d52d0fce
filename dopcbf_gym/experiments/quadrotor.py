"""The quadrotor-in-wind study: the four layers behind the goal-reaching PD controller on seeded wind fields.

Every layer flies the same episodes: wind field, start and goals come from one generator per episode
(``numpy.random.default_rng([seed, episode])``), the PD controller (:class:`~dopcbf_gym.agents.goal_pd.GoalPD`)
gives the nominal input, the layer filters it (no fallback: the layers as the paper compares them), and
the batched engine (:class:`~dopcbf_gym.vector.quadrotor.BatchedQuadrotor`) flies all episodes at once. An
episode ends at a collision. Per layer: violations (``h_true < 0`` with the true wind), collisions, the
smallest ``h_true``, the time to the first goal and the goals reached (conservatism), the RMS jerk
(comfort), and how often the filter acted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.goal_pd import GoalPD
from dopcbf_gym.envs.quadrotor import QuadrotorConfig
from dopcbf_gym.io import atomic_save_figure, atomic_write_json, fingerprint, markdown_table
from dopcbf_gym.layer_sets import QUADROTOR_ORDER
from dopcbf_gym.layers import LAYERS
from dopcbf_gym.vector.quadrotor import BatchedQuadrotor

#: a true barrier below this [m] counts as a violation (round-off is ~1e-12 m)
VIOLATION_TOL_M = 1e-6
#: the study's layers, in the report's order
STUDY_LAYERS = QUADROTOR_ORDER
LABELS = {
    "dopcbf": "DOp-CBF",
    "docbf": "DO-CBF",
    "robust": "robust",
    "cbf": "CBF (ignores the wind)",
    "none": "no filter",
}


@dataclass(frozen=True)
class QuadrotorStudyConfig:
    """What the study runs.

    | field | unit | meaning |
    | --- | --- | --- |
    | `fields` | - | seeded wind fields (episodes) per layer |
    | `horizon_s` | s | episode length |
    | `seed` | - | the first generator's seed |
    | `layers` | - | the layers compared |
    | `env` | - | the :class:`QuadrotorConfig` (or a dict of its fields) |
    | `kp`, `kd` | 1/s^2, 1/s | the PD controller's gains |
    """

    fields: int = 1000
    horizon_s: float = 30.0
    seed: int = 0
    layers: tuple[str, ...] = STUDY_LAYERS
    env: Any = field(default_factory=QuadrotorConfig)
    kp: float = 1.5
    kd: float = 2.0

    def __post_init__(self) -> None:
        V.positive_int("fields", self.fields)
        V.positive("horizon_s", self.horizon_s)
        for layer in self.layers:
            V.choice("layer", layer, LAYERS)
        object.__setattr__(self, "layers", tuple(self.layers))
        object.__setattr__(self, "env", V.from_mapping(QuadrotorConfig, self.env, "env"))

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / self.env.dt))


def run_layer(cfg: QuadrotorStudyConfig, layer: str, record: int = 0) -> tuple[dict[str, Any], list[np.ndarray]]:
    """Fly every episode behind ``layer`` (``"none"``: no filter); returns the summary and the positions of the
    first ``record`` episodes (each ``(steps + 1, 2)``, cut at a collision)."""
    n, dt = cfg.fields, cfg.env.dt
    eng = BatchedQuadrotor(n, cfg.env, None if layer == "none" else {"layer": layer, "fallback": None})
    eng.set_rows(slice(None), [np.random.default_rng([cfg.seed, j]) for j in range(n)])
    pd = GoalPD(cfg.kp, cfg.kd)
    alive = np.ones(n, dtype=bool)
    min_h = eng.true_barrier()[0]
    first_goal = np.full(n, np.nan)
    steps_alive = np.zeros(n)
    jerk2 = np.zeros(n)
    interventions = np.zeros(n)
    infeasible = np.zeros(n)
    path = np.zeros(n)
    goals = np.zeros(n)
    traces = [[eng.p[i].copy()] for i in range(min(record, n))]
    for k in range(cfg.steps):
        p0 = eng.p.copy()
        res = eng.step(pd(eng.observation()))
        live = alive
        min_h = np.where(live, np.minimum(min_h, res.h_true), min_h)
        steps_alive += live
        jerk2 += np.where(live, res.jerk**2, 0.0)
        path += np.where(live, np.linalg.norm(eng.p - p0, axis=1), 0.0)
        goals += live & res.reached
        first_goal = np.where(np.isnan(first_goal) & live & res.reached, (k + 1) * dt, first_goal)
        if res.intervened is not None:
            interventions += live & res.intervened
            infeasible += live & ~res.feasible  # type: ignore[operator]
        for i, tr in enumerate(traces):
            if live[i]:
                tr.append(eng.p[i].copy())
        alive = alive & ~res.collided
    reached = ~np.isnan(first_goal)
    summary = {
        "layer": layer,
        "episodes": n,
        "violations": int(np.sum(min_h < -VIOLATION_TOL_M)),
        "collisions": int(np.sum(~alive)),
        "min_h_true_m": float(min_h.min()),
        "reached_pct": 100.0 * float(reached.mean()),
        "time_to_goal_median_s": float(np.median(first_goal[reached])) if reached.any() else math.nan,
        "goals_mean": float(goals.mean()),
        "path_per_goal_m": float(path.sum() / goals.sum()) if goals.sum() else math.nan,
        "rms_jerk": float(np.sqrt(jerk2.sum() / steps_alive.sum())),
        "intervention_rate": float(interventions.sum() / steps_alive.sum()) if layer != "none" else 0.0,
        "infeasible_steps": int(infeasible.sum()),
    }
    return summary, [np.array(t) for t in traces]


def run_study(cfg: QuadrotorStudyConfig, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every layer of ``cfg``; returns ``{"config": fingerprint, "rows": [...], "traces": {layer: [...]}}``."""
    rows, traces = [], {}
    for layer in cfg.layers:
        summary, tr = run_layer(cfg, layer, record=1)
        rows.append(summary)
        traces[layer] = tr
        if progress:
            progress(
                f"{layer}: {summary['violations']} violations, {summary['collisions']} collisions in "
                f"{summary['episodes']} episodes; median time to goal {summary['time_to_goal_median_s']:.2f} s"
            )
    return {"config": fingerprint(_describe(cfg)), "rows": rows, "traces": traces}


def _describe(cfg: QuadrotorStudyConfig) -> dict[str, Any]:
    return {
        "fields": cfg.fields,
        "horizon_s": cfg.horizon_s,
        "seed": cfg.seed,
        "layers": cfg.layers,
        "kp": cfg.kp,
        "kd": cfg.kd,
        "env": cfg.env,
    }


def markdown(result: dict[str, Any], cfg: QuadrotorStudyConfig) -> str:
    """The study's table (generated)."""
    header = [
        "layer",
        "episodes",
        "violations",
        "collisions",
        "min h_true [m]",
        "reached a goal [%]",
        "time to first goal, median [s]",
        "goals in 30 s, mean",
        "path per goal [m]",
        "RMS jerk [m/s^3]",
        "intervention rate",
        "infeasible steps",
    ]

    def f(x: float, spec: str) -> str:
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)

    body = [
        [
            LABELS[r["layer"]],
            f"{r['episodes']:,}",
            f"{r['violations']:,}",
            f"{r['collisions']:,}",
            f(r["min_h_true_m"], ".3f"),
            f(r["reached_pct"], ".1f"),
            f(r["time_to_goal_median_s"], ".2f"),
            f(r["goals_mean"], ".2f"),
            f(r["path_per_goal_m"], ".1f"),
            f(r["rms_jerk"], ".2f"),
            f(r["intervention_rate"], ".3f"),
            f"{r['infeasible_steps']:,}",
        ]
        for r in result["rows"]
    ]
    k = cfg.env.params
    w = cfg.env.wind
    return (
        f"Generated by `dopcbf quadrotor` (config {result['config']}): {cfg.fields:,} seeded wind fields "
        f"({w.kind}: constant up to 60 % of the bound, a shear layer of gradient <= {w.gradient:g} 1/s, {w.gusts} gusts "
        f"of combined rate <= {w.rate_t:g} m/s^3, clipped to +-[{w.max_x:g}, {w.max_z:g}] m/s^2) x {cfg.horizon_s:g} s "
        f"per layer; the PD controller (k_p = {cfg.kp:g}, k_d = {cfg.kd:g}) behind each layer, no fallback; corridor "
        f"{k['x_hi'] - k['x_lo']:g} m x {k['z_hi'] - k['z_lo']:g} m with an obstacle of radius {k['r_obs']:g} m. "
        f"A violation is an episode whose true barrier (the wind as it is) went below {-VIOLATION_TOL_M:g} m.\n\n"
        + markdown_table(header, body)
        + "\n"
    )


def figure(result: dict[str, Any], cfg: QuadrotorStudyConfig, path: str | Path) -> Path:
    """The first episode's trajectories in the corridor, one per layer, with the wind field at mid-flight."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from dopcbf_gym.envs.wind import WindBatch

    k = cfg.env.params
    fig, ax = plt.subplots(figsize=(9, 2.9))
    ax.add_patch(Rectangle((k["x_lo"], k["z_lo"]), k["x_hi"] - k["x_lo"], k["z_hi"] - k["z_lo"], fill=False, lw=2))
    ax.add_patch(Circle((k["ox"], k["oz"]), k["r_obs"], color="0.6"))
    wind = WindBatch(1, cfg.env.wind)
    rng = np.random.default_rng([cfg.seed, 0])
    wind.set_rows(0, rng, (k["z_lo"], k["z_hi"]))
    xs, zs = np.meshgrid(
        np.linspace(k["x_lo"] + 2, k["x_hi"] - 2, 14), np.linspace(k["z_lo"] + 0.7, k["z_hi"] - 0.7, 5)
    )
    w = np.array([wind(np.array([0.5 * cfg.horizon_s]), np.array([z]))[0] for z in zs.ravel()])
    ax.quiver(
        xs.ravel(),
        zs.ravel(),
        w[:, 0],
        w[:, 1],
        color="tab:orange",
        alpha=0.6,
        scale=25,
        width=0.002,
        label=f"wind at t = {0.5 * cfg.horizon_s:g} s",
    )
    colors = {"dopcbf": "tab:blue", "docbf": "tab:green", "robust": "tab:purple", "cbf": "tab:red", "none": "k"}
    for layer, traces in result["traces"].items():
        if traces:
            tr = traces[0]
            ax.plot(tr[:, 0], tr[:, 1], color=colors[layer], lw=1.2, label=LABELS[layer])
    ax.set_xlim(k["x_lo"] - 0.5, k["x_hi"] + 0.5)
    ax.set_ylim(k["z_lo"] - 0.5, k["z_hi"] + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(
        f"The first {cfg.horizon_s:g} s episode (wind field 0), the PD controller behind each layer", fontsize=9
    )
    ax.legend(fontsize=7, loc="upper center", ncol=5, bbox_to_anchor=(0.5, -0.25))
    fig.tight_layout()
    out = atomic_save_figure(fig, path)
    plt.close(fig)
    return out


def write_results(result: dict[str, Any], cfg: QuadrotorStudyConfig, out: str | Path) -> list[Path]:
    """``summary.json``, ``report.md`` and ``trajectories.png`` under ``out`` (atomically)."""
    from dopcbf_gym.io import atomic_write_text

    out = Path(out)
    rows = {"config": result["config"], "rows": result["rows"]}
    return [
        atomic_write_json(out / "summary.json", rows),
        atomic_write_text(out / "report.md", "# Quadrotor in wind\n\n" + markdown(result, cfg)),
        figure(result, cfg, out / "trajectories.png"),
    ]


__all__ = [
    "LABELS",
    "QuadrotorStudyConfig",
    "STUDY_LAYERS",
    "figure",
    "markdown",
    "run_layer",
    "run_study",
    "write_results",
]
