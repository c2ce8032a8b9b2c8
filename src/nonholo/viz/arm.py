"""Plots of a mobile manipulator's run (a :class:`~nonholo.SimResult` with an arm).

End-effector path against its reference, end-effector error, joint angles (with their
limits), manipulability over time, and a top view of the whole robot (platform outline, arm
from ``arm_points``) at chosen times; and the overlays of several runs that
``nonholo compare`` draws (:func:`comparison_figures`). Each function returns a
:class:`matplotlib.figure.Figure` (never shown); a batch draws up to ``max_robots`` robots.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from nonholo.results import SimResult
from nonholo.viz.plots import each_robot, line_width
from nonholo.viz.style import COLORS, RC, new_figure

__all__ = [
    "comparison_figures",
    "plot_ee_error",
    "plot_ee_path",
    "plot_joints",
    "plot_manipulability",
    "plot_result",
    "plot_top_view",
]


def plot_ee_path(res: SimResult, max_robots: int = 50) -> Figure:
    """End-effector path(s) and the platform's, against the end-effector reference (top view)."""
    with mpl.rc_context(RC):
        fig, ax = new_figure(5.5, 5.0)
        ref = res.ee_ref
        ax.plot(
            ref[:, 0], ref[:, 1], "--", color=COLORS["reference"], label="reference $p_d$", zorder=3
        )
        for i, (ee, q) in enumerate(
            zip(
                each_robot(res, res.ee, max_robots), each_robot(res, res.q, max_robots), strict=True
            )
        ):
            ax.plot(
                ee[:, 0],
                ee[:, 1],
                color=COLORS["robot"],
                lw=line_width(res),
                label="end effector" if i == 0 else None,
            )
            ax.plot(
                q[:, 0],
                q[:, 1],
                color=COLORS["w"],
                lw=0.8 * line_width(res),
                label="platform" if i == 0 else None,
            )
            ax.plot(ee[0, 0], ee[0, 1], "o", color=COLORS["robot"], ms=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("End-effector path")
        ax.legend(loc="best")
    return fig


def plot_ee_error(res: SimResult, max_robots: int = 50) -> Figure:
    """End-effector position error ``|p_d - p_E|`` over time (log scale)."""
    with mpl.rc_context(RC):
        fig, ax = new_figure(6.0, 3.2)
        for err in each_robot(res, res.ee_error, max_robots):
            ax.semilogy(res.t, np.maximum(err, 1e-16), color=COLORS["robot"], lw=line_width(res))
        ax.set_xlabel("t (s)")
        ax.set_ylabel("end-effector error (m)")
        ax.set_title("End-effector error")
    return fig


def plot_joints(res: SimResult, max_robots: int = 50) -> Figure:
    """Joint angles over time, one panel a joint, limits dashed."""
    n = res.plant.n_joints
    lim = res.plant.joint_limits[0] if hasattr(res.plant, "robots") else res.plant.arm.joint_limits
    with mpl.rc_context(RC):
        fig, axes = new_figure(6.0, 1.4 + 1.1 * n, nrows=n, sharex=True, squeeze=False)
        for j in range(n):
            ax = axes[j, 0]
            for qj in each_robot(res, res.joints[..., j], max_robots):
                ax.plot(res.t, qj, color=COLORS["robot"], lw=line_width(res))
            for b in lim[j]:
                if np.isfinite(b):
                    ax.axhline(b, ls="--", color=COLORS["torque_loop"], lw=0.8)
            ax.set_ylabel(f"$q_{j + 1}$ (rad)")
        axes[-1, 0].set_xlabel("t (s)")
        axes[0, 0].set_title("Joint angles (limits dashed)")
    return fig


def plot_manipulability(res: SimResult, max_robots: int = 50) -> Figure:
    """The arm's manipulability measure over time."""
    with mpl.rc_context(RC):
        fig, ax = new_figure(6.0, 3.2)
        for w in each_robot(res, res.manipulability, max_robots):
            ax.plot(res.t, w, color=COLORS["robot"], lw=line_width(res))
        ax.set_xlabel("t (s)")
        ax.set_ylabel(r"$\sqrt{\det J_a J_a^T}$")
        ax.set_title("Manipulability")
        ax.set_ylim(bottom=0.0)
    return fig


def _platform_outline(q: np.ndarray, d: float, R: float) -> np.ndarray:
    """Corners of a rectangle around the axle (length 2.4 R, width 2 R) in the world frame."""
    x, y, th = q
    c, s = np.cos(th), np.sin(th)
    ax_x, ax_y = x - d * c, y - d * s  # axle midpoint
    L, W = 1.2 * R, R
    body = np.array([[-L, -W], [L, -W], [L, W], [-L, W]])
    body[:, 0] += 0.3 * L  # a little more of the body ahead of the axle
    rot = np.array([[c, -s], [s, c]])
    return body @ rot.T + [ax_x, ax_y]


def plot_top_view(res: SimResult, times: Sequence[float] | None = None, robot: int = 0) -> Figure:
    """The whole robot seen from above at ``times`` (default: five evenly spaced), one robot.

    The platform is drawn as a rectangle about its axle, the arm as the polyline through the
    mount, the joints and the end effector (``arm_points``), later times darker.
    """
    t = res.t
    times = np.linspace(t[0], t[-1], 5) if times is None else np.asarray(times, dtype=float)
    q = res.q[robot] if res.batched else res.q
    pts = res.arm_points[robot] if res.batched else res.arm_points
    ee = res.ee[robot] if res.batched else res.ee
    plant = res.plant.robots[robot] if hasattr(res.plant, "robots") else res.plant
    p = plant.platform.params
    with mpl.rc_context(RC):
        fig, ax = new_figure(6.0, 5.0)
        ax.plot(
            res.ee_ref[:, 0],
            res.ee_ref[:, 1],
            "--",
            color=COLORS["reference"],
            label="reference $p_d$",
        )
        ax.plot(ee[:, 0], ee[:, 1], color=COLORS["robot"], lw=0.8, alpha=0.6, label="end effector")
        for j, tj in enumerate(times):
            k = int(np.clip(np.searchsorted(t, tj), 0, t.size - 1))
            shade = 0.25 + 0.75 * (j + 1) / len(times)
            ax.add_patch(
                Polygon(
                    _platform_outline(q[k], float(p.com_offset), float(p.half_track)),
                    closed=True,
                    fill=False,
                    ec=(0.2, 0.2, 0.2, shade),
                    lw=1.0,
                )
            )
            ax.plot(
                pts[k, :, 0],
                pts[k, :, 1],
                "-o",
                color=COLORS["torque_loop"],
                alpha=shade,
                ms=3,
                lw=1.6,
            )
            ax.annotate(f"{t[k]:.3g} s", (q[k, 0], q[k, 1]), fontsize=7, color="0.3")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("Top view")
        ax.legend(loc="best")
    return fig


def plot_result(res: SimResult, max_robots: int = 50) -> dict[str, Figure]:
    """Every plot of a run, by file stem (``ee_path``, ``ee_error``, ``joints``,
    ``manipulability``, ``top_view``)."""
    return {
        "ee_path": plot_ee_path(res, max_robots),
        "ee_error": plot_ee_error(res, max_robots),
        "joints": plot_joints(res, max_robots),
        "manipulability": plot_manipulability(res, max_robots),
        "top_view": plot_top_view(res),
    }


def comparison_figures(results: dict[str, SimResult]) -> dict[str, Figure]:
    """Overlays of several runs, first robot of a batch: ``compare_ee_paths`` (top view, with
    the reference), ``compare_ee_errors`` (log scale), ``compare_torques`` (wheels, joints)."""
    colors = mpl.rcParams["axes.prop_cycle"].by_key()["color"]
    first = {name: (lambda a, r=res: a[0] if r.batched else a) for name, res in results.items()}
    figs: dict[str, Figure] = {}
    with mpl.rc_context(RC):
        fig, ax = new_figure(5.5, 5.0)
        ref = next(iter(results.values())).ee_ref
        ax.plot(ref[:, 0], ref[:, 1], "--", color=COLORS["reference"], label="reference $p_d$")
        for (name, res), c in zip(results.items(), colors, strict=False):
            ee = first[name](res.ee)
            ax.plot(ee[:, 0], ee[:, 1], color=c, label=name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="x (m)", ylabel="y (m)", title="End-effector paths")
        ax.legend(loc="best")
        figs["compare_ee_paths"] = fig

        fig, ax = new_figure(6.0, 3.2)
        for (name, res), c in zip(results.items(), colors, strict=False):
            ax.semilogy(res.t, np.maximum(first[name](res.ee_error), 1e-16), color=c, label=name)
        ax.set(xlabel="t (s)", ylabel="end-effector error (m)", title="End-effector errors")
        ax.legend(loc="best")
        figs["compare_ee_errors"] = fig

        fig, axes = new_figure(6.0, 4.8, nrows=2, sharex=True)
        for (name, res), c in zip(results.items(), colors, strict=False):
            tau = first[name](res.tau)
            axes[0].plot(res.t, np.abs(tau[:, :2]).max(axis=-1), color=c, label=name)
            axes[1].plot(res.t, np.abs(tau[:, 2:]).max(axis=-1), color=c, label=name)
        axes[0].set(ylabel="max |wheel torque| (N m)", title="Torques")
        axes[1].set(ylabel="max |joint torque| (N m)", xlabel="t (s)")
        axes[0].legend(loc="best")
        figs["compare_torques"] = fig
    return figs
