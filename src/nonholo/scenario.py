"""Scenario files: one TOML file describes a run (plant, reference, controller, start, solver).

Tables and keys (every key optional unless marked; defaults in brackets)::

    [platform]           model ["physical"] | "paper", mass [10.0], inertia [5.0],
                         com_offset [0.0], wheel_radius [2.0], half_track [0.5], friction [0.0],
                         coulomb [0.0] (N m, smoothed Coulomb wheel friction),
                         coulomb_width [0.01] (rad/s, its tanh width)
    [reference]          type (required): "circle" | "line" | "figure_eight" | "waypoints"
                           circle:       v [2.5], omega [1.0], start [[0, 0, 0]]
                           line:         speed [1.0], heading [0.0], start [[0, 0]]
                           figure_eight: amplitude [2.0], period [20.0], center [[0, 0]]
                           waypoints:    points (required, [[x, y], ...]), speed [1.0]
                           pose:         pose [[0, 0, 0]] (a goal to park at)
                           path:         shape (required) "line" | "circle" | "waypoints",
                                         speed [1.0];
                                         line: start [[0, 0]], heading [0.0], length [inf];
                                         circle: center [[0, 0]], radius [1.0],
                                         start_angle [0.0], direction [1] (or -1);
                                         waypoints: points (required)
    [controller]         kinematic ["velocity_gain"], k1 [2.0], k2 [2.0], ky [1.0],
                         error_point ["axle"] | "tracked"; or "io_linearisation" (b [0.5],
                         k [1.0]) or "pure_pursuit" (lookahead [0.5] s, k_along [1.0]), or
                         "mppi" (samples [1000], horizon [56], model_dt [0.05], temperature
                         [0.3], ...: MPPI's fields; it needs control_period, see docs/mppi.md);
                         torque ["backstepping"] | "none" | a TORQUE_LAWS entry, with its keys:
                           backstepping: k4 [10.0];
                           robust_damping: k4 [10.0], kappa [1.0], mass_uncertainty [0.3],
                           inertia_uncertainty [0.3], friction_bound [0.0],
                           disturbance_bound [1.0];
                           sliding_mode: k4 [10.0], eta [1.0], boundary_layer [0.05] and
                           the same four bounds;
                           adaptive: k4 [10.0], adaptation_gains [[1, 1, 1, 1]] (mass,
                           inertia, friction, coulomb; four required), mass_bounds,
                           inertia_bounds [[0.5, 2] x the model's value], friction_bounds
                           [[0, max(2 f, 1)]], coulomb_bounds [[0, max(2 c, 1)]], margin [0.1];
                           neural: k4 [10.0], learning_rate [50.0], kappa [0.01], kz [0.0],
                           weight_bound [100.0], input_scale [[3, 3, 5, 5]], n_grid [3];
                           mppi_torque (with kinematic = "mppi": torque-level MPPI):
                           torque_std [[1, 1]], effort_weight [0], speed_weight [10],
                           torque_limit [inf], speed_limit [inf]
    [controller.model]   the controller's own platform values (parameter mismatch): any
                         [platform] key; missing keys take the plant's value
    [disturbance]        optional wheel-torque disturbance at the plant (torque loop only):
                         kind ["constant"] | "sinusoid" | "random"; only the chosen kind's keys:
                           constant, sinusoid: amplitude [[0, 0]] (N m, right and left),
                                     frequency [1.0] (Hz), phase [0.0] (rad) (a constant
                                     is the amplitude)
                           random:   bound [1.0] (N m, a number or [right, left]),
                                     bandwidth [1.0] (Hz), n_components [16],
                                     seed [0] (an int, or a list of ints: one per robot)
    [actuator]           optional motor limits at the plant (torque loop only): torque_limit
                         (N m, the stall torque), speed_limit (rad/s, the no-load speed; needs
                         torque_limit); a key left out is no limit
    [sensor]             optional measurement noise the controller sees: q_std [[0, 0, 0]]
                         (m, m, rad), V_std [[0, 0]] (m/s, rad/s; torque loop only),
                         seed [0] (an int, or a list of ints: one per robot)
    [[obstacle]]         optional circular obstacles, one table each: center (required, [x, y]
                         m), radius (required, m, > 0); every result then has the metric
                         min_clearance, and the "mppi" law avoids them
    [compare.NAME]       settings of controller NAME when ``nonholo compare`` builds it
                         (NAME is not the scenario's own law): that law's keys
    [uncertainty], [montecarlo]   a Monte Carlo study (docs/montecarlo.md)
    [initial]            q [[-1.0, -1.0, 0.0]] (or a list of poses: a batch), V [[0.0, 0.0]]
    [simulation]         t_final [20.0], dt [0.001], method ["rk4"] | "dop853" | "rk45",
                         rtol [1e-9], atol [1e-12], control_period [none], output_every [1],
                         delay [0.0] (s, a whole multiple of dt: controller output to plant;
                         with [sensor] or a delay the controller is sampled, method "rk4")

A file with an ``[arm]`` table is a mobile manipulator (:class:`Scenario` with
:attr:`~Scenario.has_arm`); its tables and keys::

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
                        decentralized: k1 [2], k2 [2], ky [1], k4 [10], law [none] (a
                                       whole-body law of [robust]; "computed_torque"
                                       when the file has a [robust] table)
    [robust]          the whole-body laws (manipulator.robust.ROBUST_LAWS: computed_torque,
                      robust_damping, sliding_mode, adaptive, neural) that hold the
                      controller's model and steer the platform with the decentralized
                      velocity-gain law; their declared bounds and gains: relative [0.3],
                      payload_mass [0], friction [0], coulomb [0]
                      (robust.declared_parameter_bound), disturbance_bound [0], lam [5],
                      kv [10], kappa [0.05], eta [1], epsilon [0.3], adaptation_gain [1],
                      learning_rate [50], n_centres [64], width [1.5]. Every law is built
                      (:attr:`Scenario.laws`, what ``nonholo compare`` runs side by side)
    [uncertainty]     what the plant has and no controller knows (without [montecarlo]; with
                      it, the Monte Carlo draws of docs/montecarlo.md): link_scale [1.0]
                      (every link's mass, first moment and inertia times this), payload_mass
                      [0] (kg, a point mass at the tool), friction [the file's], coulomb [the
                      file's] (the wheels' viscous, N m s/rad, and Coulomb, N m,
                      coefficients), disturbance [none] (amplitudes of a sinusoidal torque
                      on each actuator, N m, wheels then joints; joints 1 and 2 only),
                      disturbance_frequency [1.0] (Hz), torque_limits [none] (per actuator,
                      N m, the two wheels equal: the plant clips the commanded torque)
    [montecarlo]      a Monte Carlo plan (docs/montecarlo.md); a single run ignores it
    [initial]         q [[0, 0, 0]] (platform pose, or a list of them: a batch),
                      V [[0, 0]] (platform v, w; the joints start at rest)
    [sensor]          as for the platform, with 3 + n q_std (x, y, theta, joint angles) and
                      2 + n V_std (v, w, joint rates)
    [simulation]      t_final [10.0], dt [0.002], method ["rk4"], control_period [none],
                      delay [0.0] (as for the platform), output_every [1]

Reference types and velocity laws come from the registries :data:`REFERENCES` and
:data:`KINEMATIC_LAWS`, so a new one plugs in with its keys. ``torque = "none"`` runs the kinematic loop (``V = V_c`` on a
:class:`~nonholo.models.KinematicPlatform`); then the torque laws' keys (``k4``),
``[controller.model]`` and ``initial.V`` do not apply and are refused. Any problem raises :class:`ScenarioError` with one
line naming the file, the key and the rule.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nonholo._validation import positive_number, show
from nonholo.controllers.adaptive import AdaptiveBackstepping
from nonholo.controllers.backstepping import Backstepping
from nonholo.controllers.base import KinematicController, TorqueController
from nonholo.controllers.io_linearisation import IOLinearisation
from nonholo.controllers.linear import LQRTracking
from nonholo.controllers.mppi import MPPI, check_obstacles
from nonholo.controllers.mppi_torque import MPPITorque
from nonholo.controllers.neural import NeuralCompensator
from nonholo.controllers.path_following import PathFollowing
from nonholo.controllers.polar import PolarPosture
from nonholo.controllers.pure_pursuit import PurePursuit
from nonholo.controllers.robust_damping import RobustDamping
from nonholo.controllers.samson import SamsonTimeVarying
from nonholo.controllers.sliding_mode import SlidingMode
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
from nonholo.models.actuator import Actuator
from nonholo.models.disturbance import DisturbedPlatform, RandomDisturbance, TorqueDisturbance
from nonholo.models.kinematic import KinematicPlatform
from nonholo.models.params import PlatformParams
from nonholo.models.platform import MODELS, Platform
from nonholo.references.base import Reference
from nonholo.references.circle import Circle, Line
from nonholo.references.figure_eight import FigureEight
from nonholo.references.paths import path_reference
from nonholo.references.pose import Pose
from nonholo.references.waypoints import Waypoints
from nonholo.sensing import Sensor
from nonholo.simulate import METHODS, check_delay, check_timing

__all__ = [
    "EE_REFERENCES",
    "KINEMATIC_LAWS",
    "REFERENCES",
    "Entry",
    "Key",
    "Scenario",
    "TableReader",
    "load_scenario",
    "parse_scenario",
    "robust_laws",
]

_PLATFORM_KEYS = (
    "model",
    "mass",
    "inertia",
    "com_offset",
    "wheel_radius",
    "half_track",
    "friction",
    "coulomb",
    "coulomb_width",
)
_INITIAL_KEYS = ("q", "V")
_SIMULATION_KEYS = (
    "t_final",
    "dt",
    "method",
    "rtol",
    "atol",
    "control_period",
    "output_every",
    "delay",
)
_TABLES = (
    "platform",
    "reference",
    "controller",
    "initial",
    "simulation",
    "disturbance",
    "actuator",
    "sensor",
    "arm",
    "end_effector",
    "obstacle",
)
#: Tables read by other commands (:mod:`nonholo.montecarlo`, :mod:`nonholo.compare`); a single run ignores them.
_RUN_TABLES = ("uncertainty", "montecarlo", "compare")
_LOOP_KEYS = ("kinematic", "torque", "model")
#: Velocity laws that regulate to a goal pose (and only those take a "pose" reference).
POSTURE_LAWS = ("polar", "samson")

# ---- the mobile manipulator's tables (a file with [arm])
_ARM_TABLES = (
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
_ARM_COMMON = (
    "type",
    "mount",
    "joint_limits",
    "initial",
    "gravity",
    *("joint_friction", "joint_coulomb", "joint_coulomb_width", "joint_torque_limit"),
)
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
_ARM_LAW_COMMON = (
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
_ARM_LAW_KEYS = {"whole_body": ("weights",), "decentralized": ("k1", "k2", "ky", "k4", "law")}
#: A manipulator file's tables read by the whole-body laws and the uncertain plant.
_ARM_STUDY_TABLES = ("robust", "uncertainty", "montecarlo")
#: ``[uncertainty]`` keys of a manipulator file without ``[montecarlo]`` (the module docstring).
_ARM_UNCERTAINTY_KEYS = (
    "link_scale",
    "payload_mass",
    "friction",
    "coulomb",
    "disturbance",
    "disturbance_frequency",
    "torque_limits",
)
#: ``[robust]`` keys and defaults (the module docstring).
_ROBUST_DEFAULTS = (
    ("relative", 0.3),
    ("payload_mass", 0.0),
    ("friction", 0.0),
    ("coulomb", 0.0),
    ("disturbance_bound", 0.0),
    ("lam", 5.0),
    ("kv", 10.0),
    ("kappa", 0.05),
    ("eta", 1.0),
    ("epsilon", 0.3),
    ("adaptation_gain", 1.0),
    ("learning_rate", 50.0),
    ("n_centres", 64.0),
    ("width", 1.5),
)
_ARM_SIM_KEYS = ("t_final", "dt", "method", "control_period", "output_every", "delay")

#: Marks a key without a default: the file must give it.
REQUIRED = object()
#: Marks an optional key with no default: when the file leaves it out, it is not passed on
#: (so a factory can tell "absent" from "given").
OMIT = object()


@dataclass(frozen=True)
class Key:
    """How one scenario key is read: ``kind`` is "number", "vector", "points" or "choice"."""

    kind: str
    default: Any = REQUIRED
    size: int = 0
    choices: tuple[str, ...] = ()


@dataclass(frozen=True)
class Entry:
    """A buildable thing named in a scenario: its factory and its keys (name -> :class:`Key`)."""

    factory: Any
    keys: dict[str, Key]
    #: For velocity laws that need the reference itself (e.g. a path follower needs the path):
    #: the factory is then called with ``reference=`` too.
    needs_reference: bool = False
    #: For velocity laws that plan around the scenario's obstacles over the run (MPPI): the
    #: factory is then called with ``obstacles=`` ((n, 3) array) and ``span=`` (t_final) too.
    needs_obstacles: bool = False


_DISTURBANCE_KEYS = {
    "kind": Key("choice", "constant", choices=("constant", "sinusoid", "random")),
    "amplitude": Key("vector", (0.0, 0.0), 2),
    "frequency": Key("number", 1.0),
    "phase": Key("number", 0.0),
}
#: ``[disturbance]`` keys of each kind besides ``kind`` (a key of another kind is refused).
_DISTURBANCE_KIND_KEYS = {
    # TorqueDisturbance's fields, as before the random kind (a constant ignores frequency, phase)
    "constant": ("amplitude", "frequency", "phase"),
    "sinusoid": ("amplitude", "frequency", "phase"),
    "random": ("bound", "bandwidth", "n_components", "seed"),
}
_ACTUATOR_KEYS = ("torque_limit", "speed_limit")
_SENSOR_KEYS = ("q_std", "V_std", "seed")

#: ``[reference] type`` -> the reference class and its keys. Later references register here.
REFERENCES: dict[str, Entry] = {
    "circle": Entry(
        Circle,
        {
            "v": Key("number", 2.5),
            "omega": Key("number", 1.0),
            "start": Key("vector", (0.0, 0.0, 0.0), 3),
        },
    ),
    "line": Entry(
        Line,
        {
            "speed": Key("number", 1.0),
            "heading": Key("number", 0.0),
            "start": Key("vector", (0.0, 0.0), 2),
        },
    ),
    "figure_eight": Entry(
        FigureEight,
        {
            "amplitude": Key("number", 2.0),
            "period": Key("number", 20.0),
            "center": Key("vector", (0.0, 0.0), 2),
        },
    ),
    "waypoints": Entry(Waypoints, {"points": Key("points"), "speed": Key("number", 1.0)}),
    "pose": Entry(Pose, {"pose": Key("vector", (0.0, 0.0, 0.0), 3)}),
    # A geometric path with a nominal cart at `speed` (for plots and the timing of the run);
    # only the keys of the chosen shape may be given.
    "path": Entry(
        path_reference,
        {
            "shape": Key("choice", choices=("line", "circle", "waypoints")),
            "speed": Key("number", 1.0),
            "start": Key("vector", OMIT, 2),
            "heading": Key("number", OMIT),
            "length": Key("number", OMIT),
            "center": Key("vector", OMIT, 2),
            "radius": Key("number", OMIT),
            "start_angle": Key("number", OMIT),
            "direction": Key("number", OMIT),
            "points": Key("points", OMIT),
        },
    ),
}

#: ``[controller] kinematic`` -> the velocity law and its keys. Later laws register here.
KINEMATIC_LAWS: dict[str, Entry] = {
    "velocity_gain": Entry(
        VelocityGain,
        {
            "k1": Key("number", 2.0),
            "k2": Key("number", 2.0),
            "ky": Key("number", 1.0),
            "error_point": Key("choice", "axle", choices=("axle", "tracked")),
        },
    ),
    # Samson's path follower: needs a path reference (type "path")
    "path_following": Entry(
        PathFollowing.from_reference,
        {"k2": Key("number", 1.0), "k3": Key("number", 2.0)},
        needs_reference=True,
    ),
    # gains designed on a grid over v_range x w_range (n_v x n_w points; a degenerate range
    # is one point); needs the `control` extra when built
    "lqr": Entry(
        LQRTracking.from_range,
        {
            "q_weights": Key("vector", (1.0, 1.0, 1.0), 3),
            "r_weights": Key("vector", (1.0, 1.0), 2),
            "v_range": Key("vector", (2.5, 2.5), 2),
            "w_range": Key("vector", (1.0, 1.0), 2),
            "n_v": Key("number", 5.0),
            "n_w": Key("number", 5.0),
        },
    ),
    "polar": Entry(
        PolarPosture,
        {"gamma": Key("number", 1.0), "k": Key("number", 3.0), "h": Key("number", 2.0)},
    ),
    "samson": Entry(
        SamsonTimeVarying,
        {
            "k1": Key("number", 1.0),
            "k2": Key("number", 1.0),
            "k3": Key("number", 3.0),
            "frequency": Key("number", 1.0),
        },
    ),
    # Yamamoto and Yun's input-output linearisation of the point b ahead of the axle
    "io_linearisation": Entry(IOLinearisation, {"b": Key("number", 0.5), "k": Key("number", 1.0)}),
    # pure pursuit of the reference cart `lookahead` seconds ahead (needs the reference)
    "pure_pursuit": Entry(
        PurePursuit,
        {"lookahead": Key("number", 0.5), "k_along": Key("number", 1.0)},
        needs_reference=True,
    ),
    # model predictive path integral control (nav2's defaults; controllers/mppi.py)
    "mppi": Entry(
        MPPI,
        {
            "samples": Key("integer", 1000),
            "horizon": Key("integer", 56),
            "model_dt": Key("number", 0.05),
            "temperature": Key("number", 0.3),
            "gamma": Key("number", 0.015),
            "noise_std": Key("vector", (0.2, 0.4), 2),
            "v_min": Key("number", -0.35),
            "v_max": Key("number", 0.5),
            "w_max": Key("number", 1.9),
            "a_max": Key("number", 3.0),
            "alpha_max": Key("number", 3.5),
            "track_weight": Key("number", 5.0),
            "heading_weight": Key("number", 0.0),
            "twirl_weight": Key("number", 0.1),
            "smooth_weight": Key("number", 0.0),
            "obstacle_margin": Key("number", 0.15),
            "obstacle_influence": Key("number", 0.3),
            "obstacle_weight": Key("number", 2.0),
            "collision_cost": Key("number", 1000.0),
            "seed": Key("integer", 0),
        },
        needs_reference=True,
        needs_obstacles=True,
    ),
}


#: The declared uncertainty bounds of the robust torque laws, with their defaults.
_ROBUST_KEYS = {
    "mass_uncertainty": Key("number", 0.3),
    "inertia_uncertainty": Key("number", 0.3),
    "friction_bound": Key("number", 0.0),
    "disturbance_bound": Key("number", 1.0),
}

#: ``[controller] torque`` -> the torque law and its keys (read from ``[controller]``). The
#: factory is called with ``kinematic=`` (the velocity law) and ``model=`` (the controller's
#: platform model) besides its keys. ``"none"`` (the kinematic loop) is not an entry. Later
#: torque laws register here.
TORQUE_LAWS: dict[str, Entry] = {
    "backstepping": Entry(Backstepping, {"k4": Key("number", 10.0)}),
    # online estimates of (mass, inertia, friction, coulomb), projected onto the declared
    # bounds; the bounds default to the model's values times (0.5, 2) (friction and coulomb:
    # (0, max(2 f, 1)), (0, max(2 c, 1)))
    "adaptive": Entry(
        AdaptiveBackstepping,
        {
            "k4": Key("number", 10.0),
            "adaptation_gains": Key("vector", (1.0, 1.0, 1.0, 1.0), 4),
            "mass_bounds": Key("vector", OMIT, 2),
            "inertia_bounds": Key("vector", OMIT, 2),
            "friction_bounds": Key("vector", OMIT, 2),
            "coulomb_bounds": Key("vector", OMIT, 2),
            "margin": Key("number", 0.1),
        },
    ),
    # backstepping on the model plus an online RBF network (Fierro & Lewis 1998)
    "neural": Entry(
        NeuralCompensator,
        {
            "k4": Key("number", 10.0),
            "learning_rate": Key("number", 50.0),
            "kappa": Key("number", 0.01),
            "kz": Key("number", 0.0),
            "weight_bound": Key("number", 100.0),
            "input_scale": Key("vector", (3.0, 3.0, 5.0, 5.0), 4),
            "n_grid": Key("number", 3.0),
        },
    ),
    # backstepping plus nonlinear damping sized from the declared bounds (fractions of the
    # controller model's mass and inertia; N m s/rad; N m per wheel)
    "robust_damping": Entry(
        RobustDamping, {"k4": Key("number", 10.0), "kappa": Key("number", 1.0), **_ROBUST_KEYS}
    ),
    # sliding mode on V_c - V with a boundary layer, switching gain from the same bounds
    "sliding_mode": Entry(
        SlidingMode,
        {
            "k4": Key("number", 10.0),
            "eta": Key("number", 1.0),
            "boundary_layer": Key("number", 0.05),
            **_ROBUST_KEYS,
        },
    ),
    # MPPI on wheel torques, rolling out the controller's model (controllers/mppi_torque.py)
    "mppi_torque": Entry(
        MPPITorque,
        {
            "torque_std": Key("vector", (1.0, 1.0), 2),
            "effort_weight": Key("number", 0.0),
            "speed_weight": Key("number", 10.0),
            "torque_limit": Key("number", math.inf),
            "speed_limit": Key("number", math.inf),
        },
    ),
}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A parsed scenario: everything :func:`nonholo.simulate` needs.

    One type for every plant: a file with an ``[arm]`` table gives a mobile manipulator
    (:attr:`has_arm`), whose ``reference`` is a
    :class:`~nonholo.manipulator.references.WholeBodyReference` and whose ``q0`` and ``V0``
    hold the joints after the platform's (3 + n and 2 + n numbers).

    Attributes
    ----------
    plant, controller, reference :
        The built objects.
    q0, V0 :
        Initial state (``V0`` is None for the kinematic loop).
    sim : dict
        Keyword arguments for :func:`nonholo.simulate` (t_final, dt, method, ...).
    source : str
        File name, for messages and reports.
    raw : dict
        The TOML content as read.
    """

    plant: Platform | KinematicPlatform | MobileManipulator
    controller: TorqueController | KinematicController
    reference: Reference | WholeBodyReference
    q0: tuple[float, ...] | tuple[tuple[float, ...], ...]
    V0: tuple[float, ...] | None
    sim: dict[str, Any]
    source: str = "<scenario>"
    raw: dict[str, Any] = field(default_factory=dict)
    #: ``[[obstacle]]`` tables as an (n, 3) array of (x, y, radius); n = 0 for none.
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: A manipulator file with ``[robust]``: every whole-body law by name (``controller`` is
    #: the one ``[controller] law`` names); empty otherwise.
    laws: dict[str, Any] = field(default_factory=dict)

    @property
    def has_arm(self) -> bool:
        """True for a mobile manipulator's scenario (a file with an ``[arm]`` table)."""
        return isinstance(self.plant, MobileManipulator)

    def run(self, **overrides: Any) -> Any:
        """Simulate the scenario; keyword arguments override ``sim`` entries."""
        from nonholo.simulate import simulate

        kwargs = {**self.sim, **overrides}
        res = simulate(self.plant, self.controller, self.reference, self.q0, self.V0, **kwargs)
        if len(self.obstacles):  # the result's min_clearance metric reads them
            res.info["obstacles"] = self.obstacles.tolist()
        return res


class TableReader:
    """Typed access to one table with messages that name the file, table and key.

    Every scenario table is read through it (the platform's, the arm's, a study's
    ``[uncertainty]`` and ``[robust]``): each failure is one :class:`ScenarioError` line naming
    the file, the table, the key, the value and the rule.
    """

    def __init__(self, source: str, table: str, data: Any, allowed: tuple[str, ...]) -> None:
        self.source, self.table = source, table
        if not isinstance(data, dict):
            self.fail(f"[{table}] must be a table, not {type(data).__name__}")
        self.data = data
        unknown = [k for k in data if k not in allowed]
        if unknown:
            self.fail(
                f"[{table}] unknown key {show(unknown[0])} (known keys: {', '.join(allowed)})"
            )

    def fail(self, message: str) -> None:
        raise ScenarioError(f"{self.source}: {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def number(self, key: str, default: float | None = None) -> float:
        if key not in self.data:
            if default is None:
                self.fail(f"[{self.table}] {key} is required")
            return float(default)  # type: ignore[arg-type]
        v = self.data[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be a number")
        if not math.isfinite(v):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be finite")
        return float(v)

    def seed(self, key: str) -> Any:
        """A seed: a whole number >= 0, or a non-empty list of them (one per robot)."""
        v = self.data.get(key, 0)
        ok_int = not isinstance(v, bool) and isinstance(v, int) and v >= 0
        ok_list = (
            isinstance(v, list)
            and len(v) > 0
            and all(not isinstance(x, bool) and isinstance(x, int) and x >= 0 for x in v)
        )
        if not (ok_int or ok_list):
            self.fail(
                f"[{self.table}] {key} = {show(v)}: must be a whole number >= 0, or a non-empty list "
                "of them (one per robot)"
            )
        return v if ok_int else np.array(v, dtype=np.int64)

    def integer(self, key: str, default: int | None) -> int:
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be a whole number")
        return int(v)

    def string(self, key: str, default: str | None, choices: tuple[str, ...]) -> str:
        if key not in self.data:
            if default is None:
                self.fail(
                    f"[{self.table}] {key} is required (one of {', '.join(map(repr, choices))})"
                )
            return default  # type: ignore[return-value]
        v = self.data[key]
        if not isinstance(v, str) or v not in choices:
            self.fail(
                f"[{self.table}] {key} = {show(v)}: must be one of {', '.join(map(repr, choices))}"
            )
        return v

    def vector(self, key: str, default: tuple[float, ...], size: int) -> tuple[float, ...]:
        v = self.data[key] if key in self.data else list(default)
        if (
            not isinstance(v, list)
            or len(v) != size
            or any(isinstance(x, bool) or not isinstance(x, int | float) for x in v)
        ):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be a list of {size} numbers")
        if not all(math.isfinite(x) for x in v):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be finite")
        return tuple(float(x) for x in v)

    def starts(self, key: str, default: tuple[float, ...]) -> Any:
        """One pose [x, y, theta], or a list of them (a batch of robots)."""
        v = self.data[key] if key in self.data else list(default)
        if isinstance(v, list) and v and all(isinstance(p, list) for p in v):
            return tuple(
                TableReader(self.source, self.table, {f"{key}[{i}]": p}, (f"{key}[{i}]",)).vector(
                    f"{key}[{i}]", (), 3
                )
                for i, p in enumerate(v)
            )
        return self.vector(key, default, 3)

    def numbers(self, key: str, default: Any = None) -> Any:
        """A finite number, list of numbers, or (nested, up to 3 deep) list of them, as given.

        Required when ``default`` is None.
        """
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

    def nonnegative(self, key: str, default: Any, size: int | None = None) -> Any:
        """One finite number >= 0 (``size`` None: a float), or ``size`` of them (an array).

        ``default`` None: None when the key is absent.
        """
        value = self.data.get(key, default)
        if value is None:
            return None
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError):
            self.fail(f"[{self.table}] {key} = {show(value)}: must be numbers")
        if size is not None:
            if arr.shape != (size,):
                self.fail(f"[{self.table}] {key} = {show(value)}: must be {size} numbers")
        elif arr.ndim:
            self.fail(f"[{self.table}] {key} = {show(value)}: must be one number")
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            self.fail(f"[{self.table}] {key} = {show(value)}: must be finite and >= 0")
        return arr if size is not None else float(arr)

    def boolean(self, key: str, default: bool) -> bool:
        """``true`` or ``false``."""
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            self.fail(f"[{self.table}] {key} = {show(v)}: must be true or false")
        return v

    def points(self, key: str) -> list[tuple[float, float]]:
        if key not in self.data:
            self.fail(f"[{self.table}] {key} is required")
        v = self.data[key]
        ok = isinstance(v, list) and all(
            isinstance(p, list)
            and len(p) == 2
            and all(not isinstance(x, bool) and isinstance(x, int | float) for x in p)
            for p in v
        )
        if not ok:
            self.fail(
                f"[{self.table}] {key} = {show(v)}: must be a list of [x, y] pairs of numbers"
            )
        return [(float(p[0]), float(p[1])) for p in v]

    def value(self, key: str, spec: Key) -> Any:
        """Read ``key`` as ``spec`` says (required keys without a default must be present)."""
        default = None if spec.default is REQUIRED or spec.default is OMIT else spec.default
        if spec.kind == "number":
            return self.number(key, default)
        if spec.kind == "vector":
            if default is None and key not in self.data:
                self.fail(f"[{self.table}] {key} is required")
            return self.vector(key, default or (), spec.size)
        if spec.kind == "points":
            return self.points(key)
        if spec.kind == "choice":
            return self.string(key, default, spec.choices)
        if spec.kind == "integer":
            if default is None and key not in self.data:
                self.fail(f"[{self.table}] {key} is required")
            return self.integer(key, default)
        raise AssertionError(f"unknown key kind {show(spec.kind)}")  # a registry mistake, not input

    def build_entry(self, entry: Entry, **extra: Any) -> Any:
        """Build a registry entry from this table's keys."""
        kwargs = {
            k: self.value(k, spec)
            for k, spec in entry.keys.items()
            if not (spec.default is OMIT and k not in self.data)
        }
        return self.build(entry.factory, **kwargs, **extra)

    def build(self, factory: Any, **kwargs: Any) -> Any:
        """Construct an object; its ValueError becomes a ScenarioError naming this table."""
        try:
            return factory(**kwargs)
        except (ValueError, TypeError) as exc:  # TypeError: an arm's list of the wrong shape
            self.fail(f"[{self.table}] {exc}")
        except ImportError as exc:  # an optional extra the entry needs is not installed
            self.fail(f"[{self.table}] {exc}")


def _platform_params(r: TableReader, base: PlatformParams | None) -> PlatformParams:
    base = base or PlatformParams()
    values = {k: r.number(k, getattr(base, k)) for k in _PLATFORM_KEYS if k != "model"}
    return r.build(PlatformParams, **values)


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Build a :class:`Scenario` from already-parsed TOML content.

    Raises
    ------
    ScenarioError
        One line naming ``source``, the table and key, and the rule.
    """
    if "arm" in data:  # a mobile manipulator: its own tables
        return _parse_manipulator(data, source)
    if "end_effector" in data:
        raise ScenarioError(f"{source}: [end_effector] needs an [arm] table (a mobile manipulator)")
    top = TableReader(source, "top level", data, (*_TABLES, *_RUN_TABLES))
    del top
    if "reference" not in data:
        raise ScenarioError(f"{source}: [reference] table is required (with a type key)")

    pr = TableReader(source, "platform", data.get("platform", {}), _PLATFORM_KEYS)
    model = pr.string("model", "physical", MODELS)
    params = _platform_params(pr, None)

    rtab = data["reference"]
    if not isinstance(rtab, dict):
        raise ScenarioError(f"{source}: [reference] must be a table")
    kind = rtab.get("type")
    if not isinstance(kind, str) or kind not in REFERENCES:
        raise ScenarioError(
            f"{source}: [reference] type = {show(kind)}: must be one of "
            f"{', '.join(map(repr, REFERENCES))}"
        )
    rr = TableReader(source, "reference", rtab, ("type", *REFERENCES[kind].keys))
    reference = rr.build_entry(REFERENCES[kind])

    ctab = data.get("controller", {})
    if not isinstance(ctab, dict):
        raise ScenarioError(f"{source}: [controller] must be a table")
    law_name = ctab.get("kinematic", "velocity_gain")
    if not isinstance(law_name, str) or law_name not in KINEMATIC_LAWS:
        raise ScenarioError(
            f"{source}: [controller] kinematic = {show(law_name)}: must be one of "
            f"{', '.join(map(repr, KINEMATIC_LAWS))}"
        )
    law_entry = KINEMATIC_LAWS[law_name]
    posture = law_name in POSTURE_LAWS
    if posture != isinstance(reference, Pose):
        why = (
            f"kinematic = {show(law_name)} stabilises a goal pose: use [reference] type = 'pose'"
            if posture
            else f"kinematic = {show(law_name)} tracks a moving reference (v_r > 0); for a goal "
            f"pose use one of {', '.join(map(repr, POSTURE_LAWS))}"
        )
        raise ScenarioError(f"{source}: [controller] {why}")
    torque = ctab.get("torque", "backstepping")
    torque_names = (*TORQUE_LAWS, "none")
    if not isinstance(torque, str) or torque not in torque_names:
        raise ScenarioError(
            f"{source}: [controller] torque = {show(torque)}: must be one of "
            f"{', '.join(map(repr, torque_names))}"
        )
    torque_entry = TORQUE_LAWS.get(torque)
    torque_keys = tuple(
        k for k in (torque_entry.keys if torque_entry else ()) if k not in law_entry.keys
    )
    all_torque_keys = tuple(
        dict.fromkeys(k for e in TORQUE_LAWS.values() for k in e.keys if k not in law_entry.keys)
    )
    cr = TableReader(source, "controller", ctab, (*_LOOP_KEYS, *law_entry.keys, *all_torque_keys))
    for key in all_torque_keys:
        if cr.has(key) and key not in torque_keys:
            cr.fail(
                f"[controller] {key} does not apply to torque = {show(torque)}"
                + (f" (its keys: {', '.join(torque_keys)})" if torque_keys else "")
            )
    obstacles = _obstacles(source, data.get("obstacle", []))
    law_extra: dict[str, Any] = {"reference": reference} if law_entry.needs_reference else {}
    if law_entry.needs_obstacles:
        t_final = TableReader(source, "simulation", data.get("simulation", {}), _SIMULATION_KEYS)
        law_extra |= {"obstacles": obstacles, "span": t_final.number("t_final", 20.0)}
    law = cr.build_entry(law_entry, **law_extra)

    ir = TableReader(source, "initial", data.get("initial", {}), _INITIAL_KEYS)
    q0 = ir.starts("q", (-1.0, -1.0, 0.0))

    plant: Platform | KinematicPlatform
    controller: TorqueController | KinematicController
    if torque == "none":
        if cr.has("model"):
            cr.fail("[controller] model applies only with a torque loop, not torque = 'none'")
        if ir.has("V"):
            ir.fail("[initial] V applies only with a torque loop: with torque = 'none', V = V_c")
        if "disturbance" in data:
            raise ScenarioError(
                f"{source}: [disturbance] is a wheel-torque disturbance: it needs a torque loop, "
                "not torque = 'none'"
            )
        if "actuator" in data:
            raise ScenarioError(
                f"{source}: [actuator] limits wheel torques: it needs a torque loop, "
                "not torque = 'none'"
            )
        plant = KinematicPlatform(com_offset=params.com_offset)
        controller = law
        V0 = None
    else:
        if "disturbance" in data or "actuator" in data:
            disturbance = (
                _disturbance(source, data["disturbance"]) if "disturbance" in data else None
            )
            actuator = None
            if "actuator" in data:
                ar = TableReader(source, "actuator", data["actuator"], _ACTUATOR_KEYS)
                limits = {k: ar.number(k) for k in _ACTUATOR_KEYS if ar.has(k)}
                actuator = ar.build(Actuator, **limits)
            plant = pr.build(
                DisturbedPlatform,
                params=params,
                model=model,
                disturbance=disturbance,
                actuator=actuator,
            )
        else:
            plant = pr.build(Platform, params=params, model=model)
        mr = TableReader(
            source, "controller.model", data.get("controller", {}).get("model", {}), _PLATFORM_KEYS
        )
        model_kind = mr.string("model", model, MODELS)
        ctrl_params = _platform_params(mr, params)
        ctrl_model = mr.build(Platform, params=ctrl_params, model=model_kind)
        assert torque_entry is not None
        torque_kwargs = {
            k: cr.value(k, spec)
            for k, spec in torque_entry.keys.items()
            if k in torque_keys and not (spec.default is OMIT and not cr.has(k))
        }
        controller = cr.build(
            torque_entry.factory, kinematic=law, model=ctrl_model, **torque_kwargs
        )
        V0 = ir.vector("V", (0.0, 0.0), 2)

    sr = TableReader(source, "simulation", data.get("simulation", {}), _SIMULATION_KEYS)
    sim: dict[str, Any] = {
        "t_final": sr.number("t_final", 20.0),
        "dt": sr.number("dt", 1e-3),
        "method": sr.string("method", "rk4", METHODS),
        "rtol": sr.number("rtol", 1e-9),
        "atol": sr.number("atol", 1e-12),
        "output_every": sr.integer("output_every", 1),
    }
    if sr.has("control_period"):
        sim["control_period"] = sr.number("control_period")
    elif law_entry.needs_obstacles:  # a law with memory between cycles must be held
        sr.fail(
            f"[simulation] control_period is required with kinematic = {show(law_name)} (the "
            "law is sampled: e.g. control_period = dt, or its model_dt)"
        )
    _sampling(source, data, sr, sim, 3, 2, None if torque != "none" else (
        "[sensor] V_std applies only with a torque loop: with torque = 'none', V = V_c"))  # fmt: skip
    if ("sensor" in sim or sim.get("delay", 0.0) > 0) and sim["method"] != "rk4":
        what = "[sensor]" if "sensor" in sim else "delay"
        sr.fail(
            f"[simulation] method = {show(sim['method'])}: {what} needs method 'rk4' (the "
            "controller is sampled on the fixed dt grid)"
        )
    if sim["output_every"] < 1:
        sr.fail(f"[simulation] output_every = {show(sim['output_every'])}: must be >= 1")
    try:  # the simulator's own checks, run now so that nothing starts on a bad file
        positive_number("rtol", sim["rtol"])
        positive_number("atol", sim["atol"])
        check_timing(reference, sim["t_final"], sim["dt"], sim.get("control_period"))
    except ValueError as exc:
        sr.fail(f"[simulation] {exc}")
    return Scenario(plant, controller, reference, q0, V0, sim, source, data, obstacles)


def _sampling(
    source: str,
    data: dict[str, Any],
    sr: TableReader,
    sim: dict[str, Any],
    n_q: int,
    n_v: int,
    no_v_std: str | None,
) -> None:
    """``[simulation] delay`` and the ``[sensor]`` table into ``sim`` (``n_q`` position and
    ``n_v`` velocity stds; ``no_v_std``: the message refusing ``V_std``, when it does not apply)."""
    if sr.has("delay"):
        sim["delay"] = sr.number("delay")
        try:
            check_delay(sim["delay"], sim["dt"])
        except ValueError as exc:
            sr.fail(f"[simulation] {exc}")
    if "sensor" in data:
        nr = TableReader(source, "sensor", data["sensor"], _SENSOR_KEYS)
        if no_v_std is not None and nr.has("V_std"):
            nr.fail(no_v_std)
        sim["sensor"] = nr.build(
            Sensor,
            q_std=nr.vector("q_std", (0.0,) * n_q, n_q),
            V_std=nr.vector("V_std", (0.0,) * n_v, n_v),
            seed=nr.seed("seed"),
        )


def _obstacles(source: str, tables: Any) -> np.ndarray:
    """The ``[[obstacle]]`` tables: an (n, 3) array of (x, y, radius)."""
    if not isinstance(tables, list):
        raise ScenarioError(
            f"{source}: obstacle must be an array of tables ([[obstacle]] with center and radius)"
        )
    rows = []
    for i, table in enumerate(tables):
        r = TableReader(source, f"obstacle {i + 1}", table, ("center", "radius"))
        if not r.has("center"):
            r.fail(f"[obstacle {i + 1}] center is required ([x, y], m)")
        x, y = r.vector("center", (), 2)
        radius = r.number("radius")
        if radius <= 0:
            r.fail(f"[obstacle {i + 1}] radius = {show(radius)}: must be > 0 (m)")
        rows.append((x, y, radius))
    return check_obstacles("obstacle", rows)


def _disturbance(source: str, table: Any) -> TorqueDisturbance | RandomDisturbance:
    """The ``[disturbance]`` table: a deterministic or a seeded random torque disturbance."""
    known = ("kind", *dict.fromkeys(k for keys in _DISTURBANCE_KIND_KEYS.values() for k in keys))
    dr = TableReader(source, "disturbance", table, known)
    kind = dr.string("kind", "constant", tuple(_DISTURBANCE_KIND_KEYS))
    for key in dr.data:
        if key != "kind" and key not in _DISTURBANCE_KIND_KEYS[kind]:
            dr.fail(
                f"[disturbance] {key} does not apply to kind = {show(kind)} "
                f"(its keys: {', '.join(_DISTURBANCE_KIND_KEYS[kind])})"
            )
    if kind != "random":
        return dr.build_entry(Entry(TorqueDisturbance, _DISTURBANCE_KEYS))
    bound: Any = 1.0
    if dr.has("bound"):
        bound = dr.data["bound"]
        bound = dr.vector("bound", (), 2) if isinstance(bound, list) else dr.number("bound")
    return dr.build(
        RandomDisturbance,
        bound=bound,
        bandwidth=dr.number("bandwidth", 1.0),
        n_components=dr.integer("n_components", 16),
        seed=dr.seed("seed"),
    )


def _arm(source: str, data: Any) -> tuple[Any, Any, Any, float, np.ndarray | None]:
    tab = data if isinstance(data, dict) else {}
    kind = tab.get("type")
    if not isinstance(kind, str) or kind not in _ARM_KEYS:
        raise ScenarioError(
            f"{source}: [arm] type = {show(kind)}: must be one of {', '.join(map(repr, _ARM_KEYS))}"
        )
    r = TableReader(source, "arm", data, (*_ARM_COMMON, *_ARM_KEYS[kind]))
    limits = r.numbers("joint_limits", default=False)
    limits = None if limits is False else limits
    if kind == "planar":
        kwargs = {k: r.numbers(k) for k in ("lengths", "masses")}
        kwargs.update({k: r.numbers(k) for k in ("com", "inertias") if r.data.get(k) is not None})
        arm = r.build(PlanarArm, **kwargs, joint_limits=limits)
    elif kind == "spatial":
        joints = r.data.get("joints")
        if not isinstance(joints, list) or not joints:
            r.fail("[arm] joints is required: one [[arm.joints]] table a joint")
        built = []
        for i, j in enumerate(joints):
            jt = TableReader(source, f"arm.joints[{i}]", j, _JOINT_KEYS)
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


def _parse_manipulator(data: dict[str, Any], source: str) -> Scenario:
    """A mobile manipulator's :class:`Scenario` from parsed TOML content with an ``[arm]`` table.

    Raises
    ------
    ScenarioError
        One line naming ``source``, the table and key, and the rule.
    """
    TableReader(source, "top level", data, (*_ARM_TABLES, *_ARM_STUDY_TABLES))
    pr = TableReader(source, "platform", data.get("platform", {}), _PLATFORM_KEYS)
    model = pr.string("model", "physical", ("physical", "paper"))
    params = _platform_params(pr, None)
    platform = pr.build(Platform, params=params, model=model)
    arm, mount, ar, gravity, joints0 = _arm(source, data.get("arm"))
    terms = {k: ar.numbers(k) for k in ("joint_friction", "joint_coulomb", "joint_coulomb_width")
             if k in ar.data}  # fmt: skip
    payload, known = None, True
    if "payload" in data:
        yr = TableReader(source, "payload", data["payload"], ("mass", "com", "inertia", "known"))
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
    er = TableReader(source, "end_effector", etab, ("type", *keys))
    ee_ref = er.build(cls, **{k: er.numbers(k) for k in keys if k in er.data})

    for table in ("uncertainty", "robust"):  # both read the planar arm's regressor
        if table in data and not isinstance(arm, PlanarArm):
            raise ScenarioError(
                f"{source}: [{table}] needs [arm] type = 'planar' (the whole-body laws' "
                f"regressor is derived for a planar arm; this arm is a {type(arm).__name__})"
            )
    if "uncertainty" in data and "montecarlo" not in data:  # what no controller knows
        plant = _uncertain_plant(source, plant, data["uncertainty"])
    laws: dict[str, Any] = {}
    ctab = data.get("controller", {})
    law_kind = ctab.get("type", "whole_body") if isinstance(ctab, dict) else None
    if not isinstance(law_kind, str) or law_kind not in _ARM_LAW_KEYS:
        raise ScenarioError(
            f"{source}: [controller] type = {show(law_kind)}: must be one of "
            f"{', '.join(map(repr, _ARM_LAW_KEYS))}"
        )
    cr = TableReader(source, "controller", ctab, (*_ARM_LAW_COMMON, *_ARM_LAW_KEYS[law_kind]))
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
            raise ScenarioError(
                f"{source}: [reference] type = {show(rkind)}: must be one of {names}"
            )
        rr = TableReader(source, "reference", rtab, ("type", *REFERENCES[rkind].keys))
        base_ref = rr.build_entry(REFERENCES[rkind])
        law_keys = {k: float(cr.numbers(k)) for k in ("k1", "k2", "ky") if k in cr.data}
        law = cr.build(VelocityGain, **law_keys)
        if "k4" in cr.data:
            kwargs["k4"] = cr.numbers("k4")
        controller = cr.build(DecentralizedTracking, model=model, kinematic=law, **kwargs)
        if "robust" in data or "law" in cr.data:
            laws = robust_laws(source, model, law, data.get("robust", {}))
            controller = laws[cr.string("law", "computed_torque", tuple(laws))]
    else:
        if "robust" in data:
            raise ScenarioError(
                f"{source}: [robust]: the whole-body laws need [controller] type = "
                "'decentralized' (its velocity-gain law steers the platform)"
            )
        if "reference" in data:
            raise ScenarioError(
                f"{source}: [reference] (a platform cart) applies only to [controller] type = "
                "'decentralized'; the whole-body law moves the platform itself"
            )
        if "weights" in cr.data:
            kwargs["weights"] = cr.numbers("weights")
        controller = cr.build(WholeBodyIOL, model=model, **kwargs)
    reference = WholeBodyReference(ee_ref, base_ref)

    ir = TableReader(source, "initial", data.get("initial", {}), ("q", "V"))
    poses = ir.starts("q", (0.0, 0.0, 0.0))
    V = ir.vector("V", (0.0, 0.0), 2)
    batch = isinstance(poses[0], tuple)
    if batch:
        q0: Any = tuple((*p, *joints0.tolist()) for p in poses)
    else:
        q0 = (*poses, *joints0.tolist())
    V0 = (*V, *([0.0] * plant.n_joints))

    sr = TableReader(source, "simulation", data.get("simulation", {}), _ARM_SIM_KEYS)
    sim: dict[str, Any] = {
        "t_final": sr.number("t_final", 10.0),
        "dt": sr.number("dt", 2e-3),
        "method": sr.string("method", "rk4", ("rk4",)),
        "output_every": sr.integer("output_every", 1),
    }
    if sr.has("control_period"):
        sim["control_period"] = sr.number("control_period")
    _sampling(source, data, sr, sim, plant.n_q, plant.n_nu, None)
    if sim["output_every"] < 1:
        sr.fail(f"[simulation] output_every = {show(sim['output_every'])}: must be >= 1")
    try:
        check_timing(reference, sim["t_final"], sim["dt"], sim.get("control_period"))
    except ValueError as exc:
        sr.fail(f"[simulation] {exc}")
    return Scenario(plant, controller, reference, q0, V0, sim, source, data, laws=laws)


def _uncertain_plant(source: str, plant: MobileManipulator, table: Any) -> DisturbedManipulator:
    r"""``plant`` with a manipulator file's ``[uncertainty]`` (the module docstring).

    The links and the payload shift the regressor parameters of the reduced dynamics
    (:func:`~nonholo.manipulator.robust.parameters`: each link's mass, first moment and inertia
    about its joint times ``link_scale``; a point mass :math:`m_L` at the tool adds
    :math:`(m_L, m_L l, m_L l^2)` to the last link's); the actuator terms are the core's own plant
    terms, so the plant keeps its compiled form: :math:`\tau_\mathrm{applied} =
    \mathrm{clip}(\tau, -\tau_\max, \tau_\max) + a\sin(2\pi f t)`, the wheels' limit an
    :class:`~nonholo.models.Actuator`, the joints' ``joint_torque_limit``, the sinusoid a
    :class:`~nonholo.models.TorqueDisturbance` on the wheels and one on the first two joints.
    """
    from nonholo.manipulator import robust as R

    r = TableReader(source, "uncertainty", table, _ARM_UNCERTAINTY_KEYS)
    theta = R.parameters(plant)
    scale = r.nonnegative("link_scale", 1.0)
    if scale <= 0:
        r.fail(f"[uncertainty] link_scale = {scale}: must be > 0")
    n, nn = plant.n_joints, plant.n_nu
    for i in range(n):  # mass, first moment and inertia about the joint all scale together
        theta[2 + 3 * i : 5 + 3 * i] *= scale
    m_L, length = r.nonnegative("payload_mass", 0.0), float(plant.arm.lengths[-1])
    theta[-5:-2] += (m_L, m_L * length, m_L * length**2)
    theta[-2] = r.nonnegative("friction", float(theta[-2]))
    theta[-1] = r.nonnegative("coulomb", float(theta[-1]))
    true = R.with_parameters(plant, theta)
    limits = r.nonnegative("torque_limits", None, nn)
    amplitude = r.nonnegative("disturbance", None, nn)
    frequency = r.nonnegative("disturbance_frequency", 1.0)
    kw: dict[str, Any] = {}
    if limits is not None:
        if np.any(limits <= 0):
            r.fail(f"[uncertainty] torque_limits = {show(limits)}: must be > 0 (N m)")
        if limits[0] != limits[1]:
            r.fail(
                f"[uncertainty] torque_limits = {show(limits)}: the two wheels' motors share "
                "one limit (the first two numbers must be equal)"
            )
        kw["actuator"] = Actuator(torque_limit=float(limits[0]))
        kw["joint_torque_limit"] = limits[2:]
    if amplitude is not None:
        if frequency <= 0:
            r.fail(f"[uncertainty] disturbance_frequency = {show(frequency)}: must be > 0")
        if np.any(amplitude[4:] != 0):
            r.fail(
                f"[uncertainty] disturbance = {show(amplitude)}: the joint disturbance acts "
                "on the first two joints only; the others must be 0"
            )
        joints = np.zeros(2)
        joints[: min(2, n)] = amplitude[2 : 2 + min(2, n)]
        kw["wheel_disturbance"] = TorqueDisturbance("sinusoid", amplitude[:2], frequency)
        kw["joint_disturbance"] = TorqueDisturbance("sinusoid", joints, frequency)
    if "joint_torque_limit" not in kw and isinstance(plant, DisturbedManipulator):
        kw["joint_torque_limit"] = plant.joint_torque_limit  # [arm] joint_torque_limit
    # the regressor holds the links and the wheels' friction; the rest of the plant is kept:
    # its [payload] (the uncertainty's payload_mass comes on top) and its joints' friction
    return DisturbedManipulator(
        true.platform, true.arm, mount=true.mount, gravity=true.gravity, payload=plant.payload,
        joint_friction=plant.joint_friction, joint_coulomb=plant.joint_coulomb,
        joint_coulomb_width=plant.joint_coulomb_width, **kw,
    )  # fmt: skip


def robust_laws(
    source: str, model: MobileManipulator, kinematic: Any, table: Any
) -> dict[str, Any]:
    """The whole-body laws of :data:`~nonholo.manipulator.robust.ROBUST_LAWS` by name.

    Each holds ``model`` (what the controller believes) and steers the platform with the
    velocity-gain law ``kinematic``; ``table`` is the ``[robust]`` table (module docstring).

    Raises
    ------
    ScenarioError
        Naming the file, the ``[robust]`` key and the rule.
    """
    from nonholo.manipulator import robust as R

    r = TableReader(source, "robust", table, tuple(k for k, _ in _ROBUST_DEFAULTS))
    g = {k: r.nonnegative(k, d) for k, d in _ROBUST_DEFAULTS}
    delta = R.declared_parameter_bound(
        model, g["relative"], g["payload_mass"], 0.0, g["friction"], g["coulomb"]
    )
    common = {"kinematic": kinematic, "lam": g["lam"], "kv": g["kv"]}
    bounded = {"parameter_bound": delta, "disturbance_bound": g["disturbance_bound"]}
    try:
        return {
            "computed_torque": R.ComputedTorque(model, **common),
            "robust_damping": R.RobustDampingWholeBody(
                model, **common, **bounded, kappa=g["kappa"]
            ),
            "sliding_mode": R.SlidingModeWholeBody(
                model, **common, **bounded, eta=g["eta"], epsilon=g["epsilon"]
            ),
            "adaptive": R.AdaptiveWholeBody(model, **common, adaptation_gains=g["adaptation_gain"]),
            "neural": R.NeuralWholeBody(
                model, **common, learning_rate=g["learning_rate"],
                n_centres=int(g["n_centres"]), width=g["width"],
            ),
        }  # fmt: skip
    except ValueError as exc:
        raise ScenarioError(f"{source}: [robust] {exc}") from None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Raises
    ------
    ScenarioError
        If the file is missing, not valid TOML, or breaks a rule (one line naming the key).
    """
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(data, str(path))
