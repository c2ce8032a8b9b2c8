"""Plots of a :class:`~nonholo.SimResult`: path, errors, velocities, torques, Lyapunov function.

Each function returns a :class:`matplotlib.figure.Figure` (never shown; no pyplot state). A
batch result draws every robot (up to ``max_robots``) in thin lines.
"""

from __future__ import annotations

import io
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from nonholo.results import SimResult
from nonholo.viz.style import COLORS, RC, new_figure

__all__ = [
    "draw_obstacles",
    "figure_png",
    "plot_errors",
    "plot_lyapunov",
    "plot_path",
    "plot_result",
    "plot_torques",
    "plot_velocity",
]


def each_robot(res: SimResult, arr: np.ndarray, max_robots: int) -> list[np.ndarray]:
    """The robots' (T, ...) rows of ``arr`` to draw: the first ``max_robots`` of a batch."""
    return list(arr[:max_robots]) if res.batched else [arr]


def line_width(res: SimResult) -> float:
    """Line width of a robot's curve: thinner for a batch."""
    return 0.6 if res.batched else 1.4


def draw_obstacles(ax: Any, obstacles: np.ndarray | None) -> None:
    """Circular obstacles ``(x, y, radius)`` as grey discs on ``ax`` (nothing for None)."""
    if obstacles is None:
        return
    for i, (x, y, r) in enumerate(np.asarray(obstacles, dtype=float).reshape(-1, 3)):
        ax.add_patch(
            Circle((x, y), r, facecolor="0.6", edgecolor="0.25", alpha=0.6, zorder=2,
                   label="obstacle" if i == 0 else None)
        )  # fmt: skip


def plot_path(res: SimResult, max_robots: int = 50) -> Figure:
    """Robot path(s) against the reference in the plane (equal aspect), start and heading marked."""
    with mpl.rc_context(RC):
        fig, ax = new_figure(5.5, 5.0)
        q_r = res.q_r if res.q_r.ndim == 2 else res.q_r[0]
        ax.plot(
            q_r[:, 0], q_r[:, 1], "--", color=COLORS["reference"], label="reference $q_r$", zorder=3
        )  # drawn over the robot's path so it stays visible once tracked
        for i, q in enumerate(each_robot(res, res.q, max_robots)):
            ax.plot(
                q[:, 0],
                q[:, 1],
                color=COLORS["robot"],
                lw=line_width(res),
                label="robot $q$" if i == 0 else None,
            )
            L = 0.04 * max(np.ptp(q_r[:, 0]), np.ptp(q_r[:, 1]), 1e-3)
            ax.annotate(
                "",
                xy=(q[0, 0] + L * np.cos(q[0, 2]), q[0, 1] + L * np.sin(q[0, 2])),
                xytext=(q[0, 0], q[0, 1]),
                arrowprops={"arrowstyle": "->", "color": COLORS["robot"]},
            )
            ax.plot(
                q[0, 0],
                q[0, 1],
                "o",
                color=COLORS["robot"],
                ms=4,
                label="robot start" if i == 0 else None,
            )
        ax.plot(q_r[0, 0], q_r[0, 1], "s", color=COLORS["reference"], ms=4, label="reference start")
        draw_obstacles(ax, getattr(res, "obstacles", None))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("Path")
        ax.legend(loc="best")
    return fig


def plot_errors(res: SimResult, max_robots: int = 50) -> Figure:
    """Tracking errors e1, e2 (m) and e3 (rad) over time."""
    with mpl.rc_context(RC):
        fig, axes = new_figure(6.0, 5.0, nrows=3, sharex=True)
        labels = ("$e_1$ (m)", "$e_2$ (m)", "$e_3$ (rad)")
        for j, ax in enumerate(axes):
            for e in each_robot(res, res.e, max_robots):
                y = np.unwrap(e[:, j]) if j == 2 else e[:, j]  # no jumps of 2 pi at +-pi
                ax.plot(res.t, y, color=COLORS[f"e{j + 1}"], lw=line_width(res))
            ax.set_ylabel(labels[j])
        axes[0].set_title("Tracking error (axle midpoints, Eq. (12))")
        axes[-1].set_xlabel("t (s)")
    return fig


def plot_velocity(res: SimResult, max_robots: int = 50) -> Figure:
    """v and w against the reference v_r and w_r over time."""
    with mpl.rc_context(RC):
        fig, axes = new_figure(6.0, 4.5, nrows=2, sharex=True)
        for j, (ax, name, unit) in enumerate(zip(axes, ("v", "w"), ("m/s", "rad/s"), strict=True)):
            ax.plot(res.t, res.V_r[:, j], "--", color=COLORS["reference"], label=f"${name}_r$")
            for i, V in enumerate(each_robot(res, res.V, max_robots)):
                ax.plot(
                    res.t,
                    V[:, j],
                    color=COLORS[name],
                    lw=line_width(res),
                    label=f"${name}$" if i == 0 else None,
                )
            ax.set_ylabel(f"${name}$ ({unit})")
            ax.legend(loc="best")
        axes[0].set_title("Velocity")
        axes[-1].set_xlabel("t (s)")
    return fig


def plot_torques(res: SimResult, max_robots: int = 50) -> Figure | None:
    """Wheel torques over time, in full and after the first tenth of the run (None if kinematic).

    The start-up transient is often orders of magnitude larger than the steady torques, so the
    lower panel zooms on the rest of the run. Solid lines are the motor torques
    (:attr:`~nonholo.SimResult.tau_motor`, what the metrics measure); when an actuator limits
    them, the controller's command is drawn dashed behind them.
    """
    if res.tau is None:
        return None
    motor = res.tau_motor
    limited = motor is not res.tau
    with mpl.rc_context(RC):
        fig, axes = new_figure(6.0, 4.5, nrows=2)
        late = res.t >= res.t[0] + 0.1 * (res.t[-1] - res.t[0])
        for ax, sel in zip(axes, (slice(None), late), strict=True):
            commanded = each_robot(res, res.tau, max_robots) if limited else []
            for i, (tau, style, tag) in enumerate(
                [(a, "--", "commanded ") for a in commanded]
                + [(a, "-", "") for a in each_robot(res, motor, max_robots)]
            ):
                first = i == 0 or (limited and i == len(commanded))
                for col, (key, side) in enumerate((("tau1", "right"), ("tau2", "left"))):
                    ax.plot(
                        res.t[sel],
                        tau[sel, col],
                        color=COLORS[key],
                        ls=style,
                        lw=line_width(res) * (0.6 if style == "--" else 1.0),
                        alpha=0.6 if style == "--" else 1.0,
                        label=rf"{tag}$\tau_{col + 1}$ ({side})" if first else None,
                    )
            ax.set_ylabel(r"$\tau$ (N m)")
        axes[0].set_title("Wheel torques" + (" (motor; command dashed)" if limited else ""))
        axes[1].set_title(f"after t = {res.t[late][0]:.3g} s", fontsize=8)
        axes[1].set_xlabel("t (s)")
        axes[0].legend(loc="best")
    return fig


def plot_lyapunov(res: SimResult, max_robots: int = 50) -> Figure:
    """Lyapunov function H (15) on a log scale and its rate H' (16)-(17) over time."""
    with mpl.rc_context(RC):
        fig, axes = new_figure(6.0, 4.5, nrows=2, sharex=True)
        for H, Hd in zip(
            each_robot(res, res.H, max_robots), each_robot(res, res.H_dot, max_robots), strict=True
        ):
            axes[0].semilogy(
                res.t, np.maximum(H, 1e-300), color=COLORS["robot"], lw=line_width(res)
            )
            axes[1].plot(res.t, Hd, color=COLORS["robot"], lw=line_width(res))
        axes[0].set_ylabel("$H$")
        axes[0].set_title("Lyapunov function $H$ of the law (Eq. (15) for the velocity-gain law)")
        axes[1].axhline(0.0, color="0.5", lw=0.8)
        axes[1].set_ylabel(r"$\dot H$ (units of $H$ per s)")
        axes[1].set_xlabel("t (s)")
    return fig


def plot_result(res: SimResult, max_robots: int = 50) -> dict[str, Figure]:
    """Every plot of a run, by file stem (``path``, ``errors``, ``velocity``, ``torques``, ``lyapunov``).

    A mobile manipulator's run gets the arm's plots instead
    (:func:`nonholo.viz.arm.plot_result`: ``ee_path``, ``ee_error``, ``joints``,
    ``manipulability``, ``top_view``).
    """
    if res.has_arm:
        from nonholo.viz import arm

        return arm.plot_result(res, max_robots)
    figs = {
        "path": plot_path(res, max_robots),
        "errors": plot_errors(res, max_robots),
        "velocity": plot_velocity(res, max_robots),
        "torques": plot_torques(res, max_robots),
        "lyapunov": plot_lyapunov(res, max_robots),
    }
    return {k: v for k, v in figs.items() if v is not None}


def figure_png(fig: Figure, fmt: str = "png") -> bytes:
    """Render a figure to bytes in ``fmt`` (png, pdf, svg)."""
    buf = io.BytesIO()
    with mpl.rc_context(RC):
        fig.savefig(buf, format=fmt)
    return buf.getvalue()
