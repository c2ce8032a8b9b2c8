r"""End-effector controllers of the mobile manipulator, behind the platform's torque interface.

Inputs
    measured ``q`` (N, 3 + n), ``nu`` (N, 2 + n); a :class:`~nonholo.manipulator.references.WholeBodySample`.
Outputs
    ``tau`` (N, 2 + n): wheel torques then joint torques; ``V_c``; ``z_dot`` (no state).

Both laws choose a reduced acceleration :math:`\dot\nu_d` and realise it by computed torque on
the controller's own model,

.. math::
    \tau = \mathrm{blockdiag}(\bar B, I)^{-1}\big(\tilde M(q)\dot\nu_d + \tilde b(q, \nu)\big),

``compensate=True``, which cancels the dynamic interaction; or, ``compensate=False``, each
subsystem's own block (the platform with the arm frozen, the arm on a base at rest):
:math:`u_b = \tilde M_{bb}\dot\nu_{d,b} + \tilde b_b(q, (v, w, 0))`,
:math:`u_a = \tilde M_{aa}\dot\nu_{d,a} + \tilde b_a(q, (0, 0, \dot q_a))`, which leaves the
off-diagonal inertia and the velocity coupling as a disturbance on both loops.

The task: the end-effector point's first ``task_dim`` coordinates (x, y for a planar arm),
with :math:`e = p_d - p_E`, :math:`\ddot p_E = J\dot\nu + \dot J\nu` and the desired task
acceleration :math:`a = \ddot p_d + K_d\dot e + K_p e - \dot J\nu`. If :math:`J\dot\nu_d = a`
holds and the model is exact, the error obeys :math:`\ddot e + K_d\dot e + K_p e = 0`: it
converges exponentially for :math:`K_p, K_d > 0` (input-output linearisation).

References
----------
.. [1] Y. Yamamoto and X. Yun, "Coordinating locomotion and manipulation of a mobile
   manipulator", IEEE Trans. Automatic Control 39(6), 1994 (input-output linearisation, the
   preferred manipulation region).
.. [2] O. Khatib, "A unified approach for motion and force control of robot manipulators: the
   operational space formulation", IEEE J. Robotics Automation 3(1), 1987; Y. Nakamura,
   *Advanced Robotics: Redundancy and Optimization*, Addison-Wesley 1991 (weighted
   pseudo-inverse and null-space projection).
.. [3] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Eq. (14) and Fig. 2 (the platform's velocity law and torque loop).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, show
from nonholo.controllers.base import KinematicController, TorqueController, TorqueOutput
from nonholo.kernels.builder import Builder, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.manipulator import _kernel
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.references import EE_P, EE_PD, EE_PDD, WholeBodySample

__all__ = ["DecentralizedTracking", "WholeBodyIOL", "max_manipulability_posture"]


def max_manipulability_posture(model: MobileManipulator) -> np.ndarray:
    r"""Joint angles of greatest manipulability :math:`\sqrt{\det J_aJ_a^T}`, within the limits.

    The measure does not depend on the platform's pose, nor on the first joint of a planar
    arm (which the search leaves where it ends); a deterministic multi-start search
    (L-BFGS-B from three starts) keeps the best.
    """
    lim = model.arm.joint_limits
    bounds = [
        (lo if np.isfinite(lo) else -np.pi, hi if np.isfinite(hi) else np.pi) for lo, hi in lim
    ]

    def cost(qa: np.ndarray) -> float:
        q = np.concatenate([np.zeros(3), qa])
        return -float(model.manipulability(q))

    from scipy.optimize import minimize  # lazy: scipy.optimize costs ~1 s to import

    best = None
    for start in (0.6, 0.75, 0.9):
        x0 = np.array([lo + start * (hi - lo) for lo, hi in bounds])
        res = minimize(cost, x0, method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun - 1e-12:
            best = res
    assert best is not None
    return np.asarray(best.x, dtype=float)


def _gain(name: str, value: Any) -> float:
    g = as_param(name, value)
    if np.ndim(g):
        raise ValueError(f"{name} = {show(value)}: must be one number (shared by every robot)")
    check_param(name, g, lambda a: a > 0, "must be > 0")
    return float(g)


def _nonneg(name: str, value: Any) -> float:
    g = as_param(name, value)
    if np.ndim(g):
        raise ValueError(f"{name} = {show(value)}: must be one number (shared by every robot)")
    check_param(name, g, lambda a: a >= 0, "must be >= 0")
    return float(g)


def _mv(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", M, v)


def _weighted_pinv(
    J: np.ndarray, w_inv: np.ndarray, threshold: float, damping: float
) -> np.ndarray:
    r""":math:`J_W^+ = W^{-1}J^T(JW^{-1}J^T + \lambda^2 I)^{-1}` for diagonal :math:`W`.

    ``w_inv`` is :math:`W^{-1}`'s diagonal. The damping acts only near a singularity
    (Nakamura's variable damping): :math:`\lambda^2 = \lambda_0^2(1 - w/w_0)^2` where the
    measure :math:`w = \sqrt{\det(JW^{-1}J^T)} < w_0`, else 0, so away from singularities
    :math:`J J_W^+ = I` exactly.
    """
    JW = J * w_inv  # J W^-1, (..., k, m)
    A = JW @ np.swapaxes(J, -1, -2)
    w = np.sqrt(np.maximum(np.linalg.det(A), 0.0))
    lam2 = np.where(w < threshold, damping**2 * (1.0 - w / threshold) ** 2, 0.0)
    A = A + lam2[..., None, None] * np.eye(A.shape[-1])
    return np.swapaxes(np.linalg.solve(A, JW), -1, -2)


@dataclass(frozen=True, eq=False)
class _EndEffectorLaw(TorqueController):
    model: MobileManipulator
    kp: float = 25.0
    kd: float = 10.0
    posture: Any = None
    k_posture: float = 4.0
    k_null: float = 4.0
    compensate: bool = True
    singularity_threshold: float = 0.01
    damping: float = 0.05

    def _check(self) -> None:
        if not isinstance(self.model, MobileManipulator):
            raise ValueError(f"model = {show(self.model)}: must be a MobileManipulator")
        object.__setattr__(self, "kp", _gain("kp", self.kp))
        object.__setattr__(self, "kd", _gain("kd", self.kd))
        object.__setattr__(self, "k_posture", _nonneg("k_posture", self.k_posture))
        object.__setattr__(self, "k_null", _nonneg("k_null", self.k_null))
        object.__setattr__(
            self,
            "singularity_threshold",
            _gain("singularity_threshold", self.singularity_threshold),
        )
        object.__setattr__(self, "damping", _gain("damping", self.damping))
        if not isinstance(self.compensate, bool):
            raise ValueError(f"compensate = {show(self.compensate)}: must be true or false")
        n = self.model.n_joints
        if self.posture is None:
            posture = max_manipulability_posture(self.model)
        else:
            try:
                posture = np.array(self.posture, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"posture = {show(self.posture)}: must be {n} joint angles") from None
            if posture.shape != (n,) or not np.all(np.isfinite(posture)):
                raise ValueError(f"posture = {show(self.posture)}: must be {n} finite joint angles")
        posture.setflags(write=False)
        object.__setattr__(self, "posture", posture)

    def task_error(self, q: np.ndarray, nu: np.ndarray, ref: WholeBodySample) -> np.ndarray:
        """``p_d - p_E`` on the task coordinates, shape (..., task_dim)."""
        k = self.model.task_dim
        return ref.ee.p[..., :k] - self.model.ee_position(q)[..., :k]

    def _task(
        self, q: np.ndarray, nu: np.ndarray, ref: WholeBodySample
    ) -> tuple[np.ndarray, np.ndarray]:
        """Task Jacobian (..., k, 2 + n) and desired task acceleration ``a`` (..., k)."""
        k = self.model.task_dim
        p, J, drift = self.model.task_terms(q, nu)
        J = J[..., :k, :]
        e = ref.ee.p[..., :k] - p[..., :k]
        e_dot = ref.ee.p_dot[..., :k] - _mv(J, nu)
        a = ref.ee.p_ddot[..., :k] + self.kd * e_dot + self.kp * e - drift[..., :k]
        return J, a

    def _torques(self, q: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray) -> np.ndarray:
        M_t, b_t = self.model.reduced_dynamics(q, nu)
        if self.compensate:
            return self.model.torques_for(_mv(M_t, nu_dot) + b_t)
        # each subsystem alone: platform with the arm frozen, arm on a base at rest
        nu_b = nu.copy()
        nu_b[..., 2:] = 0.0
        nu_a = nu.copy()
        nu_a[..., :2] = 0.0
        b_b = self.model.reduced_dynamics(q, nu_b)[1][..., :2]
        b_a = self.model.reduced_dynamics(q, nu_a)[1][..., 2:]
        u_b = _mv(M_t[..., :2, :2], nu_dot[..., :2]) + b_b
        u_a = _mv(M_t[..., 2:, 2:], nu_dot[..., 2:]) + b_a
        return self.model.torques_for(np.concatenate([u_b, u_a], axis=-1))

    # ------------------------------------------------------------------ compiled form
    def _compile_task(self, b: Builder) -> tuple[Any, int]:
        """``(emit(q, nu, ref), J)``: the compiled :meth:`_task`; J (k x n_nu) and a at rows.

        The emitter writes the task Jacobian (the first ``task_dim`` rows of the whole-body
        Jacobian, row-major, at ``J``) and the desired task acceleration ``a`` at ``J + 3 n_nu``
        (``task_dim`` rows).
        """
        m = self.model
        nn = m.n_nu
        terms = m.compile_task_terms(b)
        gains = b.params(self.kp, self.kd)
        p, J, drift = b.scratch(3), b.scratch(3 * nn + 3), b.scratch(3)
        a = J + 3 * nn

        def emit(q: Any, nu: Any, ref: Any) -> None:
            terms(q, nu, p, J, drift)
            b.call(_task_acceleration, nu, ref, p, J, drift, gains, nn, m.task_dim, a)

        return emit, J

    def _compile_torques(self, b: Builder) -> Any:
        """The compiled :meth:`_torques`: ``emit(q, nu, nu_dot, out)`` (n_nu rows)."""
        m = self.model
        nn = m.n_nu
        if self.compensate:
            return m.compile_inverse_dynamics(b)
        dynamics = m.compile_reduced_dynamics(b)
        bias = m.compile_bias_terms(b)
        torques = m.compile_torques_for(b)
        M, h = b.scratch(nn * nn), b.scratch(nn)
        nu_b, h_b, nu_a, h_a, u = (b.scratch(nn) for _ in range(5))

        def emit(q: Any, nu: Any, nu_dot: Any, out: Any) -> None:
            dynamics(q, nu, M, h)  # the exact model's: the plant's own of this stage (memo)
            b.call(_split_velocity, nu, nn, nu_b, nu_a)
            bias(q, nu_b, h_b)  # M does not depend on nu
            bias(q, nu_a, h_a)
            b.call(_decoupled, M, nu_dot, h_b, h_a, nn, u)
            torques(u, out)

        return emit


@dataclass(frozen=True, eq=False)
class WholeBodyIOL(_EndEffectorLaw):
    r"""End-effector tracking by whole-body input-output linearisation with redundancy resolution.

    .. math::
        \dot\nu_d = J_W^+ a + (I - J_W^+J)\,a_0,\qquad
        a_0 = -k_\nu\,\nu + k_p^{\mathrm{post}}\,(0, 0, q_{\mathrm{pref}} - q_a),

    with the weighted pseudo-inverse :math:`J_W^+ = W^{-1}J^T(JW^{-1}J^T)^{-1}`
    (:math:`W = \mathrm{diag}(\text{weights})`), so that :math:`J\dot\nu_d = a` and, with the
    computed torque on an exact model, :math:`\ddot e + K_d\dot e + K_p e = 0`. The null-space
    term damps the internal motion and pulls the arm towards its preferred posture (by default
    the one of greatest manipulability, :func:`max_manipulability_posture`): the platform then
    moves so that the arm can stay there, Yamamoto and Yun's coordination of locomotion and
    manipulation.

    Stability: the end-effector error converges exponentially where :math:`J` has full row
    rank (an exact model and ``compensate=True``). The internal motion (the null space of
    :math:`J`) is damped by :math:`k_\nu` but not proved bounded; the tests check it on their
    trajectories.

    Parameters
    ----------
    model : MobileManipulator
        The controller's model (may differ from the plant).
    kp, kd : float
        Task gains (1/s^2, 1/s), > 0.
    weights : sequence of 2 + n floats, optional
        Diagonal of :math:`W` (> 0): larger is costlier (for v, w, then each joint). Default 1.
    posture : sequence of n floats, optional
        Preferred joint angles :math:`q_{\mathrm{pref}}` (rad).
    k_posture, k_null : float
        Null-space posture stiffness (1/s^2) and damping (1/s), >= 0.
    compensate : bool
        Cancel the dynamic interaction between arm and platform (see the module docstring).
    singularity_threshold, damping : float
        Near a singularity (measure :math:`w < w_0`) the pseudo-inverse is damped with
        :math:`\lambda_0` (:func:`_weighted_pinv`); > 0.

    Examples
    --------
    >>> import nonholo as nh
    >>> mm = nh.MobileManipulator(nh.Platform(nh.PlatformParams()), nh.PlanarArm())
    >>> law = WholeBodyIOL(mm, kp=25.0, kd=10.0)
    >>> [round(float(a), 3) for a in law.posture][1:]
    [1.571]
    """

    weights: Any = None

    def __post_init__(self) -> None:
        self._check()
        m = self.model.n_nu
        if self.weights is None:
            w = np.ones(m)
        else:
            try:
                w = np.array(self.weights, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"weights = {show(self.weights)}: must be {m} numbers > 0") from None
            if w.shape != (m,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
                raise ValueError(f"weights = {show(self.weights)}: must be {m} finite numbers > 0")
        w.setflags(write=False)
        object.__setattr__(self, "weights", w)

    def acceleration(self, q: np.ndarray, nu: np.ndarray, ref: WholeBodySample) -> np.ndarray:
        """The desired reduced acceleration :math:`\\dot\\nu_d`, shape (..., 2 + n)."""
        J, a = self._task(q, nu, ref)
        Jp = _weighted_pinv(J, 1.0 / self.weights, self.singularity_threshold, self.damping)
        a0 = -self.k_null * nu
        a0[..., 2:] += self.k_posture * (self.posture - q[..., 3:])
        return _mv(Jp, a - _mv(J, a0)) + a0

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: WholeBodySample
    ) -> TorqueOutput:
        """Torques; ``V_c`` is the measured ``nu`` (an acceleration-level law has no command)."""
        q, nu = np.asarray(q, dtype=float), np.asarray(V, dtype=float)
        tau = self._torques(q, nu, self.acceleration(q, nu, ref))
        return TorqueOutput(tau, nu, np.zeros((*tau.shape[:-1], 0)))

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> WholeBodyIOL:
        """A random law on a random model (:meth:`MobileManipulator.example`), for the form tests."""
        model = MobileManipulator.example(rng, n)
        return cls(
            model, kp=rng.uniform(5, 40), kd=rng.uniform(2, 15),
            posture=rng.uniform(-1, 1, model.n_joints), k_posture=rng.uniform(0, 5),
            k_null=rng.uniform(0, 5), compensate=bool(rng.random() < 0.7),
            singularity_threshold=rng.uniform(0.01, 0.5), damping=rng.uniform(0.01, 0.2),
            weights=rng.uniform(0.5, 2, model.n_nu),
        )  # fmt: skip

    def compile_output(self, b: Builder) -> Any:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``.

        ``x`` holds q then nu, ``ref`` the whole-body block (``references.MM_REF_ROWS``).
        """
        m = self.model
        nq, nn, n, k = m.n_q, m.n_nu, m.n_joints, m.task_dim
        task, J = self._compile_task(b)
        torques = self._compile_torques(b)
        g = b.params(self.k_null, self.k_posture, self.singularity_threshold, self.damping)
        b.params(*(1.0 / self.weights), *self.posture)
        a0, acc = b.scratch(nn), b.scratch(nn)
        A, work = b.scratch(k * k), b.scratch(k * k + k)
        a = J + 3 * nn

        def emit(t: str, x: Any, ref: Any, out: Any) -> None:
            del t
            task(x, x + nq, ref)
            b.call(_null_motion, x, x + nq, g, g + 4 + nn, n, a0)
            b.call(_minus_matvec, J, a0, k, nn, a)  # a - J a0
            b.call(_kernel.pinv_solve, J, nn, 0, nn, k, g + 4, a, g + 2, acc, A, work)
            b.call(_kernel.add, acc, a0, nn, acc)
            torques(x, x + nq, acc, out)
            b.call(_kernel.copy, x + nq, out + nn, nn)  # V_c: the measured nu

        return emit


@dataclass(frozen=True, eq=False)
class DecentralizedTracking(_EndEffectorLaw):
    r"""The paper's structure extended: platform under the velocity-gain law, arm under computed torque.

    The platform follows its reference cart (``ref.base``) by the kinematic law (the paper's
    Eq. (14)) and the backstepping torque loop of Fig. 2,
    :math:`\dot V_d = \dot V_c + k_4(V_c - V)`. The arm makes the end effector track its
    reference given that platform motion:

    .. math::
        \ddot q_{a,d} = J_a^+(a - J_b\dot V_d) + (I - J_a^+J_a)\big(k_p^{\mathrm{post}}
        (q_{\mathrm{pref}} - q_a) - k_\nu\dot q_a\big),

    :math:`J = [J_b\ J_a]`, :math:`J_a^+ = J_a^T(J_aJ_a^T)^{-1}` (needs ``n >= task_dim`` and
    :math:`J_a` of full row rank: away from the arm's singularities).

    Stability: with an exact model and ``compensate=True``, :math:`\dot\nu = \dot\nu_d`, so
    :math:`\dot{\tilde V} = -k_4\tilde V` and the velocity-gain law's Lyapunov argument
    (Eq. (15)-(18)) holds for the platform, and :math:`J\dot\nu = a` gives
    :math:`\ddot e + K_d\dot e + K_p e = 0`. With ``compensate=False`` the dynamic interaction
    perturbs both loops (measured in ``docs/manipulator.md``).

    Parameters
    ----------
    model : MobileManipulator
    kinematic : KinematicController
        The platform's velocity law (e.g. :class:`~nonholo.controllers.VelocityGain`).
    k4 : float
        Velocity-error gain of the platform's torque loop (1/s), > 0.
    kp, kd, posture, k_posture, k_null, compensate, singularity_threshold, damping :
        As for :class:`WholeBodyIOL`.
    """

    kinematic: KinematicController | None = None
    k4: float = 10.0

    def __post_init__(self) -> None:
        self._check()
        if not isinstance(self.kinematic, KinematicController):
            raise ValueError(
                f"kinematic = {show(self.kinematic)}: must be a KinematicController "
                "(e.g. nonholo.controllers.VelocityGain)"
            )
        object.__setattr__(self, "k4", _gain("k4", self.k4))
        if self.model.n_joints < self.model.task_dim:
            raise ValueError(
                f"model: the arm has {self.model.n_joints} joints for a {self.model.task_dim}-D "
                "task; the decentralised law needs the arm alone to reach every direction"
            )

    def acceleration(
        self, t: float, q: np.ndarray, nu: np.ndarray, ref: WholeBodySample
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(nu_dot_d, V_c)``: the desired reduced acceleration and the platform's command."""
        if ref.base is None:
            raise ValueError(
                "reference: DecentralizedTracking needs a reference cart for the platform "
                "(WholeBodyReference(base=...))"
            )
        V = nu[..., :2]
        V_c, V_c_dot = self.kinematic.command_rate(
            t, q[..., :3], V, ref.base, self.model.com_offset
        )
        Vd_dot = V_c_dot + self.k4 * (V_c - V)  # backstepping torque loop (Fig. 2)
        J, a = self._task(q, nu, ref)
        Jb, Ja = J[..., :2], J[..., 2:]
        Jp = _weighted_pinv(Ja, np.ones(Ja.shape[-1]), self.singularity_threshold, self.damping)
        a0 = self.k_posture * (self.posture - q[..., 3:]) - self.k_null * nu[..., 2:]
        qa_dd = _mv(Jp, a - _mv(Jb, Vd_dot) - _mv(Ja, a0)) + a0
        return np.concatenate([np.broadcast_to(Vd_dot, (*qa_dd.shape[:-1], 2)), qa_dd], -1), V_c

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: WholeBodySample
    ) -> TorqueOutput:
        """Torques; ``V_c`` is the platform's command followed by the measured joint rates."""
        q, nu = np.asarray(q, dtype=float), np.asarray(V, dtype=float)
        nu_dot, V_c = self.acceleration(t, q, nu, ref)
        tau = self._torques(q, nu, nu_dot)
        V_c = np.concatenate([np.broadcast_to(V_c, (*nu[..., 2:].shape[:-1], 2)), nu[..., 2:]], -1)
        return TorqueOutput(tau, V_c, np.zeros((*tau.shape[:-1], 0)))

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> DecentralizedTracking:
        """A random law (random velocity-gain platform law) on a random model, for the form tests."""
        from nonholo.controllers.velocity_gain import VelocityGain

        while True:  # the decentralised law needs as many joints as task coordinates
            model = MobileManipulator.example(rng, n)
            if model.n_joints >= model.task_dim:
                break
        law = VelocityGain.example(rng, n)
        return cls(
            model, kp=rng.uniform(5, 40), kd=rng.uniform(2, 15),
            posture=rng.uniform(-1, 1, model.n_joints), k_posture=rng.uniform(0, 5),
            k_null=rng.uniform(0, 5), compensate=bool(rng.random() < 0.7),
            singularity_threshold=rng.uniform(0.01, 0.5), damping=rng.uniform(0.01, 0.2),
            kinematic=law, k4=rng.uniform(2, 20),
        )  # fmt: skip

    def compile_output(self, b: Builder) -> Any:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``.

        None when the platform's velocity law has no compiled ``command_rate``. The law reads
        the cart's block, the first 9 rows of the whole-body block ``ref``.
        """
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        if rate is None:
            return None
        m = self.model
        nq, nn, n, k = m.n_q, m.n_nu, m.n_joints, m.task_dim
        emit_rate = rate(b, m.com_offset)
        task, J = self._compile_task(b)
        torques = self._compile_torques(b)
        g = b.params(self.k_null, self.k_posture, self.singularity_threshold, self.damping)
        b.params(*np.ones(n), *self.posture, self.k4)
        s, acc, a0 = b.scratch(4), b.scratch(nn), b.scratch(n)
        A, work = b.scratch(k * k), b.scratch(k * k + k)
        a = J + 3 * nn

        def emit(t: str, x: Any, ref: Any, out: Any) -> None:
            emit_rate(t, x, x + nq, ref, s)  # V_c, V_c_dot of the platform's law (Eq. (14))
            b.call(_platform_acceleration, x + nq, s, g + 4 + 2 * n, acc)  # Fig. 2
            task(x, x + nq, ref)
            b.call(_arm_null_motion, x, x + nq, g, g + 4 + n, n, a0)
            b.call(_minus_block, J, acc, k, nn, 0, 2, a)  # a - J_b Vd_dot
            b.call(_minus_block, J, a0, k, nn, 2, n, a)  # - J_a a0
            b.call(_kernel.pinv_solve, J, nn, 2, n, k, g + 4, a, g + 2, acc + 2, A, work)
            b.call(_kernel.add, acc + 2, a0, n, acc + 2)
            torques(x, x + nq, acc, out)
            b.call(_kernel.copy, s, out + nn, 2)
            b.call(_kernel.copy, x + nq + 2, out + nn + 2, n)

        return emit


# ---------------------------------------------------------------------- compiled forms
@kernel
def _task_acceleration(W, j, nu, ref, p, J, drift, gains, nn, k, a):
    """``a = p_ddot_d + kd (p_dot_d - J nu) + kp (p_d - p) - Jdot nu`` on the task rows."""
    kp, kd = W[gains, j], W[gains + 1, j]
    for r in range(k):
        Jnu = 0.0
        for c in range(nn):
            Jnu += W[J + r * nn + c, j] * W[nu + c, j]
        e = W[ref + EE_P + r, j] - W[p + r, j]
        e_dot = W[ref + EE_PD + r, j] - Jnu
        W[a + r, j] = W[ref + EE_PDD + r, j] + kd * e_dot + kp * e - W[drift + r, j]


@kernel
def _null_motion(W, j, q, nu, g, posture, n, a0):
    """WholeBodyIOL's ``a0 = -k_null nu + k_posture (0, 0, q_pref - q_a)``."""
    k_null, k_post = W[g, j], W[g + 1, j]
    a0_0, a0_1 = -k_null * W[nu, j], -k_null * W[nu + 1, j]
    W[a0, j], W[a0 + 1, j] = a0_0, a0_1
    for i in range(n):
        W[a0 + 2 + i, j] = -k_null * W[nu + 2 + i, j] + k_post * (
            W[posture + i, j] - W[q + 3 + i, j]
        )


@kernel
def _arm_null_motion(W, j, q, nu, g, posture, n, a0):
    """DecentralizedTracking's ``a0 = k_posture (q_pref - q_a) - k_null q_dot_a``."""
    k_null, k_post = W[g, j], W[g + 1, j]
    for i in range(n):
        W[a0 + i, j] = k_post * (W[posture + i, j] - W[q + 3 + i, j]) - k_null * W[nu + 2 + i, j]


@kernel
def _platform_acceleration(W, j, nu, s, k4, acc):
    """``Vd_dot = V_c_dot + k4 (V_c - V)`` (the torque loop of Fig. 2) into acc's base rows."""
    W[acc, j] = W[s + 2, j] + W[k4, j] * (W[s, j] - W[nu, j])
    W[acc + 1, j] = W[s + 3, j] + W[k4, j] * (W[s + 1, j] - W[nu + 1, j])


@kernel
def _minus_matvec(W, j, J, x, k, nn, a):
    """``a = a - J x`` for the row-major k x nn ``J``."""
    for r in range(k):
        s = 0.0
        for c in range(nn):
            s += W[J + r * nn + c, j] * W[x + c, j]
        W[a + r, j] = W[a + r, j] - s


@kernel
def _minus_block(W, j, J, x, k, nn, c0, m, a):
    """``a = a - J[:, c0:c0 + m] x`` for the row-major k x nn ``J``."""
    for r in range(k):
        s = 0.0
        for c in range(m):
            s += W[J + r * nn + c0 + c, j] * W[x + c, j]
        W[a + r, j] = W[a + r, j] - s


@kernel
def _split_velocity(W, j, nu, nn, nu_b, nu_a):
    """``nu_b = (v, w, 0 ..)``, the arm frozen; ``nu_a = (0, 0, q_dot_a)``, the base at rest."""
    for c in range(nn):
        base = 1.0 if c < 2 else 0.0
        W[nu_b + c, j] = base * W[nu + c, j]
        W[nu_a + c, j] = (1.0 - base) * W[nu + c, j]


@kernel
def _decoupled(W, j, M, nu_dot, h_b, h_a, nn, u):
    """Each subsystem's own block: ``u_b = M_bb nu_dot_b + b_b``, ``u_a = M_aa nu_dot_a + b_a``."""
    for r in range(nn):
        lo, hi, h = (0, 2, h_b) if r < 2 else (2, nn, h_a)
        s = W[h + r, j]
        for c in range(lo, hi):
            s += W[M + r * nn + c, j] * W[nu_dot + c, j]
        W[u + r, j] = s
