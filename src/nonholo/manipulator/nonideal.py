r"""Actuator and disturbance terms of the mobile manipulator: explicit plant terms.

:class:`DisturbedManipulator` is a :class:`~nonholo.manipulator.MobileManipulator` whose
wheels receive ``actuator(tau_w, phi_dot) + d_w(t)`` (the platform's terms of
:mod:`nonholo.models.disturbance`, unchanged) and whose joints receive
``clip(tau_a, -limit, limit) + d_a(t)``: the controller commands ``tau`` and knows nothing of
either. Friction (wheels and joints) and a payload are parameters of the model itself
(:class:`~nonholo.manipulator.MobileManipulator`), so a controller's model may differ from the
plant in them (parameter mismatch, an unknown payload).

Inputs
    commanded ``tau = (tau_R, tau_L, tau_1 .. tau_n)`` (N m); the plant's wheel speeds.
Outputs
    applied torques (N m), shape (..., 2 + n).
Parameters
    ``wheel_disturbance`` (:class:`~nonholo.models.TorqueDisturbance` or
    :class:`~nonholo.models.RandomDisturbance`), ``actuator``
    (:class:`~nonholo.models.Actuator`, the wheel motors), ``joint_torque_limit`` (N m, one or
    n values), ``joint_disturbance`` (a wheel-torque disturbance class whose two channels act
    on the first two joints; an arm of one joint takes the first channel only).

As on the platform, saturation comes first, then the disturbance: the disturbance stands for
torques that do not pass through the motors.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.kernels.builder import Builder, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.manipulator import _kernel
from nonholo.manipulator.model import MobileManipulator
from nonholo.models.actuator import Actuator
from nonholo.models.disturbance import RandomDisturbance, TorqueDisturbance

__all__ = ["DisturbedManipulator"]


@dataclass(frozen=True, eq=False)
class DisturbedManipulator(MobileManipulator):
    """A MobileManipulator with actuator limits and torque disturbances on wheels and joints.

    Parameters
    ----------
    platform, arm, mount, gravity, payload, joint_friction, joint_coulomb, joint_coulomb_width :
        As for :class:`~nonholo.manipulator.MobileManipulator`.
    wheel_disturbance : TorqueDisturbance or RandomDisturbance, optional
    actuator : Actuator, optional
        The wheel motors' torque saturation and torque-speed envelope.
    joint_torque_limit : float or sequence of n floats
        ``|tau_i| <= limit_i`` at the joints (N m), > 0 [inf].
    joint_disturbance : TorqueDisturbance or RandomDisturbance, optional
        Its two channels on joints 1 and 2.

    Examples
    --------
    >>> import nonholo as nh
    >>> from nonholo.manipulator import PlanarArm
    >>> mm = DisturbedManipulator(nh.Platform(nh.PlatformParams()), PlanarArm(),
    ...                           joint_torque_limit=1.0)
    >>> mm.applied_torque(0.0, np.zeros(5), np.zeros(4), np.array([0.5, 0.5, 3.0, -0.2]))
    array([ 0.5,  0.5,  1. , -0.2])
    """

    wheel_disturbance: TorqueDisturbance | RandomDisturbance | None = None
    actuator: Actuator | None = None
    joint_torque_limit: Any = np.inf
    joint_disturbance: TorqueDisturbance | RandomDisturbance | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("wheel_disturbance", "joint_disturbance"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, TorqueDisturbance | RandomDisturbance):
                raise ValueError(
                    f"{name} = {show(value)}: must be a TorqueDisturbance, a RandomDisturbance "
                    "or None"
                )
        if self.actuator is not None and not isinstance(self.actuator, Actuator):
            raise ValueError(f"actuator = {show(self.actuator)}: must be an Actuator or None")
        n = self.n_joints
        try:
            lim = np.broadcast_to(np.array(self.joint_torque_limit, dtype=float), (n,)).copy()
        except (TypeError, ValueError):
            raise ValueError(
                f"joint_torque_limit = {show(self.joint_torque_limit)}: must be one number or "
                f"{n} numbers > 0 (N m)"
            ) from None
        if np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ValueError(
                f"joint_torque_limit = {show(self.joint_torque_limit)}: must be > 0 (N m)"
            )
        lim.setflags(write=False)
        object.__setattr__(self, "joint_torque_limit", lim)

    def applied_torque(self, t: Any, q: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Torques reaching wheels and joints (module docstring), shape (..., 2 + n)."""
        del q
        tau = np.asarray(tau, dtype=float)
        nu = np.asarray(nu, dtype=float)
        wheels = tau[..., :2]
        if self.actuator is not None:
            wheels = self.actuator(wheels, self.platform.wheel_speeds(nu[..., :2]))
        if self.wheel_disturbance is not None:
            wheels = wheels + self.wheel_disturbance(t)
        joints = np.clip(tau[..., 2:], -self.joint_torque_limit, self.joint_torque_limit)
        if self.joint_disturbance is not None:
            m = min(2, self.n_joints)
            d = np.asarray(self.joint_disturbance(t), dtype=float)[..., :m]
            joints = joints.copy()
            joints[..., :m] = joints[..., :m] + d
        shape = np.broadcast_shapes(wheels.shape[:-1], joints.shape[:-1])
        return np.concatenate(
            [np.broadcast_to(wheels, (*shape, 2)), np.broadcast_to(joints, (*shape, self.n_joints))],
            axis=-1,
        )

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> DisturbedManipulator:  # type: ignore[override]
        """A random manipulator (:meth:`MobileManipulator.example`) with random terms."""
        base = MobileManipulator.example(rng, n)
        kw = {f.name: getattr(base, f.name) for f in fields(MobileManipulator)}

        def disturbance() -> Any:
            kind = rng.integers(3)
            if kind == 0:
                return TorqueDisturbance.example(rng, 1)
            return RandomDisturbance.example(rng, 1) if kind == 1 else None

        return cls(
            **kw,
            wheel_disturbance=disturbance(),
            actuator=Actuator.example(rng, 1) if rng.random() < 0.7 else None,
            joint_torque_limit=rng.uniform(0.5, 4, base.n_joints),
            joint_disturbance=disturbance(),
        )

    def compile_applied_torque(self, b: Builder) -> Any:
        """Compiled twin of :meth:`applied_torque`: ``emit(t, x, u, out)`` (2 + n rows).

        None when a term has no compiled form (the numpy loop runs).
        """
        nq, n = self.n_q, self.n_joints
        limit = wheel = joint = None
        if self.actuator is not None:
            make = compiled_method(self.actuator, "compile_limit", "__call__", "torque_bounds")
            if make is None:
                return None
            limit = make(b)
        for name in ("wheel_disturbance", "joint_disturbance"):
            value = getattr(self, name)
            if value is not None:
                make = compiled_method(value, "compile_torque", "__call__")
                if make is None:
                    return None
                if name == "wheel_disturbance":
                    wheel = make(b)
                else:
                    joint = make(b)
        p = self.platform.params
        wp = b.params(p.wheel_radius, p.half_track)
        lim = b.params(*self.joint_torque_limit)
        phi, d = b.scratch(2), b.scratch(2)
        m = min(2, n)

        def emit(t: str, x: Any, u: Any, out: Any) -> None:
            if limit is None:
                b.call(_kernel.copy, u, out, 2)
            else:
                b.call(_wheel_speeds, x + nq, wp, phi)
                limit(u, phi, out)
            if wheel is not None:
                wheel(t, d)
                b.call(_kernel.add, out, d, 2, out)
            b.call(_clip_joints, u + 2, lim, n, out + 2)
            if joint is not None:
                joint(t, d)
                b.call(_kernel.add, out + 2, d, m, out + 2)

        return emit


@kernel
def _wheel_speeds(W, j, V, p, out):
    """``Platform.wheel_speeds`` of the base velocity at ``V``: ``((v + R w) / rho, (v - R w) / rho)``."""
    v, w, rho, R = W[V, j], W[V + 1, j], W[p, j], W[p + 1, j]
    W[out, j], W[out + 1, j] = (v + R * w) / rho, (v - R * w) / rho


@kernel
def _clip_joints(W, j, tau, lim, n, out):
    """``clip(tau_a, -limit, limit)`` over the n joints."""
    for k in range(n):
        x, hi = W[tau + k, j], W[lim + k, j]
        W[out + k, j] = min(max(x, -hi), hi)
