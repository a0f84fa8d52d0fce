"""``rgb_array`` rendering of the graded-road ACC env (matplotlib, imported lazily).

Every number on the frame says what it is and its unit. Top: the state (time, gap, both speeds, the true
grade). The road: the ego (blue) and the leader (red) on the elevation profile around the ego, the gap
``D`` between the ego's front and the leader's rear bumper, and the safe distance behind the leader
(orange: the ego inside it is a violation). Bottom: ``h_true`` and what it means; behind a safety filter
its last decision (the agent's input, the applied one and the filter's change of it, the observer's grade
estimate); otherwise the applied input. A violation and a collision are marked in red, a collision also
on the road, where the cars touch.
"""

from __future__ import annotations

import math

import numpy as np

from dopcbf_gym.task import true_barrier

CAR_LENGTH_M = 4.5
CAR_HEIGHT_M = 1.6
RED, GREEN = "#c0392b", "#1e7b34"


def render_frame(env, width_px: int = 720, height_px: int = 400) -> np.ndarray:
    """:func:`frame_figure` rasterised: ``(H, W, 3)`` uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(frame_figure(env, width_px, height_px))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def frame_figure(env, width_px: int = 720, height_px: int = 400):
    """The frame of ``env`` (a :class:`~dopcbf_gym.envs.graded_acc.GradedACCEnv`) as ``(H, W, 3)`` uint8;
    behind a safety filter its last decision (``env.render_filter_state``) is shown too."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Rectangle

    p = env.model.params
    theta = float(env.road.grade(env.s))
    h_true = float(true_barrier(env.D, env.v, theta, env.model))
    safe_distance = env.D - h_true  # T v + v^2 / (2 g (mu + sin theta))
    collided = env.D <= 0.0
    violated = h_true < 0.0

    fig = Figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    fig.text(
        0.5,
        0.965,
        f"t = {env.t:5.1f} s    gap D = {env.D:6.1f} m    ego speed v = {env.v:5.2f} m/s    "
        f"leader speed v_l = {env.v_lead:5.2f} m/s",
        ha="center",
        va="top",
        fontsize=9,
    )
    fig.text(
        0.5,
        0.915,
        f"road grade under the ego θ = {math.degrees(theta):+5.2f}° ({theta:+.4f} rad; the true "
        "grade, hidden from the agent and the filter)",
        ha="center",
        va="top",
        fontsize=8,
        color="0.3",
    )

    ax = fig.add_axes((0.08, 0.36, 0.9, 0.48))
    s_ego, s_lead = env.s, env.s + env.D  # the ego's front bumper, the leader's rear bumper
    lo, hi = s_ego - CAR_LENGTH_M - 35.0, max(s_lead, s_ego) + CAR_LENGTH_M + 35.0
    grid = np.linspace(lo, hi, 240)
    z = env.road.elevation(grid, s0=s_ego)
    zr = max(6.0, float(z.max() - z.min()))
    ax.set_xlim(lo, hi)
    ax.set_ylim(float(z.min()) - 0.35 * zr, float(z.max()) + 0.75 * zr)
    ax.fill_between(grid, float(z.min()) - zr, z, color="0.82", lw=0)
    ax.plot(grid, z, color="0.35", lw=1.2)
    band = (grid >= s_lead - safe_distance) & (grid <= s_lead)
    ax.plot(grid[band], z[band], color="tab:orange", lw=6, alpha=0.55, solid_capstyle="butt")

    def elevation_at(s: float) -> float:
        return float(np.interp(s, grid, z))

    ego = Rectangle(
        (s_ego - CAR_LENGTH_M, elevation_at(s_ego - CAR_LENGTH_M / 2)),
        CAR_LENGTH_M,
        CAR_HEIGHT_M,
        fc="tab:blue",
        ec=RED if violated else "tab:blue",
        lw=2.5 if violated else 0.5,
    )
    lead = Rectangle(
        (s_lead, elevation_at(s_lead + CAR_LENGTH_M / 2)),
        CAR_LENGTH_M,
        CAR_HEIGHT_M,
        fc="tab:red",
        ec="tab:red",
        lw=0.5,
    )
    ax.add_patch(ego)
    ax.add_patch(lead)
    top = float(z.max()) + 0.35 * zr
    # the labels lean apart (ego to the left, leader to the right), so they never overlap, not even in a collision
    ax.annotate(
        "ego",
        (s_ego - CAR_LENGTH_M / 2, elevation_at(s_ego) + CAR_HEIGHT_M),
        xytext=(-14, 16),
        textcoords="offset points",
        ha="right",
        fontsize=9,
        color="tab:blue",
        fontweight="bold",
        arrowprops={"arrowstyle": "-", "color": "tab:blue", "lw": 0.8},
    )
    ax.annotate(
        "leader",
        (s_lead + CAR_LENGTH_M / 2, elevation_at(s_lead) + CAR_HEIGHT_M),
        xytext=(14, 16),
        textcoords="offset points",
        ha="left",
        fontsize=9,
        color="tab:red",
        fontweight="bold",
        arrowprops={"arrowstyle": "-", "color": "tab:red", "lw": 0.8},
    )
    if not collided and env.D > 8.0:
        ax.annotate("", xy=(s_lead, top), xytext=(s_ego, top), arrowprops={"arrowstyle": "<->", "color": "0.3"})
        ax.text(0.5 * (s_ego + s_lead), top, f"D = {env.D:.1f} m", ha="center", va="bottom", fontsize=8, color="0.3")
    if collided:
        contact = (s_lead, elevation_at(s_lead) + CAR_HEIGHT_M / 2)
        ax.plot(*contact, marker="*", ms=30, color="yellow", mec=RED, mew=2, zorder=5)
        ax.text(
            0.5,
            0.97,
            f"COLLISION: gap D = {env.D:.2f} m ≤ 0",
            transform=ax.transAxes,
            ha="center",
            va="top",
            fontsize=13,
            color="white",
            fontweight="bold",
            bbox={"boxstyle": "round", "fc": RED, "ec": RED},
        )
    ax.legend(
        handles=[
            Patch(color="tab:blue", label="ego"),
            Patch(color="tab:red", label="leader"),
            Patch(
                color="tab:orange",
                alpha=0.55,
                label=f"safe distance behind the leader, T v + v²/(2 g (μ + sin θ)) = {safe_distance:.1f} m",
            ),
        ],
        loc="lower right",
        fontsize=7,
        ncol=3,
        framealpha=0.9,
    )
    ax.set_xlabel("position along the road s [m]", fontsize=8, labelpad=1)
    ax.set_ylabel("elevation rel. to ego [m]", fontsize=8)
    ax.tick_params(labelsize=7)

    lines = _status_lines(env, h_true, safe_distance, theta, p)
    y = 0.215
    for text, color, bold in lines:
        fig.text(0.02, y, text, fontsize=8.5, color=color, fontweight="bold" if bold else "normal", va="top")
        y -= 0.052
    if collided or violated:
        fig.patches.append(Rectangle((0.003, 0.003), 0.994, 0.994, transform=fig.transFigure, fill=False, ec=RED, lw=4))
    return fig


def _status_lines(env, h_true: float, safe_distance: float, theta: float, p) -> list[tuple[str, str, bool]]:
    """The bottom panel: (text, colour, bold) per line."""
    out = []
    h = f"h_true = D - safe distance = {env.D:.1f} m - {safe_distance:.1f} m = {h_true:+.2f} m"
    if h_true < 0.0:
        out.append((f"VIOLATION: {h} < 0", RED, True))
    else:
        out.append((f"safe: {h} ≥ 0", GREEN, False))
    state = getattr(env, "render_filter_state", None)
    if state is None or state["layer"] == "none":  # no filter, or one that only observes
        out.append(
            (
                f"no safety filter{'' if state is None else ' (layer none)'}: the agent's acceleration "
                f"u = {env.u_prev:+.2f} m/s² is applied",
                "k",
                False,
            )
        )
        return out
    layer = state["layer"]
    if state.get("u_agent") is None or state.get("barrier") is None:  # reset: no decision yet
        out.append((f"safety filter {layer}: no decision yet (the episode just started)", "k", False))
    else:
        ua, uf = float(state["u_agent"]), float(state["u_applied"])
        if state["intervened"]:
            out.append(
                (
                    f"filter {layer} INTERVENED: agent's acceleration u = {ua:+.2f} → applied u = {uf:+.2f} m/s²",
                    "tab:orange",
                    True,
                )
            )
            out.append((f"the filter's change of the input Δu = {uf - ua:+.2f} m/s²", "tab:orange", False))
        else:
            out.append(
                (f"filter {layer}: no intervention, the agent's acceleration u = {ua:+.2f} m/s² is applied", "k", False)
            )
    extra, alarm = [], False
    if state.get("theta_hat") is not None:
        theta_hat_deg = round(math.degrees(float(state["theta_hat"])), 2) + 0.0  # no "-0.00"
        extra.append(
            f"observer's grade estimate θ̂ = {theta_hat_deg:+.2f}° (disturbance estimate "
            f"d̂ = {round(float(state['d_hat']), 2) + 0.0:+.2f} m/s²)"
        )
    if not state.get("assumptions_hold", True):
        extra.append("OUTSIDE the design envelope: the guarantee does not cover this")
        alarm = True
    if state.get("feasible") is False:
        extra.append("INFEASIBLE: full braking")
        alarm = True
    if extra:
        out.append(("; ".join(extra), RED if alarm else "0.3", alarm))
    return out


__all__ = ["CAR_HEIGHT_M", "CAR_LENGTH_M", "frame_figure", "render_frame"]
