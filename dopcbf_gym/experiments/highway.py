"""The highway-env study behind ``dopcbf highway``: the DOp-CBF filter on highway-env traffic with a graded road.

For each scenario (single lane; three lanes with cut-ins), agent (uniform random actions,
highway-env's IDM and linear controllers driving the ego, an adversarial full-throttle agent)
and safety layer, :func:`run_highway` runs seeded episodes (the same seeds for every row) with
:func:`dopcbf_gym.rollout.rollout` and aggregates them with :mod:`dopcbf_gym.metrics`
(violations split into cut-in and own, collisions, RMS jerk). It also times the env's step
with and without the filter, side by side (medians).

Writes ``highway.md``, ``highway.csv``, ``highway.json`` (and ``highway.png``) into the output
directory through :mod:`dopcbf_gym.io` and keeps finished episodes in ``episodes.jsonl``
there (keyed by the configuration's fingerprint), so an interrupted run resumes.
"""

from __future__ import annotations

import io
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym.io import (
    append_jsonl,
    atomic_save_figure,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    fingerprint,
    jsonable,
    markdown_table,
    read_jsonl,
)
from dopcbf_gym.layer_sets import BASELINE_FIRST
from dopcbf_gym.systems.acc import CBFGains

SCENARIOS: dict[str, dict[str, Any]] = {
    "single": {"lanes_count": 1, "vehicles_count": 8},
    "multi": {"lanes_count": 3, "vehicles_count": 12},  # the cut-in stress case
}
AGENTS = ("random", "idm", "linear", "full_throttle")
LAYERS = BASELINE_FIRST  # the table's order: the unfiltered baseline first
EXTRA_KEYS = ("cut_in", "side_collision")

COLUMNS = (
    ("scenario", "scenario", "{}"),
    ("agent", "agent", "{}"),
    ("layer", "filter", "{}"),
    ("episodes", "episodes", "{}"),
    ("violation_episodes_pct", "violation ep. %", "{:.0f}"),
    ("own_violation_episodes_pct", "own violation ep. %", "{:.0f}"),
    ("violation_time_share", "violation time %", "{:.2%}"),
    ("cut_ins", "cut-ins", "{}"),
    ("cut_in_violation_time_share", "cut-in violation time %", "{:.2%}"),
    ("own_collisions", "own collisions", "{}"),
    ("cut_in_collisions", "cut-in collisions", "{}"),
    ("rms_jerk", "RMS jerk [m/s^3]", "{:.3f}"),
    ("min_h_true", "min h_true [m]", "{:.2f}"),
    ("mean_gap", "mean gap [m]", "{:.1f}"),
    ("speed_error", "speed error [m/s]", "{:.2f}"),
    ("intervention_rate", "intervention %", "{:.1%}"),
)


# --- one episode (runs in a worker) ------------------------------------------------------
_ENVS: dict[tuple, Any] = {}


def make_env(scenario: str, layer: str | None, duration: float, solver: str = "osqp", omega: float = 0.0) -> Any:
    """The highway env of ``scenario`` behind the :class:`SafetyFilter` of ``layer``.

    ``layer="none"``: the filter's observer runs and reports, nothing is projected (the
    unfiltered rows); ``layer=None``: the bare env, no filter at all (the step-time baseline).
    """
    from dopcbf_gym.envs.highway import HighwayGradedEnv
    from dopcbf_gym.wrappers import SafetyFilter

    env = HighwayGradedEnv(duration=duration, **SCENARIOS[scenario])
    if layer is None:
        return env
    return SafetyFilter(env, layer=layer, solver=solver, gains={"omega": omega})


def make_policy(agent: str, env: Any, seed: int) -> Any:
    """An ``obs -> action`` policy of kind ``agent`` for ``env`` (random draws seeded by ``seed``)."""
    from dopcbf_gym.agents.highway_driver import HighwayDriverPolicy
    from dopcbf_gym.agents.simple import make_simple_policy

    if agent in ("random", "full_throttle"):
        return make_simple_policy(agent, [seed, 2718], env.action_space.shape)
    return HighwayDriverPolicy(env, agent)


def run_episode(job: tuple[str, str, str, int, float, str, float]) -> dict[str, Any]:
    """Summary metrics of one episode ``(scenario, agent, layer, seed, duration, solver, omega)``."""
    from dopcbf_gym.metrics import summarize
    from dopcbf_gym.rollout import rollout

    scenario, agent, layer, seed, duration, solver, omega = job
    key = (scenario, layer, duration, solver, omega)
    if key not in _ENVS:
        _ENVS[key] = make_env(scenario, layer, duration, solver, omega)
    env = _ENVS[key]
    traj = rollout(env, make_policy(agent, env, seed), seed=seed, extra_keys=EXTRA_KEYS)
    summary = summarize(traj)
    summary.update({"scenario": scenario, "agent": agent, "layer": layer, "seed": seed})
    return summary


# --- step timing ---------------------------------------------------------------------------
def step_times(
    scenario: str, n_steps: int, duration: float, omega: float = 0.0, seed: int = 10_000
) -> dict[str, float]:
    """Median wall time [ms] of ``env.step`` with the IDM agent, bare and filtered, in lockstep.

    The variants take one step each in turn (each on its own copy of the same seeded episodes),
    so that machine load hits them alike.
    """
    variants = {
        "none": make_env(scenario, None, duration),
        "dopcbf_osqp": make_env(scenario, "dopcbf", duration, "osqp", omega),
        "dopcbf_closed_form": make_env(scenario, "dopcbf", duration, "closed_form", omega),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    state: dict[str, list[Any]] = {}  # per variant: [seed, observation, policy]
    for name, env in variants.items():
        state[name] = [seed, env.reset(seed=seed)[0], make_policy("idm", env, seed)]
    for _ in range(n_steps):
        for name, env in variants.items():
            st = state[name]
            action = st[2](st[1])
            t0 = time.perf_counter()
            obs, _, term, trunc, _ = env.step(action)
            times[name].append(time.perf_counter() - t0)
            if term or trunc:
                st[0] += 1
                obs = env.reset(seed=st[0])[0]
                st[2] = make_policy("idm", env, st[0])
            st[1] = obs
    return {f"{k}_ms": 1e3 * float(np.median(v)) for k, v in times.items()}


# --- the run ---------------------------------------------------------------------------------
def config_hash(opts: HighwayOptions) -> str:
    """The fingerprint of everything that determines one episode's result (the resume cache's key)."""
    from dopcbf_gym.envs.highway import HighwayGradedEnv

    spec: dict[str, Any] = {
        "duration": opts.duration,
        "solver": opts.solver,
        "scenarios": SCENARIOS,
        "env": {k: repr(v) for k, v in sorted(HighwayGradedEnv.default_config().items())},
        "none_layer": "observer",  # the "none" rows run the observer (older caches ran the bare env)
    }
    spec["omega"] = opts.omega
    spec["kappa_max"] = CBFGains().kappa_max  # the certified default gains (episodes before them are not reused)
    return fingerprint(spec)


def _load_done(path: Path, chash: str) -> dict[tuple, dict]:
    return {
        (rec["scenario"], rec["agent"], rec["layer"], rec["seed"]): rec
        for rec in read_jsonl(path)
        if rec.get("config_hash") == chash
    }


def table_rows(summaries: list[dict], scenarios, agents, layers) -> list[dict]:
    """One aggregated row per (scenario, agent, layer), in the given order."""
    from dopcbf_gym.metrics import aggregate

    rows = []
    for sc in scenarios:
        for ag in agents:
            for la in layers:
                group = [r for r in summaries if (r["scenario"], r["agent"], r["layer"]) == (sc, ag, la)]
                if group:
                    rows.append({"scenario": sc, "agent": ag, "layer": la, **aggregate(group)})
    return rows


def render_markdown(rows: list[dict], timing: dict | None, meta: dict) -> str:
    out = io.StringIO()
    out.write("# DOp-CBF on highway-env traffic with a graded road\n\n")
    out.write(
        f"Generated by `dopcbf highway` on {meta['date']} ({meta['episodes']} seeded episodes per row, "
        f"seeds {meta['seed']}..{meta['seed'] + meta['episodes'] - 1}, {meta['duration']:.0f} s each, "
        f"random roads with grades in [-0.2, 0.2] rad, solver {meta['solver']}, the default (certified) gains: "
        f"omega(v) = g kappa_max v with kappa_max = {CBFGains().kappa_max:g} rad/m, plus {meta['omega']:g} m/s^3).\n\n"
    )
    out.write(
        "Violation: `h_true < 0` (true barrier, true grade). Cut-in violations (a stretch of violation "
        "starting within 1 s of a vehicle cutting in front of the ego, which no barrier can prevent) are "
        "counted apart from the filter's own; `own violation ep. %` is the share of episodes with an own "
        "violation. Jerk: RMS of du/dt of the applied acceleration. Definitions: `dopcbf_gym/metrics.py`.\n\n"
    )
    body = []
    for r in rows:
        cells = []
        for key, _, fmt in COLUMNS:
            v = r.get(key)
            cells.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        body.append(cells)
    out.write(markdown_table([h for _, h, _ in COLUMNS], body, right=False, tight=True) + "\n")
    if timing:
        out.write(
            f"\nStep time of the env (IDM agent, `{timing['scenario']}` scenario, {timing['steps']} steps "
            "each, variants in lockstep, medians):\n\n"
        )
        base = timing["none_ms"]
        steps = [
            [name, f"{timing[f'{name}_ms']:.3f}", f"{timing[f'{name}_ms'] / base:.2f}"]
            for name in ("none", "dopcbf_osqp", "dopcbf_closed_form")
        ]
        out.write(markdown_table(["variant", "median step [ms]", "ratio to bare env"], steps, False, tight=True) + "\n")
    out.write(f"\nMachine: {meta['machine']}.\n")
    return out.getvalue()


AGENT_LABELS = {
    "random": "random actions",
    "idm": "IDM driver",
    "linear": "linear driver",
    "full_throttle": "full throttle",
}
LAYER_COLORS = {"none": "0.55", "dopcbf": "tab:blue", "docbf": "tab:red", "cbf": "tab:orange", "robust": "tab:purple"}
LAYER_LABELS = {"none": "no filter", "dopcbf": "DOp-CBF", "docbf": "DO-CBF", "cbf": "regular CBF", "robust": "robust"}
FIGURE_PANELS = (
    ("own_violation_episodes_pct", "episodes with an own violation [%]\n(h_true < 0 not caused by a cut-in)"),
    ("collisions", "collisions (own + cut-in)"),
    ("min_h_true", "worst safety margin min h_true [m]\n(< 0: unsafe)"),
)


def summary_figure(rows: list[dict], path: str | os.PathLike) -> str | os.PathLike:
    """``highway.png``: per scenario and agent, one bar per filter layer for violations, collisions, min h_true."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    groups = list(dict.fromkeys((r["scenario"], r["agent"]) for r in rows))
    layers = list(dict.fromkeys(r["layer"] for r in rows))
    by = {(r["scenario"], r["agent"], r["layer"]): r for r in rows}
    width = 0.8 / len(layers)
    fig, axes = plt.subplots(
        1,
        len(FIGURE_PANELS),
        figsize=(5.2 * len(FIGURE_PANELS), max(3.2, 1.2 + 0.5 * len(groups) * len(layers))),
        sharey=True,
    )
    for ax, (key, title) in zip(axes, FIGURE_PANELS, strict=True):
        top = 0.0
        for j, layer in enumerate(layers):
            ys, vals = [], []
            for i, g in enumerate(groups):
                r = by.get((*g, layer))
                if r is None:
                    continue
                v = r.get(key)
                if v is None or (isinstance(v, float) and not math.isfinite(v)):
                    continue
                ys.append(i + (j - (len(layers) - 1) / 2) * width)
                vals.append(float(v))
            color = LAYER_COLORS.get(layer, f"C{j}")
            top = max([top, *vals])
            ax.barh(ys, vals, height=width * 0.9, color=color, label=LAYER_LABELS.get(layer, layer))
            for y, v in zip(ys, vals, strict=True):
                if v == 0:  # a zero is a result: mark it
                    ax.plot(0, y, marker="D", mfc="white", mec=color, mew=1.5, ms=6, zorder=3, clip_on=False)
                ax.annotate(f"{v:.3g}", (v, y), xytext=(6, 0), textcoords="offset points", va="center", fontsize=7)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="x")
        if key != "min_h_true":  # counts and shares start at 0 (and stay readable when all are 0)
            ax.set_xlim(0, 1.15 * max(top, 1.0))
        if key == "collisions":
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[0].set_yticks(range(len(groups)))
    axes[0].set_yticklabels(
        [f"{sc} lane{'s' if sc == 'multi' else ''}\n{AGENT_LABELS.get(ag, ag)}" for sc, ag in groups], fontsize=8
    )
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    n = sorted({int(r["episodes"]) for r in rows})
    fig.suptitle(f"highway-env traffic on graded roads: {'/'.join(map(str, n))} seeded episodes per bar", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    atomic_save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


@dataclass(frozen=True)
class HighwayOptions:
    """One ``dopcbf highway`` run (the command's options)."""

    out: str | os.PathLike = "results/highway"
    episodes: int = 100
    seed: int = 0
    duration: float = 20.0
    scenarios: Sequence[str] = ("single", "multi")
    agents: Sequence[str] = AGENTS
    layers: Sequence[str] = ("none", "dopcbf")
    solver: str = "osqp"
    omega: float = 0.0
    timing_steps: int = 2000
    workers: int = 1
    fresh: bool = False
    plots: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        for name, valid in (("scenarios", SCENARIOS), ("agents", AGENTS), ("layers", LAYERS)):
            items = tuple(getattr(self, name))
            bad = [x for x in items if x not in valid]
            if bad or not items:
                raise ValueError(f"{name} must be a non-empty list of {tuple(valid)}, got {items!r}")
            object.__setattr__(self, name, items)


def run_highway(opts: HighwayOptions) -> str:
    """Run (or resume) the study into ``opts.out``; returns the Markdown report."""
    from tqdm import tqdm

    out = Path(opts.out)
    chash = config_hash(opts)
    cache = out / "episodes.jsonl"
    if opts.fresh and cache.exists():
        cache.unlink()
    done = _load_done(cache, chash)
    seeds = range(opts.seed, opts.seed + opts.episodes)
    grid = [(sc, ag, la, s) for sc in opts.scenarios for ag in opts.agents for la in opts.layers for s in seeds]
    jobs = [(*key[:3], key[3], float(opts.duration), opts.solver, float(opts.omega)) for key in grid if key not in done]
    wanted = set(grid)
    with (
        open(cache, "a", encoding="utf-8") as fh,
        tqdm(total=len(jobs), desc="highway episodes", disable=not opts.progress) as bar,
    ):

        def record(rec: dict[str, Any]) -> None:
            rec = {**jsonable(rec), "config_hash": chash}
            append_jsonl(fh, rec)
            done[(rec["scenario"], rec["agent"], rec["layer"], rec["seed"])] = rec
            bar.update()

        if opts.workers == 1:
            for job in jobs:
                record(run_episode(job))
        else:
            import multiprocessing as mp

            with mp.get_context().Pool(opts.workers) as pool:
                for rec in pool.imap_unordered(run_episode, jobs, chunksize=4):
                    record(rec)
    summaries = [{k: (math.nan if v is None else v) for k, v in r.items()} for key, r in done.items() if key in wanted]
    rows = table_rows(summaries, opts.scenarios, opts.agents, opts.layers)
    timing = None
    if opts.timing_steps > 0:
        timing = {"scenario": opts.scenarios[0], "steps": opts.timing_steps}
        timing.update(step_times(opts.scenarios[0], opts.timing_steps, opts.duration, opts.omega))
    meta = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "episodes": opts.episodes,
        "seed": opts.seed,
        "duration": opts.duration,
        "solver": opts.solver,
        "omega": opts.omega,
        "config_hash": chash,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
    }
    report = render_markdown(rows, timing, meta)
    atomic_write_text(out / "highway.md", report)
    atomic_write_csv(out / "highway.csv", rows)
    atomic_write_json(out / "highway.json", {"meta": meta, "timing": timing, "rows": rows})
    if opts.plots and rows:
        summary_figure(rows, out / "highway.png")
    return report


__all__ = [
    "AGENTS",
    "COLUMNS",
    "LAYERS",
    "SCENARIOS",
    "HighwayOptions",
    "config_hash",
    "make_env",
    "make_policy",
    "render_markdown",
    "run_episode",
    "run_highway",
    "step_times",
    "summary_figure",
    "table_rows",
]
