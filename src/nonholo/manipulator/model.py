r"""The mobile manipulator: an arm of n revolute joints on the differential-drive platform.

States
    ``q = (x, y, theta, q_1 .. q_n)``: the platform's centre of mass and heading (the
    ``"physical"`` platform model, :class:`~nonholo.models.Platform`), then the joint angles.
    ``nu = (v, w, q_dot_1 .. q_dot_n)``: reduced velocities (the platform's V of Eq. (6) and the
    joint rates).
Inputs
    ``tau = (tau_1, tau_2, tau_arm_1 .. tau_arm_n)``: right and left wheel torques, then joint
    torques (N m).
Parameters
    the :class:`~nonholo.models.Platform`, the arm (:class:`~nonholo.manipulator.PlanarArm` or
    :class:`~nonholo.manipulator.SpatialArm`), the mount placement, gravity.

The constrained Lagrange equations of the whole body extend Eq. (1)-(2) of the paper,

.. math::
    M(q)\ddot q + h(q,\dot q) + F = E\tau - A(q)^T\lambda,\qquad A(q)\dot q = 0,

with :math:`h = C\dot q + g` from the recursive Newton–Euler algorithm
(:mod:`nonholo.manipulator.dynamics`), :math:`A = [-\sin\theta, \cos\theta, -d, 0]` (the
platform's constraint, the joints are free), :math:`E = \mathrm{blockdiag}(E_p(q), I_n)`, and
the extended null space :math:`\tilde S = \mathrm{blockdiag}(S(q), I_n)` of :math:`A`. With
:math:`\dot q = \tilde S\nu` the reduced form (Eq. (7)-(9) extended, Yamamoto and Yun) is

.. math::
    \tilde S^T M\tilde S\,\dot\nu + \tilde S^T(M\dot{\tilde S}\nu + h) + \tilde F
    = \tilde S^T E\,\tau = \mathrm{blockdiag}(\bar B, I_n)\,\tau.

Its off-diagonal blocks are the dynamic interaction: the arm's reaction on the platform (rows
of v, w) and the platform's acceleration acting on the arm (rows of the joints). Gravity acts
along world -z; it does no work on (x, y, theta) and enters only the joint rows.

References
----------
.. [1] Y. Yamamoto and X. Yun, "Coordinating locomotion and manipulation of a mobile
   manipulator", IEEE Trans. Automatic Control 39(6), 1994, pp. 1326-1332.
.. [2] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Eq. (1)-(9).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.kernels.builder import Builder
from nonholo.manipulator import _kernel
from nonholo.manipulator.arm import Arm, Payload, PlanarArm, carrying, rotation_rpy
from nonholo.manipulator.dynamics import (
    end_effector_acceleration,
    inverse_dynamics,
    mass_matrix_columns,
)
from nonholo.manipulator.kinematics import Frames, frames, jacobian_q
from nonholo.models.platform import Platform

__all__ = ["MobileManipulator"]

#: Per builder, the models whose compiled forms share one geometry and one frames block
#: (:meth:`MobileManipulator.share_frames`): ``{id(model): slot}``, a slot holding the models
#: and, once packed, ``(g, f, frames_emitter)``.
_SHARED: weakref.WeakKeyDictionary[Builder, dict[int, dict[str, Any]]] = (
    weakref.WeakKeyDictionary()
)

GRAVITY = 9.81


def _mount(value: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"mount = {show(value)}: must be (x, y, yaw) or (x, y, z, roll, pitch, yaw)"
        ) from None
    if arr.shape == (3,):
        arr = np.array([arr[0], arr[1], 0.0, 0.0, 0.0, arr[2]])
    if arr.shape != (6,):
        raise ValueError(f"mount = {show(value)}: must be (x, y, yaw) or (x, y, z, roll, pitch, yaw)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"mount = {show(value)}: must be finite")
    return arr, rotation_rpy(arr[3:]), arr[:3].copy()


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.linalg.solve(A, b[..., None])[..., 0]


@dataclass(frozen=True, eq=False)
class MobileManipulator:
    r"""An arm on the nonholonomic platform, with whole-body reduced dynamics.

    Parameters
    ----------
    platform : Platform
        The base; its ``"physical"`` model (centre of mass at the tracked point) and scalar
        parameters (one robot description for the whole batch).
    arm : PlanarArm or SpatialArm
    mount : sequence of 3 or 6 floats
        Placement of the arm's base in the platform frame: ``(x, y, yaw)`` or
        ``(x, y, z, roll, pitch, yaw)`` (m, rad). A planar arm needs roll = pitch = 0.
    gravity : float
        ``g`` (m/s^2) along world -z, >= 0 (it does no work on a planar arm).
    payload : Payload, optional
        A load at the end effector, added to the last link (:func:`~nonholo.manipulator.arm.carrying`).
        A controller whose model has another payload (or none) does not know it.
    joint_friction, joint_coulomb : float or sequence of n floats
        Viscous (N m s/rad) and Coulomb (N m) friction at each joint, >= 0: joint i's net
        torque is ``tau_i - f_i q_dot_i - c_i tanh(q_dot_i / joint_coulomb_width)``, the
        platform's wheel friction law (Eq. (8)) applied to the joints.
    joint_coulomb_width : float
        Speed scale of the tanh (rad/s), > 0.

    Raises
    ------
    ValueError
        Naming the argument and the rule.

    Examples
    --------
    >>> import numpy as np
    >>> import nonholo as nh
    >>> mm = nh.MobileManipulator(nh.Platform(nh.PlatformParams()), nh.PlanarArm(), (0.2, 0, 0))
    >>> mm.n_q, mm.n_nu
    (5, 4)
    >>> np.round(mm.ee_position(np.zeros(5)), 6)
    array([1.1, 0. , 0. ])
    """

    platform: Platform
    arm: Arm
    mount: Any = (0.0, 0.0, 0.0)
    gravity: float = GRAVITY
    payload: Payload | None = None
    joint_friction: Any = 0.0
    joint_coulomb: Any = 0.0
    joint_coulomb_width: float = 0.1

    def __post_init__(self) -> None:
        if not isinstance(self.platform, Platform):
            raise ValueError(f"platform = {show(self.platform)}: must be a nonholo.Platform")
        if self.platform.model != "physical":
            raise ValueError(
                f"platform.model = {show(self.platform.model)}: the manipulator builds on the "
                "'physical' model (centre of mass at the tracked point)"
            )
        if self.platform.params.batch_size is not None:
            raise ValueError(
                "platform.params: per-robot parameter arrays are not supported under an arm; "
                "give scalar parameters, and for robots that differ a "
                "nonholo.manipulator.batch.ManipulatorBatch of one MobileManipulator each"
            )
        if not isinstance(self.arm, Arm):
            raise ValueError(f"arm = {show(self.arm)}: must be a PlanarArm or a SpatialArm")
        mount, R_BM, p_BM = _mount(self.mount)
        if isinstance(self.arm, PlanarArm) and (mount[3] != 0 or mount[4] != 0):
            raise ValueError(
                f"mount = {show(mount.tolist())}: a planar arm moves in the platform's plane, so its "
                "mount's roll and pitch must be 0"
            )
        g = self.gravity
        if isinstance(g, bool) or not isinstance(g, int | float) or not np.isfinite(g) or g < 0:
            raise ValueError(f"gravity = {show(g)}: must be a finite number >= 0")
        object.__setattr__(self, "gravity", float(g))
        mount.setflags(write=False)
        object.__setattr__(self, "mount", mount)
        object.__setattr__(self, "_R_BM", R_BM)
        object.__setattr__(self, "_p_BM", p_BM)
        if self.payload is not None and not isinstance(self.payload, Payload):
            raise ValueError(f"payload = {show(self.payload)}: must be a manipulator.Payload or None")
        n = self.arm.n_joints
        for name in ("joint_friction", "joint_coulomb"):
            value = self._joint_vector(name, getattr(self, name), n)
            object.__setattr__(self, name, value)
        w = self.joint_coulomb_width
        if isinstance(w, bool) or not isinstance(w, int | float) or not np.isfinite(w) or w <= 0:
            raise ValueError(f"joint_coulomb_width = {show(w)}: must be a finite number > 0 (rad/s)")
        object.__setattr__(self, "joint_coulomb_width", float(w))
        # the links as the dynamics sees them: the last one with the payload
        object.__setattr__(self, "_links", carrying(self.arm, self.payload))
        p = self.platform.params
        object.__setattr__(self, "_dyn", (float(p.mass), float(p.inertia), self._links.masses))

    @staticmethod
    def _joint_vector(name: str, value: Any, n: int) -> np.ndarray:
        try:
            arr = np.broadcast_to(np.array(value, dtype=float), (n,)).copy()
        except (TypeError, ValueError):
            raise ValueError(f"{name} = {show(value)}: must be one number or {n} numbers >= 0") from None
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"{name} = {show(value)}: must be finite and >= 0")
        arr.setflags(write=False)
        return arr

    # ------------------------------------------------------------------ sizes
    @property
    def n_joints(self) -> int:
        """Arm joints ``n``."""
        return self.arm.n_joints

    @property
    def n_q(self) -> int:
        """Generalised coordinates, ``3 + n``."""
        return 3 + self.arm.n_joints

    @property
    def n_nu(self) -> int:
        """Reduced velocities, ``2 + n``."""
        return 2 + self.arm.n_joints

    @property
    def task_dim(self) -> int:
        """End-effector coordinates tracked: 2 (planar arm) or 3 (spatial arm)."""
        return self.arm.task_dim

    @property
    def com_offset(self) -> float:
        """The platform's ``d`` (m): axle midpoint to centre of mass."""
        return float(self.platform.params.com_offset)

    @property
    def batch_size(self) -> None:
        """Always None: the description is shared by every robot of a batch."""
        return None

    # ------------------------------------------------------------------ kinematics
    def frames(self, q: np.ndarray) -> Frames:
        """World placements of every frame of the chain (see :func:`kinematics.frames`)."""
        return frames(self._links, self._R_BM, self._p_BM, np.asarray(q, dtype=float))

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector point ``p_WE`` (m), shape (..., 3)."""
        return self.frames(q).p_E

    def ee_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector orientation ``R_WE`` (..., 3, 3) and position ``p_WE`` (..., 3)."""
        f = self.frames(q)
        return f.R[..., -1, :, :], f.p_E

    def arm_points(self, q: np.ndarray) -> np.ndarray:
        """World points of the mount, every joint and the end effector, shape (..., n + 2, 3).

        Joint 0 coincides with the mount unless the first joint has an offset.
        """
        f = self.frames(q)
        return np.concatenate([f.p_M[..., None, :], f.o, f.p_E[..., None, :]], axis=-2)

    def null_space(self, q: np.ndarray) -> np.ndarray:
        r"""Extended null space :math:`\tilde S(q) = \mathrm{blockdiag}(S(q), I_n)`, (..., 3+n, 2+n)."""
        q = np.asarray(q, dtype=float)
        n = self.n_joints
        out = np.zeros((*q.shape[:-1], 3 + n, 2 + n))
        out[..., :3, :2] = self.platform.null_space(q[..., :3])
        out[..., 3:, 2:] = np.eye(n)
        return out

    def null_space_rate(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        r""":math:`\dot{\tilde S}` along :math:`\dot q = \tilde S\nu`, shape (..., 3+n, 2+n)."""
        q, nu = np.asarray(q, dtype=float), np.asarray(nu, dtype=float)
        shape = np.broadcast_shapes(q.shape[:-1], nu.shape[:-1])
        out = np.zeros((*shape, self.n_q, self.n_nu))
        out[..., :3, :2] = self.platform.null_space_rate(q[..., :3], nu[..., :2])
        return out

    def kinematics(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        r""":math:`\dot q = \tilde S(q)\nu`, shape (..., 3 + n)."""
        q, nu = np.asarray(q, dtype=float), np.asarray(nu, dtype=float)
        base = self.platform.kinematics(q[..., :3], nu[..., :2])
        shape = np.broadcast_shapes(base.shape[:-1], nu.shape[:-1])
        arm = np.broadcast_to(nu[..., 2:], (*shape, self.n_joints))
        return np.concatenate([np.broadcast_to(base, (*shape, 3)), arm], axis=-1)

    def constraint_matrix(self, q: np.ndarray) -> np.ndarray:
        """``A(q) = [-sin theta, cos theta, -d, 0 .. 0]``, shape (..., 1, 3 + n)."""
        q = np.asarray(q, dtype=float)
        out = np.zeros((*q.shape[:-1], 1, self.n_q))
        out[..., :, :3] = self.platform.constraint_matrix(q[..., :3])
        return out

    def constraint_residual(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """``A(q) q_dot`` (m/s), shape (...,)."""
        q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
        return self.platform.constraint_residual(q[..., :3], q_dot[..., :3])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        r"""Whole-body Jacobian :math:`J = J_q\tilde S` from ``nu`` to ``p_dot_WE``, (..., 3, 2 + n)."""
        q = np.asarray(q, dtype=float)
        return jacobian_q(self.frames(q)) @ self.null_space(q)

    def task_jacobian(self, q: np.ndarray) -> np.ndarray:
        """The first :attr:`task_dim` rows of :meth:`jacobian`, (..., task_dim, 2 + n)."""
        return self.jacobian(q)[..., : self.task_dim, :]

    def manipulability(self, q: np.ndarray, *, whole_body: bool = False) -> np.ndarray:
        r"""Yoshikawa's measure :math:`\sqrt{\det(J_a J_a^T)}` of the arm's task Jacobian, (...,).

        ``whole_body=True`` uses the whole-body Jacobian (platform columns included), which
        does not vanish at the arm's singularities.

        References
        ----------
        .. [1] T. Yoshikawa, "Manipulability of robotic mechanisms", Int. J. Robotics Research
           4(2), 1985.
        """
        J = self.task_jacobian(q)
        if not whole_body:
            J = J[..., 2:]
        k = J.shape[-2]
        if J.shape[-1] < k:
            raise ValueError(
                f"manipulability: the arm has {J.shape[-1]} joints for a {k}-D task; use "
                "whole_body=True"
            )
        det = np.linalg.det(J @ np.swapaxes(J, -1, -2))
        return np.sqrt(np.maximum(det, 0.0))

    def task_terms(
        self, q: np.ndarray, nu: np.ndarray, *, fast: bool | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r"""End-effector point, whole-body Jacobian and drift :math:`\dot J\nu` in one pass.

        Shapes (..., 3), (..., 3, 2 + n), (..., 3); ``fast`` as for :meth:`reduced_dynamics`.
        """
        del fast  # the compiled twin is compile_task_terms, run inside the compiled loop
        q, nu = np.asarray(q, dtype=float), np.asarray(nu, dtype=float)
        return self.ee_position(q), self.jacobian(q), self.ee_acceleration_drift(q, nu)

    def ee_acceleration_drift(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        r""":math:`\dot J\nu`: the end effector's acceleration at :math:`\dot\nu = 0`, (..., 3)."""
        q, nu = np.asarray(q, dtype=float), np.asarray(nu, dtype=float)
        f = self.frames(q)
        qd = self.kinematics(q, nu)
        qdd = np.einsum("...ij,...j->...i", self.null_space_rate(q, nu), nu)
        return end_effector_acceleration(f, qd, qdd)

    # ------------------------------------------------------------------ full model
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Whole-body inertia matrix ``M(q)``, shape (..., 3 + n, 3 + n)."""
        q = np.asarray(q, dtype=float)
        eye = np.broadcast_to(np.eye(self.n_q), (*q.shape[:-1], self.n_q, self.n_q))
        return mass_matrix_columns(self.frames(q), self._dyn, eye)

    def bias(
        self, q: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray | None = None
    ) -> np.ndarray:
        r""":math:`M\ddot q + C(q,\dot q)\dot q + g(q)` (``q_ddot`` default 0), shape (..., 3 + n)."""
        q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
        qdd = np.zeros_like(q_dot) if q_ddot is None else np.asarray(q_ddot, dtype=float)
        return inverse_dynamics(self.frames(q), self._dyn, q_dot, qdd, self.gravity)

    def input_matrix(self, q: np.ndarray) -> np.ndarray:
        """``E(q) = blockdiag(E_platform(q), I_n)``, shape (..., 3 + n, 2 + n)."""
        q = np.asarray(q, dtype=float)
        n = self.n_joints
        out = np.zeros((*q.shape[:-1], 3 + n, 2 + n))
        out[..., :3, :2] = self.platform.input_matrix(q[..., :3])
        out[..., 3:, 2:] = np.eye(n)
        return out

    def friction_force(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """The platform's wheel friction and the joints' friction, shape (..., 3 + n)."""
        q, q_dot = np.asarray(q, dtype=float), np.asarray(q_dot, dtype=float)
        F = self.platform.friction_force(q[..., :3], q_dot[..., :3])
        qd = q_dot[..., 3:]
        Fj = self.joint_friction * qd + self.joint_coulomb * np.tanh(qd / self.joint_coulomb_width)
        shape = np.broadcast_shapes(F.shape[:-1], Fj.shape[:-1])
        return np.concatenate(
            [np.broadcast_to(F, (*shape, 3)), np.broadcast_to(Fj, (*shape, self.n_joints))], -1
        )

    def constrained_dynamics(
        self, q: np.ndarray, q_dot: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""Accelerations and multiplier of the full constrained equations (KKT form).

        .. math::
            \begin{bmatrix} M & A^T \\ A & 0 \end{bmatrix}
            \begin{bmatrix} \ddot q \\ \lambda \end{bmatrix} =
            \begin{bmatrix} E\tau - h - F \\ -\dot A\dot q \end{bmatrix}

        Returns ``q_ddot`` (..., 3 + n) and ``lam`` (...,), as
        :meth:`nonholo.models.Platform.constrained_dynamics`.
        """
        q, q_dot, tau = (np.asarray(a, dtype=float) for a in (q, q_dot, tau))
        M = self.mass_matrix(q)
        A = self.constraint_matrix(q)[..., 0, :]
        rhs_top = (
            np.einsum("...ij,...j->...i", self.input_matrix(q), tau)
            - self.bias(q, q_dot)
            - self.friction_force(q, q_dot)
        )
        th, w = q[..., 2], q_dot[..., 2]
        a_dot_qd = -w * (q_dot[..., 0] * np.cos(th) + q_dot[..., 1] * np.sin(th))
        nq = self.n_q
        shape = np.broadcast_shapes(M.shape[:-2], rhs_top.shape[:-1])
        kkt = np.zeros((*shape, nq + 1, nq + 1))
        kkt[..., :nq, :nq] = M
        kkt[..., :nq, nq] = A
        kkt[..., nq, :nq] = A
        rhs = np.zeros((*shape, nq + 1))
        rhs[..., :nq] = rhs_top
        rhs[..., nq] = -a_dot_qd
        sol = _solve(kkt, rhs)
        return sol[..., :nq], sol[..., nq]

    # ------------------------------------------------------------------ reduced model
    def reduced_mass_matrix(self, q: np.ndarray) -> np.ndarray:
        r""":math:`\tilde M = \tilde S^T M\tilde S`, shape (..., 2 + n, 2 + n), positive definite."""
        q = np.asarray(q, dtype=float)
        S = self.null_space(q)
        return np.swapaxes(S, -1, -2) @ mass_matrix_columns(self.frames(q), self._dyn, S)

    def reduced_bias(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        r""":math:`\tilde S^T(M\dot{\tilde S}\nu + C\dot q + g) + \tilde F`, shape (..., 2 + n)."""
        q, nu = np.asarray(q, dtype=float), np.asarray(nu, dtype=float)
        S = self.null_space(q)
        qd = self.kinematics(q, nu)
        qdd = np.einsum("...ij,...j->...i", self.null_space_rate(q, nu), nu)
        h = inverse_dynamics(self.frames(q), self._dyn, qd, qdd, self.gravity)
        b = np.einsum("...ji,...j->...i", S, h)
        return b + self._reduced_friction(q, nu)

    def _reduced_friction(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray | float:
        """Wheel friction (Eq. (8)) on the platform rows, joint friction on the joint rows."""
        p = self.platform.params
        wheels = bool(np.any(p.friction) or np.any(p.coulomb))
        joints = bool(np.any(self.joint_friction) or np.any(self.joint_coulomb))
        if not wheels and not joints:
            return 0.0
        nu = np.asarray(nu, dtype=float)
        shape = np.broadcast_shapes(np.shape(q)[:-1], nu.shape[:-1])
        out = np.zeros((*shape, self.n_nu))
        if wheels:
            out[..., :2] = self.platform.reduced_friction(q[..., :3], nu[..., :2])
        if joints:
            qd = nu[..., 2:]
            out[..., 2:] = self.joint_friction * qd + self.joint_coulomb * np.tanh(
                qd / self.joint_coulomb_width
            )
        return out

    def reduced_dynamics(
        self, q: np.ndarray, nu: np.ndarray, *, fast: bool | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""``(M_tilde, b_tilde)``: ``M_tilde nu_dot + b_tilde = blockdiag(Bbar, I) tau``.

        Shapes (..., 2 + n, 2 + n) and (..., 2 + n). ``fast`` is accepted for compatibility
        and ignored: this is the numpy form; its compiled twin
        (:meth:`compile_reduced_dynamics`) runs inside the compiled loop.
        """
        del fast  # the compiled twin is compile_reduced_dynamics (the compiled loop runs it)
        q, nu = np.asarray(q, dtype=float), np.asarray(nu, dtype=float)
        f = self.frames(q)
        S = self.null_space(q)
        qd = self.kinematics(q, nu)
        qdd = np.einsum("...ij,...j->...i", self.null_space_rate(q, nu), nu)
        # the 2 + n mass columns and the bias as one batch of 3 + n Newton-Euler passes
        k = self.n_nu
        shape = np.broadcast_shapes(qd.shape, S.shape[:-1])
        acc = np.concatenate([np.moveaxis(S, -1, 0), qdd[None]], axis=0)
        vel = np.concatenate([np.zeros((k, *shape)), np.broadcast_to(qd, shape)[None]], axis=0)
        grav = np.concatenate([np.zeros(k), [self.gravity]])
        out = _inverse_dynamics_mixed(f, self._dyn, vel, acc, grav)
        MS = np.moveaxis(out[:k], 0, -1)
        M_t = np.swapaxes(S, -1, -2) @ MS
        b_t = np.einsum("...ji,...j->...i", S, out[k]) + self._reduced_friction(q, nu)
        return M_t, b_t

    def reduced_input_matrix(self, q: np.ndarray) -> np.ndarray:
        r""":math:`\tilde S^T E = \mathrm{blockdiag}(\bar B, I_n)`, shape (..., 2 + n, 2 + n)."""
        q = np.asarray(q, dtype=float)
        n = self.n_joints
        out = np.zeros((*q.shape[:-1], 2 + n, 2 + n))
        out[..., :2, :2] = self.platform.reduced_input_matrix(q[..., :3])
        out[..., 2:, 2:] = np.eye(n)
        return out

    def generalised_input(self, tau: np.ndarray) -> np.ndarray:
        r""":math:`\mathrm{blockdiag}(\bar B, I)\tau`: platform force and moment, joint torques."""
        tau = np.asarray(tau, dtype=float)
        p = self.platform.params
        u1 = (tau[..., 0] + tau[..., 1]) / p.wheel_radius
        u2 = p.half_track * (tau[..., 0] - tau[..., 1]) / p.wheel_radius
        return np.concatenate([u1[..., None], u2[..., None], tau[..., 2:]], axis=-1)

    def torques_for(self, u: np.ndarray) -> np.ndarray:
        r"""Inverse of :meth:`generalised_input`: ``tau`` giving the reduced forces ``u``."""
        u = np.asarray(u, dtype=float)
        p = self.platform.params
        half = 0.5 * p.wheel_radius
        t1 = half * (u[..., 0] + u[..., 1] / p.half_track)
        t2 = half * (u[..., 0] - u[..., 1] / p.half_track)
        return np.concatenate([t1[..., None], t2[..., None], u[..., 2:]], axis=-1)

    def forward_dynamics(
        self, q: np.ndarray, nu: np.ndarray, tau: np.ndarray, *, fast: bool | None = None
    ) -> np.ndarray:
        r""":math:`\dot\nu = \tilde M^{-1}(\mathrm{blockdiag}(\bar B, I)\tau - \tilde b)`, (..., 2 + n)."""
        M_t, b_t = self.reduced_dynamics(q, nu, fast=fast)
        return _solve(M_t, self.generalised_input(tau) - b_t)

    def inverse_dynamics(
        self, q: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray, *, fast: bool | None = None
    ) -> np.ndarray:
        r"""Torques giving ``nu_dot``: :math:`\tau = \mathrm{blockdiag}(\bar B, I)^{-1}(\tilde M\dot\nu + \tilde b)`."""
        M_t, b_t = self.reduced_dynamics(q, nu, fast=fast)
        return self.torques_for(np.einsum("...ij,...j->...i", M_t, nu_dot) + b_t)

    def applied_torque(self, t: Any, q: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Torques reaching wheels and joints for commanded ``tau``: ``tau`` itself."""
        del t, q, nu
        return np.asarray(tau, dtype=float)

    # ------------------------------------------------------------------ compiled forms
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> MobileManipulator:
        """A random manipulator (planar or spatial arm, friction, mount), for the form tests.

        The description is shared by the n robots (a manipulator's parameters are scalar).
        """
        from nonholo.manipulator.arm import SpatialArm
        from nonholo.models.params import PlatformParams

        del n
        params = PlatformParams(
            mass=rng.uniform(5, 15), inertia=rng.uniform(3, 8), com_offset=rng.uniform(0, 0.3),
            wheel_radius=rng.uniform(0.1, 0.5), half_track=rng.uniform(0.2, 0.8),
            friction=rng.uniform(0, 0.5), coulomb=rng.uniform(0, 1) * (rng.random() < 0.5),
            coulomb_width=rng.uniform(0.05, 1),
        )  # fmt: skip
        platform = Platform(params, model="physical")
        k = int(rng.integers(1, 4))
        if rng.random() < 0.5:
            arm: Arm = PlanarArm(
                lengths=rng.uniform(0.2, 0.8, k), masses=rng.uniform(0.5, 4, k)
            )
            mount: Any = (rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(-1, 1))
        else:
            # DH rows (a, alpha, d, theta_offset) with link lengths a > 0: an arm away from
            # the singular one of zero lengths (whose damped law amplifies rounding 1e5-fold)
            dh = [(rng.uniform(0.2, 0.6), rng.uniform(-1.5, 1.5), rng.uniform(0.05, 0.3),
                   rng.uniform(-1, 1)) for _ in range(k)]  # fmt: skip
            arm = SpatialArm.from_dh(
                dh, rng.uniform(0.5, 4, k), rng.uniform(-0.1, 0.1, (k, 3)).tolist(),
                rng.uniform(0.01, 0.1, (k, 3)).tolist(),
            )  # fmt: skip
            mount = (*rng.uniform(-0.3, 0.3, 3), *rng.uniform(-0.5, 0.5, 3))
        payload = None
        if rng.random() < 0.5:
            payload = Payload(
                float(rng.uniform(0, 3)), rng.uniform(-0.1, 0.1, 3), rng.uniform(0, 0.05, 3)
            )
        return cls(
            platform, arm, mount, gravity=float(rng.uniform(0, 10)), payload=payload,
            joint_friction=rng.uniform(0, 0.5, k), joint_coulomb=rng.uniform(0, 1, k),
            joint_coulomb_width=float(rng.uniform(0.05, 1)),
        )  # fmt: skip

    def pack(self, b: Builder) -> int:
        """Pack the geometry, inertias and wheel coefficients into rows (``_kernel`` layout)."""
        a = self._links
        p = self.platform.params
        rows: list[Any] = []
        for k in range(a.n_joints):
            rows += [*a.origin_R[k].ravel(), *a.origin_p[k], *a.axis[k], *a.coms[k]]
            rows += [*a.inertias[k].ravel(), a.masses[k]]
        rho, R = p.wheel_radius, p.half_track
        kf = 2.0 * p.friction / rho**2  # Platform._friction_terms
        rows += [*a.tool_p, *self._R_BM.ravel(), *self._p_BM, p.mass, p.inertia, p.com_offset]
        rows += [self.gravity, 1.0 / rho, R / rho, 0.5 * rho, 1.0 / R, kf, kf * R**2]
        rows += [p.coulomb, p.coulomb_width, rho, R, 1.0 / self.joint_coulomb_width]
        rows += [*self.joint_friction, *self.joint_coulomb]
        assert len(rows) == _kernel.geometry_rows(a.n_joints)
        return b.params(*rows)

    def share_frames(self, b: Builder, *others: MobileManipulator, plant: bool = False) -> None:
        """Let this model's compiled forms on ``b`` (and those of ``others``) share one block.

        One packed geometry, one block of frames rows and its memo
        (:func:`_kernel.frames_memo`): the frames are then computed once per state however
        many forms evaluate them there (the plant's forward dynamics and the controller's task
        terms and inverse dynamics, at the same stage state). ``others`` must pack the same
        rows as this model (``ManipulatorLoop`` checks it: the controller's model when it
        equals the plant); a model without a call here gets a block of its own per form, so
        that a form's layout never depends on which forms were built before it (a
        ``ManipulatorBatch`` compares each robot's layout with robot 0's). ``plant``: the slot
        holds the plant's model (whose forward dynamics computes the mass matrix anyway).
        """
        slot: dict[str, Any] = {"models": (self, *others), "plant": plant}
        shared = _SHARED.setdefault(b, {})
        for m in slot["models"]:
            shared[id(m)] = slot

    def _slot(self, b: Builder) -> dict[str, Any] | None:
        """This model's :meth:`share_frames` slot on ``b``, or None (its blocks are its own)."""
        slot = _SHARED.get(b, {}).get(id(self))
        if slot is not None and not any(m is self for m in slot["models"]):
            slot = None  # an id reused by another object
        return slot

    def _frames_block(self, b: Builder) -> tuple[int, int, Any]:
        """``(g, f, frames)``: packed geometry, frames rows and the emitter ``frames(q)``.

        Shared by the forms of the models of one :meth:`share_frames` call, else new.
        """
        slot = self._slot(b)
        if slot is not None and "block" in slot:
            return slot["block"]
        g, n = self.pack(b), self.n_joints
        f = b.scratch(_kernel.frames_rows(n))
        memo = b.scratch(_kernel.memo_rows(n))

        def frames(q: Any) -> None:
            b.call(_kernel.frames_memo, q, g, n, f, memo)

        block = (g, f, frames)
        if slot is not None:
            slot["block"] = block
        return block

    def _dynamics_block(self, b: Builder) -> tuple[int, int, Any]:
        """``(M, h, dynamics)``: rows of ``M_tilde`` (row-major) and ``b_tilde`` and the emitter
        ``dynamics(q, nu)`` that fills them, memoised by ``(q, nu)``
        (:func:`_kernel.reduced_memo`).

        Shared like the frames (:meth:`share_frames`): the plant's forward dynamics and its
        exact controller model's inverse dynamics evaluate them at the same stage state, so
        the mass matrix and the bias are computed once a stage. A function of ``(q, nu)`` and
        the constant geometry: the memo changes no bit of the result.
        """
        slot = self._slot(b)
        if slot is not None and "dynamics" in slot:
            return slot["dynamics"]
        (g, f, frames), n, nn = self._frames_block(b), self.n_joints, self.n_nu
        s = b.scratch(_kernel.reduced_rows(n))
        M, h = b.scratch(nn * nn), b.scratch(nn)
        memo = b.scratch(_kernel.state_memo_rows(n))

        def dynamics(q: Any, nu: Any) -> None:
            frames(q)
            b.call(_kernel.reduced_memo, q, nu, g, n, f, s, M, h, memo)

        block = (M, h, dynamics)
        if slot is not None:
            slot["dynamics"] = block
        return block

    def compile_reduced_dynamics(self, b: Builder) -> Any:
        """Compiled twin of :meth:`reduced_dynamics`: ``emit(q, nu, M, h)``.

        Writes ``M_tilde`` (``n_nu**2`` rows, row-major) at ``M`` and ``b_tilde`` at ``h``,
        copied from the memoised block of :meth:`_dynamics_block`.
        """
        M_, h_, dynamics = self._dynamics_block(b)
        nn = self.n_nu

        def emit(q: Any, nu: Any, M: Any, h: Any) -> None:
            dynamics(q, nu)
            b.call(_kernel.copy, M_, M, nn * nn)
            b.call(_kernel.copy, h_, h, nn)

        return emit

    def compile_task_terms(self, b: Builder) -> Any:
        """Compiled twin of :meth:`task_terms`: ``emit(q, nu, p, J, drift)`` (3, 3 n_nu, 3 rows)."""
        (g, f, frames), n = self._frames_block(b), self.n_joints

        def emit(q: Any, nu: Any, p: Any, J: Any, drift: Any) -> None:
            frames(q)
            b.call(_kernel.task, q, nu, g, n, f, p, J, drift)

        return emit

    def ee_acceleration(self, q: np.ndarray, q_dot: np.ndarray, q_ddot: np.ndarray) -> np.ndarray:
        """World acceleration of the end-effector point for generalised ``(q_dot, q_ddot)``, (..., 3)."""
        q, q_dot, q_ddot = (np.asarray(a, dtype=float) for a in (q, q_dot, q_ddot))
        return end_effector_acceleration(self.frames(q), q_dot, q_ddot)

    def compile_ee_acceleration(self, b: Builder) -> Any:
        """Compiled twin of :meth:`ee_acceleration`: ``emit(q, q_dot, q_ddot, out)`` (3 rows)."""
        (g, f, frames), n = self._frames_block(b), self.n_joints

        def emit(q: Any, q_dot: Any, q_ddot: Any, out: Any) -> None:
            frames(q)
            b.call(_kernel.ee_acceleration, q, f, g, n, q_dot, q_ddot, out)

        return emit

    def compile_bias(self, b: Builder) -> Any:
        """Compiled twin of :meth:`bias` (gravity included): ``emit(q, q_dot, q_ddot, out)`` (n_q rows)."""
        (g, f, frames), n = self._frames_block(b), self.n_joints
        s = b.scratch(9 * n)

        def emit(q: Any, q_dot: Any, q_ddot: Any, out: Any) -> None:
            frames(q)
            b.call(_kernel.rnea, q, f, g, n, q_dot, q_ddot, 1.0, s, out)

        return emit

    def compile_torques_for(self, b: Builder) -> Any:
        """Compiled twin of :meth:`torques_for`: ``emit(u, out)`` (n_nu rows)."""
        g, n = self.pack(b), self.n_joints

        def emit(u: Any, out: Any) -> None:
            b.call(_kernel.torques_for, u, g, n, out)

        return emit

    def compile_inverse_dynamics(self, b: Builder) -> Any:
        r"""Compiled twin of :meth:`inverse_dynamics`: ``emit(q, nu, nu_dot, out)`` (n_nu rows).

        When this model shares its blocks with the plant's (:meth:`share_frames` with
        ``plant=True``: the plant itself or its exact model), :math:`\tilde M\dot\nu + \tilde b` from the
        memoised :math:`(\tilde M, \tilde b)` (:meth:`_dynamics_block`), which the plant's
        forward dynamics at the same stage state computes anyway; otherwise (a mismatched
        model, a batch) one Newton–Euler pass at
        :math:`(\tilde S\nu, \tilde S\dot\nu + \dot{\tilde S}\nu)`, no mass matrix.
        """
        torques = self.compile_torques_for(b)
        slot = self._slot(b)
        if slot is None or not slot["plant"]:
            (g, f, frames), n = self._frames_block(b), self.n_joints
            s, v = b.scratch(_kernel.reduced_rows(n)), b.scratch(self.n_nu)

            def emit_pass(q: Any, nu: Any, nu_dot: Any, out: Any) -> None:
                frames(q)
                b.call(_kernel.generalised_force, q, nu, nu_dot, g, n, f, s, v)
                torques(v, out)

            return emit_pass
        M, h, dynamics = self._dynamics_block(b)
        nn = self.n_nu
        u = b.scratch(nn)

        def emit(q: Any, nu: Any, nu_dot: Any, out: Any) -> None:
            dynamics(q, nu)
            b.call(_kernel.matvec, M, nu_dot, nn, nn, u)
            b.call(_kernel.add, u, h, nn, u)
            torques(u, out)

        return emit

    def compile_bias_terms(self, b: Builder) -> Any:
        """``emit(q, nu, out)``: ``b_tilde`` at ``(q, nu)`` (n_nu rows), the bias of
        :meth:`reduced_dynamics` by one Newton–Euler pass (no mass matrix)."""
        (g, f, frames), n = self._frames_block(b), self.n_joints
        s = b.scratch(_kernel.reduced_rows(n))

        def emit(q: Any, nu: Any, out: Any) -> None:
            frames(q)
            b.call(_kernel.generalised_force, q, nu, -1, g, n, f, s, out)

        return emit

    def compile_forward_dynamics(self, b: Builder) -> Any:
        """Compiled twin of :meth:`forward_dynamics`: ``emit(q, nu, tau, out)`` (n_nu rows)."""
        g, n, nn = self.pack(b), self.n_joints, self.n_nu
        M, h, dynamics = self._dynamics_block(b)
        u, work = b.scratch(nn), b.scratch(nn * nn)

        def emit(q: Any, nu: Any, tau: Any, out: Any) -> None:
            dynamics(q, nu)
            b.call(_kernel.generalised_input, tau, g, n, u)
            b.call(_kernel.subtract, u, h, nn, u)
            b.call(_kernel.solve, M, u, nn, out, work)

        return emit

    def compile_rate(self, b: Builder) -> Any:
        """Compiled twin of ``kinematics`` + ``forward_dynamics(applied_torque(...))``.

        Returns ``emit(t, x, u, out)``: ``q_dot`` (n_q rows at ``out``) and ``nu_dot`` (n_nu
        rows at ``out + n_q``) from the state ``(q, nu)`` at ``x`` and the commanded torque at
        ``u``.
        """
        from nonholo.kernels.builder import NotCompilable, compiled_method

        make = compiled_method(self, "compile_applied_torque", "applied_torque")
        if make is None:
            raise NotCompilable(f"plant {type(self).__name__}: applied_torque has no compiled form")
        applied = make(b)
        if applied is None and type(self).compile_applied_torque is not (
            MobileManipulator.compile_applied_torque
        ):
            raise NotCompilable(
                f"plant {type(self).__name__}: a torque term has no compiled form"
            )
        g, n, nq = self.pack(b), self.n_joints, self.n_q
        forward = self.compile_forward_dynamics(b)
        tau = b.scratch(self.n_nu) if applied is not None else -1

        def emit(t: str, x: Any, u: Any, out: Any) -> None:
            b.call(_kernel.kinematics, x, x + nq, g, n, out)
            if applied is None:
                forward(x, x + nq, u, out + nq)
            else:
                applied(t, x, u, tau)
                forward(x, x + nq, tau, out + nq)

        return emit

    def compile_applied_torque(self, b: Builder) -> Any:
        """Compiled twin of :meth:`applied_torque`: None, the commanded torque is applied."""
        del b
        return None

    # ------------------------------------------------------------------ closed loop
    def closed_loop(self, controller: Any, reference: Any, q0: Any) -> Any:
        """This plant's loop for :func:`nonholo.simulate`'s driver (its state layout).

        A :class:`~nonholo.manipulator.loop.ManipulatorLoop` on ``x = (q, nu, z)``; the driver
        does the rest (validation, memory, compiled or numpy RK4, the result). ``q0`` is not
        read here (a batch of robots checks its rows).

        Raises
        ------
        ValueError
            For a controller that is not a torque law, or a reference that is not a
            :class:`~nonholo.manipulator.references.WholeBodyReference`.
        """
        from nonholo.controllers.base import TorqueController
        from nonholo.manipulator.loop import ManipulatorLoop
        from nonholo.manipulator.references import WholeBodyReference

        del q0
        if not isinstance(controller, TorqueController):
            raise ValueError(
                f"controller = {type(controller).__name__}: a MobileManipulator takes wheel and "
                "joint torques; use WholeBodyIOL or DecentralizedTracking"
            )
        if not isinstance(reference, WholeBodyReference):
            raise ValueError(
                f"reference = {show(reference)}: must be a WholeBodyReference (an end-effector "
                "reference, optionally with a reference cart for the platform)"
            )
        return ManipulatorLoop(self, controller)

    # ------------------------------------------------------------------ energy
    def kinetic_energy(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        r""":math:`\tfrac12\nu^T\tilde M\nu` (J), shape (...,)."""
        nu = np.asarray(nu, dtype=float)
        M_t = self.reduced_mass_matrix(q)
        return 0.5 * np.einsum("...i,...ij,...j->...", nu, M_t, nu)

    def potential_energy(self, q: np.ndarray) -> np.ndarray:
        r""":math:`g\sum_i m_i z_{c_i}` (J), shape (...,) (the platform stays at height 0)."""
        c = self.frames(q).c
        return self.gravity * np.einsum("i,...i->...", self._links.masses, c[..., :, 2])

    def energy(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """Total mechanical energy, kinetic plus potential (J), shape (...,)."""
        return self.kinetic_energy(q, nu) + self.potential_energy(q)

    def wheel_and_joint_speeds(self, nu: np.ndarray) -> np.ndarray:
        """``(phi_dot_R, phi_dot_L, q_dot_arm)``: the speeds conjugate to ``tau``, (..., 2 + n)."""
        nu = np.asarray(nu, dtype=float)
        return np.concatenate([self.platform.wheel_speeds(nu[..., :2]), nu[..., 2:]], axis=-1)

    def input_power(self, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Power of the wheel and joint torques (W), shape (...,)."""
        return np.sum(np.asarray(tau, dtype=float) * self.wheel_and_joint_speeds(nu), axis=-1)

    def friction_power(self, nu: np.ndarray) -> np.ndarray:
        """Power dissipated by wheel and joint friction (W), shape (...,); never negative."""
        nu = np.asarray(nu, dtype=float)
        qd = nu[..., 2:]
        Fj = self.joint_friction * qd + self.joint_coulomb * np.tanh(qd / self.joint_coulomb_width)
        return self.platform.friction_power(nu[..., :2]) + np.sum(Fj * qd, axis=-1)

    def constraint_force(self, q: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        r"""Multiplier ``lam`` along the reduced motion: :math:`\lambda = A r/(AA^T)`, (...,).

        :math:`r = E\tau - h - F - M\ddot q` with :math:`\ddot q = \tilde S\dot\nu + \dot{\tilde S}\nu`.
        """
        q, nu, tau = (np.asarray(a, dtype=float) for a in (q, nu, tau))
        nu_dot = self.forward_dynamics(q, nu, tau)
        qd = self.kinematics(q, nu)
        qdd = np.einsum("...ij,...j->...i", self.null_space(q), nu_dot) + np.einsum(
            "...ij,...j->...i", self.null_space_rate(q, nu), nu
        )
        r = (
            np.einsum("...ij,...j->...i", self.input_matrix(q), tau)
            - self.bias(q, qd, qdd)
            - self.friction_force(q, qd)
        )
        A = self.constraint_matrix(q)[..., 0, :]
        return np.sum(A * r, axis=-1) / np.sum(A * A, axis=-1)


def _inverse_dynamics_mixed(
    f: Frames,
    dyn: tuple[float, float, np.ndarray],
    vel: np.ndarray,
    acc: np.ndarray,
    grav: np.ndarray,
) -> np.ndarray:
    """:func:`inverse_dynamics` over a leading axis of (velocity, acceleration, gravity) sets."""
    # gravity only enters as the root's vertical acceleration, which is linear in g: run the
    # pass at g = 0 and add g times the response to a unit upward root acceleration
    out = inverse_dynamics(f, dyn, vel, acc, 0.0)
    if np.any(grav):
        unit = inverse_dynamics(f, dyn, np.zeros_like(acc[:1]), np.zeros_like(acc[:1]), 1.0)
        out = out + grav.reshape((-1,) + (1,) * (out.ndim - 1)) * unit
    return out
