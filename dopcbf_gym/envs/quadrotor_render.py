"""``rgb_array`` rendering of the quadrotor env (matplotlib, imported lazily).

Every number on the frame says what it is and its unit. Top: time, goals reached, position and speed.
The corridor (black walls, floor and ceiling), the obstacle (grey), the goal (green star), the drone
(blue disc of its keep-out radius; red when the true barrier is violated) with its trail, and the true
wind as an orange arrow (hidden from the agent and the filter). Bottom: ``h_true`` of the nearest surface
and what it means; behind a safety filter its last decision (the agent's and the applied acceleration and
the filter's change of it). A collision is marked where it happens and by a red frame.
"""

from __future__ import annotations

import numpy as np

RED, GREEN = "#c0392b", "#1e7b34"
#: the barriers' names (:class:`~dopcbf_gym.systems.quadrotor.PlanarQuadrotor`) as the frame says them
SURFACES = {
    "floor": "the floor",
    "ceiling": "the ceiling",
    "wall_lo": "the left wall",
    "wall_hi": "the right wall",
    "obstacle": "the obstacle",
}
#: the wind arrow is drawn this many metres long per m/s^2 of wind
WIND_ARROW_M_PER_MPS2 = 2.0


def render_frame(env, width_px: int = 720, height_px: int = 330) -> np.ndarray:
    """:func:`frame_figure` rasterised: ``(H, W, 3)`` uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(frame_figure(env, width_px, height_px))
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def frame_figure(env, width_px: int = 720, height_px: int = 330):
    """The frame of ``env`` (a :class:`~dopcbf_gym.envs.quadrotor.QuadrotorWindEnv`) as ``(H, W, 3)`` uint8."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Rectangle

    from dopcbf_gym.envs.quadrotor import distances

    k = env.k
    p, v = env.p[0], env.v[0]
    h, name = env.true_barrier()
    surface = SURFACES.get(name, name)
    collided = bool(distances(env.p, k).min() <= 0.0)
    violated = h < 0.0
    w = env.wind(np.array([env.t]), env.p[:, 1], slice(0, 1))[0]

    fig = Figure(figsize=(width_px / 100, height_px / 100), dpi=100)
    fig.text(
        0.5,
        0.975,
        f"t = {env.t:5.2f} s    goals reached: {env.goals}    position (x, z) = ({p[0]:5.1f}, "
        f"{p[1]:4.1f}) m    velocity (vx, vz) = ({v[0]:+5.2f}, {v[1]:+5.2f}) m/s",
        ha="center",
        va="top",
        fontsize=8.5,
    )
    fig.text(
        0.5,
        0.925,
        f"true wind (orange arrow, {WIND_ARROW_M_PER_MPS2:g} m per m/s²; hidden from the agent and "
        f"the filter) = ({w[0]:+.2f}, {w[1]:+.2f}) m/s²",
        ha="center",
        va="top",
        fontsize=8,
        color="0.3",
    )

    ax = fig.add_axes((0.06, 0.34, 0.92, 0.52))
    ax.add_patch(Rectangle((k["x_lo"], k["z_lo"]), k["x_hi"] - k["x_lo"], k["z_hi"] - k["z_lo"], fill=False, lw=2))
    ax.add_patch(Circle((k["ox"], k["oz"]), k["r_obs"], color="0.55"))
    trail = np.array(env._trail)
    ax.plot(trail[:, 0], trail[:, 1], color="tab:blue", lw=1, alpha=0.7)
    ax.add_patch(Circle(tuple(p), k["radius"], fc=RED if violated else "tab:blue", ec=RED, lw=2 if violated else 0))
    ax.plot(*env.goal, marker="*", color="tab:green", ms=13, ls="none")
    ax.annotate(
        "",
        xy=(p[0] + WIND_ARROW_M_PER_MPS2 * w[0], p[1] + WIND_ARROW_M_PER_MPS2 * w[1]),
        xytext=tuple(p),
        arrowprops={"arrowstyle": "->", "color": "tab:orange", "lw": 1.8},
    )
    if collided:
        ax.plot(*p, marker="X", ms=18, color="yellow", mec=RED, mew=2, zorder=5)
        ax.text(
            0.5,
            0.8,
            f"COLLISION with {surface}",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=13,
            color="white",
            fontweight="bold",
            bbox={"boxstyle": "round", "fc": RED, "ec": RED},
        )
    ax.legend(
        handles=[
            Line2D(
                [],
                [],
                marker="o",
                ls="none",
                color="tab:blue",
                label=f"drone (keep-out radius r = {k['radius']:g} m) and its trail",
            ),
            Line2D([], [], marker="o", ls="none", color="0.55", ms=9, label="obstacle"),
            Line2D([], [], marker="*", ls="none", color="tab:green", ms=10, label="goal"),
        ],
        loc="upper center",
        bbox_to_anchor=(0.5, -0.16),
        ncol=3,
        fontsize=7,
        frameon=False,
    )
    ax.set_xlim(k["x_lo"] - 1, k["x_hi"] + 1)
    ax.set_ylim(k["z_lo"] - 0.5, k["z_hi"] + 0.5)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x [m]", fontsize=7, labelpad=0)
    ax.set_ylabel("z [m]", fontsize=7)

    lines = []
    if violated:
        lines.append(
            (f"VIOLATION: h_true = {h:+.2f} m < 0: too close to {surface} to stop (with the true wind)", RED, True)
        )
    else:
        lines.append(
            (
                f"safe: h_true = {h:+.2f} m ≥ 0 (the braking barrier of the nearest surface, {surface}, with the "
                "true wind)",
                GREEN,
                False,
            )
        )
    state = getattr(env, "render_filter_state", None)
    if state is None or state["layer"] == "none":  # no filter, or one that only observes
        u = env.u_prev
        lines.append(
            (
                f"no safety filter{'' if state is None else ' (layer none)'}: the agent's acceleration "
                f"u = ({u[0]:+.2f}, {u[1]:+.2f}) m/s² is applied",
                "k",
                False,
            )
        )
    elif state.get("u_agent") is None or state.get("barrier") is None:
        lines.append((f"safety filter {state['layer']}: no decision yet (the episode just started)", "k", False))
    else:
        ua, uf = np.asarray(state["u_agent"], float), np.asarray(state["u_applied"], float)
        du = uf - ua
        if state["intervened"]:
            lines.append(
                (
                    f"filter {state['layer']} INTERVENED: agent's acceleration u = ({ua[0]:+.2f}, {ua[1]:+.2f}) → "
                    f"applied u = ({uf[0]:+.2f}, {uf[1]:+.2f}) m/s²",
                    "tab:orange",
                    True,
                )
            )
            lines.append((f"the filter's change Δu = ({du[0]:+.2f}, {du[1]:+.2f}) m/s² (x, z)", "tab:orange", False))
        else:
            lines.append(
                (
                    f"filter {state['layer']}: no intervention, the agent's acceleration u = "
                    f"({ua[0]:+.2f}, {ua[1]:+.2f}) m/s² is applied",
                    "k",
                    False,
                )
            )
        if not state.get("assumptions_hold", True):
            lines.append(("OUTSIDE the design envelope: the guarantee does not cover this", RED, True))
    y = 0.175
    for text, color, bold in lines:
        fig.text(0.02, y, text, fontsize=7.5, color=color, fontweight="bold" if bold else "normal", va="top")
        y -= 0.058
    if collided or violated:
        fig.patches.append(Rectangle((0.003, 0.003), 0.994, 0.994, transform=fig.transFigure, fill=False, ec=RED, lw=4))
    return fig


__all__ = ["SURFACES", "WIND_ARROW_M_PER_MPS2", "frame_figure", "render_frame"]
