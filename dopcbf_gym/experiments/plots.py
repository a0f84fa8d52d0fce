"""Figures of the reproduction (matplotlib, Agg backend), in the spirit of the paper's Fig. 2/3."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dopcbf_gym.io import atomic_save_figure

COLORS = {"cbf": "tab:orange", "docbf": "tab:red", "dopcbf": "tab:blue", "robust": "tab:gray"}
LABELS = {"cbf": "regular CBF", "docbf": "DO-CBF", "dopcbf": "DOp-CBF", "robust": "robust (worst case)"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike) -> Path:
    return atomic_save_figure(fig, path, dpi=110)


STYLES = {"cbf": "-", "docbf": "--", "dopcbf": "-", "robust": ":"}
SECTION_COLORS = {"flat": "0.95", "downhill": "#e3eefc", "uphill": "#fcebd9"}


def road_sections(t: np.ndarray, theta: np.ndarray) -> list[tuple[str, float, float]]:
    """``(name, t_start, t_end)`` of the road's flat, downhill and uphill stretches along ``t``.

    A step counts as downhill (uphill) when the grade is below (above) half its extreme value.
    """
    t, theta = np.asarray(t, float), np.asarray(theta, float)
    if not len(t):
        return []
    half = 0.5 * float(np.max(np.abs(theta))) if np.any(theta) else 1.0
    kind = np.where(theta <= -half, "downhill", np.where(theta >= half, "uphill", "flat"))
    out: list[tuple[str, float, float]] = []
    start = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or kind[k] != kind[start]:
            name, a, b = str(kind[start]), float(t[start]), float(t[min(k, len(t) - 1)])
            if out and (b - a < 0.05 * (t[-1] - t[0]) or out[-1][0] == name):  # a ramp between two grades
                out[-1] = (out[-1][0], out[-1][1], b)
            else:
                out.append((name, a, b))
            start = k
    return out


def _shade_sections(axes, sections, label_ax=None) -> None:
    for name, a, b in sections:
        for ax in axes:
            ax.axvspan(a, b, color=SECTION_COLORS[name], zorder=0, lw=0)
        if label_ax is not None:
            label_ax.text(
                (a + b) / 2,
                0.96,
                name,
                transform=label_ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8,
                color="0.35",
            )


def three_section_figure(series: Mapping[str, Mapping[str, np.ndarray]], path) -> Path:
    """The three-section road: grade and its estimate, the true safety margin, gap, speed, acceleration
    and the largest acceleration each filter allows; one colour per safety layer, sections shaded."""
    plt = _plt()
    fig, ax = plt.subplots(6, 1, figsize=(9, 13.5), sharex=True, gridspec_kw={"height_ratios": [1, 1.5, 1, 1, 1, 1.2]})
    ref = series.get("dopcbf") or next(iter(series.values()))
    sections = road_sections(ref["t"], ref["theta"])
    _shade_sections(ax, sections, label_ax=ax[0])
    # 0: the road (its own panel, so no barrier curve can be mistaken for it)
    ax[0].plot(ref["t"], np.degrees(ref["theta"]), color="k", lw=1.5, label="true grade")
    if "dopcbf" in series:
        ax[0].plot(
            ref["t"],
            np.degrees(ref["theta_hat"]),
            color="tab:green",
            ls="--",
            lw=1.5,
            label="grade estimated by DOp-CBF's observer",
        )
    ax[0].set_ylabel("road grade [deg]")
    ax[0].legend(fontsize=7, loc="lower left", framealpha=0.9)
    # 1-4: one curve per layer
    for layer, ts in series.items():
        kw = {"color": COLORS.get(layer), "ls": STYLES.get(layer, "-"), "lw": 1.6, "label": LABELS.get(layer, layer)}
        ax[1].plot(ts["t"], ts["h_true"], **kw)
        ax[2].plot(ts["t"], ts["D"], **kw)
        ax[3].plot(ts["t"], ts["v"], **kw)
        ax[4].plot(ts["t"], ts["u"], **kw)
    ax[1].axhline(0.0, color="k", lw=1.0)
    ax[1].set_ylabel("safety margin\nh_true [m]")
    ax[1].text(0.995, 0.0, "below 0: unsafe ", transform=ax[1].get_yaxis_transform(), ha="right", va="top", fontsize=7)
    if "cbf" in series:
        ts = series["cbf"]
        bad = ts["h_true"] < 0
        if bad.any():
            t0 = float(ts["t"][np.argmax(bad)])
            ax[1].fill_between(ts["t"], ts["h_true"], 0.0, where=bad, color=COLORS["cbf"], alpha=0.25, lw=0)
            # the label sits in the empty lower-left corner (all margins are positive before t0)
            ax[1].annotate(
                f"regular CBF unsafe from t = {t0:.1f} s\n(it ignores the grade)",
                xy=(t0, 0.0),
                xytext=(0.02, 0.08),
                textcoords="axes fraction",
                fontsize=8,
                ha="left",
                va="bottom",
                bbox={"boxstyle": "round", "fc": "white", "ec": COLORS["cbf"], "alpha": 0.95},
                arrowprops={"arrowstyle": "->", "color": COLORS["cbf"]},
            )
    ax[2].set_ylabel("gap to leader [m]")
    ax[3].set_ylabel("speed [m/s]")
    ax[4].set_ylabel("acceleration\napplied [m/s^2]")
    # 5: the room each filter leaves the controller
    if "docbf" in series and "dopcbf" in series and "u_upper" in series["docbf"]:
        t = series["docbf"]["t"]
        up_do, up_dop = series["docbf"]["u_upper"], series["dopcbf"]["u_upper"]
        ax[5].plot(t, up_do, color=COLORS["docbf"], ls=STYLES["docbf"], lw=1.6)
        ax[5].plot(t, up_dop, color=COLORS["dopcbf"], lw=1.6)
        ax[5].fill_between(t, up_do, up_dop, where=up_dop > up_do, color=COLORS["dopcbf"], alpha=0.3, lw=0)
        ax[5].text(
            0.01,
            0.92,
            "shaded: extra room DOp-CBF leaves the controller",
            transform=ax[5].transAxes,
            fontsize=7,
            color=COLORS["dopcbf"],
            va="top",
        )
        ax[5].set_ylabel("largest acceleration\nthe filter allows [m/s^2]")
    ax[5].set_xlabel("time [s]")
    handles, labels = ax[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.suptitle(
        "Three-section road (flat, downhill, uphill), constant leader: CLF controller behind each safety layer",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    out = _save(fig, path)
    plt.close(fig)
    return out


def sigma_figure(series: Sequence[tuple[float, Mapping[str, np.ndarray]]], path) -> Path:
    """The sigma study: true barrier and gap of DOp-CBF for several sigma."""
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    cmap = plt.get_cmap("viridis")
    for i, (sigma, ts) in enumerate(series):
        c = cmap(i / max(len(series) - 1, 1))
        ax[0].plot(ts["t"], ts["h_true"], color=c, label=f"sigma = {sigma:g}")
        ax[1].plot(ts["t"], ts["D"], color=c, label=f"sigma = {sigma:g}")
    ax[0].axhline(0.0, color="k", lw=0.8)
    ax[0].set_ylabel("true h [m]")
    ax[1].set_ylabel("gap D [m]")
    ax[1].set_xlabel("t [s]")
    ax[0].legend(fontsize=8)
    ax[0].set_title("DOp-CBF on the three-section road for several sigma")
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out


def random_roads_figure(
    improvement_pct: np.ndarray,
    rms: Mapping[str, np.ndarray],
    path,
    safe: Mapping[str, tuple[int, int]] | None = None,
    paper: Mapping[str, float] | None = None,
) -> Path:
    """Safety (roads kept safe per layer), the per-road RMS du/dt improvement and the RMS distributions.

    ``safe``: layer -> (roads with ``h_true >= 0`` throughout and no collision, roads); ``paper``:
    the paper's ``roads_safe_fraction`` and ``roads_improvement_mean_pct``, drawn where they apply.
    """
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    paper = paper or {}
    panels = 3 if safe else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.0 * panels, 4.4))
    ax_safe, ax_imp, ax_rms = (axes[0], axes[1], axes[2]) if safe else (None, axes[0], axes[1])
    x = np.asarray(improvement_pct, dtype=float)
    x = x[np.isfinite(x)]
    n_roads = len(x)
    if safe:
        # the unsafe roads per layer: 14 of 1000 reads at a glance where 986 vs 1000 bars look equal
        layers = list(safe)
        unsafe = [safe[k][1] - safe[k][0] for k in layers]
        bars = ax_safe.bar(
            [LABELS.get(k, k) for k in layers], unsafe, color=[COLORS.get(k, "C0") for k in layers], edgecolor="k"
        )
        top = max([*unsafe, 1])
        for b, k, u in zip(bars, layers, unsafe, strict=True):
            xc = b.get_x() + b.get_width() / 2
            if u == 0:  # a zero is a result: draw it
                ax_safe.plot([b.get_x(), b.get_x() + b.get_width()], [0, 0], color=COLORS.get(k, "C0"), lw=4)
            ax_safe.annotate(
                f"{u} unsafe\n({safe[k][0]}/{safe[k][1]} safe)",
                (xc, u),
                xytext=(0, 4),
                textcoords="offset points",
                ha="center",
                fontsize=9,
            )
        ax_safe.axhline(0.0, color="k", lw=1.0)
        if "roads_safe_fraction" in paper:
            n_paper = round((1 - paper["roads_safe_fraction"]) * max(safe[k][1] for k in layers))
            ax_safe.axhline(n_paper, color="k", ls=":", lw=1.2, label=f"paper: {n_paper} unsafe (all safe)")
            ax_safe.legend(fontsize=8, loc="upper right")
        ax_safe.set_ylim(-0.04 * top, top * 1.35)
        ax_safe.set_ylabel("roads with h_true < 0 at some time")
        ax_safe.set_title("safety (lower is better)", fontsize=10)
        ax_safe.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax_imp.hist(x, bins=min(40, max(5, n_roads // 5)), color="tab:blue", alpha=0.8)
    ax_imp.axvline(0.0, color="k", lw=1.0, label="0: no change")
    if n_roads:
        ax_imp.axvline(float(np.mean(x)), color="tab:blue", ls="--", lw=1.5, label=f"measured mean {np.mean(x):.1f} %")
    if "roads_improvement_mean_pct" in paper:
        ax_imp.axvline(
            paper["roads_improvement_mean_pct"],
            color="k",
            ls=":",
            lw=1.5,
            label=f"paper's mean {paper['roads_improvement_mean_pct']:.1f} %",
        )
    ax_imp.set_xlabel("how much smoother DOp-CBF is than DO-CBF\n(RMS du/dt improvement per road [%]; > 0: smoother)")
    ax_imp.set_ylabel("roads")
    ax_imp.set_title("comfort", fontsize=10)
    ax_imp.legend(fontsize=8)
    ax_imp.yaxis.set_major_locator(MaxNLocator(integer=True))
    for layer, vals in rms.items():
        ax_rms.hist(
            np.asarray(vals, float),
            bins=min(40, max(5, n_roads // 5)),
            alpha=0.6,
            color=COLORS.get(layer),
            label=LABELS.get(layer, layer),
        )
    ax_rms.set_xlabel("RMS du/dt after warm-up [m/s^3] (lower: smoother)")
    ax_rms.set_ylabel("roads")
    ax_rms.set_title("comfort per layer", fontsize=10)
    ax_rms.legend(fontsize=8)
    ax_rms.yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(
        f"{n_roads} random graded roads, constant leader, CLF controller behind each safety layer", fontsize=10
    )
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
