"""Reproduction of the paper's Section 5 (Figs. 3-5): the circle, both loops, and a report.

Runs the kinematic loop (``V = V_c``, the steering system (6) under the law (14)) and the
torque loop (the dynamic platform under :class:`~nonholo.controllers.Backstepping`, Fig. 2)
with the paper's values (m = 10, I = 5, rho = 2, V_r = (2.5, 1), q_r(0) = 0) and, for what the
paper leaves out, the defaults of ``docs/NOTES.md``, each stated in the report.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure

from nonholo._validation import show
from nonholo.controllers.backstepping import Backstepping
from nonholo.controllers.velocity_gain import VelocityGain
from nonholo.models.kinematic import KinematicPlatform
from nonholo.models.params import PlatformParams
from nonholo.models.platform import MODELS, Platform
from nonholo.references.circle import Circle
from nonholo.results import SimResult
from nonholo.simulate import simulate
from nonholo.viz.style import COLORS, RC, new_figure

__all__ = [
    "PaperRun",
    "PaperSetup",
    "choices",
    "paper_figures",
    "paper_metrics",
    "paper_report",
    "run_paper",
]

#: Values the paper gives (Section 5).
PAPER_VALUES = {
    "mass": 10.0,
    "inertia": 5.0,
    "wheel_radius": 2.0,
    "v_r": 2.5,
    "w_r": 1.0,
    "q_r0": (0.0, 0.0, 0.0),
}


def choices(s: PaperSetup) -> dict[str, str]:
    """Each value the paper does not give, as used in this run, with the reason for the default.

    A value changed from NOTES.md's working default is marked as the user's choice.
    """
    d = PaperSetup()

    def mark(name: str, text: str, why: str) -> str:
        return (
            f"{text}: set on the command line (default {getattr(d, name)})"
            if getattr(s, name) != getattr(d, name)
            else f"{text}: {why}"
        )

    return {
        "com_offset": mark(
            "com_offset",
            f"d = {s.com_offset:g} m",
            "not given; at d = 0 the paper's literal errors "
            "obey Eq. (13) and the proof (18), and the two model readings agree (NOTES.md items "
            "3-5); at other d nonholo forms the errors between the axle midpoints, where (13) "
            "and (18) still hold",
        ),
        "half_track": mark(
            "half_track", f"R = {s.half_track:g} m", "not given; it scales only the yaw torque"
        ),
        "k1": mark("k1", f"k1 = {s.k1:g}", "not given; any k1 > 0 satisfies the theorem"),
        "k2": mark("k2", f"k2 = {s.k2:g}", "not given; any k2 > 0 satisfies the theorem"),
        "k4": mark(
            "k4",
            f"k4 = {s.k4:g} 1/s",
            "the paper shows no torque loop; a velocity loop 5x faster than the kinematic gains",
        ),
        "model": mark(
            "model",
            f"{s.model} model",
            "the stated geometry (COM at (x, y)); equal to the printed model at d = 0",
        ),
        "start": mark(
            "start",
            f"q(0) = ({s.start[0]:g}, {s.start[1]:g}, {s.start[2]:g}), V(0) = 0",
            "not given; an initial position error of 1.41 m",
        ),
        "t_final": mark("t_final", f"{s.t_final:g} s horizon", "not given; about 3 laps"),
        "dt": mark(
            "dt",
            f"fixed-step RK4 at dt = {s.dt:g} s, controller evaluated at every stage",
            "the integrator is not given",
        ),
        "friction": "no friction: the paper's Eq. (10) assumes F = 0",
    }


@dataclass(frozen=True)
class PaperSetup:
    """What the reproduction runs; defaults are NOTES.md's working defaults.

    Parameters
    ----------
    com_offset, half_track : float
        d and R (m).
    k1, k2, k4 : float
        Gains of Eq. (14) and of the torque loop, > 0.
    model : {"physical", "paper"}
    start : tuple of 3 floats
        Robot start q(0).
    t_final, dt : float
        Horizon and RK4 step (s).
    """

    com_offset: float = 0.0
    half_track: float = 0.5
    k1: float = 2.0
    k2: float = 2.0
    k4: float = 10.0
    model: str = "physical"
    start: tuple[float, float, float] = (-1.0, -1.0, 0.0)
    t_final: float = 20.0
    dt: float = 1e-3

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model = {show(self.model)}: must be one of {', '.join(MODELS)}")
        if len(self.start) != 3 or not all(math.isfinite(float(s)) for s in self.start):
            raise ValueError(f"start = {show(self.start)}: must be 3 finite numbers (x, y, theta)")
        for name in ("t_final", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name.replace('_', '-')} = {show(v)}: must be finite and > 0")
        if not math.isfinite(self.com_offset):
            raise ValueError(f"com-offset = {show(self.com_offset)}: must be finite")


@dataclass(frozen=True, eq=False)
class PaperRun:
    """Both runs of the reproduction."""

    setup: PaperSetup
    kinematic: SimResult
    torque: SimResult
    reference: Circle


def run_paper(
    setup: PaperSetup | None = None,
    fast: bool | None = None,
    progress: Callable[[str], None] | None = None,
) -> PaperRun:
    """Run Section 5's circle for both loops.

    Parameters
    ----------
    setup : PaperSetup, optional
        The settings (default: the paper's, with NOTES.md's choices for what it leaves out).
    fast : bool or None
        Passed on to :func:`nonholo.simulate`.
    progress : callable, optional
        Called with the name of each run (``"kinematic loop"``, ``"torque loop"``) as it
        starts, for example :meth:`nonholo._progress.Progress.step`.

    Returns
    -------
    PaperRun

    Raises
    ------
    ValueError
        For invalid settings (naming the option, the value and the rule).
    """
    s = setup or PaperSetup()
    params = PlatformParams(
        mass=PAPER_VALUES["mass"],
        inertia=PAPER_VALUES["inertia"],
        com_offset=s.com_offset,
        wheel_radius=PAPER_VALUES["wheel_radius"],
        half_track=s.half_track,
        friction=0.0,
    )
    plant = Platform(params, model=s.model)  # type: ignore[arg-type]
    law = VelocityGain(k1=s.k1, k2=s.k2)
    ref = Circle(v=PAPER_VALUES["v_r"], omega=PAPER_VALUES["w_r"], start=PAPER_VALUES["q_r0"])
    common = {"t_final": s.t_final, "dt": s.dt, "fast": fast}
    step = progress if progress is not None else (lambda name: None)
    step("kinematic loop")
    kin = simulate(KinematicPlatform(com_offset=s.com_offset), law, ref, q0=s.start, **common)
    step("torque loop")
    tor = simulate(
        plant, Backstepping(law, model=plant, k4=s.k4), ref, q0=s.start, V0=(0.0, 0.0), **common
    )
    return PaperRun(s, kin, tor, ref)


def fit_circle(xy: np.ndarray) -> tuple[float, float, float]:
    """Least-squares (Kasa) circle through points ``xy`` (M, 2): centre x, centre y, radius."""
    x, y = xy[:, 0], xy[:, 1]
    A = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(A, x**2 + y**2, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return float(cx), float(cy), float(np.sqrt(sol[2] + cx**2 + cy**2))


def _period(t: np.ndarray, theta: np.ndarray) -> float:
    """Time for the heading to turn one full revolution, by linear interpolation."""
    turn = np.abs(np.unwrap(theta) - theta[0])
    if turn[-1] < 2 * np.pi:
        return float("inf")
    return float(np.interp(2 * np.pi, turn, t))


def _loop_metrics(res: SimResult) -> dict[str, Any]:
    m = res.metrics
    out = {
        "final_position_error": m["final_position_error"],
        "final_heading_error": m["final_heading_error"],
        "final_error_norm": float(np.linalg.norm(res.e[-1])),
        "settling_time_2pct": m["settling_time"],
        "rms_position_error": m["rms_position_error"],
        "peak_v": float(np.max(np.abs(res.V[:, 0]))),
        "peak_w": float(np.max(np.abs(res.V[:, 1]))),
        "final_v": float(res.V[-1, 0]),
        "final_w": float(res.V[-1, 1]),
        "max_H_dot": float(np.max(res.H_dot)),
    }
    if res.tau is not None:
        out["peak_torque"] = m["peak_torque"]
        out["final_torque"] = [float(x) for x in res.tau[-1]]
    return out


def paper_metrics(run: PaperRun) -> dict[str, Any]:
    """Numbers of the reproduction: per loop, and of the reference measured from its samples."""
    res = run.torque
    cx, cy, r = fit_circle(res.q_r[:, :2])
    return {
        "reference": {"radius": r, "center": [cx, cy], "period": _period(res.t, res.q_r[:, 2])},
        "kinematic_loop": _loop_metrics(run.kinematic),
        "torque_loop": _loop_metrics(run.torque),
        "setup": asdict(run.setup),
    }


# ---------------------------------------------------------------------- figures
def _cart(ax: Any, q: np.ndarray, size: float, color: str) -> None:
    """Draw a small cart (triangle pointing along the heading) at pose q."""
    x, y, th = q
    pts = np.array([[1.0, 0.0], [-0.6, 0.5], [-0.6, -0.5], [1.0, 0.0]]) * size
    c, s = np.cos(th), np.sin(th)
    ax.fill(
        x + c * pts[:, 0] - s * pts[:, 1],
        y + s * pts[:, 0] + c * pts[:, 1],
        color=color,
        alpha=0.8,
        lw=0,
    )


def _fig3(run: PaperRun, metrics: dict[str, Any]) -> Figure:
    res = run.torque
    fig, ax = new_figure(4.8, 4.8)
    ax.plot(res.q_r[:, 0], res.q_r[:, 1], color=COLORS["reference"], label="reference cart path")
    n = len(res.t)
    period = metrics["reference"]["period"]
    one_lap = res.t <= period if math.isfinite(period) else np.ones(n, bool)
    idx = np.flatnonzero(one_lap)[:: max(1, int(one_lap.sum()) // 8)]
    for i in idx:
        _cart(ax, res.q_r[i], 0.25, COLORS["reference"])
    cx, cy = metrics["reference"]["center"]
    ax.plot(cx, cy, "+", color="k", ms=8, label=f"centre ({cx + 0.0:.3f}, {cy + 0.0:.3f}) m")
    ax.plot(
        [cx, res.q_r[0, 0]],
        [cy, res.q_r[0, 1]],
        ":",
        color="k",
        lw=0.8,
        label=f"radius {metrics['reference']['radius']:.4g} m",
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(
        xlabel="x (m)",
        ylabel="y (m)",
        title=r"Fig. 3: reference cart, $V_r = (2.5\,\mathrm{m/s},\ 1\,\mathrm{rad/s})$",
    )
    ax.legend(loc="upper right")
    return fig


def _fig4(run: PaperRun) -> Figure:
    fig, ax = new_figure(5.2, 5.8)
    q_r = run.torque.q_r
    ax.plot(
        q_r[:, 0],
        q_r[:, 1],
        "--",
        color=COLORS["reference"],
        lw=1.2,
        label="reference $q_r$",
        zorder=3,
    )
    for res, key, label in (
        (run.kinematic, "kinematic_loop", "kinematic loop ($V = V_c$)"),
        (run.torque, "torque_loop", "torque loop (backstepping)"),
    ):
        ax.plot(res.q[:, 0], res.q[:, 1], color=COLORS[key], lw=1.1, label=label)
    q0 = run.torque.q[0]
    ax.annotate(
        "",
        xy=(q0[0] + 0.5 * np.cos(q0[2]), q0[1] + 0.5 * np.sin(q0[2])),
        xytext=(q0[0], q0[1]),
        arrowprops={"arrowstyle": "->", "color": "k"},
    )
    ax.plot(q0[0], q0[1], "o", color="k", ms=4, label="robot start and heading")
    ax.plot(q_r[0, 0], q_r[0, 1], "s", color=COLORS["reference"], ms=4, label="reference start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="Fig. 4: tracking the circular path")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=2, frameon=False)
    return fig


def _fig5(run: PaperRun) -> Figure:
    fig, axes = new_figure(6.0, 4.6, nrows=2, sharex=True)
    for j, (ax, name, unit) in enumerate(zip(axes, ("v", "w"), ("m/s", "rad/s"), strict=True)):
        ax.plot(
            run.torque.t, run.torque.V_r[:, j], "--", color=COLORS["reference"], label=f"${name}_r$"
        )
        ax.plot(
            run.kinematic.t,
            run.kinematic.V[:, j],
            color=COLORS["kinematic_loop"],
            label="kinematic loop",
        )
        ax.plot(run.torque.t, run.torque.V[:, j], color=COLORS["torque_loop"], label="torque loop")
        ax.set_ylabel(f"${name}$ ({unit})")
        ax.legend(loc="upper right")
    axes[0].set_title("Fig. 5: robot velocities following $V_r$")
    axes[1].set_xlabel("t (s)")
    return fig


def _fig_lyapunov(run: PaperRun) -> Figure:
    fig, axes = new_figure(6.0, 4.8, nrows=2)
    law = run.torque.controller.kinematic
    for res, key, label in (
        (run.kinematic, "kinematic_loop", "kinematic loop"),
        (run.torque, "torque_loop", "torque loop"),
    ):
        axes[0].semilogy(res.t, np.maximum(res.H, 1e-30), color=COLORS[key], label=label)
        axes[1].plot(res.t, res.H_dot, color=COLORS[key], label=rf"$\dot H$, {label}")
    h18 = law.lyapunov_rate_closed_loop(run.kinematic.e, run.kinematic.V_r)
    axes[1].plot(
        run.kinematic.t, h18, ":", color="k", lw=1.6, label="Eq. (18) on the kinematic run"
    )
    axes[1].axhline(0.0, color="0.5", lw=0.8)
    axes[0].set(ylabel="$H$", xlabel="t (s)", title="Lyapunov function, Eq. (15), and its rate")
    axes[1].set(ylabel=r"$\dot H$ (units of $H$ per s)", xlabel="t (s), first 5 s")
    axes[1].set_xlim(0, min(run.torque.t[-1], 5.0))
    axes[0].legend(loc="upper right")
    axes[1].legend(loc="lower right")
    return fig


def _fig_torques(run: PaperRun) -> Figure:
    from nonholo.viz.plots import plot_torques

    fig = plot_torques(run.torque)
    assert fig is not None  # the torque loop always has torques
    fig.axes[0].set_title("Wheel torques of the torque loop")
    return fig


def paper_figures(run: PaperRun, metrics: dict[str, Any]) -> dict[str, Figure]:
    """The reproduction's figures by file stem."""
    with mpl.rc_context(RC):
        return {
            "fig3_reference": _fig3(run, metrics),
            "fig4_tracking": _fig4(run),
            "fig5_velocity": _fig5(run),
            "fig_lyapunov": _fig_lyapunov(run),
            "fig_torques": _fig_torques(run),
        }


# ---------------------------------------------------------------------- report
def _g(x: Any, digits: int = 4) -> str:
    if isinstance(x, float):
        return "never" if math.isinf(x) else f"{x:.{digits}g}"
    return str(x)


def summary_table(metrics: dict[str, Any]) -> str:
    """A Markdown table of the headline numbers of both loops."""
    rows = [
        ("final position error (m)", "final_position_error"),
        ("final heading error (rad)", "final_heading_error"),
        ("2 % settling time of ‖e‖ (s)", "settling_time_2pct"),
        ("RMS position error (m)", "rms_position_error"),
        ("peak v (m/s)", "peak_v"),
        ("peak w (rad/s)", "peak_w"),
        ("v at t_final (m/s)", "final_v"),
        ("w at t_final (rad/s)", "final_w"),
        ("peak wheel torque (N m)", "peak_torque"),
    ]
    lines = ["| quantity | kinematic loop | torque loop |", "|---|---|---|"]
    for label, key in rows:
        k = metrics["kinematic_loop"].get(key, "n/a")
        t = metrics["torque_loop"].get(key, "n/a")
        lines.append(f"| {label} | {_g(k)} | {_g(t)} |")
    return "\n".join(lines)


def paper_report(
    run: PaperRun, metrics: dict[str, Any], fmt: str = "png", *, animation: str | None = None
) -> str:
    """REPORT.md: what was run, every choice the paper left out, the numbers and the figures.

    ``animation`` names the animation file of the torque loop run, if one was written.
    """
    s = run.setup
    ref = metrics["reference"]
    lines = [
        "# Reproduction of Section 5 of the paper",
        "",
        '"The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method" '
        "(NSC 92-2213-E-164-001): circle tracking under the velocity-gain law, Eq. (14).",
        "",
        "## What was run",
        "",
        "- Reference cart (Eq. (11)): constant V_r = (2.5 m/s, 1 rad/s) from q_r(0) = (0, 0, 0) "
        "(paper).",
        "- Platform: m = 10 kg, I = 5 kg m^2, wheel radius rho = 2 m (paper); "
        f"d = {s.com_offset:g} m, R = {s.half_track:g} m, {s.model} model, no friction.",
        f"- Law (14): k1 = {s.k1:g}, k2 = {s.k2:g} (ky = 1 as printed).",
        "- Kinematic loop: the steering system (6) with V = V_c.",
        f"- Torque loop (Fig. 2): backstepping with the exact model, k4 = {s.k4:g} 1/s; V(0) = 0.",
        f"- Robot start q(0) = ({s.start[0]:g}, {s.start[1]:g}, {s.start[2]:g}); horizon "
        f"{s.t_final:g} s; RK4 at dt = {s.dt:g} s.",
        "",
        "## Choices the paper leaves out",
        "",
        "The paper gives m, I, rho, V_r and q_r(0) only. Everything else is a choice "
        "(docs/NOTES.md, item 7):",
        "",
    ]
    lines += [f"- **{k}**: {v}" for k, v in choices(s).items()]
    if s.com_offset != 0:
        lines += [
            "",
            f"With d = {s.com_offset:g} m != 0 the errors of Eq. (12) are formed between the axle "
            'midpoints of robot and reference cart (`VelocityGain(error_point="axle")`), for '
            "which Eq. (13) and the proof (18) hold exactly. The paper's literal errors at the "
            "tracked points obey (13) only at d = 0, so the paper's proof covers only the "
            "axle-midpoint form (NOTES.md item 5).",
        ]
    lines += [
        "",
        "## Numbers",
        "",
        f"Reference measured from its samples: radius {ref['radius']:.6g} m, centre "
        f"({ref['center'][0] + 0.0:.4f}, {ref['center'][1]:.6g}) m, period {_g(ref['period'], 6)} s "
        "(2 pi = 6.28319 s).",
        "",
        summary_table(metrics),
        "",
        "Errors are those of Eq. (12) between the axle midpoints (the tracked points at d = 0); "
        "the 2 % settling time is the first time after which ‖e‖ (e1, e2 in m, e3 in rad) stays "
        "within 2 % of its peak over the run.",
        "",
        "The torque loop starts from V(0) = 0 while the law asks for V_c(0) = "
        f"({run.torque.V_c[0, 0]:.3g}, {run.torque.V_c[0, 1]:.3g}): the start-up torque "
        "tau(0) = Bbar^-1 Mbar (V_c'(0) + k4 (V_c(0) - V(0))) = "
        f"({run.torque.tau[0, 0]:.4g}, {run.torque.tau[0, 1]:.4g}) N m is the torque loop's "
        "answer to that step. Until V has caught up with V_c "
        f"(about {_catch_up_time(run.torque):.2g} s), H can rise: Eq. (18) holds for V = V_c only, "
        "and along the torque loop H' = (18) + e1 (v_c - v) + sin(e3) (w_c - w). "
        f"Largest H' along the kinematic run: {metrics['kinematic_loop']['max_H_dot']:.3g}; "
        f"along the torque run: {metrics['torque_loop']['max_H_dot']:.3g}.",
        "",
        "## Figures",
        "",
        f"![Fig. 3](fig3_reference.{fmt})",
        "",
        f"![Fig. 4](fig4_tracking.{fmt})",
        "",
        f"![Fig. 5](fig5_velocity.{fmt})",
        "",
        f"![Lyapunov function](fig_lyapunov.{fmt})",
        "",
        f"![Torques](fig_torques.{fmt})",
        "",
        *(
            [
                f"Animation of the torque loop run: [{animation}]({animation}) (top view, "
                "robot to scale with the reference cart outlined, `nonholo animate`).",
                "",
            ]
            if animation
            else []
        ),
        "## The paper's typos and how nonholo treats them",
        "",
        "1. **C(q, q_dot)** as printed puts theta_dot^2 inside the matrix and drops sin(theta) in "
        "row 2, which breaks energy conservation. nonholo uses "
        "C = m d theta_dot [[0, 0, cos], [0, 0, sin], [0, 0, 0]] (the Christoffel form, derived "
        "in `nonholo.models.symbolic`).",
        '2. **Eq. (7)-(8)** are OCR-damaged ("ST MS" is S^T M S, "M S-bar" is M S-dot); '
        "implemented as S^T M S and S^T (M S_dot + C S).",
        "3. **Geometry**: the printed M describes a body whose COM is on the axle with (x, y) a "
        'point d ahead, not the stated COM at (x, y). Both are offered: `model="paper"` '
        '(printed M, corrected C) and `model="physical"` (stated geometry). They agree at d = 0.',
        "4. **Eq. (10)** matches neither model (its drift depends on theta); it is not "
        "implemented. The reduced dynamics of both models are derived instead.",
        "5. **Eq. (13)** holds only for d = 0 at the tracked points; nonholo forms the errors "
        "between the axle midpoints by default, where it is exact.",
        "6. **The theorem** claims H' < 0; (18) gives H' <= 0 only. Convergence needs v_r > 0 "
        "and Barbalat's lemma. Eq. (14) is Kanayama et al. (1990) with K_y = 1.",
        "7. **Section 5** garbles V_r; it is (2.5, 1). The missing values are listed above.",
        "8. **References**: [6] is R. Fierro and F. L. Lewis, IEEE Trans. Neural Networks 9(4), "
        '1998; "Goldernberg" is Goldenberg.',
        "",
    ]
    return "\n".join(lines)


def _catch_up_time(res: SimResult, fraction: float = 0.02) -> float:
    """Time after which |V_c - V| stays below ``fraction`` of its initial value."""
    err = np.linalg.norm(res.V_c - res.V, axis=-1)
    above = np.flatnonzero(err > fraction * err[0])
    return float(res.t[min(above[-1] + 1, len(res.t) - 1)]) if above.size else 0.0
