"""The mobile manipulator: an arm on the nonholonomic platform.

Model (:class:`MobileManipulator`, :class:`PlanarArm`, :class:`SpatialArm`), whole-body
kinematics and recursive dynamics, end-effector controllers, the closed loop, results, plots
and scenario files. See ``docs/manipulator.md``.
"""

from nonholo.manipulator.arm import Joint, Payload, PlanarArm, SpatialArm
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.nonideal import DisturbedManipulator

__all__ = ["DisturbedManipulator", "Joint", "MobileManipulator", "Payload", "PlanarArm", "SpatialArm"]
