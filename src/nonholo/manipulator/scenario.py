"""Scenario files for the mobile manipulator: a TOML file with an ``[arm]`` table.

:func:`nonholo.scenario.parse_scenario` hands a file with ``[arm]`` to :func:`parse`. Tables
and keys (defaults in brackets)::

    [platform]        as for the platform (model must be "physical")
    [arm]             type (required) "planar" | "spatial" | "dh";
                        planar:  lengths (required), masses (required), com, inertias
                        spatial: [[arm.joints]] tables (xyz, rpy, axis, mass, com, inertia),
                                 tool [[0, 0, 0]]
                        dh:      dh (required, rows [a, alpha, d, theta_offset]), masses,
                                 coms, inertias (required)
                      mount [[0, 0, 0]] ((x, y, yaw) or (x, y, z, roll, pitch, yaw)),
                      joint_limits [none] ([[lower, upper], ...] rad), initial [zeros]
                      (joint angles at t = 0), gravity [9.81], joint_friction [0] and
                      joint_coulomb [0] (N m s/rad, N m; one or n values),
                      joint_coulomb_width [0.1] (rad/s), joint_torque_limit [none] (N m)
    [payload]         a load at the end effector: mass (required, kg), com [the tool point]
                      (m, last link frame), inertia [[0, 0, 0]] (kg m^2), known [true]
                      (false: the controller's model has no payload)
    [end_effector]    type (required): "circle" | "line" | "figure_eight" | "waypoints"
                        circle:       center [[0, 0, 0]], radius [0.2], period [4.0],
                                      phase [0.0], drift [[0, 0, 0]]
                        line:         start [[0, 0, 0]], velocity [[0.2, 0, 0]]
                        figure_eight: center [[0, 0, 0]], amplitude [0.5], period [10.0]
                        waypoints:    points (required), speed [0.5], start_time [0.0]
    [reference]       the platform's reference cart (as for the platform; needed by
                      type = "decentralized", refused otherwise)
    [controller]      type ["whole_body"] | "decentralized"; kp [25], kd [10], posture
                      [max. manipulability], k_posture [4], k_null [4], compensate [true],
                      singularity_threshold [0.01], damping [0.05];
                        whole_body:    weights [ones]
                        decentralized: k1 [2], k2 [2], ky [1], k4 [10]
    [initial]         q [[0, 0, 0]] (platform pose, or a list of them: a batch),
                      V [[0, 0]] (platform v, w; the joints start at rest)
    [simulation]      t_final [10.0], dt [0.002], method ["rk4"], control_period [none],
                      output_every [1], delay [0.0] (s, a whole multiple of dt: the torques
                      reach the wheels and joints that much later)
    [sensor]          optional noise on what the controller sees: q_std [zeros] (3 + n:
                      x, y, theta, joint angles), V_std [zeros] (2 + n: v, w, joint rates),
                      seed [0] (or one per robot); with it or a delay the law is sampled

Every problem raises :class:`~nonholo.exceptions.ScenarioError` with one line naming the
file, the table, the key and the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.controllers.velocity_gain import VelocityGain
from nonholo.exceptions import ScenarioError
from nonholo.manipulator.arm import Payload, PlanarArm, SpatialArm
from nonholo.manipulator.controllers import DecentralizedTracking, WholeBodyIOL
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.nonideal import DisturbedManipulator
from nonholo.manipulator.references import (
    EECircle,
    EEFigureEight,
    EELine,
    EEWaypoints,
    WholeBodyReference,
)
from nonholo.models.platform import Platform
from nonholo.scenario import _Reader

__all__ = ["EE_REFERENCES", "ManipulatorScenario", "parse"]

_TABLES = (
    "platform",
    "arm",
    "end_effector",
    "reference",
    "controller",
    "initial",
    "simulation",
    "payload",
    "sensor",
)
_ARM_COMMON = ("type", "mount", "joint_limits", "initial", "gravity", *(
    "joint_friction", "joint_coulomb", "joint_coulomb_width", "joint_torque_limit"))
_ARM_KEYS = {
    "planar": ("lengths", "masses", "com", "inertias"),
    "spatial": ("joints", "tool"),
    "dh": ("dh", "masses", "coms", "inertias"),
}
_JOINT_KEYS = ("xyz", "rpy", "axis", "mass", "com", "inertia")
#: ``[end_effector] type`` -> (class, its keys)
EE_REFERENCES: dict[str, tuple[Any, tuple[str, ...]]] = {
    "circle": (EECircle, ("center", "radius", "period", "phase", "drift")),
    "line": (EELine, ("start", "velocity")),
    "figure_eight": (EEFigureEight, ("center", "amplitude", "period")),
    "waypoints": (EEWaypoints, ("points", "speed", "start_time")),
}
_LAW_COMMON = (
    "type",
    "kp",
    "kd",
    "posture",
    "k_posture",
    "k_null",
    "compensate",
    "singularity_threshold",
    "damping",
)
_LAW_KEYS = {"whole_body": ("weights",), "decentralized": ("k1", "k2", "ky", "k4")}
_SIM_KEYS = ("t_final", "dt", "method", "control_period", "output_every", "delay")


@dataclass(frozen=True, eq=False)
class ManipulatorScenario:
    """A parsed manipulator scenario, with the :class:`nonholo.scenario.Scenario` interface."""

    plant: MobileManipulator
    controller: WholeBodyIOL | DecentralizedTracking
    reference: WholeBodyReference
    q0: Any
    V0: Any
    sim: dict[str, Any]
    source: str = "<scenario>"
    raw: dict[str, Any] = field(default_factory=dict)

    def run(self, **overrides: Any) -> Any:
        """Simulate the scenario; keyword arguments override ``sim`` entries."""
        from nonholo.simulate import simulate

        kwargs = {**self.sim, **overrides}
        return simulate(self.plant, self.controller, self.reference, self.q0, self.V0, **kwargs)


class _Table(_Reader):
    """One table's values, with one-line errors naming file, table, key and rule.

    The platform scenario's reader, plus the nested number lists, booleans and choices
    the arm tables take.
    """

    def get(self, key: str, default: Any = None) -> Any:
        return self.data.get(key, default)

    def numbers(self, key: str, default: Any = None, nested: bool = False) -> Any:
        """A finite number, list of numbers, or (nested) list of lists, as given."""
        if key not in self.data:
            if default is None:
                self.fail(f"[{self.table}] {key} is required")
            return default
        v = self.data[key]

        def ok(x: Any, depth: int) -> bool:
            if isinstance(x, list):
                return depth < 3 and all(ok(y, depth + 1) for y in x)
            return not isinstance(x, bool) and isinstance(x, int | float) and math.isfinite(x)

        if not ok(v, 0):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be finite numbers")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be true or false")
        return v

    def choice(self, key: str, choices: tuple[str, ...], default: str | None = None) -> str:
        return self.string(key, default, choices)

    def build(self, factory: Any, **kwargs: Any) -> Any:
        try:
            return factory(**kwargs)
        except (ValueError, TypeError) as exc:
            self.fail(f"[{self.table}] {exc}")


def _arm(source: str, data: Any) -> tuple[Any, Any, Any, float, np.ndarray | None]:
    tab = data if isinstance(data, dict) else {}
    kind = tab.get("type")
    if not isinstance(kind, str) or kind not in _ARM_KEYS:
        raise ScenarioError(
            f"{source}: [arm] type = {show(kind)}: must be one of {', '.join(map(repr, _ARM_KEYS))}"
        )
    r = _Table(source, "arm", data, (*_ARM_COMMON, *_ARM_KEYS[kind]))
    limits = r.numbers("joint_limits", default=False)
    limits = None if limits is False else limits
    if kind == "planar":
        kwargs = {k: r.numbers(k) for k in ("lengths", "masses")}
        kwargs.update({k: r.numbers(k) for k in ("com", "inertias") if r.get(k) is not None})
        arm = r.build(PlanarArm, **kwargs, joint_limits=limits)
    elif kind == "spatial":
        joints = r.get("joints")
        if not isinstance(joints, list) or not joints:
            r.fail("[arm] joints is required: one [[arm.joints]] table a joint")
        built = []
        for i, j in enumerate(joints):
            jt = _Table(source, f"arm.joints[{i}]", j, _JOINT_KEYS)
            built.append({k: jt.numbers(k) for k in _JOINT_KEYS if k in jt.data})
        tool = r.numbers("tool", default=[0.0, 0.0, 0.0])
        arm = r.build(SpatialArm, joints=built, tool=tool, joint_limits=limits)
    else:
        kwargs = {k: r.numbers(k) for k in ("dh", "masses", "coms", "inertias")}
        arm = r.build(SpatialArm.from_dh, **kwargs, joint_limits=limits)
    mount = r.numbers("mount", default=[0.0, 0.0, 0.0])
    gravity = r.numbers("gravity", default=9.81)
    initial = r.numbers("initial", default=[0.0] * arm.n_joints)
    init = np.array(initial, dtype=float)
    if init.shape != (arm.n_joints,):
        r.fail(f"[arm] initial = {show(initial)}: must be {arm.n_joints} joint angles (rad)")
    return arm, mount, r, float(gravity), init


def parse(data: dict[str, Any], source: str = "<scenario>") -> ManipulatorScenario:
    """Build a :class:`ManipulatorScenario` from parsed TOML content with an ``[arm]`` table.

    Raises
    ------
    ScenarioError
        One line naming ``source``, the table and key, and the rule.
    """
    from nonholo.scenario import _PLATFORM_KEYS, REFERENCES, _platform_params, _Reader
    from nonholo.sensing import Sensor
    from nonholo.simulate import check_delay, check_timing

    _Table(source, "top level", data, _TABLES)
    pr = _Reader(source, "platform", data.get("platform", {}), _PLATFORM_KEYS)
    model = pr.string("model", "physical", ("physical", "paper"))
    params = _platform_params(pr, None)
    platform = pr.build(Platform, params=params, model=model)
    arm, mount, ar, gravity, joints0 = _arm(source, data.get("arm"))
    terms = {k: ar.numbers(k) for k in ("joint_friction", "joint_coulomb", "joint_coulomb_width")
             if k in ar.data}  # fmt: skip
    payload, known = None, True
    if "payload" in data:
        yr = _Table(source, "payload", data["payload"], ("mass", "com", "inertia", "known"))
        kw = {k: yr.numbers(k) for k in ("mass", "com", "inertia") if k in yr.data}
        if "mass" not in kw:
            yr.fail("[payload] mass is required (kg)")
        payload = yr.build(Payload, **kw)
        known = yr.boolean("known", True)
    common = {"platform": platform, "arm": arm, "mount": mount, "gravity": gravity, **terms}
    if "joint_torque_limit" in ar.data:
        plant = ar.build(
            DisturbedManipulator, **common, payload=payload,
            joint_torque_limit=ar.numbers("joint_torque_limit"),
        )  # fmt: skip
    else:
        plant = ar.build(MobileManipulator, **common, payload=payload)
    # the controller's model: the plant's description, without the payload it does not know
    model = ar.build(MobileManipulator, **common, payload=payload if known else None)

    if "end_effector" not in data:
        raise ScenarioError(f"{source}: [end_effector] table is required (with a type key)")
    etab = data["end_effector"]
    kind = etab.get("type") if isinstance(etab, dict) else None
    if not isinstance(kind, str) or kind not in EE_REFERENCES:
        raise ScenarioError(
            f"{source}: [end_effector] type = {show(kind)}: must be one of "
            f"{', '.join(map(repr, EE_REFERENCES))}"
        )
    cls, keys = EE_REFERENCES[kind]
    er = _Table(source, "end_effector", etab, ("type", *keys))
    ee_ref = er.build(cls, **{k: er.numbers(k) for k in keys if k in er.data})

    ctab = data.get("controller", {})
    law_kind = ctab.get("type", "whole_body") if isinstance(ctab, dict) else None
    if not isinstance(law_kind, str) or law_kind not in _LAW_KEYS:
        raise ScenarioError(
            f"{source}: [controller] type = {show(law_kind)}: must be one of "
            f"{', '.join(map(repr, _LAW_KEYS))}"
        )
    cr = _Table(source, "controller", ctab, (*_LAW_COMMON, *_LAW_KEYS[law_kind]))
    kwargs: dict[str, Any] = {
        k: cr.numbers(k)
        for k in ("kp", "kd", "posture", "k_posture", "k_null", "singularity_threshold", "damping")
        if k in cr.data
    }
    kwargs["compensate"] = cr.boolean("compensate", True)

    base_ref = None
    if law_kind == "decentralized":
        if "reference" not in data:
            raise ScenarioError(
                f"{source}: [controller] type = 'decentralized' needs a [reference] table "
                "(the platform's reference cart)"
            )
        rtab = data["reference"]
        rkind = rtab.get("type") if isinstance(rtab, dict) else None
        if not isinstance(rkind, str) or rkind not in REFERENCES or rkind == "pose":
            names = ", ".join(repr(k) for k in REFERENCES if k != "pose")
            raise ScenarioError(f"{source}: [reference] type = {show(rkind)}: must be one of {names}")
        rr = _Reader(source, "reference", rtab, ("type", *REFERENCES[rkind].keys))
        base_ref = rr.build_entry(REFERENCES[rkind])
        law_keys = {k: float(cr.numbers(k)) for k in ("k1", "k2", "ky") if k in cr.data}
        law = cr.build(VelocityGain, **law_keys)
        if "k4" in cr.data:
            kwargs["k4"] = cr.numbers("k4")
        controller = cr.build(DecentralizedTracking, model=model, kinematic=law, **kwargs)
    else:
        if "reference" in data:
            raise ScenarioError(
                f"{source}: [reference] (a platform cart) applies only to [controller] type = "
                "'decentralized'; the whole-body law moves the platform itself"
            )
        if "weights" in cr.data:
            kwargs["weights"] = cr.numbers("weights")
        controller = cr.build(WholeBodyIOL, model=model, **kwargs)
    reference = WholeBodyReference(ee_ref, base_ref)

    ir = _Reader(source, "initial", data.get("initial", {}), ("q", "V"))
    poses = ir.starts("q", (0.0, 0.0, 0.0))
    V = ir.vector("V", (0.0, 0.0), 2)
    batch = isinstance(poses[0], tuple)
    if batch:
        q0: Any = tuple((*p, *joints0.tolist()) for p in poses)
    else:
        q0 = (*poses, *joints0.tolist())
    V0 = (*V, *([0.0] * plant.n_joints))

    sr = _Reader(source, "simulation", data.get("simulation", {}), _SIM_KEYS)
    sim: dict[str, Any] = {
        "t_final": sr.number("t_final", 10.0),
        "dt": sr.number("dt", 2e-3),
        "method": sr.string("method", "rk4", ("rk4",)),
        "output_every": sr.integer("output_every", 1),
    }
    if sr.has("control_period"):
        sim["control_period"] = sr.number("control_period")
    if sr.has("delay"):
        sim["delay"] = sr.number("delay")
        try:
            check_delay(sim["delay"], sim["dt"])
        except ValueError as exc:
            sr.fail(f"[simulation] {exc}")
    if "sensor" in data:
        nr = _Reader(source, "sensor", data["sensor"], ("q_std", "V_std", "seed"))
        sim["sensor"] = nr.build(
            Sensor,
            q_std=nr.vector("q_std", (0.0,) * plant.n_q, plant.n_q),
            V_std=nr.vector("V_std", (0.0,) * plant.n_nu, plant.n_nu),
            seed=nr.seed("seed"),
        )
    if sim["output_every"] < 1:
        sr.fail(f"[simulation] output_every = {show(sim['output_every'])}: must be >= 1")
    try:
        check_timing(reference, sim["t_final"], sim["dt"], sim.get("control_period"))
    except ValueError as exc:
        sr.fail(f"[simulation] {exc}")
    return ManipulatorScenario(plant, controller, reference, q0, V0, sim, source, data)
