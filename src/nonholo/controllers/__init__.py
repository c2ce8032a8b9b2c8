"""Controllers: what the robot is told."""

from nonholo.controllers.adaptive import AdaptiveBackstepping
from nonholo.controllers.backstepping import Backstepping
from nonholo.controllers.base import KinematicController, TorqueController, TorqueOutput
from nonholo.controllers.io_linearisation import IOLinearisation
from nonholo.controllers.linear import (
    GainSchedule,
    HInfDesign,
    HInfTracking,
    LQRTracking,
    hinf_design,
    hinf_plant,
    linearised_error_dynamics,
    lqr_gain,
)
from nonholo.controllers.mppi import MPPI
from nonholo.controllers.mppi_torque import MPPITorque
from nonholo.controllers.neural import NeuralCompensator
from nonholo.controllers.open_loop import ConstantTorque, ConstantVelocity
from nonholo.controllers.path_following import PathFollowing
from nonholo.controllers.polar import PolarPosture
from nonholo.controllers.pure_pursuit import PurePursuit
from nonholo.controllers.robust_damping import RobustDamping, uncertainty_bound
from nonholo.controllers.samson import SamsonTimeVarying
from nonholo.controllers.sliding_mode import SlidingMode
from nonholo.controllers.velocity_gain import VelocityGain

__all__ = [
    "MPPI",
    "AdaptiveBackstepping",
    "Backstepping",
    "ConstantTorque",
    "ConstantVelocity",
    "GainSchedule",
    "HInfDesign",
    "HInfTracking",
    "IOLinearisation",
    "KinematicController",
    "LQRTracking",
    "MPPITorque",
    "NeuralCompensator",
    "PathFollowing",
    "PolarPosture",
    "PurePursuit",
    "RobustDamping",
    "SamsonTimeVarying",
    "SlidingMode",
    "TorqueController",
    "TorqueOutput",
    "VelocityGain",
    "hinf_design",
    "hinf_plant",
    "linearised_error_dynamics",
    "lqr_gain",
    "uncertainty_bound",
]
