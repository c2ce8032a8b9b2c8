"""The controller interface every law in nonholo implements.

Two levels, matching the paper's Fig. 2:

* :class:`KinematicController` maps the configuration and the reference to a velocity command
  ``V_c = (v_c, w_c)``. It drives a :class:`~nonholo.models.KinematicPlatform` directly, or sits
  inside a torque controller. It also gives the exact time derivative of ``V_c`` along the
  motion, which backstepping needs.
* :class:`TorqueController` maps ``(t, q, V, z, ref)`` to wheel torques. ``z`` is the
  controller's own state (adaptive estimates, network weights, integrators): it is an array the
  simulator integrates next to the plant's, never hidden memory, so every controller is a pure
  function and any integrator can call it. ``n_states = 0`` for static laws.

Controllers are frozen dataclasses; every method accepts a leading batch axis.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from nonholo._validation import controller_expected, show
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample
from nonholo.tracking import tracking_error

__all__ = ["KinematicController", "TorqueController", "TorqueOutput", "check_parts"]


@dataclass(frozen=True, eq=False)
class TorqueOutput:
    """What a torque controller returns at one instant.

    Attributes
    ----------
    tau : ndarray, shape (..., 2)
        Wheel torques (N m).
    V_c : ndarray, shape (..., 2)
        The velocity the torque loop is steering towards (for open-loop torques, the measured V).
    z_dot : ndarray, shape (..., n_states)
        Rate of the controller state.
    """

    tau: np.ndarray
    V_c: np.ndarray
    z_dot: np.ndarray


class KinematicController(ABC):
    """Velocity-level law: ``V_c = k(t, q, ref)``."""

    @abstractmethod
    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """Velocity command ``V_c``, shape (..., 2).

        Parameters
        ----------
        t : float
            Time (s).
        q : ndarray, shape (..., 3)
            Measured configuration.
        ref : RefSample
            The reference at ``t``.
        com_offset : float or ndarray
            The robot's tracked-point offset (m), which the law may need to form its errors.
        """

    @abstractmethod
    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(V_c, dV_c/dt)`` along the motion with measured velocity ``V``; each (..., 2).

        The derivative is exact (chain rule through the error dynamics), not a finite
        difference.
        """

    def errors(self, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray) -> np.ndarray:
        """Tracking error of Eq. (12) between the axle midpoints of robot and reference cart.

        Shape (..., 3). At the axle midpoints Eq. (13) is exact for any ``com_offset``
        (NOTES.md item 5); a law that measures its errors elsewhere overrides this.
        """
        return tracking_error(q, ref.q_r, com_offset, 0.0)

    def lyapunov(self, e: np.ndarray) -> np.ndarray | None:
        """The law's Lyapunov function of the tracking error, or ``None`` if it has none."""
        return None

    def lyapunov_rate(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray | None:
        """Derivative of :meth:`lyapunov` for an error rate ``e_dot``, or ``None``."""
        return None


class TorqueController(ABC):
    """Torque-level law: ``tau, V_c, z_dot = k(t, q, V, z, ref)``."""

    #: Dimension of the controller state ``z``.
    n_states: int = 0

    # A torque controller that follows a velocity law exposes it as ``kinematic`` (a dataclass
    # field of the subclass), so results can report that law's Lyapunov function.

    def initial_state(self, batch: int | None) -> np.ndarray:
        """Initial controller state, shape (batch, n_states) or (n_states,)."""
        shape = (self.n_states,) if batch is None else (batch, self.n_states)
        return np.zeros(shape)

    @abstractmethod
    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Torques, the followed velocity command and the controller-state rate.

        Parameters
        ----------
        t : float
            Time (s).
        q : ndarray, shape (..., 3)
        V : ndarray, shape (..., 2)
            Measured configuration and velocity.
        z : ndarray, shape (..., n_states)
            Controller state.
        ref : RefSample
            The reference at ``t``.
        """


def check_parts(kinematic: object, model: object) -> None:
    """Check the velocity law and the model a torque controller is built from.

    Every torque controller that backsteps a velocity law (``Backstepping``,
    ``AdaptiveBackstepping``, ``NeuralCompensator``, ``RobustDamping``, ``SlidingMode``) calls
    this first in ``__post_init__``.

    Parameters
    ----------
    kinematic : object
        Must be a :class:`KinematicController`.
    model : object
        Must be a :class:`~nonholo.models.Platform`.

    Raises
    ------
    ValueError
        Naming the field and its value when either is of the wrong kind.

    Examples
    --------
    >>> import nonholo as nh
    >>> check_parts(nh.controllers.VelocityGain(), nh.Platform(nh.PlatformParams()))
    >>> check_parts(nh.controllers.VelocityGain(), "plant")
    Traceback (most recent call last):
    ...
    ValueError: model = 'plant': must be a nonholo.Platform
    """
    if isinstance(kinematic, str):  # a law's name, as a scenario file spells it
        raise ValueError(controller_expected(kinematic, "velocity", name="kinematic"))
    if not isinstance(kinematic, KinematicController):
        raise ValueError(
            f"kinematic = {show(kinematic)}: must be a KinematicController "
            "(e.g. nonholo.controllers.VelocityGain)"
        )
    if not isinstance(model, Platform):
        raise ValueError(f"model = {show(model)}: must be a nonholo.Platform")
