"""Figures of the reproduction (matplotlib, Agg backend), in the spirit of the paper's Fig. 2/3."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

COLORS = {"cbf": "tab:orange", "docbf": "tab:red", "dopcbf": "tab:blue", "robust": "tab:gray"}
LABELS = {"cbf": "regular CBF", "docbf": "DO-CBF", "dopcbf": "DOp-CBF", "robust": "robust (worst case)"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    return path


def three_section_figure(series: Mapping[str, Mapping[str, np.ndarray]], path) -> Path:
    """h(t) with the road grade and its estimate, gap, speed and applied acceleration per layer."""
    plt = _plt()
    fig, ax = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    for layer, ts in series.items():
        c, lab = COLORS.get(layer), LABELS.get(layer, layer)
        ax[0].plot(ts["t"], ts["h"], color=c, label=f"{lab}: h (its own barrier)")
        ax[1].plot(ts["t"], ts["D"], color=c, label=lab)
        ax[2].plot(ts["t"], ts["v"], color=c, label=lab)
        ax[3].plot(ts["t"], ts["u"], color=c, label=lab)
    if "cbf" in series:
        ts = series["cbf"]
        ax[0].plot(ts["t"], ts["h_true"], color=COLORS["cbf"], ls="--", label="regular CBF: true h (true grade)")
        bad = ts["h_true"] < 0
        if bad.any():
            t0 = ts["t"][np.argmax(bad)]
            ax[0].axvline(t0, color=COLORS["cbf"], ls=":", lw=1)
            ax[0].annotate(f"h_true < 0 at t = {t0:.1f} s", (t0, 0), xytext=(5, 10), textcoords="offset points")
    ax[0].axhline(0.0, color="k", lw=0.8)
    ax[0].set_ylabel("h [m]")
    tw = ax[0].twinx()
    ref = series.get("dopcbf") or next(iter(series.values()))
    tw.plot(ref["t"], ref["theta"], color="goldenrod", ls="--", label="road grade theta")
    if "dopcbf" in series:
        tw.plot(ref["t"], ref["theta_hat"], color="tab:green", ls="-.", label="estimate theta_hat (DOp-CBF)")
    tw.set_ylabel("grade [rad]")
    h1, l1 = ax[0].get_legend_handles_labels()
    h2, l2 = tw.get_legend_handles_labels()
    ax[0].legend(h1 + h2, l1 + l2, fontsize=7, loc="upper right")
    ax[1].set_ylabel("gap D [m]")
    ax[2].set_ylabel("speed v [m/s]")
    ax[3].set_ylabel("applied u [m/s^2]")
    if "docbf" in series and "dopcbf" in series and "u_upper" in series["docbf"]:
        t = series["docbf"]["t"]
        up_do, up_dop = series["docbf"]["u_upper"], series["dopcbf"]["u_upper"]
        lo = min(float(np.nanmin(up_do)), float(np.nanmin(up_dop))) - 0.5
        both = np.minimum(up_do, up_dop)
        ax[4].fill_between(t, lo, both, color=COLORS["docbf"], alpha=0.35, label="admissible for both")
        ax[4].fill_between(t, both, up_dop, where=up_dop > up_do, color=COLORS["dopcbf"], alpha=0.5,
                           label="extra for DOp-CBF")  # fmt: skip
        ax[4].fill_between(t, both, up_do, where=up_do > up_dop, color="tab:purple", alpha=0.5,
                           label="extra for DO-CBF")  # fmt: skip
        ax[4].plot(t, up_do, color=COLORS["docbf"], lw=0.8)
        ax[4].plot(t, up_dop, color=COLORS["dopcbf"], lw=0.8)
        ax[4].set_ylim(lo, max(float(np.nanmax(up_do)), float(np.nanmax(up_dop))) + 0.3)
        ax[4].set_ylabel("search space\nu <= u_upper [m/s^2]")
        ax[4].legend(fontsize=7, loc="lower right")
    ax[4].set_xlabel("t [s]")
    ax[1].legend(fontsize=7)
    ax[0].set_title("Three-section road (flat, decline, incline): CLF nominal + safety layer")
    fig.tight_layout()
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


def random_roads_figure(improvement_pct: np.ndarray, rms: Mapping[str, np.ndarray], path) -> Path:
    """Histogram of the per-road RMS du/dt improvement and the two RMS distributions."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    x = np.asarray(improvement_pct, dtype=float)
    x = x[np.isfinite(x)]
    ax[0].hist(x, bins=40, color="tab:blue", alpha=0.8)
    ax[0].axvline(float(np.mean(x)) if len(x) else 0.0, color="k", ls="--", label=f"mean {np.mean(x):.2f} %")
    ax[0].set_xlabel("RMS du/dt improvement of DOp-CBF over DO-CBF [%]")
    ax[0].set_ylabel("roads")
    ax[0].legend(fontsize=8)
    for layer, vals in rms.items():
        ax[1].hist(np.asarray(vals, float), bins=40, alpha=0.6, color=COLORS.get(layer), label=LABELS.get(layer))
    ax[1].set_xlabel("RMS du/dt after warm-up [m/s^3]")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"{len(x)} random roads")
    fig.tight_layout()
    out = _save(fig, path)
    plt.close(fig)
    return out
