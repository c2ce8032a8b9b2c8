"""Validation of the analytic platform model against a physics engine.

:func:`validate` runs one scenario twice, on the analytic :class:`~nonholo.models.Platform`
and on :class:`~nonholo.engines.mujoco.MujocoPlatform` built from the same parameters, with the
same controller, reference, start and times, and reports how far they part: the maximum and
RMS difference of ``x, y, theta, v, w`` over time, and the engine's lateral and longitudinal
slip speeds at the wheels, its constraint violation ``|A(q) q_dot|`` and its wheel loads.

Both runs hold the controller output over each ``dt`` (a zero-order hold: the engine cannot
evaluate the controller inside its step), so the difference is the plant's, not the
controller's sampling. Where the wheels roll, the engine follows the model to the small
terms it has and the model has not (wheel spin inertia, soft-contact creep; see
:mod:`nonholo.engines.mujoco`); where the torques ask for more traction than friction gives,
slip parts them (``docs/validation.md``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.models.platform import Platform
from nonholo.results import SimResult, _jsonable, atomic_write_bytes, atomic_write_text
from nonholo.scenario import Scenario

__all__ = ["ENGINES", "validate", "validation_figures", "write_validation"]

ENGINES = ("mujoco",)
_STATES = ("x", "y", "theta", "v", "w")


def _engine_plant(scenario: Scenario, engine: str, options: dict[str, Any]) -> Any:
    if engine not in ENGINES:
        raise ValueError(f"engine = {show(engine)}: must be one of {', '.join(ENGINES)}")
    plant = scenario.plant
    if not isinstance(plant, Platform):
        raise ValueError(
            f"{scenario.source}: validation needs a torque-loop scenario (a Platform plant, "
            f"not {type(plant).__name__}): the engine takes wheel torques"
        )
    if plant.params.batch_size is not None or np.ndim(scenario.q0) == 2:
        raise ValueError(f"{scenario.source}: validation runs one robot, not a batch")
    from nonholo.engines.mujoco import MujocoPlatform

    return MujocoPlatform.from_platform(plant, **options)


def _runs(scenario: Scenario, engine_plant: Any) -> tuple[SimResult, Any, dict[str, Any]]:
    from nonholo.simulate import simulate

    sim = dict(scenario.sim)
    sim["control_period"] = sim.get("control_period") or sim.get("dt", 1e-3)
    sim.pop("fast", None)
    analytic = simulate(
        scenario.plant, scenario.controller, scenario.reference, scenario.q0, scenario.V0, **sim
    )
    engine_sim = {**sim, "method": "rk4"}
    res = simulate(
        engine_plant,
        scenario.controller,
        scenario.reference,
        scenario.q0,
        scenario.V0,
        **engine_sim,
    )
    return analytic, res, sim


def validate(scenario: Scenario, engine: str = "mujoco", **engine_options: Any) -> dict[str, Any]:
    """Run ``scenario`` on the analytic model and in ``engine`` and compare them.

    Parameters
    ----------
    scenario : Scenario
        A torque-loop scenario (a :class:`~nonholo.models.Platform` plant, one robot); a
        ``[disturbance]`` acts on both plants (held over each ``dt`` in the engine).
    engine : {"mujoco"}
        The physics engine.
    **engine_options
        Keyword arguments of :class:`~nonholo.engines.mujoco.MujocoPlatform` (``timestep``,
        ``friction``, ``com_height``, ...).

    Returns
    -------
    dict
        ``differences`` (per state: ``max`` and ``rms`` of engine minus model over time),
        ``engine_diagnostics`` (maximum lateral and longitudinal slip speed, maximum
        constraint violation, the predicted soft-contact creep, minimum wheel normal force),
        ``settings`` (engine and simulation), and the two results under ``results``
        (``analytic``, ``engine``; not JSON, left out by :func:`write_validation`).

    Raises
    ------
    ValueError
        For an unknown engine, a scenario the engine cannot run, or invalid engine options
        (checked by nonholo before any MJCF is built).
    SimulationError
        If either run leaves the finite numbers.

    Examples
    --------
    >>> from nonholo.scenario import parse_scenario
    >>> sc = parse_scenario({"platform": {"wheel_radius": 0.2, "half_track": 0.25},
    ...     "reference": {"type": "circle", "v": 0.5, "omega": 0.5},
    ...     "controller": {"k4": 5.0}, "initial": {"q": [0.0, 0.0, 0.0], "V": [0.5, 0.5]},
    ...     "simulation": {"t_final": 0.5, "dt": 0.001}})
    >>> report = validate(sc)
    >>> report["differences"]["v"]["max"] < 1e-2
    True
    """
    plant = _engine_plant(scenario, engine, engine_options)
    analytic, res, sim = _runs(scenario, plant)
    diff = {
        "x": res.q[:, 0] - analytic.q[:, 0],
        "y": res.q[:, 1] - analytic.q[:, 1],
        "theta": res.q[:, 2] - analytic.q[:, 2],
        "v": res.V[:, 0] - analytic.V[:, 0],
        "w": res.V[:, 1] - analytic.V[:, 1],
    }
    differences = {
        k: {"max": float(np.max(np.abs(a))), "rms": float(np.sqrt(np.mean(a * a)))}
        for k, a in diff.items()
    }
    differences["position"] = {
        "max": float(np.max(np.hypot(diff["x"], diff["y"]))),
        "rms": float(np.sqrt(np.mean(diff["x"] ** 2 + diff["y"] ** 2))),
    }
    from nonholo.engines.mujoco import soft_contact_creep

    creep = soft_contact_creep(res.V, plant.timestep)
    diagnostics = {
        "max_lateral_slip": float(np.max(np.abs(res.slip_lateral))),
        "rms_lateral_slip": float(np.sqrt(np.mean(res.slip_lateral**2))),
        "max_longitudinal_slip": float(np.max(np.abs(res.slip_longitudinal))),
        "max_constraint_violation": float(np.max(np.abs(res.constraint_residual))),
        "max_soft_contact_creep": float(np.max(creep)),
        "min_wheel_normal_force": float(np.min(res.normal_force)),
        "max_wheel_normal_force": float(np.max(res.normal_force)),
    }
    return {
        "scenario": scenario.source,
        "engine": engine,
        "differences": differences,
        "engine_diagnostics": diagnostics,
        "settings": {
            "engine": res.info["engine"],
            "simulation": {k: v for k, v in sim.items()},
            "engine_seconds": res.info["seconds"],
            "analytic_seconds": analytic.info["seconds"],
        },
        "metrics": {"analytic": analytic.metrics, "engine": res.metrics},
        "results": {"analytic": analytic, "engine": res},
    }


def validation_figures(report: dict[str, Any]) -> dict[str, Any]:
    """Figures of a :func:`validate` report: state differences and engine slip over time.

    Parameters
    ----------
    report : dict
        As :func:`validate` returns it (with its ``results``).

    Returns
    -------
    dict
        ``"validation_differences"`` (x, y, theta, v, w: engine minus model) and
        ``"validation_slip"`` (lateral and longitudinal slip per wheel, ``A(q) q_dot``).
    """
    import matplotlib as mpl

    from nonholo.viz.style import COLORS, RC, new_figure

    analytic, res = report["results"]["analytic"], report["results"]["engine"]
    t = res.t
    with mpl.rc_context(RC):
        fig_d, axes = new_figure(6.5, 6.0, nrows=3, sharex=True)
        axes[0].plot(t, res.q[:, 0] - analytic.q[:, 0], label="x")
        axes[0].plot(t, res.q[:, 1] - analytic.q[:, 1], label="y")
        axes[0].set_ylabel("position (m)")
        axes[1].plot(t, res.q[:, 2] - analytic.q[:, 2], color=COLORS["e3"], label="theta")
        axes[1].set_ylabel("heading (rad)")
        axes[2].plot(t, res.V[:, 0] - analytic.V[:, 0], color=COLORS["v"], label="v (m/s)")
        axes[2].plot(t, res.V[:, 1] - analytic.V[:, 1], color=COLORS["w"], label="w (rad/s)")
        axes[2].set_ylabel("velocity")
        axes[2].set_xlabel("t (s)")
        for ax in axes:
            ax.legend(loc="best")
        axes[0].set_title("MuJoCo minus analytic model")

        fig_s, axes = new_figure(6.5, 5.0, nrows=2, sharex=True)
        for i, side in enumerate(("right", "left")):
            color = COLORS["tau1"] if i == 0 else COLORS["tau2"]
            axes[0].plot(t, res.slip_lateral[:, i], color=color, label=f"lateral, {side}")
            axes[0].plot(
                t, res.slip_longitudinal[:, i], color=color, ls="--", label=f"longitudinal, {side}"
            )
        axes[0].set_ylabel("slip speed (m/s)")
        axes[0].legend(loc="best")
        axes[0].set_title("Wheel slip at the contacts and constraint violation (MuJoCo)")
        axes[1].plot(t, res.constraint_residual, color=COLORS["robot"], label="A(q) q_dot")
        axes[1].set_ylabel("A(q) q_dot (m/s)")
        axes[1].set_xlabel("t (s)")
        axes[1].legend(loc="best")
    return {"validation_differences": fig_d, "validation_slip": fig_s}


def write_validation(report: dict[str, Any], out: str | Path, fmt: str = "png") -> list[Path]:
    """Write ``validation.json`` and the figures of :func:`validation_figures` atomically.

    Everything is rendered before anything is written.

    Parameters
    ----------
    report : dict
        As :func:`validate` returns it; its ``results`` are plotted, not written.
    out : str or Path
        Output directory (created if missing).
    fmt : {"png", "pdf", "svg"}
        Figure format.

    Returns
    -------
    list of Path
        The files written.
    """
    from nonholo.viz.plots import figure_png

    out = Path(out)
    figures = {f"{k}.{fmt}": figure_png(f, fmt) for k, f in validation_figures(report).items()}
    body = {k: v for k, v in report.items() if k != "results"}
    text = json.dumps(_jsonable(body), indent=2) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in figures.items():
        atomic_write_bytes(out / name, data)
        paths.append(out / name)
    atomic_write_text(out / "validation.json", text)
    paths.append(out / "validation.json")
    return paths
