r"""The differential-drive platform in MuJoCo: an independent plant for the analytic models.

States (read back from the engine at every control step)
    ``q = (x, y, theta)`` of the tracked point ``com_offset`` ahead of the axle midpoint, and
    ``V = (v, w)``: the axle midpoint's forward speed and the yaw rate, as in
    :class:`~nonholo.models.Platform`.
Inputs
    wheel torques ``tau = (tau1, tau2)`` (right, left), applied by two motor actuators on the
    wheel hinges (gear 1, no limits).
Parameters
    :class:`~nonholo.models.PlatformParams` and the model reading (``"physical"`` or
    ``"paper"``), plus the contact and solver settings of :class:`MujocoPlatform`.

The MJCF (:func:`platform_mjcf`) is a free-floating chassis with two wheels on hinge joints and
two frictionless casters, on a floor under gravity ``-9.81 z``. Mass is placed so the whole
robot matches the analytic model exactly:

* total mass ``m``; the centre of mass ``c`` ahead of the axle midpoint, with ``c = d``
  (``"physical"``: the COM is the tracked point) or ``c = 0`` (``"paper"``: the COM is on the
  axle); yaw inertia about the COM ``I`` (physical) or ``I - m d^2`` (paper, whose ``I`` is about
  the tracked point). So the engine's yaw inertia about the axle midpoint is the analytic
  ``Mbar[1, 1]`` (``I + m d^2`` or ``I - m d^2``) and its mass ``Mbar[0, 0] = m``; both are read
  back from ``mj_fullM`` in the tests.
* The wheels are rigid parts of that mass except for their spin: the analytic model has
  massless wheels (``Platform``: "Wheels are massless"), and an engine needs a positive spin
  inertia. Each wheel spins with ``J = spin_inertia_fraction * m * rho^2``, which adds
  ``2 J / rho^2`` to ``Mbar[0, 0]`` and ``2 J R^2 / rho^2`` to ``Mbar[1, 1]``: relative errors
  of ``2 * spin_inertia_fraction`` (2e-3 by default) and at most that times
  ``m R^2 / Mbar[1, 1]`` in the accelerations. That is the model error the tolerances of
  ``tests/engines/test_mujoco.py`` account for.
* The total COM is at ``com_height`` above the floor (default 0: on the floor). At floor
  height, traction forces have no pitch or roll moment about the COM, so accelerating and
  turning move no load between the contacts; the planar analytic model assumes loads do not
  matter. A higher COM shifts load and makes a wheel slip earlier.

Contacts are explicit pairs only (nothing else collides): each wheel (a sphere of radius
``rho``, so exactly one contact point under its centre) against the floor with ``condim = 3``
(no torsional or rolling friction: a point contact, as the model's wheel is) and Coulomb
coefficient ``friction``; each caster against the floor with ``condim = 1`` (normal force only:
carries load and never drags). The viscous wheel friction ``PlatformParams.friction`` is the
hinge damping (torque ``-f phi_dot``, as in Eq. (1)'s ``F``).

Solver settings for rolling without slip (:data:`SOLVER`): the elliptic friction cone,
``impratio`` 10, the ``noslip`` post-processor (it removes the longitudinal creep of soft
contacts: 1.2e-5 -> 7e-9 m/s under torques (2, 1) N m, ``docs/validation.md``), the ``implicitfast`` integrator (the
hinge damping implicit), and stiff wheel contacts, ``solref = (4 timestep, 1)``
(:data:`CONTACT_TIMECONST_STEPS`). One creep remains and sets the no-slip floor: MuJoCo drives
a contact's slip velocity to zero at the rate ``b = 2 / (dmax timeconst)`` but leaves the
``J_dot q_dot`` term out of the constraint acceleration, so a wheel turning at ``(v, w)``
slides sideways at ``dmax timeconst |v w| / 2`` (``dmax`` = 0.95, MuJoCo's default ``solimp``):
``0.95e-3 |v w|`` m/s at the default timestep. Neither ``noslip_iterations`` nor ``solimp``
changes it; the measured lateral slip equals it to three digits while the wheels grip.
The casters, ``L = max(rho, R)`` ahead of and behind the axle, share the weight: with the COM
``c`` ahead of the axle, statics puts at least ``m g c / L`` on the front caster (40 % of the
weight for c = 0.1 m, L = 0.25 m), and the wheels' share sets the traction limit
``friction * normal_force``.

Closed loop (:meth:`MujocoPlatform.simulate_closed_loop`): at each ``dt`` (the engine takes
``dt / timestep`` steps in between) the pose and velocity are read from the engine, the
controller is evaluated (or held over ``control_period``), and the torques are held until the
next evaluation. The controller state ``z`` advances by explicit Euler with step ``dt``.

References
----------
.. [1] E. Todorov, T. Erez, Y. Tassa, "MuJoCo: A physics engine for model-based control",
   IROS 2012. Documentation: https://mujoco.readthedocs.io (Computation: soft contacts,
   ``impratio``, ``noslip_iterations``).
.. [2] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Section 2 (the platform of Eq. (1)-(9)).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal, NamedTuple

import numpy as np

from nonholo._validation import check_vector, show
from nonholo.controllers.base import TorqueController
from nonholo.exceptions import SimulationError
from nonholo.models.params import PlatformParams
from nonholo.models.platform import MODELS, Platform
from nonholo.references.base import Reference, sample_for
from nonholo.results import SimResult

__all__ = [
    "DIAGNOSTICS",
    "SLIP_TOLERANCE",
    "SOLVER",
    "EngineResult",
    "MujocoPlatform",
    "platform_mjcf",
    "slip_account",
    "soft_contact_creep",
]

log = logging.getLogger(__name__)

GRAVITY = 9.81
#: Solver settings of the generated model (see the module docstring for why).
SOLVER = {
    "integrator": "implicitfast",
    "cone": "elliptic",
    "impratio": 10.0,
    "noslip_iterations": 20,
    "iterations": 100,
    "tolerance": 1e-10,
}
#: Time constant of the wheel contacts (MuJoCo ``solref``), in engine timesteps. MuJoCo's
#: contact constraint drives the contact's relative velocity to zero with rate
#: ``b = 2 / (dmax * timeconst)`` and leaves out the ``J_dot q_dot`` term of its acceleration,
#: so a wheel turning at ``(v, w)`` creeps sideways at ``|slip| = dmax * timeconst * |v w| / 2``
#: (measured, ``docs/validation.md``). The smallest stable value is about 2 steps; 4 keeps margin.
CONTACT_TIMECONST_STEPS = 4
#: ``dmax`` of MuJoCo's default ``solimp`` (the generated model keeps the default).
CONTACT_DMAX = 0.95
#: Engine diagnostics an :class:`EngineResult` records, each ([T,] 2) for the right and left
#: wheel: lateral and longitudinal slip speed of the wheel at its contact point (m/s) and the
#: wheel's normal contact force (N).
DIAGNOSTICS = ("slip_lateral", "slip_longitudinal", "normal_force")
#: A wheel slips when its contact point slides faster than this (m/s) beyond the creep floor
#: (:func:`soft_contact_creep`). Rolling wheels stay far below it: their longitudinal slip is
#: 1e-11 to 1e-5 m/s and their lateral slip the creep floor to three digits
#: (``docs/validation.md``).
SLIP_TOLERANCE = 1e-3


def soft_contact_creep(V: Any, timestep: float) -> np.ndarray:
    r"""Lateral creep speed of a rolling wheel in the soft contact (m/s): the no-slip floor.

    .. math:: |s| = \tfrac12\, d_{max}\, \tau_c\, |v\, \omega|,
              \qquad \tau_c = 4\, \Delta t

    with :math:`\tau_c` the wheel contacts' ``solref`` time constant
    (:data:`CONTACT_TIMECONST_STEPS` engine timesteps :math:`\Delta t`) and :math:`d_{max}`
    their ``solimp`` (:data:`CONTACT_DMAX`); measured to three digits in
    ``docs/validation.md``.

    Parameters
    ----------
    V : array_like, shape (..., 2)
        ``(v, w)`` of the platform (m/s, rad/s).
    timestep : float
        The engine's timestep (s).

    Returns
    -------
    numpy.ndarray, shape (...)
        The creep speed at each ``V``.

    Examples
    --------
    >>> float(soft_contact_creep([1.0, 1.0], 5e-4))
    0.00095
    """
    V = np.asarray(V, dtype=float)
    timeconst = CONTACT_TIMECONST_STEPS * timestep
    return 0.5 * CONTACT_DMAX * timeconst * np.abs(V[..., 0] * V[..., 1])


def slip_account(
    t: Any,
    V: Any,
    slip_lateral: Any,
    slip_longitudinal: Any,
    normal_force: Any,
    *,
    half_track: float,
    timestep: float,
) -> str:
    r"""Where and how the wheels of an engine run began to slip, in words ("" if they never did).

    A wheel rolls when the material point at its contact is at rest on the floor; its
    sliding speed is measured in the engine (:meth:`MujocoPlatform.wheel_diagnostics`) as
    the lateral and longitudinal velocity of that point. Rolling leaves only the soft-contact
    creep :math:`c` (:func:`soft_contact_creep`) sideways, so the sample's slip is

    .. math:: s_i = \sqrt{\max(|s_{lat,i}| - c, 0)^2 + s_{lon,i}^2}

    and a wheel slips where :math:`s_i` > :data:`SLIP_TOLERANCE`. The account compares the
    first slipping sample's :math:`s_i` with the speed of the wheel's centre
    (:math:`v \pm R\,\omega`: what rolling would move its rim at), and names the largest slip
    and the first sample where a wheel carried no load (lifted off the floor).

    Parameters
    ----------
    t : array_like, shape (T,)
        Times of the samples (s).
    V : array_like, shape (T, 2)
        ``(v, w)`` of the platform at those times (m/s, rad/s).
    slip_lateral, slip_longitudinal, normal_force : array_like, shape (T, 2)
        The engine diagnostics (:data:`DIAGNOSTICS`), right then left wheel.
    half_track : float
        ``R`` (m): the wheel centres are ``R`` either side of the axle midpoint.
    timestep : float
        The engine's timestep (s), for the creep floor.

    Returns
    -------
    str
        For example ``"the wheels began to slip at t = 0.001 s: the right wheel's contact
        point slid at 0.0435 m/s while its centre moved at 0.0149 m/s (rolling: 0 m/s); ..."``,
        or ``""`` when no sample slipped.

    Examples
    --------
    >>> text = slip_account([0.0, 0.1], [[0.0, 0.0], [0.1, 0.0]], [[0, 0], [0, 0]],
    ...                     [[0, 0], [0.5, 0.0]], [[30, 30], [30, 0]], half_track=0.25,
    ...                     timestep=5e-4)
    >>> print(text.replace("; ", ";\n"))
    the wheels began to slip at t = 0.1 s: the right wheel's contact point slid at 0.5 m/s while its centre moved at 0.1 m/s (rolling: 0 m/s);
    the left wheel lost contact (normal force 0) at t = 0.1 s
    """
    t = np.asarray(t, dtype=float)
    V = np.asarray(V, dtype=float).reshape(-1, 2)
    lat = np.abs(np.asarray(slip_lateral, dtype=float).reshape(-1, 2))
    lon = np.asarray(slip_longitudinal, dtype=float).reshape(-1, 2)
    normal = np.asarray(normal_force, dtype=float).reshape(-1, 2)
    if len(t) == 0:
        return ""
    creep = soft_contact_creep(V, timestep)[:, None]
    slip = np.hypot(np.maximum(lat - creep, 0.0), lon)
    slip = np.where(np.isfinite(slip), slip, np.inf)
    slipping = np.flatnonzero(np.any(slip > SLIP_TOLERANCE, axis=1))
    if len(slipping) == 0:
        return ""
    sides = ("right", "left")
    k = int(slipping[0])
    i = int(np.argmax(slip[k]))
    centre = V[k, 0] + (1.0 if i == 0 else -1.0) * float(half_track) * V[k, 1]
    text = (
        f"the wheels began to slip at t = {t[k]:.6g} s: the {sides[i]} wheel's contact point "
        f"slid at {slip[k, i]:.3g} m/s while its centre moved at {abs(centre):.3g} m/s "
        "(rolling: 0 m/s)"
    )
    kp, ip = np.unravel_index(int(np.argmax(slip)), slip.shape)
    if (kp, ip) != (k, i):
        text += f"; the slip reached {slip[kp, ip]:.3g} m/s ({sides[ip]} wheel, t = {t[kp]:.6g} s)"
    lifted = np.flatnonzero(np.any(normal <= 0.0, axis=1))
    if len(lifted):
        kl = int(lifted[0])
        il = int(np.argmax(normal[kl] <= 0.0))
        text += f"; the {sides[il]} wheel lost contact (normal force 0) at t = {t[kl]:.6g} s"
    return text


def _number(name: str, value: Any, rule: str, ok: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} = {show(value)}: must be a real number")
    v = float(value)
    if not math.isfinite(v) or not ok(v):
        raise ValueError(f"{name} = {show(v)}: {rule}")
    return v


@dataclass(frozen=True)
class _Layout:
    """Masses, inertias and geometry of the generated model (SI, chassis frame at the axle)."""

    rho: float
    R: float
    mass_chassis: float
    com_chassis: tuple[float, float]  # (x, z) of the chassis body's COM
    inertia_chassis: float  # principal moments of the chassis body (all three equal)
    mass_wheel: float
    spin_inertia: float
    wheel_inertia: float  # wheel's moments about its two diameters
    caster_x: float
    caster_radius: float


def _layout(
    p: PlatformParams,
    model: str,
    com_height: float,
    wheel_mass_fraction: float,
    spin_inertia_fraction: float,
) -> _Layout:
    m, d = float(p.mass), float(p.com_offset)
    rho, R = float(p.wheel_radius), float(p.half_track)
    c = d if model == "physical" else 0.0  # total COM ahead of the axle midpoint
    i_com = float(p.inertia) if model == "physical" else float(p.inertia) - m * d * d
    m_w = wheel_mass_fraction * m
    m_c = m - 2.0 * m_w
    # Wheel centres are at (0, +-R, 0): the chassis COM makes the total COM (c, 0, h - rho).
    x_c, z_c = m * c / m_c, m * (com_height - rho) / m_c
    i_wd = m_w * rho**2 / 4.0  # a thin disc's moment about a diameter
    # Yaw inertia about the total COM: chassis + two wheels (parallel axis theorem).
    i_c = i_com - m_c * (x_c - c) ** 2 - 2.0 * (i_wd + m_w * (c * c + R * R))
    if not i_c > 0:
        raise ValueError(
            f"wheel_mass_fraction = {show(wheel_mass_fraction)}: wheels that heavy leave the chassis "
            f"no yaw inertia (needs {i_com:.6g} kg m^2 about the COM); use a smaller fraction"
        )
    rc = min(0.2 * rho, 0.5 * R)
    return _Layout(
        rho=rho,
        R=R,
        mass_chassis=m_c,
        com_chassis=(x_c, z_c),
        inertia_chassis=i_c,
        mass_wheel=m_w,
        spin_inertia=spin_inertia_fraction * m * rho**2,
        wheel_inertia=i_wd,
        caster_x=max(rho, R),
        caster_radius=rc,
    )


def _f(x: float) -> str:
    return repr(float(x))  # shortest text that reads back as the same double


def platform_mjcf(
    params: PlatformParams,
    *,
    model: Literal["physical", "paper"] = "physical",
    timestep: float = 5e-4,
    friction: float = 1.0,
    com_height: float = 0.0,
    wheel_mass_fraction: float = 0.01,
    spin_inertia_fraction: float = 1e-3,
    attachments: str = "",
) -> str:
    r"""MJCF text of the platform described by ``params`` (see the module docstring).

    Parameters
    ----------
    params : PlatformParams
        Scalar parameters (one robot).
    model : {"physical", "paper"}
        Where the mass is, as :class:`~nonholo.models.Platform` reads ``params``.
    timestep : float
        Engine step (s), > 0.
    friction : float
        Coulomb coefficient of the wheel-floor contacts, > 0.
    com_height : float
        Height of the total centre of mass above the floor (m), >= 0.
    wheel_mass_fraction : float
        Each wheel's share of ``m``, in (0, 0.25); it is part of the total, not added to it.
    spin_inertia_fraction : float
        Each wheel's spin inertia as a fraction of ``m rho^2``, in (0, 0.01]: the only term the
        analytic model (massless wheels) does not have.
    attachments : str
        MJCF elements placed inside the chassis body (next to the ``mount`` site on its top),
        for example an arm's base body; their mass adds to ``m``.

    Returns
    -------
    str
        The MJCF document. Body ``chassis`` (free joint ``root``, frame at the axle midpoint),
        bodies and hinges ``wheel_right``/``wheel_left``, actuators ``tau_right``/``tau_left``,
        sites ``tracked`` (the point (x, y)) and ``mount``.

    Raises
    ------
    ValueError
        Naming the argument and the rule, before any MJCF is built: batched or invalid
        parameters, a non-finite or out-of-range setting, or a paper model with
        ``inertia <= m d^2``.

    Examples
    --------
    >>> xml = platform_mjcf(PlatformParams(mass=10.0, inertia=5.0))
    >>> '<freejoint name="root"/>' in xml
    True
    """
    _check_params(params, model)
    timestep = _number("timestep", timestep, "must be finite and > 0", lambda v: v > 0)
    friction = _number("friction", friction, "must be finite and > 0", lambda v: v > 0)
    com_height = _number("com_height", com_height, "must be finite and >= 0", lambda v: v >= 0)
    wheel_mass_fraction = _number(
        "wheel_mass_fraction", wheel_mass_fraction, "must be in (0, 0.25)", lambda v: 0 < v < 0.25
    )
    spin_inertia_fraction = _number(
        "spin_inertia_fraction",
        spin_inertia_fraction,
        "must be in (0, 0.01]",
        lambda v: 0 < v <= 0.01,
    )
    if not isinstance(attachments, str):
        raise ValueError(f"attachments = {show(attachments)}: must be MJCF text (a str)")
    L = _layout(params, model, com_height, wheel_mass_fraction, spin_inertia_fraction)
    rho, R, rc = L.rho, L.R, L.caster_radius
    damping = float(params.friction)
    half_w = 0.15 * min(rho, R)  # wheel half-width (visual only)
    deck = 0.1 * rho
    s = SOLVER
    span = 4.0 * max(rho, R)
    wheels = []
    for name, y in (("wheel_right", -R), ("wheel_left", R)):
        wheels.append(
            f"""
      <body name="{name}" pos="0 {_f(y)} 0">
        <joint name="{name}" type="hinge" axis="0 1 0" damping="{_f(damping)}"/>
        <inertial pos="0 0 0" mass="{_f(L.mass_wheel)}"
                  diaginertia="{_f(L.wheel_inertia)} {_f(L.spin_inertia)} {_f(L.wheel_inertia)}"/>
        <geom name="{name}" type="sphere" size="{_f(rho)}" group="3" contype="0" conaffinity="0"/>
        <geom name="{name}_tyre" type="cylinder" size="{_f(rho)} {_f(half_w)}" euler="1.5707963267948966 0 0"
              material="tyre" contype="0" conaffinity="0" mass="0"/>
        <geom name="{name}_spoke" type="box" size="{_f(0.9 * rho)} {_f(1.05 * half_w)} {_f(0.08 * rho)}"
              material="spoke" contype="0" conaffinity="0" mass="0"/>
      </body>"""
        )
    casters = []
    for name, x in (("caster_front", L.caster_x), ("caster_rear", -L.caster_x)):
        casters.append(
            f"""
      <geom name="{name}" type="sphere" size="{_f(rc)}" pos="{_f(x)} 0 {_f(-rho + rc)}"
            material="caster" contype="0" conaffinity="0" mass="0"/>
      <geom name="{name}_strut" type="capsule" fromto="{_f(x)} 0 0 {_f(x)} 0 {_f(-rho + rc)}"
            size="{_f(0.3 * rc)}" material="chassis" contype="0" conaffinity="0" mass="0"/>"""
        )
    pairs = [
        f'<pair geom1="floor" geom2="{w}" condim="3" friction="{_f(friction)} {_f(friction)} 0 0 0" '
        f'solref="{_f(CONTACT_TIMECONST_STEPS * timestep)} 1"/>'
        for w in ("wheel_right", "wheel_left")
    ] + [f'<pair geom1="floor" geom2="{c}" condim="1"/>' for c in ("caster_front", "caster_rear")]
    return f"""<mujoco model="nonholo_platform">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(timestep)}" gravity="0 0 {-GRAVITY}" integrator="{s["integrator"]}"
          cone="{s["cone"]}" impratio="{s["impratio"]}" noslip_iterations="{s["noslip_iterations"]}"
          iterations="{s["iterations"]}" tolerance="{s["tolerance"]}"/>
  <visual>
    <global offwidth="1920" offheight="1080"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.7 0.72 0.75"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="{_f(span)} {_f(span)}" texuniform="false"/>
    <material name="chassis" rgba="0.12 0.47 0.71 1"/>
    <material name="tyre" rgba="0.15 0.15 0.15 1"/>
    <material name="spoke" rgba="0.85 0.55 0.1 1"/>
    <material name="caster" rgba="0.6 0.6 0.6 1"/>
    <material name="marker" rgba="0.84 0.15 0.16 1"/>
  </asset>
  <worldbody>
    <light pos="0 0 {_f(10 * span)}" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="floor" contype="0" conaffinity="0"/>
    <body name="chassis" pos="0 0 {_f(rho)}">
      <freejoint name="root"/>
      <inertial pos="{_f(L.com_chassis[0])} 0 {_f(L.com_chassis[1])}" mass="{_f(L.mass_chassis)}"
                diaginertia="{_f(L.inertia_chassis)} {_f(L.inertia_chassis)} {_f(L.inertia_chassis)}"/>
      <geom name="deck" type="box" size="{_f(L.caster_x)} {_f(0.7 * R)} {_f(deck)}"
            material="chassis" contype="0" conaffinity="0" mass="0"/>
      <site name="tracked" pos="{_f(float(params.com_offset))} 0 0" size="{_f(0.6 * deck)}"
            material="marker"/>
      <site name="mount" pos="0 0 {_f(deck)}" size="{_f(0.01 * rho)}"/>{"".join(casters)}{"".join(wheels)}
      {attachments}
    </body>
  </worldbody>
  <contact>
    {chr(10).join("    " + p for p in pairs).strip()}
  </contact>
  <actuator>
    <motor name="tau_right" joint="wheel_right" gear="1"/>
    <motor name="tau_left" joint="wheel_left" gear="1"/>
  </actuator>
</mujoco>
"""


def _check_params(params: Any, model: str) -> None:
    """nonholo's own checks, before the engine sees anything."""
    if not isinstance(params, PlatformParams):
        raise ValueError(f"params = {show(params)}: must be a PlatformParams instance")
    if params.batch_size is not None:
        raise ValueError(
            f"params: per-robot arrays of length {params.batch_size}; the MuJoCo plant "
            "simulates one robot (scalar PlatformParams)"
        )
    Platform(params, model)  # the model name, and the paper model's inertia > m d^2


def _check_no_coulomb(params: Any) -> None:
    """Refuse Coulomb wheel friction: the engine's hinges have viscous damping only.

    The MJCF carries ``PlatformParams.friction`` as hinge damping but has no counterpart of the
    smoothed dry friction ``coulomb tanh(phi_dot / coulomb_width)``; dropping it silently would
    make the engine a different plant from the analytic one.
    """
    coulomb = getattr(params, "coulomb", 0.0)
    if isinstance(params, PlatformParams) and np.any(np.asarray(coulomb) != 0):
        raise ValueError(
            f"coulomb = {show(np.asarray(coulomb).tolist())}: the MuJoCo plant has no Coulomb wheel "
            "friction model (viscous friction only); set platform coulomb = 0 to run in the engine"
        )


@dataclass(frozen=True, eq=False)
class _EngineDiagnostics:
    """The contact diagnostics an engine result adds to its analytic result class.

    Mixed in before the analytic class (``class EngineResult(_EngineDiagnostics, SimResult)``),
    so its fields follow the analytic ones and :meth:`arrays` extends the analytic arrays.
    """

    slip_lateral: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    slip_longitudinal: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    normal_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    measured_residual: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @cached_property
    def constraint_residual(self) -> np.ndarray:
        """``A(q) q_dot`` (m/s) measured in the engine, shape (T,)."""
        return self.measured_residual

    def arrays(self) -> dict[str, np.ndarray]:
        """The analytic result's arrays and the engine diagnostics of :data:`DIAGNOSTICS`."""
        out = super().arrays()  # type: ignore[misc]  # the analytic result class's
        for name in DIAGNOSTICS:
            out[name] = np.asarray(getattr(self, name))
        return out


@dataclass(frozen=True, eq=False)
class EngineResult(_EngineDiagnostics, SimResult):
    """A :class:`~nonholo.results.SimResult` from the engine, with its contact diagnostics.

    ``plant`` is the analytic :class:`~nonholo.models.Platform` of the same parameters (the
    engine's ``torque_terms`` plant if it has one), so
    errors, metrics, plots and :meth:`save` work as for an analytic run. The arrays of
    :data:`DIAGNOSTICS` (shape (T, 2), right then left wheel) are written to ``result.npz``
    too, and :attr:`constraint_residual` is the engine's measured ``A(q) q_dot``.

    Attributes
    ----------
    slip_lateral : ndarray, shape (T, 2)
        Velocity of the wheel's material point at the contact along the axle (m/s): zero when
        the wheel rolls without slip, Eq. (2).
    slip_longitudinal : ndarray, shape (T, 2)
        Same along the heading (m/s): ``v +- R w - rho_c phi_dot`` (right, left), with
        ``rho_c`` the hinge's height above MuJoCo's contact point.
    normal_force : ndarray, shape (T, 2)
        Normal contact force on each wheel (N).
    measured_residual : ndarray, shape (T,)
        ``A(q) q_dot`` (m/s): the engine's lateral velocity of the axle midpoint.
    """


class _Run(NamedTuple):
    """Timing and initial controller state of one closed-loop engine run."""

    t_final: float
    dt: float
    n_steps: int
    hold: int  # controller evaluated every ``hold`` steps of ``dt``
    sub: int  # engine timesteps per ``dt``
    out_idx: np.ndarray  # the steps that are recorded
    times: np.ndarray  # (n_steps + 1,), clipped at the reference's duration
    z: np.ndarray  # initial controller state, (n_states,)


@dataclass(frozen=True, eq=False)
class MujocoPlatform:
    """The platform simulated by MuJoCo, usable wherever :func:`nonholo.simulate` takes a plant.

    Parameters
    ----------
    params : PlatformParams
        Scalar physical parameters (the same object the analytic :class:`Platform` takes).
    model : {"physical", "paper"}
        Where the mass is (see :class:`~nonholo.models.Platform`).
    timestep : float
        Engine step (s); every ``dt`` of a run must be a whole multiple of it.
    friction : float
        Coulomb coefficient of the wheel-floor contacts (> 0).
    com_height, wheel_mass_fraction, spin_inertia_fraction :
        See :func:`platform_mjcf`.
    torque_terms : Platform, optional
        An analytic plant whose explicit torque terms act between controller and wheels
        (:meth:`~nonholo.models.Platform.applied_torque`; e.g. a
        :class:`~nonholo.models.DisturbedPlatform`'s disturbance), with the same params and
        model. Evaluated at each ``dt`` and held over it. :meth:`from_platform` sets it.

    Raises
    ------
    ValueError
        Naming the argument, the value and the rule, before any MJCF is built.

    Examples
    --------
    >>> import nonholo as nh
    >>> p = nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.25)
    >>> engine = MujocoPlatform(p)
    >>> ctrl = nh.controllers.ConstantTorque((0.5, 0.5))
    >>> res = nh.simulate(engine, ctrl, nh.references.Circle(), (0.0, 0.0, 0.0), t_final=1.0,
    ...                   dt=1e-3)
    >>> round(float(res.V[-1, 0]), 2)  # v = 2 tau t / (rho m) = 0.5 m/s
    0.5
    """

    params: PlatformParams
    model: Literal["physical", "paper"] = "physical"
    timestep: float = 5e-4
    friction: float = 1.0
    com_height: float = 0.0
    wheel_mass_fraction: float = 0.01
    spin_inertia_fraction: float = 1e-3
    torque_terms: Platform | None = None

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"model = {show(self.model)}: must be one of {', '.join(MODELS)}")
        _check_no_coulomb(self.params)
        terms = self.torque_terms
        if terms is not None and (
            not isinstance(terms, Platform)
            or terms.model != self.model
            or not isinstance(self.params, PlatformParams)
            or terms.params != self.params
        ):
            raise ValueError(
                f"torque_terms = {show(terms)}: must be a Platform with this plant's params and model"
            )
        xml = platform_mjcf(
            self.params,
            model=self.model,
            timestep=self.timestep,
            friction=self.friction,
            com_height=self.com_height,
            wheel_mass_fraction=self.wheel_mass_fraction,
            spin_inertia_fraction=self.spin_inertia_fraction,
        )
        object.__setattr__(self, "timestep", float(self.timestep))
        object.__setattr__(self, "friction", float(self.friction))
        object.__setattr__(self, "_xml", xml)

    @classmethod
    def from_platform(cls, plant: Platform, **options: Any) -> MujocoPlatform:
        """The engine twin of an analytic ``plant``: its params and model, and its torque
        terms if it has any (a :class:`Platform` subclass such as ``DisturbedPlatform``).

        ``options`` are the other fields (``timestep``, ``friction``, ...).
        """
        if not isinstance(plant, Platform):
            raise ValueError(f"plant = {show(plant)}: must be a Platform")
        terms = None if type(plant) is Platform else plant
        return cls(plant.params, plant.model, torque_terms=terms, **options)

    # ------------------------------------------------------------------ the engine's model
    @property
    def xml(self) -> str:
        """The MJCF this plant simulates."""
        return self._xml  # type: ignore[attr-defined]

    @cached_property
    def mj_model(self) -> Any:
        """The compiled ``mujoco.MjModel``."""
        import mujoco

        return mujoco.MjModel.from_xml_string(self.xml)

    @property
    def analytic(self) -> Platform:
        """The analytic plant of the same parameters and model (``torque_terms`` if given)."""
        if self.torque_terms is not None:
            return self.torque_terms
        return Platform(self.params, self.model)

    @property
    def com_offset(self) -> float:
        """Distance from the axle midpoint to the tracked point (m)."""
        return float(self.params.com_offset)

    @property
    def settings(self) -> dict[str, Any]:
        """The engine settings, for reports."""
        import mujoco

        return {
            "engine": "mujoco",
            "mujoco_version": mujoco.__version__,
            "model": self.model,
            "timestep": self.timestep,
            "friction": self.friction,
            "com_height": float(self.com_height),
            "wheel_mass_fraction": float(self.wheel_mass_fraction),
            "spin_inertia_fraction": float(self.spin_inertia_fraction),
            **SOLVER,
        }

    def _ids(self) -> dict[str, int]:
        import mujoco

        m = self.mj_model
        obj = mujoco.mjtObj
        return {
            "chassis": mujoco.mj_name2id(m, obj.mjOBJ_BODY, "chassis"),
            "tracked": mujoco.mj_name2id(m, obj.mjOBJ_SITE, "tracked"),
            "wheel_right": mujoco.mj_name2id(m, obj.mjOBJ_BODY, "wheel_right"),
            "wheel_left": mujoco.mj_name2id(m, obj.mjOBJ_BODY, "wheel_left"),
            "geom_right": mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "wheel_right"),
            "geom_left": mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "wheel_left"),
            "hinge_right": int(m.jnt_dofadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "wheel_right")]),
            "hinge_left": int(m.jnt_dofadr[mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "wheel_left")]),
        }

    def initial_data(
        self, q0: Any, V0: Any = None, rest: tuple[float, np.ndarray] | None = None
    ) -> Any:
        """A ``mujoco.MjData`` resting on the floor at pose ``q0`` with velocity ``V0``.

        The chassis frame (the axle midpoint) is placed ``com_offset`` behind the tracked
        point, the wheels spin at the rolling speeds ``(v +- R w) / rho``, and the contacts
        start at zero penetration. ``rest``: the chassis height and attitude at rest
        (default :attr:`_rest`; a manipulator's depend on its arm's pose).
        """
        import mujoco

        q0 = check_vector("q0", q0, 3)
        V0 = np.zeros(2) if V0 is None else check_vector("V0", V0, 2)
        if q0.ndim != 1 or V0.ndim != 1:
            raise ValueError(
                f"q0 has shape {q0.shape}, V0 has shape {V0.shape}: the MuJoCo plant simulates "
                "one robot, (3,) and (2,)"
            )
        m, data = self.mj_model, mujoco.MjData(self.mj_model)
        p = self.params
        x, y, th = q0
        v, w = V0
        d, rho, R = float(p.com_offset), float(p.wheel_radius), float(p.half_track)
        z_rest, quat_rest = self._rest if rest is None else rest
        yaw = np.array([np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)])
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, yaw, quat_rest)
        data.qpos[:3] = [x - d * np.cos(th), y - d * np.sin(th), z_rest]
        data.qpos[3:7] = quat
        R_WB = np.empty(9)
        mujoco.mju_quat2Mat(R_WB, quat)
        data.qvel[:3] = [v * np.cos(th), v * np.sin(th), 0.0]
        data.qvel[3:6] = R_WB.reshape(3, 3).T @ [0.0, 0.0, w]  # the free joint's: body frame
        ids = self._ids_cached
        data.qvel[ids["hinge_right"]] = (v + R * w) / rho
        data.qvel[ids["hinge_left"]] = (v - R * w) / rho
        mujoco.mj_kinematics(m, data)
        # the rest attitude pitches the chassis by a hair: shift so the tracked point is at q0
        data.qpos[:2] += np.array([x, y]) - data.site_xpos[ids["tracked"]][:2]
        mujoco.mj_forward(m, data)
        return data

    @cached_property
    def _rest(self) -> tuple[float, np.ndarray]:
        """Height and attitude of the chassis frame at rest on its contacts.

        Soft contacts carry load only once they penetrate a little; a robot placed with its
        wheels just touching the floor would fall into contact while its light wheels spin
        free. Runs start from this settled state instead (found once by letting the robot
        come to rest from zero penetration, without torques, for 1 s of engine time).
        """
        import mujoco

        m, data = self.mj_model, mujoco.MjData(self.mj_model)
        data.qpos[2] = float(self.params.wheel_radius)
        mujoco.mj_step(m, data, nstep=max(1, round(1.0 / self.timestep)))
        quat = data.qpos[3:7].copy()
        quat[3] = 0.0  # keep pitch and roll, drop any yaw drift
        quat /= np.linalg.norm(quat)
        return float(data.qpos[2]), quat

    def read_state(self, data: Any) -> tuple[np.ndarray, np.ndarray, float]:
        """``(q, V, A(q) q_dot)`` of the engine state (theta in (-pi, pi]).

        ``V = (v, w)``: ``v`` is the axle midpoint's velocity along the heading, ``w`` the
        yaw rate; ``A(q) q_dot`` is the axle midpoint's lateral velocity (equal to the
        tracked point's lateral velocity less ``d w``).
        """
        ids = self._ids_cached
        R_WB = data.xmat[ids["chassis"]].reshape(3, 3)
        th = math.atan2(R_WB[1, 0], R_WB[0, 0])
        c, s = math.cos(th), math.sin(th)
        p_tracked = data.site_xpos[ids["tracked"]]
        # The free joint's linear velocity is the chassis frame's, the axle midpoint's, in
        # world axes: v along the heading, and its lateral part is A(q) q_dot, Eq. (2).
        x_dot, y_dot = data.qvel[0], data.qvel[1]
        w = float((R_WB @ data.qvel[3:6])[2])
        v = c * x_dot + s * y_dot
        residual = -s * x_dot + c * y_dot
        return np.array([p_tracked[0], p_tracked[1], th]), np.array([v, w]), float(residual)

    def wheel_diagnostics(self, data: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lateral slip, longitudinal slip (m/s) and normal force (N) at each wheel's contact."""
        import mujoco

        m, ids = self.mj_model, self._ids_cached
        R_WB = data.xmat[ids["chassis"]].reshape(3, 3)
        heading = np.array([R_WB[0, 0], R_WB[1, 0], 0.0])
        heading /= np.linalg.norm(heading)
        axle = np.array([-heading[1], heading[0], 0.0])
        lat, lon, normal = np.zeros(2), np.zeros(2), np.zeros(2)
        centre = [data.xpos[ids["wheel_right"]], data.xpos[ids["wheel_left"]]]
        # The friction constraint acts on the relative velocity at MuJoCo's contact point,
        # midway through the (soft) penetration; without a contact, the floor point below.
        point = [np.array([c[0], c[1], 0.0]) for c in centre]
        force = np.empty(6)
        for k in range(data.ncon):
            con = data.contact[k]
            for i, side in enumerate(("right", "left")):
                if ids[f"geom_{side}"] in (con.geom1, con.geom2):
                    mujoco.mj_contactForce(m, data, k, force)
                    normal[i] += force[0]
                    point[i] = np.array(con.pos)
        vel = np.empty(6)
        for i, side in enumerate(("right", "left")):
            mujoco.mj_objectVelocity(
                m, data, mujoco.mjtObj.mjOBJ_XBODY, ids[f"wheel_{side}"], vel, 0
            )
            v_contact = vel[3:] + np.cross(vel[:3], point[i] - centre[i])
            lat[i], lon[i] = v_contact @ axle, v_contact @ heading
        return lat, lon, normal

    @cached_property
    def _ids_cached(self) -> dict[str, int]:
        return self._ids()

    # ------------------------------------------------------------------ closed loop
    def simulate_closed_loop(
        self,
        controller: TorqueController,
        reference: Reference,
        q0: Any,
        V0: Any = None,
        *,
        t_final: float = 20.0,
        dt: float = 1e-3,
        method: str = "rk4",
        rtol: float = 1e-9,
        atol: float = 1e-12,
        control_period: float | None = None,
        output_every: int = 1,
        z0: Any = None,
        fast: bool | None = None,
    ) -> EngineResult:
        """Run ``controller`` on the engine; :func:`nonholo.simulate` dispatches here.

        The arguments are :func:`nonholo.simulate`'s. The engine integrates with its own
        fixed ``timestep`` (``dt`` must be a whole multiple of it), so ``method`` must be
        ``"rk4"`` (the fixed-step default; adaptive methods do not apply) and ``rtol``/``atol``
        are unused; ``fast=True`` is refused (no numba kernel drives an engine). The
        controller is evaluated at every ``dt`` (or held over ``control_period``), its state
        ``z`` advanced by explicit Euler with step ``dt``.

        Returns
        -------
        EngineResult
            With ``plant`` the analytic :class:`Platform` and the engine diagnostics.

        Raises
        ------
        ValueError
            For inconsistent arguments (naming the argument, the value and the rule).
        SimulationError
            If the engine state or the torques become non-finite, or MuJoCo reports an
            unstable step.
        """
        del rtol, atol
        if not isinstance(controller, TorqueController):
            raise ValueError(
                f"controller = {type(controller).__name__}: the MuJoCo plant takes wheel "
                "torques; wrap a velocity law in Backstepping(law, model=Platform(...), k4=...)"
            )
        if not isinstance(reference, Reference):
            raise ValueError(f"reference = {show(reference)}: must be a nonholo.references.Reference")
        run = self._check_run(
            controller, reference, method, fast, t_final, dt, control_period, output_every, z0
        )
        data = self.initial_data(q0, V0)
        T, nz = len(run.out_idx), controller.n_states
        rec = {
            "q": np.empty((T, 3)),
            "V": np.empty((T, 2)),
            "V_c": np.empty((T, 2)),
            "tau": np.empty((T, 2)),
            "z": np.empty((T, nz)),
        }

        def record(j: int, q: Any, V: Any, tau: Any, V_c: Any, z: Any, z_dot: Any) -> None:
            rec["q"][j], rec["V"][j] = q, V
            rec["V_c"][j], rec["tau"][j], rec["z"][j] = V_c, tau, z

        ref = sample_for(reference, run.times, self.com_offset)
        seconds, diag, residuals = self._run_loop(
            controller, data, self.read_state, ref, run, self._actuators(), record, "V"
        )
        info = self._run_info(
            run,
            control_period,
            output_every,
            seconds,
            diag,
            residuals,
            extra={"rtol": None, "atol": None},
        )
        t_out = run.times[run.out_idx]
        return EngineResult(
            t_out,
            rec["q"],
            rec["V"],
            rec["V_c"],
            rec["tau"],
            rec["z"],
            self.analytic,
            controller,
            reference,
            info,
            measured_residual=residuals,
            **diag,
        )

    # ------------------------------------------------------------------ the shared loop
    # The platform's and the manipulator's closed loops (MujocoManipulator) differ only in how
    # the state is read, what is recorded and which actuators the torques drive; the checks,
    # the control/hold loop and the run's info are these methods, once.
    def _actuators(self) -> np.ndarray:
        """MuJoCo actuator ids the controller's torques drive, in ``tau``'s order."""
        import mujoco

        names = ("tau_right", "tau_left")
        return np.array(
            [mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names]
        )

    def _check_run(
        self,
        controller: TorqueController,
        reference: Any,
        method: str,
        fast: bool | None,
        t_final: float,
        dt: float,
        control_period: float | None,
        output_every: int,
        z0: Any,
    ) -> _Run:
        """The checks a closed loop on the engine shares, and its timing and initial ``z``.

        Raises
        ------
        ValueError
            Naming the argument, the value and the rule: ``method`` not ``"rk4"``,
            ``fast=True``, a per-robot controller, ``dt`` not a whole multiple of the
            timestep, a bad ``output_every`` or ``z0`` (and :func:`~nonholo.simulate.check_timing`'s
            rules).
        """
        from nonholo.simulate import check_timing

        if method != "rk4":
            raise ValueError(
                f"method = {show(method)}: the MuJoCo plant steps with its own integrator "
                f"({SOLVER['integrator']}, timestep {show(self.timestep)} s); use 'rk4' (the default)"
            )
        if fast:
            raise ValueError("fast = True: the MuJoCo plant has no numba kernel; omit fast")
        if getattr(controller, "batch_size", None) is not None:
            raise ValueError(
                f"controller: per-robot arrays of length {controller.batch_size}; the MuJoCo "
                "plant simulates one robot"
            )
        t_final, dt, n_steps, hold = check_timing(reference, t_final, dt, control_period)
        sub = round(dt / self.timestep)
        if sub < 1 or abs(sub * self.timestep - dt) > 1e-9 * dt:
            raise ValueError(
                f"dt = {show(dt)}: must be a whole multiple of the engine timestep {show(self.timestep)}"
            )
        if (
            isinstance(output_every, bool)
            or not isinstance(output_every, int | np.integer)
            or output_every < 1
        ):
            raise ValueError(f"output_every = {show(output_every)}: must be a whole number >= 1")
        nz = int(controller.n_states)
        if z0 is None:
            z = np.asarray(controller.initial_state(None), dtype=float).reshape(nz).copy()
        else:
            if nz == 0:
                raise ValueError("z0: this controller has no state (n_states = 0); omit z0")
            z = check_vector("z0", z0, nz).astype(float)
            if z.ndim != 1:
                raise ValueError(f"z0 has shape {z.shape}: the MuJoCo plant simulates one robot")
        out_idx = np.arange(0, n_steps + 1, output_every)
        if out_idx[-1] != n_steps:
            out_idx = np.append(out_idx, n_steps)
        times = np.minimum(np.arange(n_steps + 1) * dt, reference.duration)
        return _Run(t_final, dt, n_steps, hold or 1, sub, out_idx, times, z)

    def _run_loop(
        self,
        controller: TorqueController,
        data: Any,
        read: Callable[[Any], tuple[np.ndarray, np.ndarray, float]],
        ref: Any,
        run: _Run,
        actuators: np.ndarray,
        record: Callable[..., None],
        velocity: str,
    ) -> tuple[float, dict[str, np.ndarray], np.ndarray]:
        """Step the engine under ``controller``; returns ``(seconds, diagnostics, residuals)``.

        ``read(data)`` gives ``(q, velocity, A(q) q_dot)``; at every output step
        ``record(j, q, velocity, tau, V_c, z, z_dot)`` stores what the caller keeps, and the
        wheel diagnostics of :data:`DIAGNOSTICS` and the residual are returned, each (T, ...).
        ``velocity`` names the velocity in a :class:`SimulationError`.
        """
        import mujoco

        m, dt, hold, nz = self.mj_model, run.dt, run.hold, len(run.z)
        n_u = len(actuators)
        T = len(run.out_idx)
        diag = {name: np.empty((T, 2)) for name in DIAGNOSTICS}
        residuals = np.empty(T)
        vw = np.empty((T, 2))  # (v, w) at the recorded steps, for a divergence's slip account
        z = run.z

        def slipped(j: int) -> str:
            """The slip account of the ``j`` samples recorded so far, as a message's tail."""
            account = slip_account(
                run.times[run.out_idx[:j]],
                vw[:j],
                diag["slip_lateral"][:j],
                diag["slip_longitudinal"][:j],
                diag["normal_force"][:j],
                half_track=float(self.params.half_track),
                timestep=self.timestep,
            )
            return f", after {account}" if account else ""

        started = time.perf_counter()
        # MuJoCo prints its warnings and appends them to MUJOCO_LOG.TXT in the working
        # directory; route them to logging instead (an unstable step is raised below).
        previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(lambda msg: log.warning("MuJoCo: %s", msg))
        try:
            theta_prev, turns = None, 0.0
            tau = V_c = z_dot = None
            j = 0
            for k in range(run.n_steps + 1):
                t = float(run.times[k])
                q, V, residual = read(data)
                # unwrap theta: the engine reports (-pi, pi], the reference's heading grows on
                if theta_prev is not None:
                    jump = q[2] + turns - theta_prev
                    turns -= 2 * math.pi * round(jump / (2 * math.pi))
                q[2] += turns
                theta_prev = q[2]
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(V))):
                    raise SimulationError(
                        f"MuJoCo state became non-finite at t = {t:.6g} s{slipped(j)}",
                        time=t,
                        robot=0,
                        quantity="q" if not np.all(np.isfinite(q)) else velocity,
                    )
                if k % hold == 0 or tau is None:
                    out = controller.output(t, q, V, z, ref[k])
                    tau = np.asarray(out.tau, dtype=float).reshape(n_u)
                    V_c = np.asarray(out.V_c, dtype=float).reshape(n_u)
                    z_dot = np.asarray(out.z_dot, dtype=float).reshape(nz)
                    if not np.all(np.isfinite(tau)):
                        raise SimulationError(
                            f"the controller's torques became non-finite at t = {t:.6g} s",
                            time=t,
                            robot=0,
                            quantity="tau",
                        )
                if j < T and run.out_idx[j] == k:
                    lat, lon, normal = self.wheel_diagnostics(data)
                    record(j, q, V, tau, V_c, z, z_dot)
                    diag["slip_lateral"][j], diag["slip_longitudinal"][j] = lat, lon
                    diag["normal_force"][j], residuals[j] = normal, residual
                    vw[j] = V[:2]
                    j += 1
                if k == run.n_steps:
                    break
                applied = tau
                if self.torque_terms is not None:
                    applied = np.asarray(self.torque_terms.applied_torque(t, q, V, tau), float)
                data.ctrl[actuators] = applied
                mujoco.mj_step(m, data, nstep=run.sub)
                if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
                    account = slipped(j)
                    advice = (
                        "; a smaller timestep does not stop the slip: friction must hold the "
                        "wheels (|F| <= mu N)"
                        if account
                        else f"; try a smaller timestep than {self.timestep!r} s"
                    )
                    raise SimulationError(
                        "MuJoCo reported an unstable step (bad qacc) before "
                        f"t = {t + dt:.6g} s{account}{advice}",
                        time=t + dt,
                        robot=0,
                        quantity=velocity,
                    )
                z = z + dt * z_dot
        finally:
            mujoco.set_mju_user_warning(previous)
        seconds = time.perf_counter() - started
        log.info(
            "MuJoCo: %d steps of %g s in %.3g s", run.n_steps * run.sub, self.timestep, seconds
        )
        return seconds, diag, residuals

    def _run_info(
        self,
        run: _Run,
        control_period: float | None,
        output_every: int,
        seconds: float,
        diag: dict[str, np.ndarray],
        residuals: np.ndarray,
        extra: dict[str, Any],
    ) -> dict[str, Any]:
        """The result's ``info`` of an engine run (``extra`` after ``output_every``)."""
        return {
            "method": "mujoco",
            "dt": run.dt,
            "t_final": run.t_final,
            "n_robots": 1,
            "control_period": control_period,
            "output_every": int(output_every),
            **extra,
            "kernel": "mujoco",
            "seconds": seconds,
            "engine": self.settings,
            "max_slip_lateral": float(np.max(np.abs(diag["slip_lateral"]))),
            "max_constraint_violation": float(np.max(np.abs(residuals))),
        }
