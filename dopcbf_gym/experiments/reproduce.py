"""The paper's experiments end to end (the library behind ``dopcbf reproduce``).

1. Three-section road, regular CBF / DO-CBF / DOp-CBF / robust, scalar OSQP path
   (:func:`run_experiment`), 100 s at ``dt = 0.01`` s.
2. The sigma study: DOp-CBF on the same road for several ``sigma``.
3. The random-road study, DO-CBF vs DOp-CBF, batched and resumable (:func:`run_study`).
4. A cross-check of the batched study against the scalar OSQP path on the first roads.
5. What certifying costs (:mod:`~dopcbf_gym.experiments.conservatism`: the gain presets and the
   robust layer on the three-section and the random roads) and the comfort ablation
   (:mod:`~dopcbf_gym.experiments.comfort`: where DOp-CBF is smoother than DO-CBF).
6. Files in ``out``: PNG figures, ``summary.json`` (every number and the parameters),
   CSVs, ``paper_vs_measured.md``, ``conservatism.md``, ``comfort.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym import _validate as V
from dopcbf_gym.agents.nominal import CLFParams
from dopcbf_gym.experiments import comfort, conservatism, plots
from dopcbf_gym.experiments.paper import PAPER, markdown
from dopcbf_gym.experiments.runner import TIMESERIES_COLUMNS, ExperimentConfig, run_experiment
from dopcbf_gym.experiments.study import KEEP, StudyConfig, run_study
from dopcbf_gym.io import (
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    atomic_write_timeseries_csv,
    jsonable,
)
from dopcbf_gym.layer_sets import PAPER_ORDER
from dopcbf_gym.metrics import distribution, improvement_pct, safety_counts
from dopcbf_gym.roads import three_section_road
from dopcbf_gym.systems.acc import CBFGains

LAYERS_3S = PAPER_ORDER

#: files every reproduce run writes (relative to ``out``)
OUTPUT_FILES = (
    "three_section.png",
    "sigma.png",
    "random_roads.png",
    "summary.json",
    "runs.csv",
    "timeseries.csv",
    "random_roads.csv",
    "paper_vs_measured.md",
    "conservatism.md",
    "comfort.md",
)
#: written unless the studies are skipped (``--quick``)
STUDY_FILES = ("conservatism.png",)


@dataclass(frozen=True)
class ReproduceOptions:
    """What ``dopcbf reproduce`` runs (``quick``: 20 roads and no cross-check by default)."""

    out: str = "results/reproduce"
    roads: int = 1000
    seed: int = 0
    workers: int | None = None
    backend: str = "local"
    address: str | None = None
    preset: str = "paper"
    sigmas: tuple[float, ...] = (0.5, 5.0, 50.0)
    chunk_size: int = 200
    check_roads: int = 2
    horizon_s: float = 100.0
    dt: float = 0.01
    warmup_s: float = 5.0
    gains: CBFGains = field(default_factory=CBFGains)
    clf: CLFParams = field(default_factory=CLFParams)
    solver: str = "osqp"
    dt_check: bool = True
    progress: bool = True
    ablation_roads: int = 50
    studies: bool = True

    def __post_init__(self) -> None:
        V.positive_int("roads", self.roads)
        from dopcbf_gym.parallel import BACKENDS

        V.choice("backend", self.backend, BACKENDS)
        V.positive_int("chunk_size", self.chunk_size)
        if isinstance(self.check_roads, bool) or not isinstance(self.check_roads, int) or self.check_roads < 0:
            raise ValueError(f"check_roads must be an int >= 0, got {self.check_roads!r}")
        object.__setattr__(self, "sigmas", tuple(V.positive("sigma", s) for s in self.sigmas))
        if isinstance(self.ablation_roads, bool) or not isinstance(self.ablation_roads, int) or self.ablation_roads < 0:
            raise ValueError(f"ablation_roads must be an int >= 0, got {self.ablation_roads!r}")
        if len(self.sigmas) < 1:
            raise ValueError("need at least one sigma")

    def experiment(self, layer: str = "dopcbf", **changes) -> ExperimentConfig:
        kw = dict(
            layer=layer,
            road="three_section",
            horizon_s=self.horizon_s,
            dt=self.dt,
            gains=self.gains,
            clf=self.clf,
            preset=self.preset,
            warmup_s=self.warmup_s,
            solver=self.solver,
        )
        kw.update(changes)
        return ExperimentConfig(**kw)

    def study(self) -> StudyConfig:
        return StudyConfig(
            roads=self.roads,
            seed=self.seed,
            chunk_size=self.chunk_size,
            experiment=self.experiment("dopcbf", road="random", solver="osqp"),
        )


def _summary_row(run: str, summary: dict[str, Any]) -> dict[str, Any]:
    return {"run": run, **summary}


def road_table(scfg: StudyConfig, study: dict[str, Any], improvement: np.ndarray) -> list[dict[str, Any]]:
    """One row per road: every kept metric per layer (fixed column order) and the improvement."""
    rows = []
    for i in range(scfg.roads):
        row: dict[str, Any] = {"road": i}
        for layer in scfg.layers:
            rec = study["layers"][layer][i]
            for k in KEEP:  # fixed order, whether the chunk was computed now or loaded from JSON
                row[f"{layer}_{k}"] = rec[k]
        row["rms_improvement_pct"] = improvement[i]
        rows.append(row)
    return rows


def reproduce(opts: ReproduceOptions) -> dict[str, Any]:
    """Run everything, write the files, return the results dict (also in ``summary.json``)."""
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    timing: dict[str, float] = {}
    t_all = time.perf_counter()

    # 1. three-section road, all layers (scalar OSQP path, timed)
    t0 = time.perf_counter()
    road = three_section_road()
    series, runs, rows = {}, {}, []
    for layer in LAYERS_3S:
        r = run_experiment(opts.experiment(layer, timing=True), road=road)
        series[layer] = r.timeseries()
        runs[layer] = r.summary
        rows.append(_summary_row(layer, r.summary))
    # 2. sigma study
    sigma_series, sigma_rows = [], []
    for sigma in opts.sigmas:
        r = run_experiment(opts.experiment("dopcbf", gains=opts.gains.replace(sigma=sigma), timing=True), road=road)
        sigma_series.append((sigma, r.timeseries()))
        sigma_rows.append({"sigma": sigma, **r.summary})
        rows.append(_summary_row(f"dopcbf_sigma_{sigma:g}", r.summary))
    # discretisation check: the comfort comparison at half and double the control period
    dt_check = []
    for dt in (opts.dt / 2, opts.dt * 2) if opts.dt_check else ():
        rms = {
            layer: run_experiment(opts.experiment(layer, dt=dt, solver="closed_form"), road=road).summary["rms_jerk"]
            for layer in ("docbf", "dopcbf")
        }
        dt_check.append(
            {
                "dt_s": dt,
                **{f"rms_jerk_{k}": v for k, v in rms.items()},
                "rms_improvement_pct": improvement_pct(rms["docbf"], rms["dopcbf"]),
            }
        )
    timing["three_section_and_sigma"] = time.perf_counter() - t0
    ts_runs = [*series.items(), *((f"dopcbf_sigma_{s:g}", ts) for s, ts in sigma_series)]

    # 3. random roads (batched, chunked, resumable)
    t0 = time.perf_counter()
    scfg = opts.study()
    study = run_study(
        scfg, out / "roads", workers=opts.workers, progress=opts.progress, backend=opts.backend, address=opts.address
    )
    timing["random_roads"] = time.perf_counter() - t0
    do, dop = study["layers"]["docbf"], study["layers"]["dopcbf"]
    rms_do = np.array([r["rms_jerk"] for r in do], float)
    rms_dop = np.array([r["rms_jerk"] for r in dop], float)
    imp = improvement_pct(rms_do, rms_dop)
    road_rows = road_table(scfg, study, imp)

    # 4. cross-check batched vs scalar OSQP on the first roads
    t0 = time.perf_counter()
    cross = None
    if opts.check_roads > 0:
        from dopcbf_gym.experiments.batch import simulate_batch

        k = min(opts.check_roads, scfg.roads)
        sample = [scfg.road(i) for i in range(k)]
        gains = study["gains"]
        du, drms = 0.0, 0.0
        for layer in scfg.layers:
            exp = scfg.experiment.replace(layer=layer, solver="osqp")
            batch = simulate_batch(exp, sample, gains=gains)
            for i, rd in enumerate(sample):
                ref = run_experiment(exp, road=rd, gains=gains)
                du = max(du, float(np.max(np.abs(ref.trajectory["u"] - batch[i]["u"]))))
                drms = max(drms, abs(ref.summary["rms_jerk"] - study["layers"][layer][i]["rms_jerk"]))
        cross = {"roads": k, "layers": list(scfg.layers), "max_abs_du": du, "max_abs_drms": drms}
    timing["cross_check"] = time.perf_counter() - t0

    e = opts.experiment()
    pm = e.params
    params = {
        "preset": opts.preset,
        "mass_kg": pm.mass,
        "g_mps2": pm.g,
        "drag_Ns2pm2": pm.drag,
        "mu": pm.mu,
        "reaction_time_s": pm.reaction_time,
        "u_min_mps2": pm.u_min,
        "u_max_mps2": pm.u_max,
        "theta_max_rad": pm.theta_max,
        "v_lead_mps": e.leader_speed,
        "v_ref_mps": opts.clf.v_ref,
        "D0_m": e.initial_gap,
        "v0_mps": e.initial_speed,
        "clf_gamma_1ps": opts.clf.gamma,
        "clf_slack_weight_p": opts.clf.p,
        "alpha_1ps": opts.gains.alpha,
        "sigma": opts.gains.sigma,
        "nu_1ps": opts.gains.nu,
        "alpha_d_1ps": opts.gains.alpha_d,
        "observer_gain_l_1ps": opts.gains.observer_gain,
        "omega_three_section_mps3": runs["dopcbf"]["omega"],
        "omega_random_roads_mps3": study["omega"],
        "v_max_for_omega_mps": e.v_max,
        "three_section_qp_solver": opts.solver,
        "workers": opts.workers or "all cores",
        "dt_s": opts.dt,
        "rk4_substeps": e.substeps,
        "horizon_s": opts.horizon_s,
        "warmup_s": opts.warmup_s,
        "sigma_study": ", ".join(f"{s:g}" for s in opts.sigmas),
        "roads": scfg.roads,
        "road_seed": scfg.seed,
        "road_length_m": scfg.road_length,
        "road_knot_spacing_m": scfg.segment_length,
        "road_theta_range_rad": f"[-{scfg.theta_max}, {scfg.theta_max}]",
        "road_max_grade_rate_radpm": scfg.max_grade_rate,
        "three_section_road": str(road.describe()),
    }
    res: dict[str, Any] = {
        "parameters": params,
        "paper": PAPER,
        "three_section": runs,
        "three_section_rms_improvement_pct": improvement_pct(runs["docbf"]["rms_jerk"], runs["dopcbf"]["rms_jerk"]),
        "three_section_rms_u_improvement_pct": improvement_pct(runs["docbf"]["rms_u"], runs["dopcbf"]["rms_u"]),
        "sigma_study": sigma_rows,
        "dt_check": dt_check,
        "random_roads": {
            "roads": scfg.roads,
            "fingerprint": study["fingerprint"],
            "layers": {
                layer: {
                    **safety_counts(study["layers"][layer]),
                    "rms_jerk": distribution([r["rms_jerk"] for r in study["layers"][layer]]),
                    "mean_gap": distribution([r["mean_gap"] for r in study["layers"][layer]]),
                    "max_speed": distribution([r["max_speed"] for r in study["layers"][layer]]),
                }
                for layer in scfg.layers
            },
            "rms_improvement_pct": distribution(imp),
            "rms_u_improvement_pct": distribution(improvement_pct([r["rms_u"] for r in do], [r["rms_u"] for r in dop])),
            "dopcbf_smoother_roads": int(np.sum(imp > 0)),
        },
        "cross_check": cross,
    }
    # 5. what certifying costs (the gain presets and the robust layer) and the comfort ablation
    cons = abl = None
    if opts.studies:
        t0 = time.perf_counter()
        e3 = opts.experiment("dopcbf", solver="closed_form")
        random_roads = [scfg.road(i) for i in range(scfg.roads)]
        cons = conservatism.conservatism(e3, {"three-section": [road], "random": random_roads})
        timing["conservatism"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        abl = comfort.ablation(e3, road, random_roads[: opts.ablation_roads])
        timing["comfort_ablation"] = time.perf_counter() - t0
    res["conservatism"] = cons
    res["comfort_ablation"] = abl
    # 6. files
    t0 = time.perf_counter()
    skipped = "Not run (`--quick`); `dopcbf reproduce` runs it.\n"
    if cons is not None:
        conservatism.figure(cons, out / "conservatism.png")
    atomic_write_text(out / "conservatism.md", skipped if cons is None else conservatism.markdown(cons) + "\n")
    atomic_write_text(out / "comfort.md", skipped if abl is None else comfort.markdown(abl) + "\n")
    plots.three_section_figure(series, out / "three_section.png")
    plots.sigma_figure(sigma_series, out / "sigma.png")
    safe = {k: (v["safe"], v["runs"]) for k, v in ((k, safety_counts(study["layers"][k])) for k in scfg.layers)}
    plots.random_roads_figure(
        imp, {"docbf": rms_do, "dopcbf": rms_dop}, out / "random_roads.png", safe=safe, paper=PAPER
    )
    atomic_write_csv(out / "runs.csv", rows)
    atomic_write_timeseries_csv(out / "timeseries.csv", ts_runs, (*TIMESERIES_COLUMNS, "u_upper"))
    atomic_write_csv(out / "random_roads.csv", road_rows)
    timing["files"] = time.perf_counter() - t0
    timing["total"] = time.perf_counter() - t_all
    res["timing"] = timing
    atomic_write_text(out / "paper_vs_measured.md", markdown(jsonable(res)))
    atomic_write_json(out / "summary.json", res)
    return jsonable(res)


__all__ = ["LAYERS_3S", "OUTPUT_FILES", "ReproduceOptions", "reproduce", "road_table"]
