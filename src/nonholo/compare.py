"""Run one scenario under several controllers and compare them.

Each name in :data:`CONTROLLERS` maps to a builder that takes the parsed
:class:`~nonholo.scenario.Scenario` and returns the ``(plant, controller)`` pair to run; the
plant, reference, start and solver settings are the scenario's. New controllers register a
builder here to take part in ``nonholo compare``; every entry of the scenario registries
``TORQUE_LAWS`` and ``KINEMATIC_LAWS`` gets one from :func:`torque_law_builder` or
:func:`velocity_law_builder`. A controller that is not the scenario's own takes its settings
from an optional ``[compare.<name>]`` table of the scenario file (e.g. the declared bounds of a
robust law compared against plain backstepping), the registry's defaults otherwise.

Metrics (per controller): RMS, max and final position error, RMS heading error, 2 % settling
time (see :func:`nonholo.analysis.tracking_metrics`), peak and RMS wheel torque, and the
actuator energy :math:`\\int \\sum_i |\\tau_i \\dot\\varphi_i|\\,dt` (J).

A mobile manipulator's scenario (a file with ``[arm]``) compares its exact-model law with and
without the arm-platform interaction compensated (:data:`ARM_CONTROLLERS`: ``compensated``,
``uncompensated``) on the end effector's metrics (:data:`ARM_METRICS`). One with a ``[robust]``
table compares its whole-body laws (:attr:`~nonholo.scenario.Scenario.laws`:
``computed_torque``, the nominal exact-model law, and the robust ones) on the plant with the
file's ``[uncertainty]``: one row of :data:`LAW_COLUMNS` per law (:func:`law_metrics`), each
law's ``ee_rms_error_2nd_half`` as a ratio to the nominal law's (:func:`law_report`).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure

from nonholo._validation import show
from nonholo.controllers.backstepping import Backstepping
from nonholo.controllers.base import KinematicController, TorqueController
from nonholo.exceptions import ScenarioError
from nonholo.models.kinematic import KinematicPlatform
from nonholo.models.platform import Platform
from nonholo.results import SimResult
from nonholo.scenario import KINEMATIC_LAWS, TORQUE_LAWS, Entry, Scenario, TableReader
from nonholo.viz.plots import draw_obstacles
from nonholo.viz.style import RC, new_figure

__all__ = [
    "ARM_CONTROLLERS",
    "ARM_METRICS",
    "CONTROLLERS",
    "LAW_COLUMNS",
    "METRICS",
    "add_attraction",
    "attraction_radii",
    "compare",
    "comparison_csv",
    "comparison_figures",
    "comparison_markdown",
    "comparison_metrics",
    "law_csv",
    "law_figure",
    "law_metrics",
    "law_report",
]

Builder = Callable[[Scenario], tuple[Any, TorqueController | KinematicController]]


def _scenario_law(sc: Scenario) -> KinematicController:
    c = sc.controller
    return c if isinstance(c, KinematicController) else c.kinematic  # type: ignore[attr-defined]


def _in_scenario_loop(sc: Scenario, law: KinematicController) -> tuple[Any, Any]:
    """Put a velocity law in the scenario's loop: on its torque loop if it has one.

    Any torque law that follows a velocity law (a dataclass with a ``kinematic`` field:
    backstepping and the robust, adaptive and neural laws) keeps its settings and follows
    ``law`` instead.
    """
    c = sc.controller
    if isinstance(c, TorqueController):
        if not (dataclasses.is_dataclass(c) and hasattr(c, "kinematic")):
            raise ValueError(
                f"the scenario's torque controller ({type(c).__name__}) does not follow a "
                "velocity law"
            )
        return sc.plant, dataclasses.replace(c, kinematic=law)
    return sc.plant, law


def _compare_table(sc: Scenario, name: str) -> dict[str, Any]:
    """The scenario's ``[compare.<name>]`` table: settings for ``name`` when compare builds it."""
    tables = sc.raw.get("compare", {})
    if not isinstance(tables, dict):
        raise ScenarioError(
            f"{sc.source}: [compare] must be a table of [compare.<controller>] tables"
        )
    table = tables.get(name, {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{sc.source}: [compare.{name}] must be a table")
    return table


def _build(sc: Scenario, name: str, entry: Entry, **extra: Any) -> Any:
    """Build registry ``entry`` from ``[compare.<name>]``'s keys (the registry's defaults else)."""
    reader = TableReader(sc.source, f"compare.{name}", _compare_table(sc, name), tuple(entry.keys))
    keys = {k: spec for k, spec in entry.keys.items() if k not in extra or reader.has(k)}
    extra = {k: v for k, v in extra.items() if not reader.has(k)}
    return reader.build_entry(Entry(entry.factory, keys, entry.needs_reference), **extra)


def _is_instance(obj: Any, factory: Any) -> bool:
    return isinstance(factory, type) and isinstance(obj, factory)


def velocity_law_builder(name: str) -> Builder:
    """A builder for ``scenario.KINEMATIC_LAWS[name]`` in the scenario's loop.

    The scenario's own law when it is this one (and ``[compare.<name>]`` does not re-set
    it); otherwise the law built from ``[compare.<name>]``'s keys, with the registry's
    defaults for the rest. It runs on the scenario's torque loop when there is one.
    """

    def build(sc: Scenario) -> tuple[Any, Any]:
        entry = KINEMATIC_LAWS[name]
        law = _scenario_law(sc)
        if _compare_table(sc, name) or not _is_instance(law, entry.factory):
            extra = {"reference": sc.reference} if entry.needs_reference else {}
            if entry.needs_obstacles:
                extra |= {"obstacles": sc.obstacles, "span": sc.sim["t_final"]}
            law = _build(sc, name, entry, **extra)
        return _in_scenario_loop(sc, law)

    build.__doc__ = f"The velocity law {show(name)} in the scenario's loop."
    return build


def torque_law_builder(name: str) -> Builder:
    """A builder for ``scenario.TORQUE_LAWS[name]`` on the scenario's plant.

    The scenario's own controller when it is this law (and ``[compare.<name>]`` does not
    re-set it); otherwise the law built on the scenario's velocity law and controller model
    (mismatch included), with the scenario's ``k4`` and the keys of ``[compare.<name>]``,
    the registry's defaults for the rest.
    """

    def build(sc: Scenario) -> tuple[Any, Any]:
        entry = TORQUE_LAWS[name]
        if not isinstance(sc.plant, Platform):
            raise ValueError(
                f"{show(name)} is a torque controller: the scenario has torque = 'none'"
            )
        c = sc.controller
        if not _compare_table(sc, name) and _is_instance(c, entry.factory):
            return sc.plant, c
        extra: dict[str, Any] = {
            "kinematic": _scenario_law(sc),
            "model": getattr(c, "model", sc.plant),
        }
        if "k4" in entry.keys and hasattr(c, "k4"):
            extra["k4"] = c.k4
        return sc.plant, _build(sc, name, entry, **extra)

    build.__doc__ = f"The torque law {show(name)} on the scenario's plant."
    return build


def _kinematic(sc: Scenario) -> tuple[Any, Any]:
    """The scenario's velocity law on the kinematic platform: an ideal velocity loop.

    The torque-side non-idealities (actuator limits, disturbance, friction) have no place in
    it; ``[sensor]`` pose noise and ``delay`` apply, velocity noise cannot (no velocity state).
    """
    sensor = sc.sim.get("sensor")
    if sensor is not None and np.any(np.asarray(sensor.V_std) != 0):
        raise ValueError(
            f"[sensor] V_std = {np.asarray(sensor.V_std).tolist()}: the kinematic platform has "
            "no velocity state to measure (set V_std = [0, 0] or leave 'kinematic' out)"
        )
    d = sc.plant.com_offset
    return KinematicPlatform(com_offset=d), _scenario_law(sc)


def _lqr(sc: Scenario) -> tuple[Any, Any]:
    """Gain-scheduled LQR on the linearised Eq. (13), scheduled over the V_r the run visits."""
    from nonholo.controllers.linear import GainSchedule, LQRTracking

    schedule = GainSchedule.covering(sc.reference, sc.sim["t_final"], n_v=3, n_w=3)
    return _in_scenario_loop(sc, LQRTracking(schedule=schedule))


def _hinf(sc: Scenario) -> tuple[Any, Any]:
    """Gain-scheduled H-infinity torque controller with the torque disturbance as input."""
    from nonholo.controllers.linear import GainSchedule, HInfTracking

    if not isinstance(sc.plant, Platform):
        raise ValueError("'hinf' is a torque controller: the scenario has torque = 'none'")
    model = sc.controller.model if isinstance(sc.controller, Backstepping) else sc.plant
    schedule = GainSchedule.covering(sc.reference, sc.sim["t_final"], n_v=3, n_w=3)
    return sc.plant, HInfTracking(model=model, schedule=schedule)


#: Controller name -> builder. Later controllers add themselves here.
CONTROLLERS: dict[str, Builder] = {
    "velocity_gain": velocity_law_builder("velocity_gain"),
    "backstepping": torque_law_builder("backstepping"),
    "kinematic": _kinematic,
    "lqr": _lqr,
    "hinf": _hinf,
    "robust_damping": torque_law_builder("robust_damping"),
    "sliding_mode": torque_law_builder("sliding_mode"),
    "adaptive": torque_law_builder("adaptive"),
    "neural": torque_law_builder("neural"),
    "io_linearisation": velocity_law_builder("io_linearisation"),
    "pure_pursuit": velocity_law_builder("pure_pursuit"),
    "mppi": velocity_law_builder("mppi"),
    "mppi_torque": torque_law_builder("mppi_torque"),
}

#: Metric key -> (column label, unit).
METRICS = {
    "rms_position_error": ("RMS position error", "m"),
    "max_position_error": ("max position error", "m"),
    "final_position_error": ("final position error", "m"),
    "rms_heading_error": ("RMS heading error", "rad"),
    "settling_time": ("2 % settling time", "s"),
    "peak_torque": ("peak torque", "N m"),
    "rms_torque": ("RMS torque", "N m"),
    "actuator_energy": ("actuator energy", "J"),
    "attraction_min": ("region of attraction, min over directions", "m"),
    "attraction_max": ("region of attraction, max over directions", "m"),
    "min_clearance": ("min obstacle clearance", "m"),
}
#: Columns shown only when some run has them (a scenario with obstacles).
_OPTIONAL = ("min_clearance",)


def _arm_law(compensate: bool) -> Builder:
    def build(sc: Scenario) -> tuple[Any, TorqueController | KinematicController]:
        return sc.plant, dataclasses.replace(sc.controller, compensate=compensate)

    build.__doc__ = f"The scenario's manipulator law with compensate = {compensate}: " + (
        "the interaction terms in its model." if compensate else "the arm and platform apart."
    )
    return build


#: ``nonholo compare`` names for a mobile manipulator's scenario: its exact-model law
#: (:class:`~nonholo.manipulator.WholeBodyIOL` or
#: :class:`~nonholo.manipulator.DecentralizedTracking`) with the arm-platform interaction
#: compensated (the scenario's model) and without it.
ARM_CONTROLLERS: dict[str, Builder] = {
    "compensated": _arm_law(True),
    "uncompensated": _arm_law(False),
}
#: A mobile manipulator's comparison columns (:meth:`nonholo.SimResult.metrics` with an arm):
#: name -> (label, unit).
ARM_METRICS = {
    "ee_rms_error": ("EE RMS error", "m"),
    "ee_max_error": ("EE max error", "m"),
    "ee_rms_error_second_half": ("EE RMS error, 2nd half", "m"),
    "ee_final_error": ("EE final error", "m"),
    "min_manipulability": ("min manipulability", "-"),
    "peak_torque": ("peak torque", "N m"),
    "rms_torque": ("RMS torque", "N m"),
    "base_rms_position_error": ("platform RMS position error", "m"),
}
_LABELS = {**METRICS, **ARM_METRICS}


def _columns(metrics: dict[str, dict[str, float]]) -> list[str]:
    rows = metrics.values()
    if any("ee_rms_error" in row for row in rows):  # a mobile manipulator's runs
        return [k for k in ARM_METRICS if any(k in row for row in rows)]
    return [k for k in METRICS if k not in _OPTIONAL or any(k in row for row in rows)]


def compare(
    scenario: Scenario, names: list[str], progress: Callable[[str], None] | None = None
) -> dict[str, SimResult]:
    """Run ``scenario`` under each named controller.

    Raises
    ------
    ValueError
        For an unknown name (listing the known ones) or a controller that does not fit the
        scenario (naming it and why), before anything is run.
    """
    if not names:
        raise ValueError("--controllers is empty: name at least one controller")
    if scenario.laws:  # a manipulator file with [robust]: its whole-body laws
        for name in names:
            if name not in scenario.laws:
                raise ValueError(
                    f"--controllers: {show(name)} is not a whole-body law of {scenario.source} "
                    f"(known: {', '.join(scenario.laws)})"
                )
        if "computed_torque" not in names:
            raise ValueError(
                "--controllers: must include computed_torque (the nominal law the report's "
                "ratios are taken to)"
            )
        laws = {n: (scenario.plant, scenario.laws[n]) for n in dict.fromkeys(names)}
        return _run_all(scenario, laws, progress)
    registry = ARM_CONTROLLERS if scenario.has_arm else CONTROLLERS
    unknown = [n for n in names if n not in registry]
    if unknown:
        what = " for a mobile manipulator" if scenario.has_arm else ""
        raise ValueError(
            f"--controllers: unknown controller {show(unknown[0])}{what} (known: "
            f"{', '.join(registry)})"
        )
    if scenario.has_arm:
        return _run_all(scenario, {n: ARM_CONTROLLERS[n](scenario) for n in names}, progress)
    tables = scenario.raw.get("compare", {})
    stray = [n for n in tables if n not in CONTROLLERS] if isinstance(tables, dict) else []
    if stray:
        raise ScenarioError(
            f"{scenario.source}: [compare.{stray[0]}]: unknown controller (known: "
            f"{', '.join(CONTROLLERS)})"
        )
    built = {}
    for name in names:
        try:
            built[name] = CONTROLLERS[name](scenario)
        except ScenarioError:
            raise
        except (ValueError, ImportError) as exc:  # ImportError: an optional extra is missing
            raise ValueError(f"--controllers: {name}: {exc}") from None
    return _run_all(scenario, built, progress)


def _run_all(
    scenario: Scenario,
    built: dict[str, tuple[Any, Any]],
    progress: Callable[[str], None] | None,
) -> dict[str, SimResult]:
    """Run ``scenario`` with each ``(plant, controller)`` of ``built``, by name."""
    results = {}
    for name, (plant, controller) in built.items():
        if progress is not None:
            progress(name)
        run = dataclasses.replace(scenario, plant=plant, controller=controller)
        if not isinstance(plant, Platform) and not scenario.has_arm:  # the kinematic loop
            run = dataclasses.replace(run, V0=None)
        results[name] = run.run()
    return results


def attraction_radii(
    scenario: Scenario,
    names: list[str],
    r_max: float,
    n_directions: int = 8,
    tol: float = 0.05,
    converged: float = 1e-3,
    progress: Callable[[str], None] | None = None,
) -> dict[str, np.ndarray]:
    """Largest initial position error (m) from which each controller converges, per direction.

    Bisection (:func:`nonholo.analysis.attraction.region_of_attraction`) along
    ``n_directions`` evenly spaced directions in the (e1, e2) plane with e3 = 0, each run over
    the scenario's horizon, to a bracket of ``tol`` (m); converged means
    ``|e(t_final)| < converged`` (under a persistent disturbance, which leaves a residual error,
    pass a bound above that residual: the radius is then that of ultimate boundedness).
    ``progress``, if given, is called with each controller's name as its search starts.
    """
    from nonholo.analysis.attraction import region_of_attraction, tracking_converges

    angles = 2 * np.pi * np.arange(n_directions) / n_directions
    directions = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(n_directions)])
    out = {}
    for name in names:
        if progress is not None:
            progress(name)
        plant, controller = CONTROLLERS[name](scenario)
        V0 = scenario.V0 if isinstance(plant, Platform) else None
        converges = tracking_converges(
            plant,
            controller,
            scenario.reference,
            t_final=scenario.sim["t_final"],
            dt=scenario.sim["dt"],
            V0=V0,
            tol=converged,
            **{k: v for k, v in scenario.sim.items() if k not in ("t_final", "dt", "output_every")},
        )
        out[name] = region_of_attraction(converges, directions, r_max, tol=tol)
    return out


def _energy(res: SimResult) -> float:
    if res.tau is None or not isinstance(res.plant, Platform):
        return float("nan")
    # time-major, so per-robot parameters (N,) broadcast against the robot axis
    V = np.swapaxes(res.V, 0, 1) if res.batched else res.V
    motor = res.tau_motor  # under saturation, the limited torque is what the motors deliver
    tau = np.swapaxes(motor, 0, 1) if res.batched else motor
    power = np.sum(np.abs(tau * res.plant.wheel_speeds(V)), axis=-1)
    power = power.T if res.batched else power
    return float(np.trapezoid(power, res.t, axis=-1).mean())


def comparison_metrics(results: dict[str, SimResult]) -> dict[str, dict[str, float]]:
    """Metrics of each run (batch runs are averaged over robots)."""
    out = {}
    for name, res in results.items():
        m = res.metrics
        if res.has_arm:
            out[name] = {k: float(np.mean(m[k])) for k in ARM_METRICS if k in m}
            continue
        row = {k: float(np.mean(m[k])) for k in METRICS if k in m}
        row["actuator_energy"] = _energy(res)
        out[name] = row
    return out


def add_attraction(
    metrics: dict[str, dict[str, float]], radii: dict[str, np.ndarray]
) -> dict[str, dict[str, float]]:
    """Metrics with the region-of-attraction columns of :func:`attraction_radii` added."""
    out = {name: dict(row) for name, row in metrics.items()}
    for name, r in radii.items():
        out[name]["attraction_min"] = float(np.min(r))
        out[name]["attraction_max"] = float(np.max(r))
    return out


def _fmt(x: float) -> str:
    if math.isnan(x):
        return "n/a"
    return "never" if math.isinf(x) else f"{x:.4g}"


def comparison_markdown(metrics: dict[str, dict[str, float]]) -> str:
    """The metrics as a Markdown table, one row per controller."""
    keys = _columns(metrics)
    head = ["controller"] + [f"{_LABELS[k][0]} ({_LABELS[k][1]})" for k in keys]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, row in metrics.items():
        cells = [_fmt(row.get(k, float("nan"))) for k in keys]
        lines.append("| " + " | ".join([name, *cells]) + " |")
    return "\n".join(lines)


def comparison_csv(metrics: dict[str, dict[str, float]]) -> str:
    """The metrics as CSV (empty cells for metrics a run does not have)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = _columns(metrics)
    w.writerow(["controller", *keys])
    for name, row in metrics.items():
        w.writerow(
            [name]
            + ["" if math.isnan(v := row.get(k, float("nan"))) else f"{v:.10g}" for k in keys]
        )
    return buf.getvalue()


def _first(a: np.ndarray, res: SimResult) -> np.ndarray:
    return a[0] if res.batched else a


def comparison_figures(results: dict[str, SimResult]) -> dict[str, Figure]:
    """Overlay plots: paths, position and heading error, torques (first robot of a batch).

    A mobile manipulator's runs: :func:`nonholo.viz.arm.comparison_figures` (end-effector
    paths, errors, wheel and joint torques).
    """
    if next(iter(results.values())).has_arm:
        from nonholo.viz.arm import comparison_figures as arm_figures

        return arm_figures(results)
    colors = mpl.rcParams["axes.prop_cycle"].by_key()["color"]
    figs: dict[str, Figure] = {}
    with mpl.rc_context(RC):
        fig, ax = new_figure(5.5, 5.5)
        any_res = next(iter(results.values()))
        q_r = any_res.q_r if any_res.q_r.ndim == 2 else any_res.q_r[0]
        ax.plot(q_r[:, 0], q_r[:, 1], "--", color="0.35", label="reference")
        for (name, res), c in zip(results.items(), colors, strict=False):
            q = _first(res.q, res)
            ax.plot(q[:, 0], q[:, 1], color=c, label=name)
        ax.plot(*_first(any_res.q, any_res)[0, :2], "o", color="k", ms=4, label="start")
        draw_obstacles(ax, any_res.obstacles)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="x (m)", ylabel="y (m)", title="Paths")
        ax.legend(loc="best")
        figs["compare_paths"] = fig

        fig, axes = new_figure(6.0, 4.8, nrows=2, sharex=True)
        for (name, res), c in zip(results.items(), colors, strict=False):
            e = _first(res.e, res)
            axes[0].semilogy(
                res.t, np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-16), color=c, label=name
            )
            axes[1].semilogy(res.t, np.maximum(np.abs(e[:, 2]), 1e-16), color=c, label=name)
        axes[0].set(ylabel="|(e1, e2)| (m)", title="Tracking errors")
        axes[1].set(ylabel="|e3| (rad)", xlabel="t (s)")
        axes[0].legend(loc="best")
        figs["compare_errors"] = fig

        with_tau = {n: r for n, r in results.items() if r.tau is not None}
        if with_tau:
            fig, axes = new_figure(6.0, 4.8, nrows=2, sharex=True)
            for (name, res), c in zip(with_tau.items(), colors, strict=False):
                tau = _first(res.tau_motor, res)  # as the table: what the motors delivered
                axes[0].plot(res.t, tau[:, 0], color=c, label=name)
                axes[1].plot(res.t, tau[:, 1], color=c, label=name)
            axes[0].set(ylabel=r"$\tau_1$ (N m)", title="Wheel torques")
            axes[1].set(ylabel=r"$\tau_2$ (N m)", xlabel="t (s)")
            axes[0].legend(loc="best")
            figs["compare_torques"] = fig
    return figs


#: The whole-body laws' comparison columns (:func:`law_metrics`).
LAW_COLUMNS = (
    "controller",
    "ee_rms_error",
    "ee_rms_error_2nd_half",
    "ee_final_error",
    "ee_max_error",
    "peak_wheel_torque",
    "peak_joint_torque",
    "rms_position_error",
    "torque_variation",
)


def law_metrics(res: SimResult) -> dict[str, float]:
    """A whole-body law's metrics of one manipulator run (the :data:`LAW_COLUMNS` after the first).

    ``ee_rms_error``, ``ee_rms_error_2nd_half``, ``ee_final_error``, ``ee_max_error`` (m) of
    the end-effector error; ``peak_wheel_torque``, ``peak_joint_torque`` (N m, commanded);
    ``rms_position_error`` (m, the platform's distance to its cart) and ``torque_variation``
    (N m/s: the commanded torques' total variation per second, the chattering measure).
    """
    m = res.metrics
    tau = np.asarray(res.tau)
    dt = np.diff(res.t)
    variation = float(np.sum(np.abs(np.diff(tau, axis=0))) / max(res.t[-1] - res.t[0], dt.sum()))
    e = res.e
    pos = np.hypot(e[..., 0], e[..., 1]) if e is not None else np.full(res.t.shape, np.nan)
    return {
        "ee_rms_error": m["ee_rms_error"],
        "ee_rms_error_2nd_half": m["ee_rms_error_second_half"],
        "ee_final_error": m["ee_final_error"],
        "ee_max_error": m["ee_max_error"],
        "peak_wheel_torque": float(np.abs(tau[:, :2]).max()),
        "peak_joint_torque": float(np.abs(tau[:, 2:]).max()),
        "rms_position_error": float(np.sqrt(np.mean(pos**2))),
        "torque_variation": variation,
    }


def law_csv(rows: dict[str, dict[str, float]]) -> str:
    """:func:`law_metrics` rows as CSV, one per law."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(LAW_COLUMNS)
    for name, m in rows.items():
        w.writerow([name, *(f"{m[c]:.6g}" for c in LAW_COLUMNS[1:])])
    return buf.getvalue()


def law_report(scenario: Scenario, rows: dict[str, dict[str, float]], figures: list[str]) -> str:
    """REPORT.md of the whole-body laws: the table, each law's ratio to ``computed_torque``."""
    nominal = rows["computed_torque"]["ee_rms_error_2nd_half"]
    uncertainty = scenario.raw.get("uncertainty", {})
    lines = [
        f"# Robust whole-body laws on {scenario.source}",
        "",
        "Plant uncertainty (unknown to every controller): "
        + (", ".join(f"{k} = {v}" for k, v in uncertainty.items()) or "none"),
        "",
        "| " + " | ".join(LAW_COLUMNS) + " | ratio to nominal (2nd half) |",
        "|" + "---|" * (len(LAW_COLUMNS) + 1),
    ]
    for name, m in rows.items():
        cells = [f"{m[c]:.3g}" for c in LAW_COLUMNS[1:]]
        ratio = m["ee_rms_error_2nd_half"] / nominal if nominal > 0 else float("nan")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ratio:.2f} |")
    lines += ["", "Target: each robust law's ee_rms_error_2nd_half <= 0.5 x computed_torque's.", ""]
    missed = [
        n
        for n, m in rows.items()
        if n != "computed_torque" and m["ee_rms_error_2nd_half"] > 0.5 * nominal
    ]
    lines.append(
        "Met by every robust law."
        if not missed
        else f"Not met by: {', '.join(missed)} (see the figures)."
    )
    lines += [""] + [f"![{f}]({f})\n" for f in figures]
    return "\n".join(lines) + "\n"


def law_figure(results: dict[str, SimResult]) -> Figure:
    """Each law's end-effector error and largest joint torque against time."""
    with mpl.rc_context(RC):
        fig, (ax1, ax2) = new_figure(8.0, 6.0, nrows=2, sharex=True)
        for name, res in results.items():
            ax1.semilogy(res.t, np.maximum(res.ee_error, 1e-9), label=name)
            ax2.plot(res.t, np.abs(res.tau[:, 2:]).max(axis=-1), label=name)
        ax1.set_ylabel("end-effector error (m)")
        ax2.set_ylabel("max |joint torque| (N m)")
        ax2.set_xlabel("t (s)")
        ax1.legend(fontsize=8)
    return fig


def comparison_report(
    scenario: Scenario, metrics: dict[str, dict[str, float]], figures: list[str]
) -> str:
    """REPORT.md of a comparison (a platform's controllers, or a manipulator's law with and
    without compensation)."""
    timing = f"horizon {scenario.sim['t_final']:g} s, dt = {scenario.sim['dt']:g} s"
    if scenario.has_arm:
        setup = (
            f"Plant: {type(scenario.plant).__name__} ({scenario.plant.n_joints}-joint arm); law "
            f"{type(scenario.controller).__name__} with (compensated) and without "
            f"(uncompensated) the arm-platform interaction terms; {timing}."
        )
        method = (
            "Every run has the same plant, reference, start and step. The end-effector error is "
            "|p_d - p_E| on the task coordinates; its RMS over the second half is after the "
            "transient; the platform's error (with a reference cart) is |(e1, e2)| between the "
            "axle midpoints."
        )
    else:
        setup = (
            f"Plant: {type(scenario.plant).__name__}"
            + (f" ({scenario.plant.model} model)" if isinstance(scenario.plant, Platform) else "")
            + f"; reference: {type(scenario.reference).__name__}; {timing}, method "
            f"{scenario.sim['method']}."
        )
        method = (
            "Every controller runs the same plant, reference, start and solver. Position error "
            "is |(e1, e2)| between the axle midpoints; the settling time is when |e| stays "
            "within 2 % of its peak; actuator energy is the integral of sum |tau_i phi_dot_i|."
        )
    if np.ndim(scenario.q0) == 2:
        method += (
            f" The scenario runs a batch of {np.shape(scenario.q0)[0]} robots: each number is the "
            "mean over the robots (per-robot values are in each controller's metrics.json)."
        )
    if any("attraction_min" in row for row in metrics.values()):
        method += (
            " Region of attraction: the largest initial position error (m) along 8 directions "
            "(e3 = 0) from which |e(t_final)| ends below the convergence bound, by bisection; a "
            "value equal to the search limit means at least that much (no boundary found)."
        )
    title = f"# Controller comparison: {scenario.source}"
    lines = [title, "", setup, "", method, "", comparison_markdown(metrics), ""]
    lines += [f"![{f}]({f})\n" for f in figures]
    return "\n".join(lines)
