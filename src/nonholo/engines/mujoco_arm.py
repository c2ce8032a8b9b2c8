r"""The mobile manipulator in MuJoCo: the platform of :mod:`nonholo.engines.mujoco` with the arm.

States (read back from the engine at every control step)
    ``q = (x, y, theta, q_1 .. q_n)``: the platform's tracked point (its centre of mass, the
    ``"physical"`` model) and heading, then the arm's hinge angles; ``nu = (v, w, q_dot_1 ..
    q_dot_n)``, as in :class:`~nonholo.manipulator.MobileManipulator`.
Inputs
    ``tau = (tau_1, tau_2, tau_arm_1 .. tau_arm_n)``: wheel torques (motors ``tau_right``,
    ``tau_left``) then joint torques (motors ``tau_arm_1`` ..), gear 1, no limits.
Parameters
    the :class:`~nonholo.manipulator.MobileManipulator` and the engine settings of
    :class:`~nonholo.engines.mujoco.MujocoPlatform`.

The MJCF (:func:`manipulator_mjcf`) is :func:`~nonholo.engines.mujoco.platform_mjcf` of the
platform's parameters (``model="physical"``) with the arm's links as nested bodies inside the
chassis (its ``attachments`` hook), so the mass is where the analytic model has it:

* the chassis carries the platform's own ``m``, ``I`` about its centre of mass and
  ``com_offset``, exactly as for the platform alone: the analytic model
  (:mod:`nonholo.manipulator.dynamics`) puts ``m`` and ``I`` at the platform origin (the
  tracked point) and adds the links on top, and so does this model;
* link ``i`` is a body at ``origin_p[i]``, rotated by ``origin_R[i]`` in its parent (URDF
  ``<origin xyz rpy>``), with a hinge about ``axis[i]`` in that frame at its origin (URDF
  ``<axis>``), mass ``masses[i]``, centre of mass ``coms[i]`` and the full inertia tensor
  ``inertias[i]`` about it, all in the link's own frame, which is how
  :class:`~nonholo.manipulator.SpatialArm` defines them; hinge damping 0, no limits (the
  analytic model integrates through its joint limits too; they are reported, not enforced);
* the arm's base (frame ``M``) sits at the mount ``(x, y, z, roll, pitch, yaw)`` in the
  analytic platform frame ``B``, whose origin is the tracked point at floor height. The
  engine lifts it onto the chassis deck: ``B``'s ``z = 0`` is the deck's top. A vertical
  shift of the whole arm changes none of the planar model's equations (gravity is uniform;
  the platform's generalised forces are horizontal forces and moments about a vertical
  axis), so the engine's joint-space mass matrix and bias forces equal the analytic ones
  (``tests/engines/test_mujoco_arm.py`` checks both to 1e-9), only the heights differ.

One setting departs from the platform's MJCF: the caster contacts are as stiff as the
wheels' (``solref = (4 timestep, 1)``). With MuJoCo's default (0.02 s) the chassis rests tilted
by about 1e-3 rad under the arm's weight, which tilts a planar arm's joint axes so that gravity
acts on them (measured: 4.9e-3 rad of joint-angle drift in 1 s, ``docs/validation.md``).

The model errors are the platform's (``docs/validation.md``): the wheels' spin inertia
``J = spin_inertia_fraction m rho^2`` each (2 J / rho^2 added to the platform's translational
inertia, 2 J R^2 / rho^2 to its yaw inertia) and the soft-contact creep. The arm's weight and
its reaction moments now load the contacts: wheels and casters must carry them (keep the total
centre of mass inside the support of wheels and casters), and accelerating or swinging the arm
moves load between them.

Closed loop (:meth:`MujocoManipulator.simulate_closed_loop`): as for the platform, at each
``dt`` the engine state is read, the controller evaluated (or held over ``control_period``)
and its torques held for the ``dt / timestep`` engine steps to the next evaluation.

References
----------
.. [1] E. Todorov, T. Erez, Y. Tassa, "MuJoCo: A physics engine for model-based control",
   IROS 2012; MJCF reference (``body``, ``joint``, ``inertial fullinertia``, ``motor``).
.. [2] Y. Yamamoto and X. Yun, "Coordinating locomotion and manipulation of a mobile
   manipulator", IEEE Trans. Automatic Control 39(6), 1994.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from nonholo._validation import check_vector, show
from nonholo.controllers.base import TorqueController
from nonholo.engines.mujoco import (
    CONTACT_TIMECONST_STEPS,
    MujocoPlatform,
    _check_no_coulomb,
    _EngineDiagnostics,
    platform_mjcf,
)
from nonholo.manipulator.arm import Arm, Joint, PlanarArm, SpatialArm, rotation_rpy
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.references import WholeBodyReference
from nonholo.models.params import PlatformParams
from nonholo.models.platform import Platform
from nonholo.results import SimResult

__all__ = [
    "EngineManipulatorResult",
    "MujocoManipulator",
    "arm_definition",
    "deck_height",
    "manipulator_from_definition",
    "manipulator_mjcf",
]

log = logging.getLogger(__name__)


#: Floor on a payload body's principal moments (kg m^2): MuJoCo needs them positive.
PAYLOAD_MIN_INERTIA = 1e-12


def _f(x: float) -> str:
    return repr(float(x))  # shortest text that reads back as the same double


def _vec(v: Any) -> str:
    return " ".join(_f(x) for x in np.asarray(v, dtype=float).ravel())


def _xyaxes(R: np.ndarray) -> str:
    """MJCF ``xyaxes`` of a rotation: its first two columns (the frame's x and y axes)."""
    return _vec(np.concatenate([R[:, 0], R[:, 1]]))


def deck_height(params: PlatformParams) -> float:
    """Height of the chassis deck's top above the chassis frame (m): where ``B``'s z = 0 goes."""
    return 0.1 * float(params.wheel_radius)  # platform_mjcf's deck half-thickness


def _arm_bodies(mm: MobileManipulator) -> str:
    """Nested MJCF bodies of the arm, its base placed in the chassis frame (axle midpoint)."""
    arm, p = mm.arm, mm.platform.params
    R_BM, p_BM = rotation_rpy(mm.mount[3:]), np.asarray(mm.mount[:3], dtype=float)
    base = np.array([float(p.com_offset), 0.0, deck_height(p)]) + p_BM
    radius = max(0.01, 0.025 * max(arm.reach, float(p.half_track)))
    n = arm.n_joints
    lines = [f'<body name="arm_base" pos="{_vec(base)}" xyaxes="{_xyaxes(R_BM)}">']
    lines.append(f'  <site name="arm_base" size="{_f(radius)}"/>')
    indent = "  "
    for i in range(n):
        I = arm.inertias[i]  # noqa: E741
        ev = np.linalg.eigvalsh(I)
        if ev[0] + ev[1] < ev[2] * (1.0 - 1e-12):
            # a rigid body's principal moments obey A + B >= C; MuJoCo refuses any other
            raise ValueError(
                f"arm.inertias[{i}] = {show(I.tolist())}: principal moments {show(ev.tolist())} break "
                "A + B >= C, so no rigid body has this inertia; MuJoCo cannot simulate it"
            )
        full = (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
        tip = arm.origin_p[i + 1] if i + 1 < n else arm.tool_p
        axis = arm.axis[i]
        lines += [
            f'{indent}<body name="link_{i + 1}" pos="{_vec(arm.origin_p[i])}" '
            f'xyaxes="{_xyaxes(arm.origin_R[i])}">',
            f'{indent}  <joint name="arm_{i + 1}" type="hinge" axis="{_vec(axis)}" damping="0"/>',
            f'{indent}  <inertial pos="{_vec(arm.coms[i])}" mass="{_f(arm.masses[i])}" '
            f'fullinertia="{_vec(full)}"/>',
            f'{indent}  <geom name="joint_{i + 1}" type="cylinder" size="{_f(1.4 * radius)} '
            f'{_f(1.2 * radius)}" fromto="{_vec(-1.2 * radius * axis)} {_vec(1.2 * radius * axis)}" '
            'rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0" mass="0"/>',
        ]
        if np.linalg.norm(tip) > 1e-9:
            lines.append(
                f'{indent}  <geom name="link_{i + 1}" type="capsule" size="{_f(radius)}" '
                f'fromto="0 0 0 {_vec(tip)}" rgba="0.2 0.7 0.3 1" contype="0" '
                'conaffinity="0" mass="0"/>'
            )
        indent += "  "
    lines.append(
        f'{indent}<site name="ee" pos="{_vec(arm.tool_p)}" size="{_f(1.3 * radius)}" '
        'rgba="0.84 0.15 0.16 1"/>'
    )
    payload = mm.payload
    if payload is not None and payload.mass > 0:
        # the load in the last link's frame, as manipulator.arm.carrying adds it to that link
        # (its own body, welded there: the engine sums it into the link as the model does)
        com = arm.tool_p if payload.com is None else payload.com
        # MuJoCo refuses a body without positive principal moments (a point mass): each gets
        # at least PAYLOAD_MIN_INERTIA, 1e-10 of a 1 kg load's inertia at a 0.1 m radius
        P = payload.inertia + PAYLOAD_MIN_INERTIA * np.eye(3)
        full = (P[0, 0], P[1, 1], P[2, 2], P[0, 1], P[0, 2], P[1, 2])
        lines += [
            f'{indent}<body name="payload" pos="0 0 0">',
            f'{indent}  <inertial pos="{_vec(com)}" mass="{_f(payload.mass)}" '
            f'fullinertia="{_vec(full)}"/>',
            f'{indent}  <geom name="payload" type="sphere" size="{_f(1.6 * radius)}" '
            f'pos="{_vec(com)}" rgba="0.85 0.6 0.1 1" contype="0" conaffinity="0" mass="0"/>',
            f"{indent}</body>",
        ]
    for i in range(n, -1, -1):
        lines.append("  " * i + "</body>")
    return "\n".join("      " + line for line in lines)


def manipulator_mjcf(
    mm: MobileManipulator,
    *,
    timestep: float = 5e-4,
    friction: float = 1.0,
    com_height: float = 0.0,
    wheel_mass_fraction: float = 0.01,
    spin_inertia_fraction: float = 1e-3,
) -> str:
    r"""MJCF text of the mobile manipulator ``mm`` (see the module docstring).

    Parameters
    ----------
    mm : MobileManipulator
        Platform (``"physical"`` model, scalar parameters), arm and mount.
    timestep, friction, com_height, wheel_mass_fraction, spin_inertia_fraction :
        As for :func:`~nonholo.engines.mujoco.platform_mjcf` (``com_height`` is the
        platform's own centre of mass, without the arm).

    Returns
    -------
    str
        :func:`~nonholo.engines.mujoco.platform_mjcf`'s document with, inside ``chassis``, the
        body ``arm_base`` (site ``arm_base``), bodies ``link_1`` .. ``link_n`` on hinges
        ``arm_1`` .. ``arm_n``, the site ``ee`` (the end-effector point), and motors
        ``tau_arm_1`` .. ``tau_arm_n`` after the wheel motors. Gravity is ``mm.gravity``.

    Raises
    ------
    ValueError
        For something other than a MobileManipulator, or bad engine settings (naming the
        argument and the rule).

    Examples
    --------
    >>> import nonholo as nh
    >>> mm = nh.MobileManipulator(nh.Platform(nh.PlatformParams()), nh.PlanarArm(), (0.2, 0, 0))
    >>> xml = manipulator_mjcf(mm)
    >>> '<motor name="tau_arm_2" joint="arm_2" gear="1"/>' in xml
    True
    """
    if not isinstance(mm, MobileManipulator):
        raise ValueError(f"mm = {show(mm)}: must be a nonholo.MobileManipulator")
    xml = platform_mjcf(
        mm.platform.params,
        model="physical",
        timestep=timestep,
        friction=friction,
        com_height=com_height,
        wheel_mass_fraction=wheel_mass_fraction,
        spin_inertia_fraction=spin_inertia_fraction,
        attachments=_arm_bodies(mm).strip(),
    )
    motors = "".join(
        f'    <motor name="tau_arm_{i + 1}" joint="arm_{i + 1}" gear="1"/>\n'
        for i in range(mm.n_joints)
    )
    # Stiff caster contacts, as stiff as the wheels': with MuJoCo's default (timeconst
    # 0.02 s) the casters sink under the load differences and the chassis rests tilted by
    # ~1e-3 rad, which tilts a planar arm's joint axes so that gravity acts on them; the
    # platform alone does not feel that tilt, an arm does (docs/validation.md).
    for caster in ("caster_front", "caster_rear"):
        plain = f'<pair geom1="floor" geom2="{caster}" condim="1"/>'
        if xml.count(plain) != 1:
            raise RuntimeError(f"platform_mjcf's document lacks the {caster} contact pair")
        stiff = f'solref="{_f(CONTACT_TIMECONST_STEPS * timestep)} 1"'
        xml = xml.replace(plain, plain[:-2] + f" {stiff}/>")
    head, sep, tail = xml.rpartition("  </actuator>")
    gravity = f'gravity="0 0 {show(-mm.gravity)}"'
    if not sep or head.count('gravity="0 0 ') != 1:
        raise RuntimeError("platform_mjcf's document lacks its actuator block or gravity")
    head = head.replace('model="nonholo_platform"', 'model="nonholo_manipulator"', 1)
    head = head[: head.index('gravity="0 0 ')] + gravity + head[head.index('" integrator') + 1 :]
    return head + motors + sep + tail


# ---------------------------------------------------------------------------- saved definition
def arm_definition(mm: MobileManipulator) -> str:
    """The arm, mount and gravity of ``mm`` as JSON text (rebuilt by
    :func:`manipulator_from_definition`).

    A planar arm is written as its ``lengths``, ``masses``, ``com`` and yaw ``inertias``; a
    spatial arm as its URDF-style joints (``xyz``, ``rpy``, ``axis``, ``mass``, ``com``,
    ``inertia`` as a 3x3 matrix) and ``tool``. Joint limits are ``null`` where unbounded.
    """
    arm = mm.arm
    limits = [[None if not math.isfinite(v) else float(v) for v in row] for row in arm.joint_limits]
    spec: dict[str, Any]
    if isinstance(arm, PlanarArm):
        spec = {
            "type": "planar",
            "lengths": np.asarray(arm.lengths).tolist(),
            "masses": arm.masses.tolist(),
            "com": np.asarray(arm.com).tolist(),
            "inertias": arm.link_inertias.tolist(),
        }
    elif isinstance(arm, SpatialArm):
        spec = {
            "type": "spatial",
            "joints": [
                {
                    "xyz": np.asarray(j.xyz).tolist(),
                    "rpy": np.asarray(j.rpy).tolist(),
                    "axis": np.asarray(j.axis).tolist(),
                    "mass": float(j.mass),
                    "com": np.asarray(j.com).tolist(),
                    "inertia": np.asarray(j.inertia).tolist(),
                }
                for j in arm.joints  # type: ignore[union-attr]
            ],
            "tool": np.asarray(arm.tool).tolist(),
        }
    else:
        raise ValueError(f"arm = {show(arm)}: only PlanarArm and SpatialArm can be saved")
    spec["joint_limits"] = limits
    spec["mount"] = np.asarray(mm.mount).tolist()
    spec["gravity"] = float(mm.gravity)
    return json.dumps(spec)


def manipulator_from_definition(platform: dict[str, Any], arm: str) -> MobileManipulator:
    """Rebuild a :class:`MobileManipulator` from saved ``platform`` parameters and
    :func:`arm_definition` text.

    Raises
    ------
    ValueError
        If the text is not an arm definition (naming what is wrong).
    """
    try:
        spec = json.loads(arm)
        limits = np.array(
            [
                [-np.inf if a is None else a, np.inf if b is None else b]
                for a, b in spec["joint_limits"]
            ]
        )
        built: Arm
        if spec["type"] == "planar":
            built = PlanarArm(
                lengths=spec["lengths"],
                masses=spec["masses"],
                com=spec["com"],
                inertias=spec["inertias"],
                joint_limits=limits,
            )
        elif spec["type"] == "spatial":
            built = SpatialArm(
                joints=[Joint(**j) for j in spec["joints"]], tool=spec["tool"], joint_limits=limits
            )
        else:
            raise ValueError(f"type = {show(spec['type'])}: must be 'planar' or 'spatial'")
        params = {k: v for k, v in platform.items() if k != "model"}
        return MobileManipulator(
            Platform(PlatformParams(**params)), built, spec["mount"], spec["gravity"]
        )
    except (KeyError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not a saved arm definition: {type(exc).__name__}: {exc}") from None


# ---------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class EngineManipulatorResult(_EngineDiagnostics, SimResult):
    """A mobile manipulator's :class:`~nonholo.SimResult` from the engine, with the platform's
    contact diagnostics (see :class:`~nonholo.engines.mujoco.EngineResult`).

    Attributes
    ----------
    slip_lateral, slip_longitudinal, normal_force : ndarray, shape (T, 2)
        Right then left wheel (m/s, m/s, N).
    measured_residual : ndarray, shape (T,)
        ``A(q) q_dot`` (m/s): the engine's lateral velocity of the axle midpoint.
    """


# ---------------------------------------------------------------------------- the plant
@dataclass(frozen=True, eq=False, init=False)
class MujocoManipulator(MujocoPlatform):
    """The mobile manipulator simulated by MuJoCo, for :func:`nonholo.simulate`.

    Parameters
    ----------
    manipulator : MobileManipulator
        The analytic model whose platform, arm, mount and gravity the engine reproduces.
    timestep, friction, com_height, wheel_mass_fraction, spin_inertia_fraction :
        As for :class:`~nonholo.engines.mujoco.MujocoPlatform`.

    Raises
    ------
    ValueError
        Naming the argument, the value and the rule, before any MJCF is built.

    Examples
    --------
    >>> import nonholo as nh
    >>> p = nh.PlatformParams(mass=12.0, inertia=3.5, wheel_radius=0.15, half_track=0.3)
    >>> mm = nh.MobileManipulator(nh.Platform(p), nh.PlanarArm(), (0.2, 0.0, 0.0))
    >>> engine = MujocoManipulator(mm)
    >>> engine.mj_model.nu  # two wheel motors and two joint motors
    4
    """

    manipulator: MobileManipulator

    def __init__(
        self,
        manipulator: MobileManipulator,
        *,
        timestep: float = 5e-4,
        friction: float = 1.0,
        com_height: float = 0.0,
        wheel_mass_fraction: float = 0.01,
        spin_inertia_fraction: float = 1e-3,
    ) -> None:
        if not isinstance(manipulator, MobileManipulator):
            raise ValueError(f"manipulator = {show(manipulator)}: must be a nonholo.MobileManipulator")
        _check_no_coulomb(manipulator.platform.params)
        xml = manipulator_mjcf(
            manipulator,
            timestep=timestep,
            friction=friction,
            com_height=com_height,
            wheel_mass_fraction=wheel_mass_fraction,
            spin_inertia_fraction=spin_inertia_fraction,
        )
        values = {
            "manipulator": manipulator,
            "params": manipulator.platform.params,
            "model": "physical",
            "timestep": float(timestep),
            "friction": float(friction),
            "com_height": com_height,
            "wheel_mass_fraction": wheel_mass_fraction,
            "spin_inertia_fraction": spin_inertia_fraction,
            "torque_terms": None,
            "_xml": xml,
        }
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @classmethod
    def from_platform(cls, plant: Any, **options: Any) -> MujocoManipulator:  # type: ignore[override]
        """The engine twin of an analytic :class:`MobileManipulator` ``plant``.

        ``options`` are the engine settings (``timestep``, ``friction``, ...).
        """
        if not isinstance(plant, MobileManipulator):
            raise ValueError(f"plant = {show(plant)}: must be a nonholo.MobileManipulator")
        return cls(plant, **options)

    @property
    def analytic(self) -> MobileManipulator:  # type: ignore[override]
        """The analytic :class:`MobileManipulator` this engine reproduces."""
        return self.manipulator

    @property
    def n_q(self) -> int:
        """Generalised coordinates, ``3 + n``."""
        return self.manipulator.n_q

    @property
    def n_nu(self) -> int:
        """Reduced velocities, ``2 + n``."""
        return self.manipulator.n_nu

    @property
    def settings(self) -> dict[str, Any]:
        """The engine settings, for reports (the platform's and the arm's joints)."""
        return {**super().settings, "arm_joints": self.manipulator.n_joints}

    @cached_property
    def arm_ids(self) -> dict[str, np.ndarray]:
        """``qpos``/``qvel`` addresses and actuator ids of the arm joints, in joint order."""
        import mujoco

        m, obj = self.mj_model, mujoco.mjtObj
        n = self.manipulator.n_joints
        jid = [mujoco.mj_name2id(m, obj.mjOBJ_JOINT, f"arm_{i + 1}") for i in range(n)]
        return {
            "qpos": np.array([m.jnt_qposadr[j] for j in jid]),
            "dof": np.array([m.jnt_dofadr[j] for j in jid]),
            "actuator": np.array(
                [mujoco.mj_name2id(m, obj.mjOBJ_ACTUATOR, f"tau_arm_{i + 1}") for i in range(n)]
            ),
        }

    @cached_property
    def _rest(self) -> tuple[float, np.ndarray]:
        """Height and attitude of the chassis at rest, the arm held at zero joint angles."""
        return self.rest_at(np.zeros(self.manipulator.n_joints))

    def rest_at(self, joints: Any) -> tuple[float, np.ndarray]:
        """Height and attitude of the chassis at rest, the arm held at ``joints``.

        As :attr:`MujocoPlatform._rest` (1 s from zero penetration without torques), with the
        arm's joints held (reset every step) so that a spatial arm does not swing down while
        the contacts settle. The attitude depends on the arm's pose: its weight (and a
        payload's) loads the casters and wheels differently as it reaches out, so a run
        starts from the rest of its own initial joint angles.
        """
        import mujoco

        key = tuple(float(a) for a in np.asarray(joints, dtype=float).ravel())
        cache = self.__dict__.setdefault("_rests", {})
        if key in cache:
            return cache[key]
        m, data = self.mj_model, mujoco.MjData(self.mj_model)
        ids = self.arm_ids
        data.qpos[2] = float(self.params.wheel_radius)
        for _ in range(max(1, round(1.0 / self.timestep))):
            mujoco.mj_step(m, data)
            data.qpos[ids["qpos"]] = key
            data.qvel[ids["dof"]] = 0.0
        quat = data.qpos[3:7].copy()
        quat[3] = 0.0  # keep pitch and roll, drop any yaw drift
        quat /= np.linalg.norm(quat)
        cache[key] = (float(data.qpos[2]), quat)
        return cache[key]

    def initial_manipulator_data(self, q0: Any, V0: Any = None) -> Any:
        """A ``mujoco.MjData`` at rest on the floor at ``q0 = (x, y, theta, q_arm)``, moving
        with ``V0 = nu``: the platform as :meth:`MujocoPlatform.initial_data` places it,
        then the joint angles and rates."""
        import mujoco

        mm = self.manipulator
        q0 = check_vector("q0", q0, mm.n_q)
        V0 = np.zeros(mm.n_nu) if V0 is None else check_vector("V0", V0, mm.n_nu)
        if q0.ndim != 1 or V0.ndim != 1:
            raise ValueError(
                f"q0 has shape {q0.shape}, V0 has shape {V0.shape}: the MuJoCo plant simulates "
                f"one robot, ({mm.n_q},) and ({mm.n_nu},)"
            )
        data = self.initial_data(q0[:3], V0[:2], rest=self.rest_at(q0[3:]))
        ids = self.arm_ids
        data.qpos[ids["qpos"]] = q0[3:]
        data.qvel[ids["dof"]] = V0[2:]
        mujoco.mj_forward(self.mj_model, data)
        return data

    def read_manipulator_state(self, data: Any) -> tuple[np.ndarray, np.ndarray, float]:
        """``(q, nu, A(q) q_dot)`` of the engine state (theta in (-pi, pi])."""
        q, V, residual = self.read_state(data)
        ids = self.arm_ids
        return (
            np.concatenate([q, data.qpos[ids["qpos"]]]),
            np.concatenate([V, data.qvel[ids["dof"]]]),
            residual,
        )

    def _actuators(self) -> np.ndarray:
        """Wheel then joint actuator ids, in the order of the controller's ``tau``."""
        return np.concatenate([super()._actuators(), self.arm_ids["actuator"]]).astype(int)

    # ------------------------------------------------------------------ closed loop
    def simulate_closed_loop(  # type: ignore[override]
        self,
        controller: TorqueController,
        reference: WholeBodyReference,
        q0: Any,
        V0: Any = None,
        *,
        t_final: float = 10.0,
        dt: float = 1e-3,
        method: str = "rk4",
        rtol: float | None = None,
        atol: float | None = None,
        control_period: float | None = None,
        output_every: int = 1,
        z0: Any = None,
        fast: bool | None = None,
    ) -> EngineManipulatorResult:
        """Run a manipulator ``controller`` on the engine; :func:`nonholo.simulate` dispatches here.

        The arguments are :func:`nonholo.simulate`'s, with ``q0`` (3 + n,) and ``V0`` (the
        initial ``nu``, (2 + n,)); the rules are :meth:`MujocoPlatform.simulate_closed_loop`'s
        (``dt`` a whole multiple of the timestep, ``method="rk4"``, no ``fast=True``, one
        robot; controller state advanced by explicit Euler).

        Returns
        -------
        EngineManipulatorResult
            With ``plant`` the analytic :class:`MobileManipulator` and the engine diagnostics.

        Raises
        ------
        ValueError
            For inconsistent arguments (naming the argument, the value and the rule).
        SimulationError
            If the engine state or the torques become non-finite, or MuJoCo reports an
            unstable step.
        """
        del rtol, atol
        mm = self.manipulator
        if not isinstance(controller, TorqueController):
            raise ValueError(
                f"controller = {type(controller).__name__}: the MuJoCo manipulator takes wheel "
                "and joint torques; use WholeBodyIOL or DecentralizedTracking"
            )
        if not isinstance(reference, WholeBodyReference):
            raise ValueError(f"reference = {show(reference)}: must be a WholeBodyReference")
        run = self._check_run(
            controller, reference, method, fast, t_final, dt, control_period, output_every, z0
        )
        data = self.initial_manipulator_data(q0, V0)
        nz, nn, T = int(controller.n_states), mm.n_nu, len(run.out_idx)
        X = np.empty((T, mm.n_q + nn + nz))
        U = np.empty((T, 2 * nn + nz))

        def record(j: int, q: Any, nu: Any, tau: Any, V_c: Any, z: Any, z_dot: Any) -> None:
            X[j] = np.concatenate([q, nu, z])
            U[j] = np.concatenate([tau, V_c, z_dot])

        ref = reference.sample(run.times, mm.com_offset)
        seconds, diag, residuals = self._run_loop(
            controller, data, self.read_manipulator_state, ref, run, self._actuators(), record, "nu"
        )
        info = self._run_info(run, control_period, output_every, seconds, diag, residuals, {})
        times, out_idx = run.times, run.out_idx
        base = SimResult.from_arrays(
            times[out_idx], X, U, plant=mm, controller=controller, reference=reference, info=info
        )
        return EngineManipulatorResult(
            **{f: getattr(base, f) for f in ("t", "q_full", "nu", "V_c", "tau", "z")},
            plant=mm,
            controller=controller,
            reference=reference,
            info=info,
            measured_residual=residuals,
            **diag,
        )
