"""``dopcbf perf``'s targets (the issue's, on the user's path) and its Markdown tables."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from dopcbf_gym.io import markdown_table
from dopcbf_gym.perf.timing import REFERENCE_ENV

_OPS = {"<=": lambda v, b: v <= b, "<": lambda v, b: v < b, ">=": lambda v, b: v >= b}


@dataclass(frozen=True)
class Target:
    """A target on the median of the summary at ``path`` in the results: ``median <op> bound``; ``unit`` is
    how it prints ("x": a ratio, "s", "%": a share, "/s": a rate)."""

    figure: str
    path: tuple[str, ...]
    bound: float
    unit: str = "x"
    op: str = "<="

    def __post_init__(self) -> None:
        if self.op not in _OPS:
            raise ValueError(f"op must be one of {sorted(_OPS)}, got {self.op!r}")

    def met(self, value: float) -> bool:
        return _OPS[self.op](value, self.bound)

    def text(self) -> str:
        return f"{self.op} {fmt_value(self.bound, self.unit)}"


def _targets() -> tuple[Target, ...]:
    venv = tuple(
        Target(
            f"VectorEnv step / N (gym.make_vec, full info), N={n} / CartPole step",
            ("batched", "ratio_to_cartpole", "venv", n),
            bound,
        )
        for n, bound in (("1", 1.0), ("16", 0.15), ("1024", 0.04))
    )
    resets = tuple(
        Target(f"step with a reset / step without, N={n} (mixed leader incl. traces)", ("resets", n, "ratio"), 2.0)
        for n in ("16", "1024")
    )
    return (
        Target(
            "scalar env + closed-form filter (gym.make) / CartPole step",
            ("scalar", "ratio_to_cartpole", "make_closed_form"),
            1.5,
        ),
        *venv,
        *resets,
        Target("first filtered step, scalar env (gym.make), empty cache", ("compile", "first_step_scalar_s"), 1.5, "s"),
        Target(
            "first filtered step, VectorEnv N=16 (gym.make_vec), empty cache",
            ("compile", "first_step_vector_s"),
            1.5,
            "s",
        ),
        Target("kernel compile: warmup() of every kernel, empty cache", ("compile", "compile_s"), 5.0, "s"),
        Target("kernel cached load: warmup() of every kernel, same cache", ("compile", "load_s"), 0.3, "s"),
        Target("PPO, shipped config, DOp-CBF: env steps/s", ("ppo", "batched_dopcbf_steps_per_s"), 30_000, "/s", ">="),
        Target(
            "PPO, shipped config, DOp-CBF: share of learn() time in env",
            ("ppo", "batched_dopcbf_env_share"),
            0.05,
            "%",
            "<",
        ),
    )


TARGETS: tuple[Target, ...] = _targets()


def lookup(res: dict[str, Any], path: Sequence[str]) -> Any:
    node: Any = res
    for key in path:
        if not isinstance(node, dict) or key not in node:
            return None
        node = node[key]
    return node


def fmt_value(x: float, unit: str) -> str:
    if unit == "%":
        return f"{100 * x:.1f} %"
    if unit == "s":
        return f"{x:.2f} s"
    if unit == "/s":
        return f"{x:,.0f} /s"
    return f"{x:.3f}x"


def _not_measured(res: dict[str, Any], path: Sequence[str]) -> str:
    """Why a target has no figure: its section's status (e.g. no kernel), or not measured."""
    status = lookup(res, (path[0], "status"))
    return status if isinstance(status, str) and status != "measured" else "not measured"


def _measured(s: dict[str, Any], unit: str) -> str:
    lo, hi = (fmt_value(s[k], unit) for k in ("min", "max"))
    return f"{fmt_value(s['median'], unit)} [{lo}, {hi}]"


def target_rows(res: dict[str, Any], targets: Sequence[Target] = TARGETS) -> list[dict[str, str]]:
    """Each target with the measured median (and [min, max]) and whether the median meets it."""
    rows = []
    for t in targets:
        s = lookup(res, t.path)
        row = {"figure": t.figure, "target": t.text()}
        if isinstance(s, dict) and "median" in s:
            row.update(measured=_measured(s, t.unit), met="yes" if t.met(s["median"]) else "no")
        else:
            row.update(measured=_not_measured(res, t.path), met="n/a")
        rows.append(row)
    return rows


# --- the tables -----------------------------------------------------------------------------------
def _fmt(s: dict[str, Any], unit: str = "", digits: int = 2) -> str:
    return f"{s['median']:.{digits}f}{unit} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def _md_table(rows: Sequence[Sequence[str]]) -> list[str]:
    """Markdown lines of ``rows`` (the first is the header), first column padded."""
    return markdown_table(rows[0], rows[1:], right=False, pad_first=True).split("\n")


def _meta_lines(meta: dict[str, Any] | None) -> list[str]:
    if not meta:
        return []

    def load(xs: Any) -> str:
        return "n/a" if not xs else ", ".join(f"{x:.1f}" for x in xs)

    end = f", {load(meta['load_avg_end'])} at the end" if "load_avg_end" in meta else ""
    return [
        f"Measured {meta.get('time_utc')} on {meta.get('cpu_count')} cores (load average "
        f"{load(meta.get('load_avg'))} at the start{end}: 1-, 5- and 15-minute means of the runnable processes, "
        f"this run's and any other job's), {meta.get('repeats')} repeats"
        f"{' (quick sizes)' if meta.get('quick') else ''}; generated by `dopcbf perf`. Reference: a "
        f'`gym.make("{REFERENCE_ENV}")` step (gymnasium {meta.get("gymnasium", "n/a")}), timed by the same '
        "loop in every repeat; ratios are paired per repeat, median [min, max].",
        "",
    ]


def _targets_lines(res: dict[str, Any]) -> list[str]:
    rows = [("figure", "target", "measured median [min, max]", "met")]
    rows += [(r["figure"], r["target"], r["measured"], r["met"]) for r in target_rows(res)]
    return ["### Targets (what users run)", "", *_md_table(rows), ""]


SCALAR_LABELS = {
    "env_raw": "env step, raw",
    "env_make": "env step, gym.make",
    "wrapped_osqp": "env + OSQP wrapper",
    "wrapped_closed_form": "env + closed-form wrapper",
    "wrapped_generic": "env + closed-form wrapper, fused=False (its own loops)",
    "make_closed_form": "gym.make env + closed-form filter",
}
PART_LABELS = {
    "venv": "VectorEnv step, full info",
    "venv_read": "VectorEnv step, every info entry read",
    "engine": "engine only (diagnostic)",
}
TRAIN_LABELS = {
    "batched_dopcbf": "batched engine, DOp-CBF (closed form)",
    "batched_nofilter": "batched engine, no filter",
}


def _scalar_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    rows = []
    if "cartpole_us" in s:
        rows.append((f"(a) reference: {REFERENCE_ENV} step, gym.make [us]", _fmt(s["cartpole_us"])))
    for name, label in SCALAR_LABELS.items():
        if f"{name}_us" in s:
            rows.append((f"(a) {label} [us]", _fmt(s[f"{name}_us"])))
    for solver in ("osqp", "closed_form", "generic"):
        if f"wrapper_overhead_{solver}_us" in s:
            rows.append((f"(b) wrapper added time, {solver} [us]", _fmt(s[f"wrapper_overhead_{solver}_us"])))
    for name, r in s.get("ratio_to_cartpole", {}).items():
        rows.append((f"    {SCALAR_LABELS.get(name, name)} / CartPole step [x]", _fmt(r, digits=3)))
    return rows


def _batched_rows(b: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [("(c) scalar env + OSQP wrapper (same run) [us]", _fmt(b["scalar_osqp_wrapped_us"]))]
    if "cartpole_us" in b:
        rows.append((f"(c) reference: {REFERENCE_ENV} step (same run) [us]", _fmt(b["cartpole_us"])))
    ratio, per = b.get("ratio_to_cartpole", {}), b["per_env_step_us"]
    for n in per.get("venv", {}):
        for part, label in PART_LABELS.items():
            if n in per.get(part, {}):
                rows.append((f"(c) {label}, N={n} [us/env-step]", _fmt(per[part][n], digits=3)))
                rows.append((f"    {label} / CartPole step, N={n} [x]", _fmt(ratio[part][n], digits=3)))
        rows.append((f"    speed-up vs scalar+OSQP, N={n} [x]", _fmt(b["speedup_vs_scalar_osqp"][n], digits=1)))
    return rows


def _reset_rows(r: dict[str, Any]) -> list[tuple[str, str]]:
    rows = []
    for n, x in r.items():
        if n == "config":
            continue
        rows.append((f"(d) step with a reset, N={n} [ms]", _fmt(x["with_reset_ms"], digits=3)))
        rows.append((f"(d) step without a reset, N={n} [ms]", _fmt(x["without_ms"], digits=3)))
        rows.append((f"    with / without, N={n} [x]", _fmt(x["ratio"], digits=2)))
    return rows


def _study_rows(st: dict[str, Any]) -> list[tuple[str, str]]:
    c = st["config"]
    if "study" in c:
        return [(f"(e) study {c['study']} {c['kwargs']} [s]", _fmt(st))]
    return [
        (f"(e) study {c['n_roads']} roads x {c['steps']} steps x 2 layers [s]", _fmt(st)),
        ("    per env-step [us]", f"{st['us_per_env_step']:.3f}"),
    ]


def _curves_rows(cu: dict[str, Any]) -> list[tuple[str, str]]:
    rows = []
    for name in ("scalar", "batched"):
        fr = cu[name]["final_ep_rew_mean"]
        rows.append((f"PPO curve {name}: final ep_rew_mean", "n/a" if fr is None else f"{fr:.2f}"))
    rows.append(("PPO curve speed-up batched/scalar [x]", f"{cu['speedup_batched_vs_scalar']:.2f}"))
    return rows


def _figures_lines(res: dict[str, Any]) -> list[str]:
    makers = {
        "scalar": _scalar_rows,
        "batched": _batched_rows,
        "resets": _reset_rows,
        "study": _study_rows,
        "curves": _curves_rows,
    }
    rows: list[tuple[str, str]] = [r for key, rows_of in makers.items() if key in res for r in rows_of(res[key])]
    return ["### Figures", "", *_md_table([("figure", "median [min, max]"), *rows]), ""] if rows else []


def _training_lines(ppo: dict[str, Any]) -> list[str]:
    """One row per case: env steps/s and the share of ``learn()`` time in the env."""
    rows = [("PPO on", "env steps/s", "share of learn() time in env (+filter)")]
    for key in (k.removesuffix("_steps_per_s") for k in ppo if k.endswith("_steps_per_s")):
        share = ppo.get(f"{key}_env_share")
        shown = "n/a" if share is None else _measured(share, "%")
        rows.append((TRAIN_LABELS.get(key, key), _fmt(ppo[f"{key}_steps_per_s"], digits=0), shown))
    c = ppo.get("config", {})
    note = (
        f"The shipped configuration (`dopcbf_gym/hyperparams/ppo.yml`): {c.get('n_envs')} envs, n_steps={c.get('n_steps')}, "
        f"batch {c.get('batch_size')}, n_epochs={c.get('n_epochs')}, observations normalised, torch as configure_torch() sets it; "
        f"{c.get('total_steps')} env steps per run; share: time in the VecEnv's reset/step_async/step_wait over "
        "learn()'s wall time."
    )
    return ["### Training throughput", "", *_md_table(rows), "", note, ""]


def _compile_lines(c: dict[str, Any]) -> list[str]:
    """A new user's first filtered step, compile and cached-load time of the kernel, ``import dopcbf_gym`` [s]."""
    status = c.get("status", "not measured")
    labels = {
        "first_step_scalar_s": "first filtered step, scalar env: make + reset + step, empty cache [s]",
        "first_step_vector_s": "first filtered step, VectorEnv N=16: make_vec + reset + step, empty cache [s]",
        "first_s": f"`import {c.get('module')}; warmup()`, empty cache (compiles) [s]",
        "cached_s": f"`import {c.get('module')}; warmup()`, same cache (cached load) [s]",
        "compile_s": "of which `warmup()`, empty cache: compiling every kernel [s]",
        "load_s": "of which `warmup()`, same cache: loading every kernel [s]",
        "import_s": "`import dopcbf_gym` [s]",
    }
    rows: list[tuple[str, str]] = []
    for key, label in labels.items():
        rows.append((label, _fmt(c[key], digits=3) if key in c else status))
        parts = c.get(key.replace("_s", "_parts_s"), {}) if key in ("compile_s", "load_s") else {}
        rows += [(f"    of it `warmup(({p!r},))` [s]", _fmt(x, digits=3)) for p, x in parts.items()]  # in order
    head = "### Compile and import time (fresh interpreter per figure, timed from inside it)"
    return [head, "", *_md_table([("figure", "median [min, max]"), *rows]), ""]


def format_table(res: dict[str, Any]) -> str:
    """Markdown of the figures (median [min, max] over repeats): the targets, every figure, the
    training throughput and the compile times, under a line with the date, load and repeats."""
    lines = _meta_lines(res.get("meta")) + _targets_lines(res) + _figures_lines(res)
    if "ppo" in res:
        lines += _training_lines(res["ppo"])
    if "compile" in res:
        lines += _compile_lines(res["compile"])
    return "\n".join(lines).rstrip("\n")


__all__ = [
    "PART_LABELS",
    "SCALAR_LABELS",
    "TARGETS",
    "TRAIN_LABELS",
    "Target",
    "fmt_value",
    "format_table",
    "lookup",
    "target_rows",
]
