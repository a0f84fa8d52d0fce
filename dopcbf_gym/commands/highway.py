"""``dopcbf highway``: the DOp-CBF filter on highway-env traffic with a graded road.

For each scenario (single lane; three lanes with cut-ins), agent (uniform random actions,
highway-env's IDM and linear controllers driving the ego, an adversarial full-throttle agent)
and filter layer (none, DOp-CBF), runs ``--episodes`` seeded episodes (the same seeds for every
row) with :func:`dopcbf_gym.rollout.rollout` and aggregates them with
:mod:`dopcbf_gym.metrics` (violations split into cut-in and own, collisions, RMS jerk). Also
times the env's step with and without the filter, side by side (medians).

Writes ``highway.md``, ``highway.csv``, ``highway.json`` into ``--out`` (atomic writes) and
keeps finished episodes in ``episodes.jsonl`` there, so an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import math
import os
import platform
import time
from typing import Any

import numpy as np

from dopcbf_gym.barriers import CBFGains
from dopcbf_gym.commands._args import (
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
    prepare_out,
    removed_on_error,
)

HELP = "DOp-CBF filter on highway-env traffic with a graded road: violations, collisions, jerk per agent"
DOCS = "docs/highway.md"

SCENARIOS: dict[str, dict[str, Any]] = {
    "single": {"lanes_count": 1, "vehicles_count": 8},
    "multi": {"lanes_count": 3, "vehicles_count": 12},  # the cut-in stress case
}
AGENTS = ("random", "idm", "linear", "full_throttle")
LAYERS = ("none", "dopcbf", "docbf", "cbf", "robust")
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


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=positive_int, default=100, help="seeded episodes per row")
    parser.add_argument("--workers", type=positive_int, default=1, help="worker processes")
    parser.add_argument("--seed", type=nonnegative_int, default=0, help="first seed (seeds seed .. seed+episodes-1)")
    parser.add_argument("--duration", type=positive_float, default=20.0, help="episode length [s]")
    parser.add_argument("--scenarios", default="single,multi", help=f"comma list of {{{','.join(SCENARIOS)}}}")
    parser.add_argument("--agents", default=",".join(AGENTS), help=f"comma list of {{{','.join(AGENTS)}}}")
    parser.add_argument("--layers", default="none,dopcbf", help=f"comma list of {{{','.join(LAYERS)}}}")
    parser.add_argument("--solver", default="osqp", choices=("osqp", "closed_form"), help="filter QP solver")
    parser.add_argument(
        "--omega",
        type=nonnegative_float,
        default=0.0,
        help="constant bound on |d_dot| [m/s^3] added to the certified omega(v) = g kappa_max v in the filter's iota",
    )
    parser.add_argument(
        "--timing-steps", type=nonnegative_int, default=2000, help="steps timed per variant (0: skip timing)"
    )
    parser.add_argument("--out", default="results/highway", help="output directory")
    parser.add_argument("--fresh", action="store_true", help="ignore finished episodes of an earlier run")
    parser.add_argument("--no-plots", action="store_true", help="do not write the summary figure highway.png")


def _split(text: str, valid, what: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in valid]
    if bad or not items:
        raise ValueError(f"--{what} must be a comma list of {tuple(valid)}, got {text!r}")
    return items


# --- one episode (runs in a worker) ------------------------------------------------------
_ENVS: dict[tuple, Any] = {}


def make_env(scenario: str, layer: str, duration: float, solver: str = "osqp", omega: float = 0.0):
    """The highway env of ``scenario``, bare (``layer="none"``) or behind the :class:`SafetyFilter`."""
    from dopcbf_gym.envs.highway_graded import HighwayGradedEnv
    from dopcbf_gym.wrappers import SafetyFilter

    env = HighwayGradedEnv(duration=duration, **SCENARIOS[scenario])
    if layer == "none":
        return env
    return SafetyFilter(env, layer=layer, solver=solver, gains={"omega": omega})


def make_policy(agent: str, env, seed: int):
    """An ``obs -> action`` policy of kind ``agent`` for ``env`` (random draws seeded by ``seed``)."""
    from dopcbf_gym.envs.highway_graded import HighwayDriverPolicy

    shape = env.action_space.shape
    if agent == "random":
        rng = np.random.default_rng([seed, 2718])
        return lambda obs: rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
    if agent == "full_throttle":
        return lambda obs: np.ones(shape, dtype=np.float32)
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
        "none": make_env(scenario, "none", duration),
        "dopcbf_osqp": make_env(scenario, "dopcbf", duration, "osqp", omega),
        "dopcbf_closed_form": make_env(scenario, "dopcbf", duration, "closed_form", omega),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    state = {}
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
def _config_hash(args) -> str:
    from dopcbf_gym.envs.highway_graded import HighwayGradedEnv

    spec = {
        "duration": args.duration,
        "solver": args.solver,
        "scenarios": SCENARIOS,
        "env": {k: repr(v) for k, v in sorted(HighwayGradedEnv.default_config().items())},
    }
    spec["omega"] = args.omega
    spec["kappa_max"] = CBFGains().kappa_max  # the certified default gains (episodes before them are not reused)
    blob = json.dumps(spec, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _atomic_write(path: str, text: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _load_done(path: str, chash: str) -> dict[tuple, dict]:
    done: dict[tuple, dict] = {}
    if not os.path.exists(path):
        return done
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by an interruption
            if rec.get("config_hash") == chash:
                done[(rec["scenario"], rec["agent"], rec["layer"], rec["seed"])] = rec
    return done


def _json_safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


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
    out.write("| " + " | ".join(h for _, h, _ in COLUMNS) + " |\n")
    out.write("|" + "---|" * len(COLUMNS) + "\n")
    for r in rows:
        cells = []
        for key, _, fmt in COLUMNS:
            v = r.get(key)
            cells.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        out.write("| " + " | ".join(cells) + " |\n")
    if timing:
        out.write(
            f"\nStep time of the env (IDM agent, `{timing['scenario']}` scenario, {timing['steps']} steps "
            "each, variants in lockstep, medians):\n\n"
        )
        out.write("| variant | median step [ms] | ratio to bare env |\n|---|---|---|\n")
        base = timing["none_ms"]
        for name in ("none", "dopcbf_osqp", "dopcbf_closed_form"):
            v = timing[f"{name}_ms"]
            out.write(f"| {name} | {v:.3f} | {v / base:.2f} |\n")
    out.write(f"\nMachine: {meta['machine']}.\n")
    return out.getvalue()


AGENT_LABELS = {"random": "random actions", "idm": "IDM driver", "linear": "linear driver",
                "full_throttle": "full throttle"}  # fmt: skip
LAYER_COLORS = {"none": "0.55", "dopcbf": "tab:blue", "docbf": "tab:red", "cbf": "tab:orange", "robust": "tab:purple"}
LAYER_LABELS = {"none": "no filter", "dopcbf": "DOp-CBF", "docbf": "DO-CBF", "cbf": "regular CBF", "robust": "robust"}
FIGURE_PANELS = (
    ("own_violation_episodes_pct", "episodes with an own violation [%]\n(h_true < 0 not caused by a cut-in)"),
    ("collisions", "collisions (own + cut-in)"),
    ("min_h_true", "worst safety margin min h_true [m]\n(< 0: unsafe)"),
)


def summary_figure(rows: list[dict], path: str) -> str:
    """``highway.png``: per scenario and agent, one bar per filter layer for violations, collisions, min h_true."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    groups = list(dict.fromkeys((r["scenario"], r["agent"]) for r in rows))
    layers = list(dict.fromkeys(r["layer"] for r in rows))
    by = {(r["scenario"], r["agent"], r["layer"]): r for r in rows}
    width = 0.8 / len(layers)
    fig, axes = plt.subplots(1, len(FIGURE_PANELS), figsize=(5.2 * len(FIGURE_PANELS), max(3.2, 1.2 + 0.5 * len(groups) * len(layers))),
                             sharey=True)  # fmt: skip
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
    axes[0].set_yticklabels([f"{sc} lane{'s' if sc == 'multi' else ''}\n{AGENT_LABELS.get(ag, ag)}" for sc, ag in groups],
                            fontsize=8)  # fmt: skip
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    n = sorted({int(r["episodes"]) for r in rows})
    fig.suptitle(f"highway-env traffic on graded roads: {'/'.join(map(str, n))} seeded episodes per bar", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    tmp = f"{path}.tmp{os.getpid()}.png"
    fig.savefig(tmp, dpi=100)
    os.replace(tmp, path)
    plt.close(fig)
    return path


def run(args) -> int:
    scenarios = _split(args.scenarios, SCENARIOS, "scenarios")
    agents = _split(args.agents, AGENTS, "agents")
    layers = _split(args.layers, LAYERS, "layers")
    with removed_on_error(args.out):
        prepare_out(args.out)
        return _run(args, scenarios, agents, layers)


def _run(args, scenarios, agents, layers) -> int:
    from tqdm import tqdm

    chash = _config_hash(args)
    cache = os.path.join(args.out, "episodes.jsonl")
    if args.fresh and os.path.exists(cache):
        os.remove(cache)
    done = _load_done(cache, chash)
    seeds = range(args.seed, args.seed + args.episodes)
    jobs = [
        (sc, ag, la, s, float(args.duration), args.solver, float(args.omega))
        for sc in scenarios
        for ag in agents
        for la in layers
        for s in seeds
        if (sc, ag, la, s) not in done
    ]
    wanted = {(sc, ag, la, s) for sc in scenarios for ag in agents for la in layers for s in seeds}
    with open(cache, "a", encoding="utf-8") as fh, tqdm(total=len(jobs), desc="highway episodes") as bar:

        def record(rec):
            rec = {k: _json_safe(v) for k, v in rec.items()}
            rec["config_hash"] = chash
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            done[(rec["scenario"], rec["agent"], rec["layer"], rec["seed"])] = rec
            bar.update()

        if args.workers == 1:
            for job in jobs:
                record(run_episode(job))
        else:
            import multiprocessing as mp

            with mp.get_context().Pool(args.workers) as pool:
                for rec in pool.imap_unordered(run_episode, jobs, chunksize=4):
                    record(rec)
    summaries = [{k: (math.nan if v is None else v) for k, v in r.items()} for key, r in done.items() if key in wanted]
    rows = table_rows(summaries, scenarios, agents, layers)
    timing = None
    if args.timing_steps > 0:
        timing = {"scenario": scenarios[0], "steps": args.timing_steps}
        timing.update(step_times(scenarios[0], args.timing_steps, args.duration, args.omega))
    meta = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "episodes": args.episodes,
        "seed": args.seed,
        "duration": args.duration,
        "solver": args.solver,
        "omega": args.omega,
        "config_hash": chash,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}",
    }
    _atomic_write(os.path.join(args.out, "highway.md"), render_markdown(rows, timing, meta))
    buf = io.StringIO()
    keys = list(dict.fromkeys(k for r in rows for k in r))
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(rows)
    _atomic_write(os.path.join(args.out, "highway.csv"), buf.getvalue())
    _atomic_write(
        os.path.join(args.out, "highway.json"),
        json.dumps(
            {"meta": meta, "timing": timing, "rows": [{k: _json_safe(v) for k, v in r.items()} for r in rows]}, indent=2
        ),
    )
    if not args.no_plots and rows:
        summary_figure(rows, os.path.join(args.out, "highway.png"))
    print(render_markdown(rows, timing, meta))
    return 0
