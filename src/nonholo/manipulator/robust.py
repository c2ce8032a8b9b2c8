r"""Robust, adaptive and neural torque loops of the whole mobile manipulator.

Inputs
    measured ``q`` (N, 3 + n), ``nu`` (N, 2 + n); a :class:`~nonholo.manipulator.references.WholeBodySample`
    with a reference cart for the platform; the controller state ``z``.
Outputs
    ``tau`` (N, 2 + n): wheel torques then joint torques; ``V_c``: the whole-body command
    :math:`\nu_c`; ``z_dot``.

The kinematic command (the paper's structure, whole body)
----------------------------------------------------------
The platform follows its reference cart by the velocity-gain law, Eq. (14) of the paper,
:math:`V_c = (v_c, w_c)`, and the arm's joint-rate command makes the end effector's task
coordinates (x, y of a planar arm) track :math:`p_d` given that platform command:

.. math::
    \nu_c = \begin{bmatrix} V_c \\ J_a^{-1}(\dot p_d + \Lambda e - J_b V_c) \end{bmatrix},
    \qquad e = p_d - p_E, \qquad J\nu_c = \dot p_d + \Lambda e,

with the task Jacobian :math:`J = [J_b\ J_a]` (:meth:`MobileManipulator.task_jacobian`;
:math:`J_a` square, ``n = task_dim``, away from the arm's singularities). Its exact rate along
the motion is

.. math::
    \dot\nu_c = \begin{bmatrix} \dot V_c \\
        J_a^{-1}(\ddot p_d + \Lambda\dot e - \dot J\nu_c - J_b\dot V_c) \end{bmatrix},

with the velocity-gain law's exact :math:`\dot V_c`
(:meth:`~nonholo.controllers.KinematicController.command_rate`) and
:math:`\dot J\nu_c` from :func:`jacobian_rate_times` (no finite difference). With the
velocity error :math:`s = \nu_c - \nu`, :math:`Js = \dot e + \Lambda e`: once :math:`s` is
small the task error obeys a stable first-order filter, and the platform's velocity error
:math:`s_{1:2} = V_c - V` enters the velocity-gain law's Lyapunov function (Eq. (15)-(18))
as in the paper's backstepping loop (Fig. 2).

The torque loop (Slotine and Li's passivity structure)
------------------------------------------------------
With :math:`u = \mathrm{blockdiag}(\bar B, I)\tau` the reduced dynamics are
:math:`\tilde M(q)\dot\nu + \tilde C(q,\nu)\nu + \tilde g(q) + \tilde F(\nu) = u + d`
(:mod:`nonholo.manipulator.model`, ``d`` a generalised disturbance), where
:math:`\tilde C(q,\nu)x = \tilde S^T(M\dot{\tilde S}(\nu)x + C(\tilde S\nu)\tilde Sx)` and
:math:`C` is the Christoffel-symbol factorisation of the full chain, so that
:math:`\dot{\tilde M} - 2\tilde C` is skew-symmetric (:math:`\dot{\tilde M} - 2\tilde C =
\dot{\tilde S}^TM\tilde S - \tilde S^TM\dot{\tilde S} + \tilde S^T(\dot M - 2C)\tilde S`; tested).
Every law here applies

.. math::
    u = \hat T + K_D s + w, \qquad
    T(q, \nu, \nu_c, \dot\nu_c) = \tilde M\dot\nu_c + \tilde C(q,\nu)\nu_c + \tilde g + \tilde F(\nu)
      = Y(q, \nu, \nu_c, \dot\nu_c)\,\theta,

:math:`\hat T` the controller's model's :math:`T` (:func:`passivity_torque`, or
:math:`Y\hat\theta` with adapted :math:`\hat\theta`), :math:`K_D = k_vD`,
:math:`D = \mathrm{diag}(\hat{\tilde M}(0))` (the model's inertia at the zero configuration:
every velocity error then decays at about the rate :math:`k_v`), and a robust term :math:`w`. Substituting, with :math:`\Delta = T - \hat T - d`,

.. math::
    \tilde M\dot s = -\tilde C s - K_D s + \Delta - w, \qquad
    W = \tfrac12 s^T\tilde M s, \qquad \dot W = -s^TK_Ds + s^T(\Delta - w)

by the skew symmetry (Slotine and Li 1987; Fierro and Lewis 1997 for the nonholonomic
reduction). The linear-in-parameters regressor :math:`Y` (:func:`regressor`) of a planar arm
has the parameters :data:`parameter_names`: the platform's mass and yaw inertia, each link's
mass, first moment :math:`m_ic_i` and inertia about its joint :math:`I_i + m_ic_i^2` (a
payload at the tool changes the last three), and the wheels' viscous and Coulomb friction.
The declared bound :math:`|\theta_j - \hat\theta_j| \le \delta_j`, :math:`|d| \le \bar d` gives, in the
norm :math:`|s|_D = \sqrt{s^TDs}` and its dual (:math:`s^T\Delta \le |s|_D|\Delta|_{D^{-1}}`),
:math:`|\Delta|_{D^{-1}} \le \rho = \sum_j |D^{-1/2}Y_{:,j}|\,\delta_j + \bar d/\sqrt{\min_i D_{ii}}`
(:func:`uncertainty_bound`). The robust terms act along :math:`Ds`, so that every joint sees
the same rate whatever its inertia.

References
----------
.. [1] J.-J. E. Slotine and W. Li, "On the adaptive control of robot manipulators", Int. J.
   Robotics Research 6(3), 1987, pp. 49-59; *Applied Nonlinear Control*, Prentice Hall 1991,
   Sec. 7.4 (boundary layer), 9.2-9.3 (robust and adaptive trajectory control).
.. [2] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot: backstepping
   kinematics into dynamics", J. Robotic Systems 14(3), 1997 (the reduced dynamics' skew
   symmetry); "Control of a nonholonomic mobile robot using neural networks", IEEE Trans.
   Neural Networks 9(4), 1998.
.. [3] M. Krstić, I. Kanellakopoulos and P. Kokotović, *Nonlinear and Adaptive Control
   Design*, Wiley 1995, Sec. 2.5 (nonlinear damping).
.. [4] F. L. Lewis, S. Jagannathan and A. Yeşildirek, *Neural Network Control of Robot
   Manipulators and Nonlinear Systems*, Taylor & Francis 1999, ch. 4 (RBF tuning with
   e-modification).
.. [5] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Eq. (14)-(18) and Fig. 2.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from nonholo._validation import show
from nonholo.controllers.base import KinematicController, TorqueController, TorqueOutput
from nonholo.kernels.builder import Builder, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.manipulator import _kernel as K
from nonholo.manipulator._kernel import (
    F_C,
    F_HEAD,
    F_I,
    F_O,
    F_R,
    F_STRIDE,
    F_Z,
    G_MASS,
    G_STRIDE,
    T_D,
    T_IB,
    T_MB,
    T_R,
    T_RHO,
    T_ROWS,
    T_WC,
    inward,
    outward,
)
from nonholo.manipulator.arm import PlanarArm
from nonholo.manipulator.controllers import _gain, _mv, _nonneg
from nonholo.manipulator.dynamics import end_effector_acceleration, inverse_dynamics
from nonholo.manipulator.kinematics import Frames
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.references import EE_P, EE_PD, EE_PDD, WholeBodySample
from nonholo.models.platform import Platform

__all__ = [
    "ROBUST_LAWS",
    "AdaptiveWholeBody",
    "ComputedTorque",
    "NeuralWholeBody",
    "RobustDampingWholeBody",
    "SlidingModeWholeBody",
    "declared_parameter_bound",
    "jacobian_rate_times",
    "parameter_names",
    "parameters",
    "passivity_torque",
    "regressor",
    "uncertainty_bound",
    "with_parameters",
]


# ---------------------------------------------------------------------- kinematics and dynamics
def _flat(model: MobileManipulator, *arrays: Any) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """Broadcast (q, nu, ...) to one leading batch axis; q first, the rest of size 2 + n."""
    arrs = [np.asarray(a, dtype=float) for a in arrays]
    shape = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
    out = [
        np.ascontiguousarray(np.broadcast_to(a, (*shape, a.shape[-1])).reshape(-1, a.shape[-1]))
        for a in arrs
    ]
    return shape, out


def jacobian_rate_times(
    model: MobileManipulator,
    q: np.ndarray,
    nu: np.ndarray,
    x: np.ndarray,
    frames: Frames | None = None,
) -> np.ndarray:
    r""":math:`\dot J(q, \nu)\,x`: the whole-body Jacobian's rate along :math:`\dot q = \tilde S\nu`, times ``x``.

    With :math:`J = J_q\tilde S`, :math:`\dot J x = H(\tilde S\nu, \tilde Sx) + J_q\dot{\tilde S}(\nu)x`,
    :math:`H` the symmetric bilinear form of the chain's velocity-product acceleration
    (:math:`\partial^2 p_E/\partial q_i\partial q_k` is symmetric), whose quadratic form is
    :func:`~nonholo.manipulator.dynamics.end_effector_acceleration` at zero joint
    acceleration. By polarisation, exactly,
    :math:`\dot Jx = a_E(\tilde S(\nu + x)/2, \dot{\tilde S}(\nu)x) - a_E(\tilde S(\nu - x)/2, 0)`.
    At ``x = nu`` it is the drift of :meth:`MobileManipulator.task_terms`.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    q, nu, x = (np.asarray(a, dtype=float) for a in (q, nu, x))
    f = model.frames(q) if frames is None else frames
    S = model.null_space(q)
    qdd = _mv(model.null_space_rate(q, nu), x)
    # both polarisation terms in one recursive pass, stacked on a leading axis
    qd = np.stack(np.broadcast_arrays(0.5 * _mv(S, nu + x), 0.5 * _mv(S, nu - x)))
    out = end_effector_acceleration(f, qd, np.stack([qdd, np.zeros_like(qdd)]))
    return out[0] - out[1]


def passivity_torque(
    model: MobileManipulator,
    q: np.ndarray,
    nu: np.ndarray,
    x: np.ndarray,
    a: np.ndarray,
    frames: Frames | None = None,
) -> np.ndarray:
    r""":math:`T = \tilde M a + \tilde C(q, \nu)x + \tilde g + \tilde F(\nu)`, shape (..., 2 + n).

    The Christoffel product :math:`C(\tilde S\nu)\tilde Sx` is the symmetric bilinear form of
    the Newton-Euler velocity terms (whose quadratic form is :math:`C(\dot q)\dot q`), so
    two recursive passes give :math:`T` exactly:
    :math:`\tilde S^T[\mathrm{ID}(\tilde S(\nu + x)/2, \tilde Sa + \dot{\tilde S}(\nu)x, g)
    - \mathrm{ID}(\tilde S(\nu - x)/2, 0, 0)] + \tilde F(\nu)`. At ``x = nu``, ``a = nu_dot``
    it is :math:`\tilde M\dot\nu + \tilde b` (:meth:`MobileManipulator.reduced_dynamics`).
    """
    q, nu, x, a = (np.asarray(v, dtype=float) for v in (q, nu, x, a))
    f = model.frames(q) if frames is None else frames
    S = model.null_space(q)
    acc = _mv(S, a) + _mv(model.null_space_rate(q, nu), x)
    out = np.einsum("...ji,...j->...i", S, _polarised(model, f, S, nu, x, acc, model._dyn))
    return out + model._reduced_friction(q, nu)


def _polarised(
    model: MobileManipulator,
    f: Frames,
    S: np.ndarray,
    nu: np.ndarray,
    x: np.ndarray,
    acc: np.ndarray,
    dyn: Any,
    lead: tuple[int, ...] = (),
) -> np.ndarray:
    r""":math:`\mathrm{ID}(\tilde S(\nu + x)/2, a, g) - \mathrm{ID}(\tilde S(\nu - x)/2, 0, 0)` in one pass.

    The two Newton-Euler passes are stacked on a leading axis (``lead`` more axes follow it,
    for the regressor's unit bodies). Gravity then cancels between them, so its generalised
    force is added by a third pass, except on a planar arm, where it does no work (every
    axis vertical: zero exactly).
    """
    plus, minus = np.broadcast_arrays(0.5 * _mv(S, nu + x), 0.5 * _mv(S, nu - x))
    shape = (2, *lead, *plus.shape)
    qd = np.broadcast_to(
        np.stack([plus, minus]).reshape((2,) + (1,) * len(lead) + plus.shape), shape
    )
    qdd = np.zeros(shape)
    qdd[0] = acc
    out = inverse_dynamics(f, dyn, qd, qdd, 0.0)
    out = out[0] - out[1]
    if model.gravity and not isinstance(model.arm, PlanarArm):
        out = out + inverse_dynamics(
            f, dyn, np.zeros(shape[1:]), np.zeros(shape[1:]), model.gravity
        )
    return out


# ---------------------------------------------------------------------- the regressor
def _planar(model: MobileManipulator, what: str) -> PlanarArm:
    if not isinstance(model, MobileManipulator) or not isinstance(model.arm, PlanarArm):
        raise ValueError(
            f"model = {show(model)}: {what} is derived for a MobileManipulator with a PlanarArm"
        )
    return model.arm


def parameter_names(model: MobileManipulator) -> tuple[str, ...]:
    """Names of the regressor's parameters, in the order of :func:`parameters`."""
    arm = _planar(model, "the regressor")
    links = []
    for i in range(arm.n_joints):
        links += [f"link{i}_mass", f"link{i}_first_moment", f"link{i}_inertia"]
    return ("platform_mass", "platform_inertia", *links, "friction", "coulomb")


def parameters(model: MobileManipulator) -> np.ndarray:
    r""":math:`\theta` of ``model``: SI units, see :data:`parameter_names` (shape (4 + 3n,))."""
    arm = _planar(model, "the regressor")
    p = model.platform.params
    out = [float(p.mass), float(p.inertia)]
    for m, c, izz in zip(arm.masses, arm.com, arm.link_inertias, strict=True):
        out += [m, m * c, izz + m * c * c]
    return np.array([*out, float(p.friction), float(p.coulomb)])


def with_parameters(model: MobileManipulator, theta: Any) -> MobileManipulator:
    """``model`` with the inertial and friction parameters ``theta`` (:func:`parameters`' order).

    Raises
    ------
    ValueError
        If ``theta`` has the wrong size or describes no physical body (a mass or a moment of
        inertia about the centre of mass <= 0, negative friction).
    """
    arm = _planar(model, "with_parameters")
    n = arm.n_joints
    th = np.asarray(theta, dtype=float)
    if th.shape != (4 + 3 * n,) or not np.all(np.isfinite(th)):
        raise ValueError(f"theta = {show(theta)}: must be {4 + 3 * n} finite numbers")
    m, h, J = th[2:-2:3], th[3:-2:3], th[4:-2:3]
    if np.any(m <= 0):
        raise ValueError(f"theta = {show(th.tolist())}: every link mass must be > 0")
    izz = J - h * h / m
    if np.any(izz <= 0):
        raise ValueError(
            f"theta = {show(th.tolist())}: a link's inertia about its joint must exceed m c^2"
        )
    new_arm = PlanarArm(
        lengths=arm.lengths, masses=m, com=h / m, inertias=izz, joint_limits=arm.joint_limits
    )
    params = dataclasses.replace(
        model.platform.params, mass=th[0], inertia=th[1], friction=th[-2], coulomb=th[-1]
    )
    platform = Platform(params, model=model.platform.model)
    return MobileManipulator(platform, new_arm, mount=model.mount, gravity=model.gravity)


def regressor(
    model: MobileManipulator, q: np.ndarray, nu: np.ndarray, x: np.ndarray, a: np.ndarray
) -> np.ndarray:
    r""":math:`Y(q, \nu, x, a)` with :math:`Y\theta = \tilde Ma + \tilde C(q,\nu)x + \tilde g + \tilde F(\nu)`.

    Newton-Euler is linear in each body's inertial parameters, so column ``j`` is
    :func:`passivity_torque` of a chain of "unit bodies" carrying only parameter ``j`` (a unit
    mass at the joint; a unit mass one metre along the link minus the first two; a unit yaw
    inertia), all columns in one vectorised pass; the friction columns are the platform's
    :math:`\tilde F` with unit viscous and unit Coulomb coefficients (the Coulomb smoothing
    width, the geometry and the wheel radius are known). The identity is tested against
    :func:`passivity_torque` of random models.

    Returns
    -------
    ndarray, shape (..., 2 + n, 4 + 3n)
    """
    arm = _planar(model, "the regressor")
    shape, (q2, nu2, x2, a2) = _flat(model, q, nu, x, a)
    N, n = q2.shape[0], arm.n_joints
    P = 2 + 3 * n
    f = model.frames(q2)
    c = np.broadcast_to(f.o, (P, N, n, 3)).copy()
    inertia = np.zeros((P, N, n, 3, 3))
    m_B, I_B, masses = np.zeros(P), np.zeros(P), np.zeros((n, P))
    m_B[0], I_B[1] = 1.0, 1.0
    for i in range(n):
        k = 2 + 3 * i
        masses[i, k] = masses[i, k + 1] = 1.0
        c[k + 1, :, i] += f.R[:, i, :, 0]  # one metre along the link
        zi = f.z[:, i]
        inertia[k + 2, :, i] = zi[:, :, None] * zi[:, None, :]
    units = dataclasses.replace(f, c=c, I=inertia)
    dyn = (m_B[:, None, None], I_B[:, None], [masses[i][:, None, None] for i in range(n)])
    S = model.null_space(q2)
    acc = _mv(S, a2) + _mv(model.null_space_rate(q2, nu2), x2)
    out = _polarised(model, units, S, nu2, x2, acc, dyn, lead=(P,))
    cols = np.einsum("nji,pnj->nip", S, out)  # (N, 2 + n, P)
    for i in range(n):  # (1, 1, 1) -> first-moment column = (mass 1 at 1 m) - mass - inertia
        k = 2 + 3 * i
        cols[..., k + 1] -= cols[..., k] + cols[..., k + 2]
    Y = np.zeros((N, model.n_nu, P + 2))
    Y[..., :P] = cols
    p = model.platform.params
    for j, (fv, fc) in enumerate(((1.0, 0.0), (0.0, 1.0))):
        unit = Platform(dataclasses.replace(p, friction=fv, coulomb=fc), model=model.platform.model)
        Y[:, :2, P + j] = unit.reduced_friction(q2[:, :3], nu2[:, :2])
    return Y.reshape((*shape, model.n_nu, P + 2))


def declared_parameter_bound(
    model: MobileManipulator,
    relative: float = 0.0,
    payload_mass: float = 0.0,
    payload_inertia: float = 0.0,
    friction: float = 0.0,
    coulomb: float = 0.0,
) -> np.ndarray:
    r"""Bound :math:`\delta` on :math:`|\theta - \hat\theta|` from physical statements.

    Every inertial parameter of ``model`` may be off by ``relative`` of its value; a payload
    of at most ``payload_mass`` (kg, a point at the tool, plus ``payload_inertia`` kg m^2 about
    it) may add :math:`(m_L, m_Ll, m_Ll^2 + I_L)` to the last link's three parameters
    (:math:`l` the last link's length); the wheels' viscous and Coulomb coefficients may be off
    by ``friction`` (N m s/rad) and ``coulomb`` (N m).
    """
    arm = _planar(model, "the declared bound")
    for name, value in (
        ("relative", relative),
        ("payload_mass", payload_mass),
        ("payload_inertia", payload_inertia),
        ("friction", friction),
        ("coulomb", coulomb),
    ):
        _nonneg(name, value)
    delta = relative * np.abs(parameters(model))
    delta[-2:] = (friction, coulomb)
    length = float(arm.lengths[-1])
    delta[-5:-2] += (
        payload_mass,
        payload_mass * length,
        payload_mass * length**2 + payload_inertia,
    )
    return delta


def uncertainty_bound(
    Y: np.ndarray, delta: np.ndarray, disturbance: float, metric: np.ndarray
) -> np.ndarray:
    r""":math:`\rho \ge |\Delta|_{D^{-1}}` (module docstring), shape (...,).

    ``Y`` (..., 2 + n, P), ``delta`` (P,), ``metric`` :math:`D`'s diagonal (2 + n,).
    """
    scaled = Y / np.sqrt(metric)[:, None]
    return np.linalg.norm(scaled, axis=-2) @ delta + disturbance / np.sqrt(np.min(metric))


# ---------------------------------------------------------------------- the laws
def _vector(name: str, value: Any, size: int, rule: str = ">= 0") -> np.ndarray:
    try:
        arr = np.array(value, dtype=float) * np.ones(size)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be one number or {size} numbers") from None
    ok = arr >= 0 if rule == ">= 0" else arr > 0
    if arr.shape != (size,) or not np.all(np.isfinite(arr)) or not np.all(ok):
        raise ValueError(f"{name} = {show(value)}: must be one or {size} finite numbers {rule}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ComputedTorque(TorqueController):
    r"""The nominal exact-model law: the whole-body command and the passivity-based computed torque.

    :math:`u = T(q, \nu, \nu_c, \dot\nu_c) + K_Ds` on the controller's own ``model`` (see the
    module docstring), ``w = 0``.

    Stability: with an exact model and no disturbance, :math:`\Delta = 0` and
    :math:`\dot W = -s^TK_Ds \le -\alpha W`, :math:`\alpha = 2k_v/\bar\lambda`
    (:math:`s^T\tilde Ms \le \bar\lambda s^TDs` along the motion): :math:`s`
    converges exponentially, hence :math:`\dot e + \Lambda e \to 0` and the platform follows
    the velocity-gain law's command (Slotine and Li 1987; paper Eq. (15)-(18)). Under a model
    error :math:`\Delta \neq 0` nothing rejects it: :math:`s` settles where
    :math:`K_Ds \approx \Delta`.

    Parameters
    ----------
    model : MobileManipulator
        The controller's model (its arm must have ``n = task_dim`` joints).
    kinematic : KinematicController
        The platform's velocity law (e.g. :class:`~nonholo.controllers.VelocityGain`).
    lam : float
        :math:`\Lambda` (1/s), > 0: the task error's rate in the arm's command.
    kv : float
        :math:`k_v` (1/s), > 0: :math:`K_D = k_vD`, :math:`D = \mathrm{diag}(\hat{\tilde M}(0))`.
    """

    model: MobileManipulator
    kinematic: KinematicController | None = None
    lam: float = 5.0
    kv: float = 10.0

    name: ClassVar[str] = "computed_torque"

    def __post_init__(self) -> None:
        self._check()

    def _check(self) -> None:
        if not isinstance(self.model, MobileManipulator):
            raise ValueError(f"model = {show(self.model)}: must be a MobileManipulator")
        if not isinstance(self.kinematic, KinematicController):
            raise ValueError(
                f"kinematic = {show(self.kinematic)}: must be a KinematicController "
                "(e.g. nonholo.controllers.VelocityGain)"
            )
        if self.model.n_joints != self.model.task_dim:
            raise ValueError(
                f"model: the arm has {self.model.n_joints} joints for a {self.model.task_dim}-D "
                "task; the whole-body velocity command needs a square arm Jacobian "
                f"(n = {self.model.task_dim})"
            )
        object.__setattr__(self, "lam", _gain("lam", self.lam))
        object.__setattr__(self, "kv", _gain("kv", self.kv))
        D = np.diag(self.model.reduced_mass_matrix(np.zeros(self.model.n_q))).copy()
        KD = self.kv * D
        D.setflags(write=False)
        KD.setflags(write=False)
        object.__setattr__(self, "metric", D)
        object.__setattr__(self, "K_D", KD)

    # -------------------------------------------------------------- command
    def command(
        self,
        t: float,
        q: np.ndarray,
        nu: np.ndarray,
        ref: WholeBodySample,
        frames: Frames | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""``(nu_c, nu_c_dot)``: the whole-body command and its exact rate, each (..., 2 + n).

        ``frames``: the model's :meth:`~MobileManipulator.frames` at ``q``, if already formed.
        """
        if ref.base is None:
            raise ValueError(
                "reference: the whole-body laws need a reference cart for the platform "
                "(WholeBodyReference(base=...))"
            )
        model, k = self.model, self.model.task_dim
        V = nu[..., :2]
        V_c, V_c_dot = self.kinematic.command_rate(t, q[..., :3], V, ref.base, model.com_offset)
        shape = np.broadcast_shapes(q.shape[:-1], nu.shape[:-1])
        V_c = np.broadcast_to(V_c, (*shape, 2))
        V_c_dot = np.broadcast_to(V_c_dot, (*shape, 2))
        p, J, _ = model.task_terms(q, nu)
        J = J[..., :k, :]
        Jb, Ja = J[..., :2], J[..., 2:]
        e = ref.ee.p[..., :k] - p[..., :k]
        e_dot = ref.ee.p_dot[..., :k] - _mv(J, nu)
        qa_c = np.linalg.solve(Ja, (ref.ee.p_dot[..., :k] + self.lam * e - _mv(Jb, V_c))[..., None])
        nu_c = np.concatenate([V_c, qa_c[..., 0]], axis=-1)
        Jd_nuc = jacobian_rate_times(model, q, nu, nu_c, frames)[..., :k]
        rhs = ref.ee.p_ddot[..., :k] + self.lam * e_dot - Jd_nuc - _mv(Jb, V_c_dot)
        qa_c_dot = np.linalg.solve(Ja, rhs[..., None])[..., 0]
        return nu_c, np.concatenate([V_c_dot, qa_c_dot], axis=-1)

    # -------------------------------------------------------------- torque
    def nominal_torque(
        self,
        q: np.ndarray,
        nu: np.ndarray,
        nu_c: np.ndarray,
        nu_c_dot: np.ndarray,
        frames: Frames | None = None,
    ) -> np.ndarray:
        r""":math:`\hat T`: the model's :func:`passivity_torque` (generalised forces)."""
        return passivity_torque(self.model, q, nu, nu_c, nu_c_dot, frames)

    def robust_term(
        self, q: np.ndarray, nu: np.ndarray, nu_c: np.ndarray, nu_c_dot: np.ndarray, s: np.ndarray
    ) -> np.ndarray:
        """The robust term ``w`` (generalised forces); zero for the nominal law."""
        return np.zeros_like(s)

    def _errors(self, t: float, q: Any, V: Any, ref: WholeBodySample) -> tuple[np.ndarray, ...]:
        """``(q, nu, frames, nu_c, nu_c_dot, s)`` at one instant."""
        q, nu = np.asarray(q, dtype=float), np.asarray(V, dtype=float)
        f = self.model.frames(q)
        nu_c, nu_c_dot = self.command(t, q, nu, ref, f)
        return q, nu, f, nu_c, nu_c_dot, nu_c - nu

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: WholeBodySample
    ) -> TorqueOutput:
        """Torques; ``V_c`` is the whole-body command :math:`\\nu_c`."""
        q, nu, f, nu_c, nu_c_dot, s = self._errors(t, q, V, ref)
        u = (
            self.nominal_torque(q, nu, nu_c, nu_c_dot, f)
            + self.K_D * s
            + self.robust_term(q, nu, nu_c, nu_c_dot, s)
        )
        return TorqueOutput(self.model.torques_for(u), nu_c, np.zeros((*s.shape[:-1], 0)))

    def task_condition(self, q: np.ndarray) -> np.ndarray:
        r"""2-norm condition number of the arm's task Jacobian :math:`J_a` at ``q``, (...,).

        The command divides by :math:`J_a` twice (:math:`\nu_c` and :math:`\dot\nu_c`, whose
        :math:`\dot J\nu_c` is quadratic in :math:`\nu_c`): rounding grows about as its square.
        """
        k = self.model.task_dim
        return np.linalg.cond(self.model.task_jacobian(np.asarray(q, dtype=float))[..., 2 : 2 + k])

    # -------------------------------------------------------------- compiled form
    @classmethod
    def _example_args(cls, rng: np.random.Generator, n: int) -> dict[str, Any]:
        """A random planar model with ``n = task_dim`` and a random velocity-gain platform law."""
        from nonholo.controllers.velocity_gain import VelocityGain

        while True:
            model = MobileManipulator.example(rng, n)
            if isinstance(model.arm, PlanarArm) and model.n_joints == model.task_dim:
                break
        return {
            "model": model, "kinematic": VelocityGain.example(rng, n),
            "lam": float(rng.uniform(1, 10)), "kv": float(rng.uniform(2, 20)),
        }  # fmt: skip

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> ComputedTorque:
        """A random law on a random planar model, for the form tests."""
        return cls(**cls._example_args(rng, n))

    def _compile_command(self, b: Builder) -> Any:
        """Compiled :meth:`command` and :func:`passivity_torque`, or None (no compiled platform law).

        Returns ``(command, torque, r)``: ``command(t, x, ref)`` writes ``nu_c, nu_c_dot, s`` at
        ``r.nuc, r.nucd, r.s`` (and the frames at ``r.f``); ``torque(x, xr, a, out)`` writes
        :math:`T(q, \nu, x, a)` (``nu_c`` at ``xr``) at ``out``, after ``command``.
        """
        rate = compiled_method(self.kinematic, "compile_command_rate", "command_rate")
        if rate is None:
            return None
        m = self.model
        nq, nn, n, k = m.n_q, m.n_nu, m.n_joints, m.task_dim
        emit_rate = rate(b, m.com_offset)
        r = _Rows(b, m)
        r.prm = b.params(self.lam, *self.K_D)  # lam, then K_D
        gs = 1.0 if m.gravity and not isinstance(m.arm, PlanarArm) else 0.0
        g, f, zero, qp, qm, acc = r.g, r.f, r.zero, r.qp, r.qm, r.acc

        def command(t: str, x: int, ref: int) -> None:
            emit_rate(t, x, x + nq, ref, r.vc)  # V_c, V_c_dot: the paper's Eq. (14)
            b.call(K.frames, x, g, n, f)
            b.call(K.task, x, x + nq, g, n, f, r.p, r.J, r.dr)
            b.call(_velocity_command, ref, r.vc, r.p, r.J, r.prm, nn, k, r.nuc, r.lu)
            b.call(_polar, x, x + nq, r.nuc, zero, g, n, qp, qm, acc)  # Jdot nu_c, polarised
            b.call(K.ee_acceleration, x, f, g, n, qp, acc, r.jd)
            b.call(K.ee_acceleration, x, f, g, n, qm, zero, r.jd + 3)
            b.call(_command_rate, x + nq, ref, r.vc, r.J, r.jd, r.prm, nn, k, r.nuc, r.nucd, r.s,
                   r.lu)  # fmt: skip

        def torque(x: int, xr: int, a: int, out: int) -> None:
            b.call(_polar, x, x + nq, xr, a, g, n, qp, qm, acc)
            b.call(K.rnea, x, f, g, n, qp, acc, gs, r.rs, r.r1)
            b.call(K.rnea, x, f, g, n, qm, zero, 0.0, r.rs, r.r2)
            b.call(_project, x, r.r1, r.r2, g, n, out)
            b.call(K.friction, x + nq, g, n, out)

        return command, torque, r

    def _robust_kernel(self) -> Any:
        """The compiled :meth:`robust_term`: ``(kernel, gains)`` of a bounded law; None: ``w = 0``."""
        return None

    def compile_output(self, b: Builder) -> Any:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c``.

        None when the platform's velocity law has no compiled ``command_rate``.
        """
        parts = self._compile_command(b)
        spec = compiled_method(self, "_robust_kernel", "robust_term")
        if parts is None or spec is None:  # spec None: a robust_term without its compiled twin
            return None
        command, torque, r = parts
        nn = self.model.n_nu
        robust = None if spec() is None else self._compile_robust(b, r, *spec())

        def emit(t: str, x: int, ref: int, out: int) -> None:
            command(t, x, ref)
            torque(x, r.nuc, r.nucd, r.T)
            if robust is None:
                b.call(_law_torque, r.T, r.prm + 1, r.s, -1, nn, r.u)
            else:
                robust(x)
                b.call(_law_torque, r.T, r.prm + 1, r.s, r.w, nn, r.u)
            b.call(K.torques_for, r.u, r.g, self.model.n_joints, out)
            b.call(K.copy, r.nuc, out + nn, nn)

        return emit


@dataclass(frozen=True, eq=False)
class _Bounded(ComputedTorque):
    """A law with the declared bound: ``parameter_bound`` (delta) and ``disturbance_bound``."""

    parameter_bound: Any = None
    disturbance_bound: float = 0.0

    def _check(self) -> None:
        super()._check()
        P = len(parameter_names(self.model))
        delta = _vector(
            "parameter_bound", 0.0 if self.parameter_bound is None else self.parameter_bound, P
        )
        object.__setattr__(self, "parameter_bound", delta)
        object.__setattr__(
            self, "disturbance_bound", _nonneg("disturbance_bound", self.disturbance_bound)
        )

    def bound(
        self, q: np.ndarray, nu: np.ndarray, nu_c: np.ndarray, nu_c_dot: np.ndarray
    ) -> np.ndarray:
        r""":math:`\rho(q, \nu, \nu_c, \dot\nu_c) \ge |\Delta|` (:func:`uncertainty_bound`), (...,)."""
        Y = regressor(self.model, q, nu, nu_c, nu_c_dot)
        return uncertainty_bound(Y, self.parameter_bound, self.disturbance_bound, self.metric)

    @classmethod
    def _example_args(cls, rng: np.random.Generator, n: int) -> dict[str, Any]:
        args = super()._example_args(rng, n)
        theta = parameters(args["model"])
        args["parameter_bound"] = rng.uniform(0, 0.5, theta.size) * np.abs(theta)
        args["disturbance_bound"] = float(rng.uniform(0, 2))
        return args

    def _compile_robust(self, b: Builder, r: Any, term: Any, gains: tuple[float, ...]) -> Any:
        """Emitter ``robust(x)``: :math:`\\rho` (:meth:`_compile_bound`), then ``term``'s ``w``."""
        bound = self._compile_bound(b, r)
        c = b.params(*gains, *self.metric)
        nn = self.model.n_nu

        def robust(x: int) -> None:
            bound(x)
            b.call(term, r.rho, c, r.s, nn, r.w)

        return robust

    def _compile_bound(self, b: Builder, r: Any) -> Any:
        """Emitter ``bound(x)``: the regressor at ``r.Y`` and :math:`\rho` at ``r.rho``."""
        m = self.model
        nq, nn, n = m.n_q, m.n_nu, m.n_joints
        r.regressor_rows(b)
        P = len(parameter_names(m))
        sqrt_d = np.sqrt(self.metric)
        d_term = self.disturbance_bound / np.sqrt(np.min(self.metric))
        c = b.params(*sqrt_d, *self.parameter_bound, d_term)
        rho = b.scratch(1)
        r.rho = rho

        def bound(x: int) -> None:
            b.call(_regressor, x, x + nq, r.g, r.f, n, r.gu, r.fu, r.rs, r.rs2, r.qp, r.qm,
                   r.acc, r.r1, r.r2, r.Y)  # fmt: skip
            b.call(_bound, r.Y, c, nn, P, rho)

        return bound


@dataclass(frozen=True, eq=False)
class RobustDampingWholeBody(_Bounded):
    r"""Lyapunov redesign by nonlinear damping against the declared bound: :math:`w = \kappa\rho^2 Ds`.

    Stability (uniform ultimate boundedness; Krstić, Kanellakopoulos and Kokotović 1995,
    Sec. 2.5, on Slotine and Li's structure). For every plant and disturbance within the
    declared bound (:math:`|\theta_j - \hat\theta_j| \le \delta_j`, :math:`|d| \le \bar d`, so
    :math:`|\Delta|_{D^{-1}} \le \rho`),
    :math:`s^T\Delta - \kappa\rho^2|s|_D^2 \le \rho|s|_D - \kappa\rho^2|s|_D^2 \le 1/(4\kappa)`, so

    .. math::
        \dot W \le -s^TK_Ds + \frac{1}{4\kappa} \le -\alpha W + \frac{1}{4\kappa}, \qquad
        W(t) \le W(0)e^{-\alpha t} + \frac{1}{4\kappa\alpha}(1 - e^{-\alpha t}),

    :math:`\alpha = 2k_v/\bar\lambda` (:math:`\underline\lambda s^TDs \le s^T\tilde Ms \le
    \bar\lambda s^TDs` along the motion; comparison lemma): :math:`|s|_D` is ultimately below
    :math:`\sqrt{2W_\infty/\underline\lambda}`, proportional to :math:`1/\sqrt\kappa`. The rate
    bound is tested pointwise at random states of random admissible plants, :math:`\dot W`
    formed from the plant's own dynamics. The task error follows through
    :math:`\dot e + \Lambda e = Js`.

    Parameters
    ----------
    model, kinematic, lam, kv :
        As for :class:`ComputedTorque`.
    kappa : float
        :math:`\kappa` (1/(N m s)), > 0.
    parameter_bound : sequence of 4 + 3n floats
        :math:`\delta` (SI units of :func:`parameters`), >= 0; see :func:`declared_parameter_bound`.
    disturbance_bound : float
        :math:`\bar d` (N, N m), >= 0: bound on the generalised disturbance's norm.
    """

    kappa: float = 1.0

    name: ClassVar[str] = "robust_damping"

    def _check(self) -> None:
        super()._check()
        object.__setattr__(self, "kappa", _gain("kappa", self.kappa))

    def robust_term(self, q, nu, nu_c, nu_c_dot, s):  # type: ignore[no-untyped-def]
        """:math:`\\kappa\\rho^2 Ds`."""
        rho = self.bound(q, nu, nu_c, nu_c_dot)
        return self.kappa * (rho * rho)[..., None] * self.metric * s

    @classmethod
    def _example_args(cls, rng: np.random.Generator, n: int) -> dict[str, Any]:
        return {**super()._example_args(rng, n), "kappa": float(rng.uniform(0.01, 2))}

    def _robust_kernel(self) -> Any:
        """The compiled :meth:`robust_term`: its kernel and its gains (then D)."""
        return _damping_term, (self.kappa,)

    # the numpy form and its compiled twin, both ComputedTorque's with this law's w (listed
    # here so that the compiled-form test finds the class and compiled_method pairs them)
    output = ComputedTorque.output
    compile_output = ComputedTorque.compile_output


@dataclass(frozen=True, eq=False)
class SlidingModeWholeBody(_Bounded):
    r"""Sliding mode with a boundary layer: :math:`w = (\rho + \eta)\,Ds/\max(|s|_D, \varepsilon)`.

    Stability (Slotine and Li 1991, Sec. 7.4 and 9.3, the vector form). Outside the layer
    :math:`|s|_D > \varepsilon`, :math:`s^T(\Delta - w) \le \rho|s|_D - (\rho + \eta)|s|_D =
    -\eta|s|_D`, so :math:`\dot W \le -s^TK_Ds - \eta|s|_D \le -\eta\sqrt{2W/\bar\lambda}`:
    :math:`\sqrt W` falls at least at the rate :math:`\eta/\sqrt{2\bar\lambda}`, and :math:`s`
    reaches the layer (:math:`|s|_D \le \sqrt{2W/\underline\lambda} \le \varepsilon`) no later
    than

    .. math::
        t_r = \sqrt{2\bar\lambda}\,\big(\sqrt{W(0)} - \varepsilon\sqrt{\underline\lambda/2}\big)/\eta,

    (:math:`\underline\lambda s^TDs \le s^T\tilde Ms \le \bar\lambda s^TDs` along the motion);
    afterwards :math:`W` can grow only inside the layer, so
    :math:`|s|_D \le \varepsilon\sqrt{\bar\lambda/\underline\lambda}` for all later times (the
    reaching inequality is tested pointwise on admissible plants; the reaching time along a
    run is not yet). Inside the layer the term is the linear :math:`(\rho + \eta)Ds/\varepsilon`: no
    chattering of the ideal switching law, at the price of an error of order
    :math:`\varepsilon`; its residual chattering is measured as the torque's total variation.

    Parameters
    ----------
    model, kinematic, lam, kv, parameter_bound, disturbance_bound :
        As for :class:`RobustDampingWholeBody`.
    eta : float
        Reaching margin :math:`\eta` (N), > 0.
    epsilon : float
        Boundary-layer width :math:`\varepsilon` (of :math:`|s|_D`, square root of J), > 0.
    """

    eta: float = 1.0
    epsilon: float = 0.05

    name: ClassVar[str] = "sliding_mode"

    def _check(self) -> None:
        super()._check()
        object.__setattr__(self, "eta", _gain("eta", self.eta))
        object.__setattr__(self, "epsilon", _gain("epsilon", self.epsilon))

    def robust_term(self, q, nu, nu_c, nu_c_dot, s):  # type: ignore[no-untyped-def]
        """:math:`(\\rho + \\eta)\\,Ds/\\max(|s|_D, \\varepsilon)`."""
        rho = self.bound(q, nu, nu_c, nu_c_dot)
        norm = np.maximum(np.sqrt(np.sum(self.metric * s * s, axis=-1)), self.epsilon)
        return ((rho + self.eta) / norm)[..., None] * self.metric * s

    @classmethod
    def _example_args(cls, rng: np.random.Generator, n: int) -> dict[str, Any]:
        args = super()._example_args(rng, n)
        return {**args, "eta": float(rng.uniform(0.1, 3)), "epsilon": float(rng.uniform(0.05, 2))}

    def _robust_kernel(self) -> Any:
        """The compiled :meth:`robust_term`: its kernel and its gains (then D)."""
        return _sliding_term, (self.eta, self.epsilon,)

    # the numpy form and its compiled twin, both ComputedTorque's with this law's w (listed
    # here so that the compiled-form test finds the class and compiled_method pairs them)
    output = ComputedTorque.output
    compile_output = ComputedTorque.compile_output

    def reaching_time(self, W0: float, lam_min: float, lam_max: float) -> float:
        """:math:`t_r` of the class docstring (s) for :math:`W(0)` and the eigenvalue bounds."""
        return float(
            np.sqrt(2 * lam_max)
            * max(np.sqrt(W0) - self.epsilon * np.sqrt(lam_min / 2), 0.0)
            / self.eta
        )


@dataclass(frozen=True, eq=False)
class AdaptiveWholeBody(ComputedTorque):
    r"""Slotine and Li's adaptive law on the whole-body regressor: :math:`u = Y\hat\theta + K_Ds`.

    States
        :math:`\hat\theta` (:func:`parameter_names`), starting at the controller model's
        :func:`parameters`.

    .. math::
        \dot{\hat\theta} = \Gamma Y(q, \nu, \nu_c, \dot\nu_c)^T s, \qquad
        \Gamma = \mathrm{diag}(\gamma).

    Stability (Slotine and Li 1987): for a plant of the regressor's class (:math:`T = Y\theta`
    exactly: any link masses and inertias, a payload at the tool, wheel friction of the known
    Coulomb width) and no disturbance, :math:`\tilde M\dot s = -\tilde Cs - K_Ds + Y\tilde\theta`,
    :math:`\tilde\theta = \theta - \hat\theta`, and

    .. math::
        V = \tfrac12 s^T\tilde Ms + \tfrac12\tilde\theta^T\Gamma^{-1}\tilde\theta, \qquad
        \dot V = -s^TK_Ds \le 0,

    so :math:`s \in L_2 \cap L_\infty`, :math:`\hat\theta` bounded, and :math:`s \to 0`
    (Barbalat's lemma; :math:`\dot s` bounded while the arm stays away from its singularities).
    :math:`\dot V = -s^TK_Ds` is tested pointwise at random states and estimates of an
    admissible plant.

    Convergence of the estimates (persistent excitation). On a planar arm the parameters are
    not all identifiable: a mass at joint k + 1 is link k's mass, first moment :math:`l_k` and
    inertia :math:`l_k^2`, so :math:`Yn_k = 0` along every motion for
    :math:`n_k = e_{m_k} + l_ke_{h_k} + l_k^2e_{J_k} - e_{m_{k+1}}` (k < n - 1), and
    :math:`n_k^T\Gamma^{-1}\hat\theta` stays constant (:math:`\dot{\hat\theta} = \Gamma Y^Ts`).
    The PE condition is therefore stated on the complement :math:`\mathcal N^\perp` of these
    directions: if there are :math:`T_0, \beta > 0` with
    :math:`x^T\int_t^{t+T_0}Y^TY\,d\tau\,x \ge \beta|x|^2` for every :math:`x \in
    \mathcal N^\perp` and every t (with :math:`s` and the reference bounded), then
    :math:`\hat\theta \to \theta^* = \theta + \sum_k\alpha_kn_k`, the :math:`\alpha_k` fixed
    by the invariants at :math:`\hat\theta(0)` (Slotine and Li 1987, Sec. 4; Sastry and Bodson,
    *Adaptive Control*, 1989, Thm 2.5.1 for the exponential convergence of the gradient law).
    Tested on a figure eight of the platform with the end effector at a fixed world offset
    (``tests/manipulator/test_robust_compiled.py``): the invariant, the PE bound on the run,
    and the distance to :math:`\theta^*` more than halved in 60 s. A disturbance
    breaks :math:`\dot V \le 0` (no projection or leakage here: parameter drift is possible
    under disturbances; the robust laws cover that case).

    Parameters
    ----------
    model, kinematic, lam, kv :
        As for :class:`ComputedTorque`; the model's parameters are the initial estimate.
    adaptation_gains : float or sequence of 4 + 3n floats
        :math:`\gamma` (SI units of :math:`\theta^2/(\text{N m})`), > 0.
    """

    adaptation_gains: Any = 1.0

    name: ClassVar[str] = "adaptive"

    def _check(self) -> None:
        super()._check()
        P = len(parameter_names(self.model))
        object.__setattr__(
            self, "adaptation_gains", _vector("adaptation_gains", self.adaptation_gains, P, "> 0")
        )
        object.__setattr__(self, "n_states", P)

    def initial_state(self, batch: int | None) -> np.ndarray:
        """:math:`\\hat\\theta(0)`: the model's parameters, (P,) or (batch, P)."""
        th = parameters(self.model)
        return th.copy() if batch is None else np.tile(th, (batch, 1))

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: WholeBodySample
    ) -> TorqueOutput:
        """Torques, :math:`\\nu_c` and :math:`\\dot{\\hat\\theta}`."""
        q, nu, _, nu_c, nu_c_dot, s = self._errors(t, q, V, ref)
        Y = regressor(self.model, q, nu, nu_c, nu_c_dot)
        u = _mv(Y, np.asarray(z, dtype=float)) + self.K_D * s
        z_dot = self.adaptation_gains * np.einsum("...ij,...i->...j", Y, s)
        return TorqueOutput(self.model.torques_for(u), nu_c, z_dot)

    @classmethod
    def _example_args(cls, rng: np.random.Generator, n: int) -> dict[str, Any]:
        args = super()._example_args(rng, n)
        P = len(parameter_names(args["model"]))
        return {**args, "adaptation_gains": rng.uniform(0.1, 10, P)}

    def compile_output(self, b: Builder) -> Any:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c, z_dot``.

        None when the platform's velocity law has no compiled ``command_rate``.
        """
        parts = self._compile_command(b)
        if parts is None:
            return None
        command, _, r = parts
        m = self.model
        nq, nn, n = m.n_q, m.n_nu, m.n_joints
        P = self.n_states
        r.regressor_rows(b)
        gam = b.params(*self.adaptation_gains)

        def emit(t: str, x: int, ref: int, out: int) -> None:
            command(t, x, ref)
            b.call(_polar, x, x + nq, r.nuc, r.nucd, r.g, n, r.qp, r.qm, r.acc)
            b.call(_regressor, x, x + nq, r.g, r.f, n, r.gu, r.fu, r.rs, r.rs2, r.qp, r.qm,
                   r.acc, r.r1, r.r2, r.Y)  # fmt: skip
            b.call(_adaptive_law, r.Y, x + nq + nn, r.prm + 1, r.s, gam, nn, P, r.u, out + 2 * nn)
            b.call(K.torques_for, r.u, r.g, n, out)
            b.call(K.copy, r.nuc, out + nn, nn)

        return emit


@dataclass(frozen=True, eq=False)
class NeuralWholeBody(ComputedTorque):
    r"""An RBF network learns online what the model's :math:`\hat T` gets wrong (Lewis et al. 1999).

    States
        the output weights :math:`\hat W` (``n_centres`` x (2 + n), flattened row-major),
        starting at zero.

    .. math::
        u = \hat T + \hat W^T\sigma(x) + K_Ds, \qquad
        \dot{\hat W} = F\big(\sigma(x)s^T - \kappa_e|s|\hat W\big),

    with Gaussian RBFs :math:`\sigma_j(x) = \exp(-|x - c_j|^2/(2h^2))` of the scaled input
    :math:`x = (q_a/\pi, \nu/s_\nu, \dot\nu_c/s_a)` at fixed centres :math:`c_j` drawn once
    (seeded, uniform in :math:`[-1, 1]`), :math:`h` the width, and the e-modification
    :math:`-\kappa_e F|s|\hat W` (Narendra and Annaswamy) that bounds the weights without
    persistent excitation. With zero weights it is :class:`ComputedTorque`.

    Stability (Lewis, Jagannathan and Yeşildirek 1999, Thm 4.1.1 in the one-layer form).
    Assume :math:`\Delta = W^T\sigma(x) + \varepsilon(x)` with :math:`\|W\|_F \le W_M`,
    :math:`|\varepsilon| \le \varepsilon_N` on the compact set the inputs stay in. Then
    :math:`L = W + \tfrac{1}{2F}\|\tilde W\|_F^2` has

    .. math::
        \dot L \le -|s|\Big(k_\min|s| + \kappa_e\big(\|\tilde W\|_F - \tfrac{W_M}{2}\big)^2
            - \tfrac{\kappa_eW_M^2}{4} - \varepsilon_N\Big),

    negative outside :math:`|s| > (\kappa_eW_M^2/4 + \varepsilon_N)/k_\min` or
    :math:`\|\tilde W\|_F > W_M/2 + \sqrt{W_M^2/4 + \varepsilon_N/\kappa_e}`: :math:`s` and
    :math:`\hat W` are uniformly ultimately bounded. The weight bound along a run,
    :math:`\|\hat W\|_F \le \max(\|\hat W(0)\|_F, \sqrt{n_c}/\kappa_e)` (from
    :math:`\frac{d}{dt}\|\hat W\|_F^2 \le 2F|s|\|\hat W\|_F(\sqrt{n_c} - \kappa_e\|\hat W\|_F)`,
    since :math:`|\sigma| \le \sqrt{n_c}`), holds for any plant; the rate inequality is tested
    at random states and weights.


    Parameters
    ----------
    model, kinematic, lam, kv :
        As for :class:`ComputedTorque`.
    n_centres : int
        Number of RBF centres, >= 1.
    width : float
        :math:`h`, > 0 (in the scaled input; the default 1.5 keeps :math:`\sigma` of order 0.1-1
        over the (2n + 4)-dimensional input cube, where a narrow width leaves every feature
        near zero and the network idle).
    learning_rate : float
        :math:`F`, > 0.
    kappa_e : float
        :math:`\kappa_e`, > 0.
    velocity_scale, acceleration_scale : float
        :math:`s_\nu, s_a` (> 0): the inputs' scales.
    seed : int
        Seed of the centres.
    """

    n_centres: int = 64
    width: float = 1.5
    learning_rate: float = 50.0
    kappa_e: float = 0.1
    velocity_scale: float = 1.0
    acceleration_scale: float = 2.0
    seed: int = 0

    name: ClassVar[str] = "neural"

    def _check(self) -> None:
        super()._check()
        nc = self.n_centres
        if isinstance(nc, bool) or not isinstance(nc, int | np.integer) or nc < 1:
            raise ValueError(f"n_centres = {show(nc)}: must be a whole number >= 1")
        for name in ("width", "learning_rate", "kappa_e", "velocity_scale", "acceleration_scale"):
            object.__setattr__(self, name, _gain(name, getattr(self, name)))
        n_in = self.model.n_joints + 2 * self.model.n_nu
        centres = np.random.default_rng(self.seed).uniform(-1.0, 1.0, (int(nc), n_in))
        centres.setflags(write=False)
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "n_states", int(nc) * self.model.n_nu)

    def features(self, q: np.ndarray, nu: np.ndarray, nu_c_dot: np.ndarray) -> np.ndarray:
        r""":math:`\sigma(x)`, shape (..., n_centres)."""
        x = np.concatenate(
            [q[..., 3:] / np.pi, nu / self.velocity_scale, nu_c_dot / self.acceleration_scale],
            axis=-1,
        )
        d2 = np.sum((x[..., None, :] - self.centres) ** 2, axis=-1)
        return np.exp(-d2 / (2.0 * self.width**2))

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: WholeBodySample
    ) -> TorqueOutput:
        """Torques, :math:`\\nu_c` and the weight rates."""
        q, nu, f, nu_c, nu_c_dot, s = self._errors(t, q, V, ref)
        nn = self.model.n_nu
        W = np.asarray(z, dtype=float).reshape((*np.shape(z)[:-1], self.n_centres, nn))
        sig = self.features(q, nu, nu_c_dot)
        u = self.nominal_torque(q, nu, nu_c, nu_c_dot, f) + np.einsum("...ji,...j->...i", W, sig)
        u = u + self.K_D * s
        s_norm = np.linalg.norm(s, axis=-1)[..., None, None]
        W_dot = self.learning_rate * (
            sig[..., :, None] * s[..., None, :] - self.kappa_e * s_norm * W
        )
        return TorqueOutput(self.model.torques_for(u), nu_c, W_dot.reshape((*W_dot.shape[:-2], -1)))

    @classmethod
    def _example_args(cls, rng: np.random.Generator, n: int) -> dict[str, Any]:
        args = super()._example_args(rng, n)
        return {
            **args, "n_centres": int(rng.integers(1, 9)), "width": float(rng.uniform(0.5, 2)),
            "learning_rate": float(rng.uniform(1, 100)), "kappa_e": float(rng.uniform(0.01, 1)),
            "velocity_scale": float(rng.uniform(0.5, 2)),
            "acceleration_scale": float(rng.uniform(1, 4)), "seed": int(rng.integers(0, 100)),
        }  # fmt: skip

    def compile_output(self, b: Builder) -> Any:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c, z_dot``.

        None when the platform's velocity law has no compiled ``command_rate``.
        """
        parts = self._compile_command(b)
        if parts is None:
            return None
        command, torque, r = parts
        m = self.model
        nq, nn, n, nc = m.n_q, m.n_nu, m.n_joints, self.n_centres
        n_in = self.centres.shape[1]
        c = b.params(
            np.pi, self.velocity_scale, self.acceleration_scale, 2.0 * self.width**2,
            self.learning_rate, self.kappa_e, *self.centres.ravel(),
        )  # fmt: skip
        feat, xin = b.scratch(nc), b.scratch(n_in)

        def emit(t: str, x: int, ref: int, out: int) -> None:
            command(t, x, ref)
            torque(x, r.nuc, r.nucd, r.T)
            b.call(_features, x, x + nq, r.nucd, c, n, nn, nc, xin, feat)
            b.call(_neural_law, r.T, x + nq + nn, feat, r.prm + 1, r.s, c, nn, nc, r.u,
                   out + 2 * nn)  # fmt: skip
            b.call(K.torques_for, r.u, r.g, n, out)
            b.call(K.copy, r.nuc, out + nn, nn)

        return emit


#: The whole-body laws by their names in a comparison.
ROBUST_LAWS: dict[str, type[ComputedTorque]] = {
    cls.name: cls
    for cls in (
        ComputedTorque,
        RobustDampingWholeBody,
        SlidingModeWholeBody,
        AdaptiveWholeBody,
        NeuralWholeBody,
    )
}


# ---------------------------------------------------------------------- compiled forms
class _Rows:
    """Rows one whole-body law's compiled form works in (one robot's column of the table)."""

    def __init__(self, b: Builder, m: MobileManipulator) -> None:
        nq, nn, n, k = m.n_q, m.n_nu, m.n_joints, m.task_dim
        self.n = n
        self.g = m.pack(b)
        self.zero = b.params(*np.zeros(nq))  # never written: zero velocities and accelerations
        self.f = b.scratch(K.frames_rows(n))
        self.p, self.J, self.dr, self.jd = (
            b.scratch(3),
            b.scratch(3 * nn),
            b.scratch(3),
            b.scratch(6),
        )
        self.vc = b.scratch(4)
        self.nuc, self.nucd, self.s = b.scratch(nn), b.scratch(nn), b.scratch(nn)
        self.lu = b.scratch(k * k + k)
        self.qp, self.qm, self.acc = b.scratch(nq), b.scratch(nq), b.scratch(nq)
        self.rs, self.r1, self.r2 = b.scratch(9 * n), b.scratch(nq), b.scratch(nq)
        self.T, self.w, self.u = b.scratch(nn), b.scratch(nn), b.scratch(nn)

    def regressor_rows(self, b: Builder) -> None:
        """Scratch of :func:`_regressor`: the unit bodies' geometry and frames, and ``Y``."""
        n = self.n
        self.gu = b.scratch(K.geometry_rows(n))
        self.fu = b.scratch(K.frames_rows(n))
        self.rs2 = b.scratch(9 * n)  # the link motion of the second polarised pass
        self.Y = b.scratch((2 + n) * (4 + 3 * n))


@kernel
def _solve_block(W, j, A, lda, c0, rhs, m, out, work):
    """``out = A_blk^-1 rhs``: the m x m block of columns ``c0 ..`` of the row-major ``A``
    (row stride ``lda``), by Gaussian elimination with partial pivoting (as LAPACK's gesv,
    ``np.linalg.solve``); ``work`` holds m*m rows, ``out`` must not overlap ``rhs``."""
    for r in range(m):
        for c in range(m):
            W[work + r * m + c, j] = W[A + r * lda + c0 + c, j]
        W[out + r, j] = W[rhs + r, j]
    for c in range(m):
        piv = c
        big = abs(W[work + c * m + c, j])
        for r in range(c + 1, m):
            if abs(W[work + r * m + c, j]) > big:
                piv, big = r, abs(W[work + r * m + c, j])
        if piv != c:
            for i in range(m):
                a = W[work + c * m + i, j]
                W[work + c * m + i, j] = W[work + piv * m + i, j]
                W[work + piv * m + i, j] = a
            a = W[out + c, j]
            W[out + c, j] = W[out + piv, j]
            W[out + piv, j] = a
        for r in range(c + 1, m):
            l = W[work + r * m + c, j] / W[work + c * m + c, j]  # noqa: E741
            for i in range(c + 1, m):
                W[work + r * m + i, j] -= l * W[work + c * m + i, j]
            W[out + r, j] -= l * W[out + c, j]
    for r in range(m - 1, -1, -1):
        acc = W[out + r, j]
        for i in range(r + 1, m):
            acc -= W[work + r * m + i, j] * W[out + i, j]
        W[out + r, j] = acc / W[work + r * m + r, j]


@kernel
def _velocity_command(W, j, ref, vc, p, J, prm, nn, k, nuc, lu):
    r""":math:`\nu_c = (V_c, J_a^{-1}(\dot p_d + \Lambda e - J_bV_c))` (:meth:`ComputedTorque.command`)."""
    lam = W[prm, j]
    v_c, w_c = W[vc, j], W[vc + 1, j]
    W[nuc, j], W[nuc + 1, j] = v_c, w_c
    rhs = lu + k * k
    for r in range(k):
        e = W[ref + EE_P + r, j] - W[p + r, j]
        jb = W[J + r * nn, j] * v_c + W[J + r * nn + 1, j] * w_c
        W[rhs + r, j] = W[ref + EE_PD + r, j] + lam * e - jb
    _solve_block(W, j, J, nn, 2, rhs, k, nuc + 2, lu)


@kernel
def _command_rate(W, j, nu, ref, vc, J, jd, prm, nn, k, nuc, nucd, s, lu):
    r""":math:`\dot\nu_c` (the class docstring's rate, :math:`\dot J\nu_c` at ``jd`` as two
    polarisation terms) and :math:`s = \nu_c - \nu`."""
    lam = W[prm, j]
    dv, dw = W[vc + 2, j], W[vc + 3, j]
    W[nucd, j], W[nucd + 1, j] = dv, dw
    rhs = lu + k * k
    for r in range(k):
        Jnu = 0.0
        for c in range(nn):
            Jnu += W[J + r * nn + c, j] * W[nu + c, j]
        e_dot = W[ref + EE_PD + r, j] - Jnu
        jb = W[J + r * nn, j] * dv + W[J + r * nn + 1, j] * dw
        jdx = W[jd + r, j] - W[jd + 3 + r, j]
        W[rhs + r, j] = W[ref + EE_PDD + r, j] + lam * e_dot - jdx - jb
    _solve_block(W, j, J, nn, 2, rhs, k, nucd + 2, lu)
    for c in range(nn):
        W[s + c, j] = W[nuc + c, j] - W[nu + c, j]


@kernel
def _polar(W, j, q, nu, x, a, g, n, qp, qm, acc):
    r"""``qp = S(nu + x)/2``, ``qm = S(nu - x)/2``, ``acc = S a + Sdot(nu) x`` (3 + n rows each)."""
    d = W[g + G_STRIDE * n + T_D, j]
    ct, st = sincos(W[q + 2, j])
    w = W[nu + 1, j]
    p0, p1 = W[nu, j] + W[x, j], W[nu + 1, j] + W[x + 1, j]
    m0, m1 = W[nu, j] - W[x, j], W[nu + 1, j] - W[x + 1, j]
    W[qp, j], W[qp + 1, j], W[qp + 2, j] = (
        0.5 * (ct * p0 - d * st * p1),
        0.5 * (st * p0 + d * ct * p1),
        0.5 * p1,
    )
    W[qm, j], W[qm + 1, j], W[qm + 2, j] = (
        0.5 * (ct * m0 - d * st * m1),
        0.5 * (st * m0 + d * ct * m1),
        0.5 * m1,
    )
    a0, a1, x0, x1 = W[a, j], W[a + 1, j], W[x, j], W[x + 1, j]
    W[acc, j] = (ct * a0 - d * st * a1) + (-st * w * x0 - d * ct * w * x1)
    W[acc + 1, j] = (st * a0 + d * ct * a1) + (ct * w * x0 - d * st * w * x1)
    W[acc + 2, j] = a1
    for i in range(n):
        W[qp + 3 + i, j] = 0.5 * (W[nu + 2 + i, j] + W[x + 2 + i, j])
        W[qm + 3 + i, j] = 0.5 * (W[nu + 2 + i, j] - W[x + 2 + i, j])
        W[acc + 3 + i, j] = W[a + 2 + i, j]


@kernel
def _project(W, j, q, r1, r2, g, n, out):
    r"""``out = S^T (r1 - r2)`` (2 + n rows from 3 + n)."""
    d = W[g + G_STRIDE * n + T_D, j]
    ct, st = sincos(W[q + 2, j])
    d0, d1, d2 = W[r1, j] - W[r2, j], W[r1 + 1, j] - W[r2 + 1, j], W[r1 + 2, j] - W[r2 + 2, j]
    W[out, j] = ct * d0 + st * d1
    W[out + 1, j] = -d * st * d0 + d * ct * d1 + d2
    for i in range(n):
        W[out + 2 + i, j] = W[r1 + 3 + i, j] - W[r2 + 3 + i, j]


@kernel(inline="never")
def _regressor(W, j, q, nu, g, f, n, gu, fu, rs, rs2, qp, qm, acc, r1, r2, Y):
    r"""The regressor :math:`Y` (2 + n rows of 4 + 3n, row-major) at the polarised rows of :func:`_polar`.

    Column by column the passivity torque of a chain of unit bodies (:func:`regressor`). The
    link motion does not depend on the bodies: the two polarised outward passes run once (no
    gravity: a planar arm's does no work), into ``rs`` and ``rs2``. Then per column the
    geometry and frames copied to ``gu``, ``fu`` have every body emptied and the column's unit
    body set, and two inward passes give its forces; then the first-moment columns' correction
    and the wheels' unit friction columns.
    """
    nn, P = n + 2, 2 + 3 * n
    ncol = P + 2
    rows = G_STRIDE * n + T_ROWS + 2 * n
    for i in range(rows):
        W[gu + i, j] = W[g + i, j]
    for i in range(F_HEAD + F_STRIDE * n + 3):
        W[fu + i, j] = W[f + i, j]
    t = g + G_STRIDE * n
    tu = gu + G_STRIDE * n
    d = W[t + T_D, j]
    ct, st = sincos(W[q + 2, j])
    ax, ay, alz = W[acc, j], W[acc + 1, j], W[acc + 2, j]
    outward(W, j, q, f, n, W[qp + 2, j], ax, ay, 0.0, alz, qp + 3, acc + 3, rs)
    outward(W, j, q, f, n, W[qm + 2, j], 0.0, 0.0, 0.0, 0.0, qm + 3, -1, rs2)
    for col in range(P):
        W[tu + T_MB, j] = 1.0 if col == 0 else 0.0
        W[tu + T_IB, j] = 1.0 if col == 1 else 0.0
        for i in range(n):
            jf = fu + F_HEAD + F_STRIDE * i
            kind = col - 2 - 3 * i  # 0: mass, 1: mass one metre along the link, 2: inertia
            W[gu + G_STRIDE * i + G_MASS, j] = 1.0 if kind == 0 or kind == 1 else 0.0
            for a in range(3):
                W[jf + F_C + a, j] = W[jf + F_O + a, j]
                if kind == 1:
                    W[jf + F_C + a, j] += W[jf + F_R + 3 * a, j]
            for a in range(3):
                for c in range(3):
                    zz = W[jf + F_Z + a, j] * W[jf + F_Z + c, j] if kind == 2 else 0.0
                    W[jf + F_I + 3 * a + c, j] = zz
        inward(W, j, q, fu, gu, n, ax, ay, alz, rs, r1)
        inward(W, j, q, fu, gu, n, 0.0, 0.0, 0.0, rs2, r2)
        d0, d1, d2 = W[r1, j] - W[r2, j], W[r1 + 1, j] - W[r2 + 1, j], W[r1 + 2, j] - W[r2 + 2, j]
        W[Y + col, j] = ct * d0 + st * d1
        W[Y + ncol + col, j] = -d * st * d0 + d * ct * d1 + d2
        for i in range(n):
            W[Y + (2 + i) * ncol + col, j] = W[r1 + 3 + i, j] - W[r2 + 3 + i, j]
    for i in range(n):  # (1, 1, 1) -> the first-moment column
        c = 2 + 3 * i
        for r in range(nn):
            W[Y + r * ncol + c + 1, j] -= W[Y + r * ncol + c, j] + W[Y + r * ncol + c + 2, j]
    v, w = W[nu, j], W[nu + 1, j]
    rho, R = W[t + T_RHO, j], W[t + T_R, j]
    kf = 2.0 / rho**2
    c1 = math.tanh(((v + R * w) / rho) / W[t + T_WC, j])
    c2 = math.tanh(((v - R * w) / rho) / W[t + T_WC, j])
    W[Y + P, j], W[Y + ncol + P, j] = kf * v, kf * R**2 * w
    W[Y + P + 1, j], W[Y + ncol + P + 1, j] = (c1 + c2) / rho, R * (c1 - c2) / rho
    for r in range(2, nn):
        W[Y + r * ncol + P, j] = 0.0
        W[Y + r * ncol + P + 1, j] = 0.0


@kernel(inline="never")
def _bound(W, j, Y, c, nn, P, rho):
    r""":math:`\rho = \sum_j|D^{-1/2}Y_{:,j}|\delta_j + \bar d/\sqrt{\min D}` (:func:`uncertainty_bound`).

    ``c``: :math:`\sqrt{D}` (nn rows), :math:`\delta` (P rows), the disturbance term."""
    acc = 0.0
    for col in range(P):
        s2 = 0.0
        for r in range(nn):
            y = W[Y + r * P + col, j] / W[c + r, j]
            s2 += y * y
        acc += math.sqrt(s2) * W[c + nn + col, j]
    W[rho, j] = acc + W[c + nn + P, j]


@kernel
def _damping_term(W, j, rho, c, s, nn, w):
    r""":math:`w = \kappa\rho^2Ds` (``c``: :math:`\kappa`, then D)."""
    r = W[rho, j]
    kr = W[c, j] * (r * r)
    for i in range(nn):
        W[w + i, j] = kr * W[c + 1 + i, j] * W[s + i, j]


@kernel
def _sliding_term(W, j, rho, c, s, nn, w):
    r""":math:`w = (\rho + \eta)Ds/\max(|s|_D, \varepsilon)` (``c``: :math:`\eta, \varepsilon`, D)."""
    n2 = 0.0
    for i in range(nn):
        n2 += W[c + 2 + i, j] * W[s + i, j] * W[s + i, j]
    gain = (W[rho, j] + W[c, j]) / max(math.sqrt(n2), W[c + 1, j])
    for i in range(nn):
        W[w + i, j] = gain * W[c + 2 + i, j] * W[s + i, j]


@kernel
def _law_torque(W, j, T, kd, s, w, nn, u):
    """``u = T + K_D s + w`` (no ``w`` when its row is -1)."""
    for i in range(nn):
        W[u + i, j] = W[T + i, j] + W[kd + i, j] * W[s + i, j]
        if w >= 0:
            W[u + i, j] += W[w + i, j]


@kernel(inline="never")
def _adaptive_law(W, j, Y, z, kd, s, gam, nn, P, u, zdot):
    r""":math:`u = Y\hat\theta + K_Ds`, :math:`\dot{\hat\theta} = \Gamma Y^Ts` (:class:`AdaptiveWholeBody`)."""
    for r in range(nn):
        acc = 0.0
        for c in range(P):
            acc += W[Y + r * P + c, j] * W[z + c, j]
        W[u + r, j] = acc + W[kd + r, j] * W[s + r, j]
    for c in range(P):
        acc = 0.0
        for r in range(nn):
            acc += W[Y + r * P + c, j] * W[s + r, j]
        W[zdot + c, j] = W[gam + c, j] * acc


@kernel(inline="never")
def _features(W, j, q, nu, nucd, c, n, nn, nc, x, out):
    r"""RBF features :math:`\sigma_i = \exp(-|x - c_i|^2/(2h^2))` (:meth:`NeuralWholeBody.features`).

    ``c``: :math:`\pi, s_\nu, s_a, 2h^2, F, \kappa_e`, then the centres (row-major)."""
    for i in range(n):
        W[x + i, j] = W[q + 3 + i, j] / W[c, j]
    for i in range(nn):
        W[x + n + i, j] = W[nu + i, j] / W[c + 1, j]
        W[x + n + nn + i, j] = W[nucd + i, j] / W[c + 2, j]
    n_in = n + 2 * nn
    for i in range(nc):
        d2 = 0.0
        for a in range(n_in):
            e = W[x + a, j] - W[c + 6 + i * n_in + a, j]
            d2 += e * e
        W[out + i, j] = math.exp(-d2 / W[c + 3, j])


@kernel(inline="never")
def _neural_law(W, j, T, z, sig, kd, s, c, nn, nc, u, zdot):
    r""":math:`u = \hat T + \hat W^T\sigma + K_Ds`, :math:`\dot{\hat W} = F(\sigma s^T - \kappa_e|s|\hat W)`."""
    s2 = 0.0
    for r in range(nn):
        acc = 0.0
        for i in range(nc):
            acc += W[z + i * nn + r, j] * W[sig + i, j]
        W[u + r, j] = (W[T + r, j] + acc) + W[kd + r, j] * W[s + r, j]
        s2 += W[s + r, j] * W[s + r, j]
    F, ke = W[c + 4, j], W[c + 5, j]
    ks = ke * math.sqrt(s2)
    for i in range(nc):
        for r in range(nn):
            zi = z + i * nn + r
            W[zdot + i * nn + r, j] = F * (W[sig + i, j] * W[s + r, j] - ks * W[zi, j])
