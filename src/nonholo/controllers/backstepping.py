r"""Backstepping torque loop that makes the dynamic platform follow a velocity law (Fig. 2).

Inputs
    measured ``q``, ``V``; the reference sample.
Outputs
    wheel torques ``tau``; the followed command ``V_c``.
Parameters
    the kinematic law, the controller's own platform model, ``k4 > 0`` (1/s).

.. math::
    \tau = \bar B^{-1}\big(\bar M(\dot V_c + k_4 (V_c - V)) + \bar C V + \bar F\big)

with :math:`\bar M, \bar C, \bar F, \bar B` of Eq. (8) taken from ``model``. When ``model``
equals the plant, the velocity error obeys :math:`\dot{\tilde V} = -k_4 \tilde V`
(:math:`\tilde V = V_c - V`) exactly. :math:`\dot V_c` is the exact derivative of the
kinematic law along the motion (the law's :meth:`command_rate`, through Eq. (13) with the
measured V and :math:`\dot V_r`); no finite differences. With a ``model`` whose parameters
differ from the plant's, this simulates parameter mismatch.

References
----------
.. [1] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot: backstepping
   kinematics into dynamics", J. Robotic Systems 14(3), 1997, pp. 149-163.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import as_param, check_param
from nonholo.controllers.base import (
    KinematicController,
    TorqueController,
    TorqueOutput,
    check_parts,
)
from nonholo.kernels.builder import Builder, compiled_method, copy2
from nonholo.kernels.jit import kernel
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample

__all__ = ["Backstepping"]


@dataclass(frozen=True, eq=False)
class Backstepping(TorqueController):
    """Computed-torque backstepping of a kinematic law onto the dynamic platform.

    Parameters
    ----------
    kinematic : KinematicController
        The velocity law to follow (e.g. :class:`~nonholo.controllers.VelocityGain`).
    model : Platform
        The controller's model of the plant (may differ from the plant: mismatch).
    k4 : float or ndarray
        Velocity-error gain (1/s), > 0.

    Examples
    --------
    >>> import nonholo as nh
    >>> plant = nh.Platform(nh.PlatformParams())
    >>> ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=plant, k4=10.0)
    >>> ctrl.n_states
    0
    """

    kinematic: KinematicController
    model: Platform
    k4: float | np.ndarray = 10.0

    def __post_init__(self) -> None:
        check_parts(self.kinematic, self.model)
        k4 = as_param("k4", self.k4)
        check_param("k4", k4, lambda a: a > 0, "must be > 0")
        object.__setattr__(self, "k4", k4)

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Torques that make ``V`` converge to the kinematic law's ``V_c``."""
        V_c, V_c_dot = self.kinematic.command_rate(t, q, V, ref, self.model.com_offset)
        k4 = np.asarray(self.k4)[..., None]
        tau = self.model.inverse_dynamics(q, V, V_c_dot + k4 * (V_c - V))
        return TorqueOutput(tau, V_c, np.zeros((*tau.shape[:-1], 0)))

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> Backstepping:
        """Backstepping of a random velocity-gain law on a random model, for the form tests."""
        from nonholo.controllers.velocity_gain import VelocityGain

        return cls(VelocityGain.example(rng, n), Platform.example(rng, n), rng.uniform(2, 20, n))

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``.

        None when the velocity law or the model has no compiled form (the numpy path runs).
        """
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        inverse = compiled_method(self.model, "compile_inverse_dynamics", "inverse_dynamics")
        if rate is None or inverse is None:
            return None
        emit_rate = rate(b, self.model.com_offset)
        emit_inverse = inverse(b)
        k4 = b.params(self.k4)
        s = b.scratch(4)  # V_c, then V_c_dot overwritten by the commanded acceleration

        def emit(t: str, x: int, ref: int, out: int) -> None:
            emit_rate(t, x, x + 3, ref, s)
            b.call(_acceleration, x + 3, s, k4)
            emit_inverse(x, x + 3, s + 2, out)
            b.call(copy2, s, out + 2)

        return emit


@kernel
def _acceleration(W, j, V, s, k4):
    """``V_c_dot + k4 (V_c - V)`` into rows ``s + 2, s + 3`` (V_c at ``s``, V_c_dot at ``s + 2``)."""
    W[s + 2, j] = W[s + 2, j] + W[k4, j] * (W[s, j] - W[V, j])
    W[s + 3, j] = W[s + 3, j] + W[k4, j] * (W[s + 1, j] - W[V + 1, j])
