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

Traction. The analytic model's wheels roll whatever the torque; the engine's wheels roll only
while the floor can push them as hard as the torques ask, ``|F_i| <= mu N_i`` (Coulomb).
Before it runs the engine, :func:`validate` measures that demand on the analytic run
(:func:`traction_estimate`) against the engine's wheel loads (:func:`wheel_loads`). Without a
``friction`` option it gives the engine's floor the friction rolling needs (with the margin
:data:`GRIP_MARGIN`, never less than the engine's default) and says so; with one it keeps it
and warns when the wheels will slip, and if the engine then diverges the error names the
traction estimate next to the slip the engine measured
(:func:`~nonholo.engines.mujoco.slip_account`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from nonholo._validation import show
from nonholo.exceptions import SimulationError
from nonholo.models.platform import Platform
from nonholo.results import SimResult, _jsonable, atomic_write_bytes, atomic_write_text
from nonholo.scenario import Scenario

__all__ = [
    "ENGINES",
    "ENGINE_UNCERTAINTY",
    "GRIP_MARGIN",
    "LATERAL_MARGIN",
    "TractionEstimate",
    "engine_study_plant",
    "traction_estimate",
    "validate",
    "validate_manipulator",
    "validate_study",
    "validation_figures",
    "wheel_loads",
    "write_validation",
]

log = logging.getLogger(__name__)

ENGINES = ("mujoco",)
_STATES = ("x", "y", "theta", "v", "w")
_SIDES = ("right", "left")
#: Factor on the friction rolling needs (:attr:`TractionEstimate.friction_needed`) when
#: :func:`validate` picks the engine's friction: the engine's closed loop computes its torques
#: from its own state, and its wheels have the spin inertia the analytic ones lack, so its
#: demand differs a little from the analytic run's. (On ``scenarios/paper_circle.toml``
#: rolling needs mu >= 9.72 by the estimate; in the engine mu = 9.7 slips at 1.5e-3 m/s and
#: 9.8 rolls, ``docs/validation.md``.)
GRIP_MARGIN = 1.5
#: Factor on the sideways force when :attr:`TractionEstimate.torque_limit` suggests a torque
#: limit (a limited run turns a little harder than the run the estimate is of).
LATERAL_MARGIN = 1.1


def _round(x: float, digits: int, up: bool) -> float:
    """``x > 0`` rounded up (or down) to ``digits`` significant digits (14.58 -> 15, 1.95 -> 2
    up to two digits; 59.6 -> 59 down)."""
    e = math.floor(math.log10(x)) - digits + 1
    whole = (math.ceil if up else math.floor)(round(x / 10.0**e, 9))
    return float(f"{whole * 10.0**e:.12g}")


@dataclass(frozen=True)
class TractionEstimate:
    """The traction a run of the analytic model asks of the floor, against what friction gives.

    Made by :func:`traction_estimate` (the physics is there). All forces in N.

    Attributes
    ----------
    friction : float
        The Coulomb coefficient ``mu`` the demand is measured against.
    normal_force : tuple of float
        ``N_i``, the normal load of the right and the left wheel.
    peak_force : float
        ``|F_i|`` where the demand is largest relative to its wheel's load.
    peak_wheel : {"right", "left"}
        The wheel of :attr:`peak_force`.
    peak_time : float
        The time of :attr:`peak_force` (s).
    friction_needed : float
        The smallest ``mu`` at which the wheels roll throughout: ``max_t max_i |F_i| / N_i``.
    lateral_force : float
        The largest sideways force a wheel needs, ``max_t |lam| / 2`` (the turns').
    wheel_radius : float
        ``rho`` (m), for :attr:`torque_limit`.
    """

    friction: float
    normal_force: tuple[float, float]
    peak_force: float
    peak_wheel: str
    peak_time: float
    friction_needed: float
    lateral_force: float
    wheel_radius: float

    @property
    def limit(self) -> float:
        """``mu N`` of :attr:`peak_wheel`: the largest floor force friction gives it (N)."""
        return self.friction * self.normal_force[_SIDES.index(self.peak_wheel)]

    @property
    def ratio(self) -> float:
        """:attr:`friction_needed` over :attr:`friction`: above 1 the wheels slip."""
        return self.friction_needed / self.friction

    @property
    def needed(self) -> str:
        """:attr:`friction_needed` rounded up to three digits, as text."""
        return f"{_round(self.friction_needed, 3, up=True):.3g}"

    @property
    def slips(self) -> bool:
        """Whether the demand exceeds ``mu N`` somewhere: the wheels will slip."""
        return self.friction_needed > self.friction

    @property
    def grip_friction(self) -> float:
        """The friction :func:`validate` gives the engine for rolling: :data:`GRIP_MARGIN`
        times :attr:`friction_needed`, rounded up to two digits."""
        return _round(GRIP_MARGIN * self.friction_needed, 2, up=True)

    @property
    def torque_limit(self) -> float:
        r"""A wheel torque the floor holds next to the turns' sideways force (N m):
        :math:`\rho \sqrt{(\mu \min_i N_i)^2 - (k F_y)^2}` with ``F_y`` :attr:`lateral_force`
        and ``k`` = :data:`LATERAL_MARGIN`, rounded down to two digits; 0 if the sideways
        force alone takes all of ``mu N``.

        An estimate from this run, for an ``[actuator] torque_limit``: a limited start reaches
        the reference later and faster, so it turns a little harder than the unlimited run
        (``scenarios/paper_circle.toml``: 37.4 N against 35.6 N per wheel); ``k`` leaves
        room for that.
        """
        room = (self.friction * min(self.normal_force)) ** 2 - (
            LATERAL_MARGIN * self.lateral_force
        ) ** 2
        if room <= 0:
            return 0.0
        return _round(self.wheel_radius * math.sqrt(room), 2, up=False)

    def _remedies(self, option: str) -> str:
        torque = (
            f"limit the torques with [actuator] torque_limit = {self.torque_limit:.3g} N m, "
            if self.torque_limit > 0
            else ""
        )
        return f"raise {option} (e.g. {option} {self.grip_friction:.3g}), {torque}or start gentler"

    def demand(self) -> str:
        """The peak demand against ``mu N``, in words (the start of :meth:`summary`)."""
        return (
            f"the wheel force the analytic run asks of the floor peaks at {self.peak_force:.3g} N "
            f"({self.peak_wheel} wheel, t = {self.peak_time:.4g} s) against mu N = "
            f"{self.limit:.3g} N (mu = {self.friction:.3g})"
        )

    def summary(self, option: str = "--friction") -> str:
        """One sentence: the peak demand against ``mu N``, and, if the wheels will slip, the
        remedies (``option`` names the friction setting in them).

        Examples
        --------
        >>> est = TractionEstimate(1.0, (46.3, 46.3), 450.0, "right", 0.0, 9.72, 35.6, 2.0)
        >>> est.summary()[:80]
        'the wheel force the analytic run asks of the floor peaks at 450 N (right wheel, '
        """
        head = self.demand()
        if not self.slips:
            return f"{head}: the wheels can roll (rolling needs mu >= {self.needed})"
        return (
            f"{head}: the wheels will slip; rolling needs mu >= {self.needed}: "
            f"{self._remedies(option)}"
        )

    def as_dict(self) -> dict[str, Any]:
        """The fields and the derived values, JSON-ready."""
        return {
            **dataclasses.asdict(self),
            "normal_force": list(self.normal_force),
            "limit": self.limit,
            "ratio": self.ratio,
            "slips": self.slips,
            "grip_friction": self.grip_friction,
            "torque_limit": self.torque_limit,
        }


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} = {value!r}: must be a real number")
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} = {v!r}: must be finite and > 0")
    return v


def traction_estimate(
    result: SimResult, normal_force: ArrayLike, friction: float
) -> TractionEstimate:
    r"""The floor force a run of the analytic model needs at each wheel, against ``mu N``.

    Physics. The analytic wheels are massless, so the torque balance about a wheel's hinge
    leaves the floor's push along the heading on wheel ``i`` equal to the torque that reaches
    it less its bearing friction, over the radius:

    .. math:: F_{x,i} = \bigl(\tau_i - \tau_{f,i}(\dot\varphi_i)\bigr) / \rho,

    with ``tau_i`` the torque the wheel receives (:attr:`~nonholo.results.SimResult.tau_applied`:
    after actuator limits and disturbance) and ``tau_f`` the wheel friction
    (:meth:`~nonholo.models.Platform.wheel_friction`). Sideways, the floor holds the no-slip
    constraint with the multiplier ``lam`` of Eq. (1) (:attr:`~nonholo.results.SimResult.lam`),
    a lateral force at the axle; the two wheels share it, taken as half each
    (:math:`F_{y,i} = \lambda/2`: the split between two wheels on one axle is statically
    indeterminate and does not change the motion). A wheel rolls while the Coulomb limit holds
    (the engine's contacts are isotropic, an elliptic cone):

    .. math:: |F_i| = \sqrt{F_{x,i}^2 + F_{y,i}^2} \le \mu N_i,

    so rolling throughout needs :math:`\mu \ge \max_t \max_i |F_i(t)| / N_i`
    (:attr:`TractionEstimate.friction_needed`). ``N_i`` is the wheel's share of the weight
    :math:`m g` (the casters carry the rest); with the engine's centre of mass at floor
    height (``com_height = 0``) traction moves no load between the contacts, so the rest loads
    (:func:`wheel_loads`) hold throughout. The estimate is of the run's output samples.

    Parameters
    ----------
    result : SimResult
        One robot's run on a torque-loop plant (a :class:`~nonholo.models.Platform`).
    normal_force : array_like, shape (2,)
        ``N_i`` (N), right and left wheel, each finite and > 0.
    friction : float
        ``mu``, finite and > 0.

    Returns
    -------
    TractionEstimate

    Raises
    ------
    ValueError
        Naming the argument, the value and the rule: a kinematic or batched run, or loads or
        a friction that are not finite and positive.

    Examples
    --------
    >>> import nonholo as nh
    >>> p = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.25)
    >>> res = nh.simulate(nh.Platform(p), nh.controllers.ConstantTorque((2.0, 1.0)),
    ...                   nh.references.Circle(), (0.0, 0.0, 0.0), t_final=0.1)
    >>> est = traction_estimate(res, (29.4, 29.4), 1.0)
    >>> round(est.peak_force, 3), est.peak_wheel, est.slips  # 2 N m / 0.2 m at t = 0
    (10.0, 'right', False)
    >>> round(est.friction_needed, 3)  # 10 N / 29.4 N
    0.34
    """
    if not isinstance(result, SimResult) or not isinstance(result.plant, Platform):
        raise ValueError(
            f"result = {type(result).__name__}: must be a SimResult of a torque-loop run "
            "(a Platform plant): the estimate needs its wheel torques"
        )
    if result.batched:
        raise ValueError(f"result: a batch of {result.q.shape[0]} robots; estimate one robot's run")
    N = np.asarray(normal_force, dtype=float)
    if N.shape != (2,) or not np.all(np.isfinite(N) & (N > 0)):
        raise ValueError(
            f"normal_force = {np.asarray(normal_force).tolist()!r}: must be two finite loads > 0 (N)"
        )
    mu = _positive("friction", friction)
    plant = result.plant
    rho = float(plant.params.wheel_radius)
    tau = np.asarray(result.tau_applied, dtype=float)
    bearing = plant.wheel_friction(plant.wheel_speeds(result.V))
    f_x = (tau - bearing) / rho
    f_y = 0.5 * np.asarray(result.lam, dtype=float)[:, None]
    ratio = np.hypot(f_x, f_y) / N
    k, i = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    return TractionEstimate(
        friction=mu,
        normal_force=(float(N[0]), float(N[1])),
        peak_force=float(ratio[k, i] * N[i]),
        peak_wheel=_SIDES[i],
        peak_time=float(result.t[k]),
        friction_needed=float(ratio[k, i]),
        lateral_force=float(np.max(np.abs(f_y))),
        wheel_radius=rho,
    )


def wheel_loads(engine: Any) -> np.ndarray:
    """Normal load on each wheel (N, right and left) of an engine plant at rest.

    Read from the engine's own model: the contact forces of
    :meth:`~nonholo.engines.mujoco.MujocoPlatform.initial_data`'s settled rest state
    (:meth:`~nonholo.engines.mujoco.MujocoPlatform.wheel_diagnostics`). With the centre of
    mass ``c`` ahead of the axle, the front caster takes ``m g c / L`` and the wheels share
    the rest (29.4 N each for 10 kg, ``c = 0.1`` m, ``L = 0.25`` m); with ``c = 0`` the soft
    casters still take a little (2.8 N each for ``scenarios/paper_circle.toml``'s robot,
    whose wheels carry 46.3 N of the 49.05 N half-weight).

    Parameters
    ----------
    engine : MujocoPlatform
        The engine plant.

    Returns
    -------
    numpy.ndarray, shape (2,)
    """
    return np.asarray(engine.wheel_diagnostics(engine.initial_data((0.0, 0.0, 0.0)))[2], float)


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


def _analytic_run(scenario: Scenario) -> tuple[SimResult, dict[str, Any]]:
    from nonholo.simulate import simulate

    sim = dict(scenario.sim)
    sim["control_period"] = sim.get("control_period") or sim.get("dt", 1e-3)
    sim.pop("fast", None)
    analytic = simulate(
        scenario.plant, scenario.controller, scenario.reference, scenario.q0, scenario.V0, **sim
    )
    return analytic, sim


def _engine_run(scenario: Scenario, engine_plant: Any, sim: dict[str, Any]) -> Any:
    from nonholo.simulate import simulate

    return simulate(
        engine_plant,
        scenario.controller,
        scenario.reference,
        scenario.q0,
        scenario.V0,
        **{**sim, "method": "rk4"},
    )


def _traction(
    scenario: Scenario,
    engine: str,
    options: dict[str, Any],
    plant: Any,
    analytic: SimResult,
) -> tuple[Any, TractionEstimate, dict[str, Any]]:
    """The engine plant to run, its traction estimate and the report's ``traction`` entry."""
    estimate = traction_estimate(analytic, wheel_loads(plant), plant.friction)
    if "friction" in options:
        source, note = "given", estimate.summary()
        if estimate.slips:
            log.warning("%s: %s", scenario.source, note)
    elif estimate.slips:
        before = estimate
        plant = _engine_plant(scenario, engine, {**options, "friction": before.grip_friction})
        estimate = traction_estimate(analytic, wheel_loads(plant), plant.friction)
        source = "raised"
        torque = (
            f"limit the torques with [actuator] torque_limit = {before.torque_limit:.3g} N m or "
            if before.torque_limit > 0
            else ""
        )
        note = (
            f"friction raised from the engine's default {before.friction:.3g} to "
            f"{plant.friction:.3g}: {before.demand()}, and rolling needs mu >= "
            f"{before.needed}. The analytic model's wheels roll whatever the "
            f"torque, so validate gives the engine's floor that traction ({GRIP_MARGIN:g} x the "
            f"need) and compares the dynamics. On a floor of mu = {before.friction:.3g} these "
            f"wheels would slip (--friction {before.friction:.3g} runs that floor); to stay "
            f"within it, {torque}start gentler"
        )
        log.warning("%s: %s", scenario.source, note)
    else:
        source, note = "default", estimate.summary()
    entry = {**estimate.as_dict(), "friction_source": source, "note": note}
    return plant, estimate, entry


def validate(scenario: Scenario, engine: str = "mujoco", **engine_options: Any) -> dict[str, Any]:
    """Run ``scenario`` on the analytic model and in ``engine`` and compare them.

    Parameters
    ----------
    scenario : Scenario
        A torque-loop scenario (a :class:`~nonholo.models.Platform` plant, one robot); a
        ``[disturbance]`` acts on both plants (held over each ``dt`` in the engine). A mobile
        manipulator's scenario goes to :func:`validate_manipulator` (its report instead).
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
        constraint violation, the predicted soft-contact creep, minimum wheel normal force,
        and ``slip``: where the engine's wheels began to slip, in words, "" if they rolled
        throughout; :func:`~nonholo.engines.mujoco.slip_account`), ``traction`` (:meth:`TractionEstimate.as_dict` of the analytic run against the
        engine's friction and wheel loads, ``friction_source``: ``"default"``, ``"given"`` or
        ``"raised"``, and the ``note`` that says it), ``settings`` (engine and simulation),
        and the two results under ``results`` (``analytic``, ``engine``; not JSON, left out
        by :func:`write_validation`).

    Raises
    ------
    ValueError
        For an unknown engine, a scenario the engine cannot run, or invalid engine options
        (checked by nonholo before any MJCF is built).
    SimulationError
        If either run leaves the finite numbers; from the engine, with the slip it measured
        and the traction estimate.

    Notes
    -----
    The traction the analytic run asks of the floor is estimated before the engine runs
    (:func:`traction_estimate`, against :func:`wheel_loads`). Without a ``friction`` option,
    if the engine's default friction cannot hold the wheels, the engine gets
    :attr:`TractionEstimate.grip_friction` instead (the analytic model's wheels roll whatever
    the torque: the comparison is of the dynamics) and a warning says so; with ``friction``
    given, it is kept and a warning says the wheels will slip. The warnings go to the
    ``nonholo.validate`` logger (stderr under the ``nonholo`` command).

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
    from nonholo.manipulator import MobileManipulator

    if isinstance(scenario.plant, MobileManipulator):
        laws = {type(scenario.controller).__name__: scenario.controller}
        return validate_manipulator(
            scenario.plant, laws, scenario.reference, scenario.q0, scenario.V0, scenario.sim,
            scenario.source, engine, **engine_options,
        )  # fmt: skip
    plant = _engine_plant(scenario, engine, engine_options)  # options checked before any run
    analytic, sim = _analytic_run(scenario)
    plant, estimate, traction = _traction(scenario, engine, engine_options, plant, analytic)
    try:
        res = _engine_run(scenario, plant, sim)
    except SimulationError as exc:
        why = (
            estimate.summary()
            if estimate.slips
            else f"{estimate.demand()}: within the limit by this estimate"
        )
        raise SimulationError(
            f"{exc}. Traction: {why}", time=exc.time, robot=exc.robot, quantity=exc.quantity
        ) from exc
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
    from nonholo.engines.mujoco import slip_account, soft_contact_creep

    creep = soft_contact_creep(res.V, plant.timestep)
    slip = slip_account(
        res.t,
        res.V,
        res.slip_lateral,
        res.slip_longitudinal,
        res.normal_force,
        half_track=float(plant.params.half_track),
        timestep=plant.timestep,
    )
    if slip:
        log.warning("%s: in %s %s", scenario.source, engine, slip)
    diagnostics = {
        "max_lateral_slip": float(np.max(np.abs(res.slip_lateral))),
        "rms_lateral_slip": float(np.sqrt(np.mean(res.slip_lateral**2))),
        "max_longitudinal_slip": float(np.max(np.abs(res.slip_longitudinal))),
        "max_constraint_violation": float(np.max(np.abs(res.constraint_residual))),
        "max_soft_contact_creep": float(np.max(creep)),
        "min_wheel_normal_force": float(np.min(res.normal_force)),
        "max_wheel_normal_force": float(np.max(res.normal_force)),
        "slip": slip,
    }
    return {
        "scenario": scenario.source,
        "engine": engine,
        "differences": differences,
        "engine_diagnostics": diagnostics,
        "traction": traction,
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
    make = _manipulator_figures if "controllers" in report else validation_figures
    figures = {f"{k}.{fmt}": figure_png(f, fmt) for k, f in make(report).items()}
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


# ---------------------------------------------------------------------- the mobile manipulator
#: The uncertainty of a robust study the engine reproduces (as bodies of its MJCF).
ENGINE_UNCERTAINTY = ("payload_mass", "link_scale")


def engine_study_plant(study: Any) -> Any:
    """The true plant of a robust study as the engine builds it: links and an unknown payload.

    ``study`` is a manipulator :class:`~nonholo.scenario.Scenario` with ``[robust]`` (its
    :attr:`~nonholo.scenario.Scenario.laws`) and ``[uncertainty]``. The parser makes its true
    plant by shifting the
    regressor parameters of the nominal model (links scaled by ``link_scale``; a point mass
    ``payload_mass`` at the tip of the last link); this is the same robot written as bodies,
    a :class:`~nonholo.manipulator.MobileManipulator` with the scaled links and a
    :class:`~nonholo.manipulator.arm.Payload` at the tool point, which
    :func:`~nonholo.engines.mujoco_arm.manipulator_mjcf` turns into a payload body. Every law
    of the study keeps the nominal model: the payload is unknown to them.

    Raises
    ------
    ValueError
        For uncertainty the engine has no body for (wheel friction, disturbances, torque
        limits), naming the key.
    """
    from nonholo.manipulator import MobileManipulator, PlanarArm
    from nonholo.manipulator.arm import Payload

    unc = study.raw.get("uncertainty", {})
    extra = sorted(set(unc) - set(ENGINE_UNCERTAINTY))
    if extra:
        raise ValueError(
            f"{study.source}: [uncertainty] {extra[0]} = {show(unc[extra[0]])}: the engine "
            f"validation reproduces {' and '.join(ENGINE_UNCERTAINTY)} only (see "
            "docs/validation/mm_robust_gentle.toml)"
        )
    model = next(iter(study.laws.values())).model  # the file's nominal robot
    _no_joint_friction(study.source, model)
    if "payload" in study.raw:
        raise ValueError(
            f"{study.source}: [payload]: a study's payload is [uncertainty] payload_mass"
        )
    arm, scale = model.arm, float(unc.get("link_scale", 1.0))
    true_arm = PlanarArm(
        lengths=arm.lengths, masses=arm.masses * scale, com=arm.com,
        inertias=arm.link_inertias * scale, joint_limits=arm.joint_limits,
    )  # fmt: skip
    payload = Payload(mass=float(unc.get("payload_mass", 0.0)))  # at the tool point
    return MobileManipulator(
        model.platform, true_arm, model.mount, gravity=model.gravity, payload=payload
    )


def _no_joint_friction(source: str, plant: Any) -> None:
    """Refuse joint friction: the engine's joints have none (an analytic term of the plant)."""
    for key in ("joint_friction", "joint_coulomb"):
        value = getattr(plant, key)
        if np.any(np.asarray(value) != 0.0):
            raise ValueError(
                f"{source}: [arm] {key} = {show(value)}: the engine's joints have no friction "
                "(an analytic term); set it to 0 to validate"
            )


def _arm_agreement(analytic: Any, res: Any, timestep: float, half_track: float) -> dict[str, Any]:
    """Engine minus model of one manipulator run: states, end effector, slip."""
    from nonholo.engines.mujoco import slip_account

    n = analytic.plant.n_joints
    columns = {"x": (0, "q"), "y": (1, "q"), "theta": (2, "q"), "v": (0, "V"), "w": (1, "V")}
    diff = {
        k: getattr(res, arr)[:, i] - getattr(analytic, arr)[:, i] for k, (i, arr) in columns.items()
    }
    for i in range(n):
        diff[f"q{i + 1}"] = res.joints[:, i] - analytic.joints[:, i]
        diff[f"qd{i + 1}"] = res.joint_rates[:, i] - analytic.joint_rates[:, i]
    out = {
        k: {"max": float(np.max(np.abs(a))), "rms": float(np.sqrt(np.mean(a * a)))}
        for k, a in diff.items()
    }
    ee = np.linalg.norm(res.ee - analytic.ee, axis=-1)
    out["ee"] = {"max": float(ee.max()), "rms": float(np.sqrt(np.mean(ee**2)))}
    slip = slip_account(
        res.t, res.V, res.slip_lateral, res.slip_longitudinal, res.normal_force,
        half_track=half_track, timestep=timestep,
    )  # fmt: skip
    return {
        "differences": out,
        "ee_rms_error": {"analytic": float(analytic.metrics["ee_rms_error"]),
                         "engine": float(res.metrics["ee_rms_error"])},
        "engine_diagnostics": {
            "max_lateral_slip": float(np.max(np.abs(res.slip_lateral))),
            "max_longitudinal_slip": float(np.max(np.abs(res.slip_longitudinal))),
            "min_wheel_normal_force": float(np.min(res.normal_force)),
            "slip": slip,
            "grip": not slip,
        },
    }  # fmt: skip


def _arm_traction(
    engine_plant: Any, analytic: Any, q0: Any, options: dict[str, Any]
) -> tuple[Any, dict[str, Any]]:
    """The engine to run a law on, and the traction its analytic run asks of the floor.

    The wheels' longitudinal force is ``|tau_i| / rho``; the floor holds it while it is at most
    ``mu N_i``, ``N_i`` the wheel's load at rest in the run's initial pose. Without a
    ``friction`` option, a floor that cannot hold the largest demand is raised to
    :data:`GRIP_MARGIN` times the need (the analytic wheels roll whatever the torque: the
    comparison is of the dynamics), and the note says so, as :func:`validate` does for the
    platform.
    """
    from nonholo.engines.mujoco_arm import MujocoManipulator

    rho = float(engine_plant.params.wheel_radius)
    data = engine_plant.initial_manipulator_data(np.asarray(q0, dtype=float))
    loads = np.asarray(engine_plant.wheel_diagnostics(data)[2], dtype=float)
    force = np.abs(np.asarray(analytic.tau)[:, :2]).max(axis=0) / rho
    needed = float(np.max(force / np.maximum(loads, 1e-9)))
    friction = float(engine_plant.friction)
    entry: dict[str, Any] = {
        "friction_needed": needed,
        "wheel_loads": loads.tolist(),
        "peak_wheel_force": force.tolist(),
        "friction": friction,
        "friction_source": "given" if "friction" in options else "default",
    }
    if needed <= friction or "friction" in options:
        entry["note"] = f"rolling needs mu >= {needed:.3g}; the floor has {friction:.3g}"
        return engine_plant, entry
    raised = _round(GRIP_MARGIN * needed, 2, up=True)
    plant = MujocoManipulator(engine_plant.manipulator, **{**options, "friction": raised})
    entry |= {"friction": raised, "friction_source": "raised"}
    entry["note"] = (
        f"friction raised from {friction:.3g} to {raised:.3g}: the wheel torques ask "
        f"{show(force.round(3).tolist())} N of wheels loaded {show(loads.round(3).tolist())} N, "
        f"rolling needs mu >= {needed:.3g} (--friction {friction:.3g} runs that floor)"
    )
    return plant, entry


def validate_manipulator(
    plant: Any,
    laws: dict[str, Any],
    reference: Any,
    q0: Any,
    V0: Any,
    sim: dict[str, Any],
    source: str = "<scenario>",
    engine: str = "mujoco",
    **engine_options: Any,
) -> dict[str, Any]:
    """Run each of ``laws`` on the analytic mobile manipulator ``plant`` and in the engine.

    Both plants are the same robot (the engine's MJCF of ``plant``, its payload a body at the
    end effector); each law holds its output over each ``dt`` on both (the engine cannot
    evaluate it inside its step). The analytic run is the numpy loop: the engine's loop
    evaluates the numpy law anyway, and compiling every law's loop would cost minutes for one
    run. Where the wheels grip (``grip``: the engine measured no slip,
    :func:`~nonholo.engines.mujoco.slip_account`) the difference is the engine's model error
    (wheel spin inertia, soft contacts; ``docs/validation.md``).

    Returns
    -------
    dict
        ``controllers``: per law, ``differences`` (engine minus model: ``max`` and ``rms`` of
        x, y, theta, v, w, every joint angle ``q<i>`` and rate ``qd<i>``, and the end
        effector's distance ``ee``), ``ee_rms_error`` (the law's tracking error on each
        plant) and ``engine_diagnostics``; ``settings``; ``results`` (per law, ``analytic``
        and ``engine``; not JSON, left out by :func:`write_validation`).

    Raises
    ------
    ValueError
        For an unknown engine, a batch, a sampled run the engine cannot take (sensor, delay),
        or invalid engine options.
    """
    from nonholo.engines.mujoco_arm import MujocoManipulator
    from nonholo.manipulator import MobileManipulator
    from nonholo.simulate import simulate

    if engine not in ENGINES:
        raise ValueError(f"engine = {show(engine)}: must be one of {', '.join(ENGINES)}")
    if type(plant) is not MobileManipulator:  # a subclass adds terms the engine has not
        raise ValueError(
            f"{source}: plant {type(plant).__name__}: the engine reproduces a MobileManipulator "
            "(links, payload); joint friction, disturbances and torque limits are analytic terms"
        )
    _no_joint_friction(source, plant)
    if np.ndim(q0) == 2:
        raise ValueError(f"{source}: validation runs one robot, not a batch")
    for key in ("sensor", "delay"):
        if sim.get(key):
            raise ValueError(f"{source}: [simulation] {key}: the engine's loop takes none; drop it")
    engine_plant = MujocoManipulator(plant, **engine_options)  # options checked before any run
    sim = {k: v for k, v in sim.items() if k not in ("fast", "sensor", "delay")}
    sim["control_period"] = sim.get("control_period") or sim["dt"]
    controllers, results = {}, {}
    for name, law in laws.items():
        analytic = simulate(plant, law, reference, q0, V0, fast=False, **sim)
        run_plant, traction = _arm_traction(engine_plant, analytic, q0, engine_options)
        res = simulate(run_plant, law, reference, q0, V0, **{**sim, "method": "rk4"})
        controllers[name] = _arm_agreement(
            analytic, res, run_plant.timestep, float(plant.platform.params.half_track)
        )
        controllers[name]["traction"] = traction
        if traction["friction_source"] == "raised":
            log.warning("%s (%s): %s", source, name, traction["note"])
        if controllers[name]["engine_diagnostics"]["slip"]:
            log.warning(
                "%s (%s): in %s %s",
                source,
                name,
                engine,
                controllers[name]["engine_diagnostics"]["slip"],
            )
        results[name] = {"analytic": analytic, "engine": res}
    return {
        "scenario": source,
        "engine": engine,
        "controllers": controllers,
        "settings": {"engine": engine_plant.settings, "simulation": sim},
        "results": results,
    }


def validate_study(study: Any, engine: str = "mujoco", **engine_options: Any) -> dict[str, Any]:
    """:func:`validate_manipulator` of every law of a robust study on its true plant.

    ``study`` is a manipulator :class:`~nonholo.scenario.Scenario` with ``[robust]``; the
    plant is :func:`engine_study_plant` (the payload unknown to every law).
    """
    sc = study
    return validate_manipulator(
        engine_study_plant(sc), sc.laws, sc.reference, sc.q0, sc.V0, sc.sim,
        sc.source, engine, **engine_options,
    )  # fmt: skip


def _manipulator_figures(report: dict[str, Any]) -> dict[str, Any]:
    """End-effector distance engine-model and lateral slip over time, one line per law."""
    import matplotlib as mpl

    from nonholo.viz.style import RC, new_figure

    with mpl.rc_context(RC):
        fig, axes = new_figure(6.5, 5.0, nrows=2, sharex=True)
        for name, pair in report["results"].items():
            a, e = pair["analytic"], pair["engine"]
            axes[0].plot(e.t, np.linalg.norm(e.ee - a.ee, axis=-1), label=name)
            axes[1].plot(e.t, np.abs(e.slip_lateral).max(axis=-1), label=name)
        axes[0].set_ylabel("|ee engine - ee model| (m)")
        axes[0].set_title("MuJoCo minus analytic model, per controller")
        axes[1].set_ylabel("max lateral wheel slip (m/s)")
        axes[1].set_xlabel("t (s)")
        for ax in axes:
            ax.legend(loc="best")
    return {"validation_differences": fig}
