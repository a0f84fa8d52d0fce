"""What certifying costs: the filter's gain presets and the robust layer, side by side on the paper's roads.

Settings (all with the paper's nominal CLF controller, on the paper's scenario):

| setting | layer | bound on `abs(d_dot)` in `iota` |
| --- | --- | --- |
| `paper` | DOp-CBF | `omega = 0` (the paper's) |
| `certified_constant` | DOp-CBF | `omega = g kappa_max v_max` |
| `certified` (the default) | DOp-CBF | `omega(v) = g kappa_max v` |
| `robust` | robust | none needed: the worst-case grade everywhere |
| `default` | DOp-CBF + the robust fallback | `omega(v) = g kappa_max v`; the robust rows while the monitor flags (the filter as it ships) |

with the default envelope (:class:`~dopcbf_gym.systems.acc.DesignEnvelope`: `kappa_max` =
0.0045 rad/m, `v_max` = 40 m/s), on the random-road study's roads and the three-section road,
batched (:func:`~dopcbf_gym.experiments.batch.simulate_batch`, tested against the scalar OSQP
path). Reported per road set: mean gap [m], speed error [m/s], RMS jerk [m/s^3] (mean over
roads), the smallest `h_true` [m], roads with a violation, and the mean gap relative to the
paper preset's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dopcbf_gym.experiments.batch import summarize_batch
from dopcbf_gym.experiments.runner import ExperimentConfig
from dopcbf_gym.io import markdown_table
from dopcbf_gym.roads import RoadProfile
from dopcbf_gym.systems.acc import DesignEnvelope, preset_gains

#: setting -> (layer, gain preset, fallback)
SETTINGS = {
    "paper": ("dopcbf", "paper", None),
    "certified_constant": ("dopcbf", "certified_constant", None),
    "certified": ("dopcbf", "certified", None),
    "robust": ("robust", "paper", None),
    "default": ("dopcbf", "certified", "auto"),
}
LABELS = {
    "paper": "paper (omega = 0)",
    "certified_constant": "certified, constant omega",
    "certified": "certified, omega(v), no fallback",
    "robust": "robust layer",
    "default": "default: certified + robust fallback",
}
METRICS = ("mean_gap", "speed_error", "rms_jerk", "min_h_true")


def conservatism(
    experiment: ExperimentConfig,
    road_sets: Mapping[str, Sequence[RoadProfile]],
    envelope: DesignEnvelope | None = None,
) -> list[dict[str, Any]]:
    """One row per road set and setting (:data:`SETTINGS`), JSON-ready."""
    env = DesignEnvelope.for_model(experiment.params) if envelope is None else envelope
    rows = []
    for set_name, roads in road_sets.items():
        base = None
        for name, (layer, preset, fallback) in SETTINGS.items():
            gains = preset_gains(preset, env, base=experiment.gains, g=experiment.params.g)
            exp = experiment.replace(layer=layer, fallback=fallback)
            sums = summarize_batch(exp, roads, gains)
            row: dict[str, Any] = {"roads": set_name, "n_roads": len(roads), "setting": name}
            for m in ("mean_gap", "speed_error", "rms_jerk"):
                row[m] = float(np.nanmean([s[m] for s in sums]))
            row["min_h_true"] = float(min(s["min_h_true"] for s in sums))
            row["violating_roads"] = int(sum(bool(s["any_violation"]) for s in sums))
            if base is None:
                base = row["mean_gap"]
            row["gap_vs_paper_pct"] = 100.0 * (row["mean_gap"] / base - 1.0)
            rows.append(row)
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    head = [
        "roads",
        "setting",
        "mean gap [m]",
        "vs paper",
        "speed error [m/s]",
        "RMS jerk [m/s^3]",
        "min h_true [m]",
        "roads violating",
    ]
    body = [
        [
            f"{r['roads']} ({r['n_roads']:,})",
            LABELS[r["setting"]],
            f"{r['mean_gap']:.2f}",
            f"{r['gap_vs_paper_pct']:+.1f} %",
            f"{r['speed_error']:.3f}",
            f"{r['rms_jerk']:.3f}",
            f"{r['min_h_true']:.3f}",
            f"{r['violating_roads']:,}",
        ]
        for r in rows
    ]
    return markdown_table(head, body, right=False)


def figure(rows: list[dict[str, Any]], path) -> None:
    """Four panels (mean gap, speed error, RMS jerk, min h_true), one bar group per road set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dopcbf_gym.io import atomic_save_figure

    sets = list(dict.fromkeys(r["roads"] for r in rows))
    names = list(SETTINGS)
    titles = {
        "mean_gap": "mean gap [m]",
        "speed_error": "speed error [m/s]",
        "rms_jerk": "RMS jerk [m/s$^3$]",
        "min_h_true": "smallest true barrier h_true [m]",
    }
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
    width = 0.8 / len(names)
    colors = ("#999999", "#4477aa", "#228833", "#cc6677", "#ddaa33")
    for ax, m in zip(axes, METRICS, strict=True):
        for k, name in enumerate(names):
            vals = [next(r[m] for r in rows if r["roads"] == s and r["setting"] == name) for s in sets]
            x = np.arange(len(sets)) + (k - (len(names) - 1) / 2) * width
            ax.bar(x, vals, width, color=colors[k], label=LABELS[name], edgecolor="black", linewidth=0.5)
        ax.set_xticks(np.arange(len(sets)), sets)
        ax.set_title(titles[m], fontsize=10)
        if m == "min_h_true":
            ax.axhline(0.0, color="black", linewidth=1.0)
            if min(r[m] for r in rows) < 0.0:
                ax.text(0.02, 0.95, "below 0: left the true safe set", transform=ax.transAxes, fontsize=8, va="top")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(names), frameon=False)
    fig.suptitle("What certifying costs: DOp-CBF's gain presets and the robust layer (the paper's controller)")
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    atomic_save_figure(fig, path)
    plt.close(fig)
