"""The sweep's summary figure: its aggregate table as bars with 95 % intervals, one panel per metric."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from dopcbf_gym.io import atomic_save_figure

#: metrics shown first when a sweep reports them (safety before comfort and return)
PREFERRED = (
    "violation_episodes_pct",
    "collision_episodes_pct",
    "violation_time_share",
    "min_h_true",
    "intervention_rate",
    "mean_return",
    "rms_jerk",
    "mean_gap",
)


def _metrics(rows: Sequence[dict[str, Any]], group_keys: Sequence[str], most: int) -> list[str]:
    names = [k for k in rows[0] if k not in group_keys and k != "n" and not k.endswith("_ci95")]
    numeric = [k for k in names if all(isinstance(r.get(k), (int, float)) and math.isfinite(r[k]) for r in rows)]
    ranked = [k for k in PREFERRED if k in numeric] + [k for k in numeric if k not in PREFERRED]
    ranked = [k for k in ranked if len({r[k] for r in rows}) > 1 or k in PREFERRED] or ranked
    return ranked[:most]


def sweep_figure(rows: Sequence[dict[str, Any]], group_keys: Sequence[str], path, title: str = "", most: int = 6):
    """Bars (mean over the seeds of each configuration, 95 % interval) of up to ``most`` metrics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return None
    metrics = _metrics(rows, group_keys, most)
    if not metrics:
        return None
    labels = [", ".join(f"{k}={r.get(k)}" for k in group_keys) or "all jobs" for r in rows]
    cols = min(3, len(metrics))
    nrows = math.ceil(len(metrics) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 0.45 * len(rows) * nrows + 1.6 * nrows), squeeze=False)
    y = list(range(len(rows)))
    for ax, name in zip(axes.flat, metrics, strict=False):
        m = [float(r[name]) for r in rows]
        ci = [r.get(f"{name}_ci95") or [v, v] for r, v in zip(rows, m, strict=True)]
        lo = [max(0.0, v - (c[0] if c[0] is not None else v)) for v, c in zip(m, ci, strict=True)]
        hi = [max(0.0, (c[1] if c[1] is not None else v) - v) for v, c in zip(m, ci, strict=True)]
        ax.barh(y, m, xerr=[lo, hi], color="C0", capsize=3)
        for yi, v in zip(y, m, strict=True):
            if v == 0:  # a zero is a result: mark it
                ax.plot(0, yi, marker="D", mfc="white", mec="C0", mew=1.5, ms=6, zorder=3, clip_on=False)
            ax.annotate(f"{v:.3g}", (v, yi), xytext=(6, 0), textcoords="offset points", va="center", fontsize=7)
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_title(name.replace("_", " "), fontsize=9)
        ax.set_yticks(y)
        ax.set_yticklabels(labels, fontsize=7)
        ax.invert_yaxis()
        ax.grid(alpha=0.3, axis="x")
    for ax in list(axes.flat)[len(metrics) :]:
        ax.set_visible(False)
    n = sorted({r["n"] for r in rows})
    fig.suptitle(f"{title}: mean over {'/'.join(map(str, n))} job(s) per configuration, 95 % interval", fontsize=10)
    fig.tight_layout()
    path = atomic_save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path
