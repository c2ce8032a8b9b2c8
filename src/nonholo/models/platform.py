r"""The paper's differential-drive platform, Eq. (1)-(9).

States
    ``q = (x, y, theta)``: the tracked point (x, y) (m) and the heading (rad).
    ``V = (v, w)``: the axle midpoint's forward speed (m/s) and the yaw rate (rad/s), Eq. (6).
Inputs
    ``tau = (tau1, tau2)``: right and left wheel torques (N m); tau1 gives a +R yaw moment.
Parameters
    :class:`~nonholo.models.params.PlatformParams`.

Two models share the paper's constraint :math:`A(q)`, null space :math:`S(q)` and input matrix
:math:`E(q)`; they differ in where the mass is (``docs/NOTES.md`` items 1, 3, 4):

``"physical"``
    The stated geometry: the COM is ``com_offset`` ahead of the axle midpoint and is the tracked
    point; ``inertia`` is about the COM. Then :math:`M = \mathrm{diag}(m, m, I)` and :math:`C = 0`,
    and the reduced equations are

    .. math::
        m\dot v - m d w^2 = (\tau_1+\tau_2)/\rho - F_v, \qquad
        (I + m d^2)\dot w + m d v w = R(\tau_1-\tau_2)/\rho - F_w.

``"paper"``
    The printed :math:`M` with the corrected :math:`C` (NOTES.md item 1). That pair is the exact
    model of a body whose COM lies on the axle, with (x, y) a point ``com_offset`` ahead of it and
    ``inertia`` about (x, y). The reduced equations are
    :math:`m\dot v = (\tau_1+\tau_2)/\rho - F_v`, :math:`(I - m d^2)\dot w = R(\tau_1-\tau_2)/\rho - F_w`,
    which need :math:`I > m d^2`.

The printed Eq. (10) matches neither model (its drift depends on theta) and is not implemented.

Friction acts at each wheel: wheel i, turning at :math:`\dot\varphi_i`, feels the torque
:math:`\tau_{f,i} = f\dot\varphi_i + c\tanh(\dot\varphi_i/w_c)` (viscous plus Coulomb, smoothed;
``friction``, ``coulomb``, ``coulomb_width``). By virtual power (:math:`E = J_\varphi^T`,
:math:`\dot\varphi = E^T\dot q`) the generalised force is :math:`F = E\,\tau_f(E^T\dot q)`, and
along :math:`\dot q = S V` its projection is :math:`\bar F = \bar B\,\tau_f(\bar B^T V)` with
wheel speeds :math:`\dot\varphi = \bar B^T V`; for ``coulomb = 0`` this is the viscous
:math:`F = f E E^T \dot q`. Friction dissipates, :math:`\tau_f\cdot\dot\varphi \ge 0`. Wheels are
massless.

Every method accepts a leading batch axis on its array arguments, and parameters that are
arrays of length N broadcast against a batch of N robots.

References
----------
.. [1] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Section 2.
.. [2] R. Fierro and F. L. Lewis, "Control of a nonholonomic mobile robot using neural
   networks", IEEE Trans. Neural Networks 9(4), 1998.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from nonholo._validation import show
from nonholo.kernels.builder import Builder, NotCompilable
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos, tanh
from nonholo.models._arrays import matrix, vector
from nonholo.models.params import PlatformParams

__all__ = ["MODELS", "Platform"]

MODELS = ("physical", "paper")
ArrayLike = np.ndarray | list[float] | tuple[float, ...]


@dataclass(frozen=True, eq=False)
class Platform:
    """Dynamic differential-drive platform under the nonholonomic constraint, Eq. (1)-(9).

    Parameters
    ----------
    params : PlatformParams
        Physical parameters.
    model : {"physical", "paper"}
        Which mass distribution (see the module docstring).

    Raises
    ------
    ValueError
        For an unknown model, or for the paper model when ``inertia <= mass * com_offset**2``.

    Examples
    --------
    >>> import numpy as np
    >>> plant = Platform(PlatformParams(mass=10.0, inertia=5.0, wheel_radius=2.0))
    >>> plant.forward_dynamics(np.zeros(3), np.array([1.0, 0.0]), np.array([2.0, 2.0]))
    array([0.2, 0. ])
    """

    params: PlatformParams
    model: Literal["physical", "paper"] = "physical"

    def __post_init__(self) -> None:
        if not isinstance(self.params, PlatformParams):
            raise ValueError(f"params = {show(self.params)}: must be a PlatformParams instance")
        if self.model not in MODELS:
            raise ValueError(f"model = {show(self.model)}: must be one of {', '.join(MODELS)}")
        if self.model == "paper":
            p = self.params
            inertia, md2 = np.broadcast_arrays(
                np.atleast_1d(p.inertia), np.atleast_1d(p.mass * p.com_offset**2)
            )
            bad = np.flatnonzero(inertia <= md2)
            if bad.size:
                i = int(bad[0])
                where = f"[{i}]" if p.batch_size is not None else ""
                raise ValueError(
                    f"inertia{where} = {show(float(inertia[i]))}: the paper model needs inertia > "
                    f"mass * com_offset**2 = {show(float(md2[i]))} (inertia is about the tracked point)"
                )

    # ------------------------------------------------------------------ geometry, Eq. (1)-(6)
    def mass_matrix(self, q: ArrayLike) -> np.ndarray:
        """Inertia matrix ``M(q)`` of Eq. (1), shape (..., 3, 3)."""
        th = np.asarray(q, dtype=float)[..., 2]
        p = self.params
        m, i_ = np.broadcast_to(p.mass, np.shape(th)), p.inertia
        if self.model == "physical":
            z = np.zeros_like(th)
            return matrix([[m, z, z], [z, m, z], [z, z, i_ + z]])
        md = p.mass * p.com_offset
        s, c = np.sin(th), np.cos(th)
        return matrix([[m, 0.0, md * s], [0.0, m, -md * c], [md * s, -md * c, i_ + 0 * th]])

    def coriolis_matrix(self, q: ArrayLike, q_dot: ArrayLike) -> np.ndarray:
        """Centripetal and Coriolis matrix ``C(q, q_dot)`` of Eq. (1), shape (..., 3, 3).

        For the paper model this is the corrected form of NOTES.md item 1,
        ``m d theta_dot [[0, 0, cos], [0, 0, sin], [0, 0, 0]]``: the print puts theta_dot**2
        inside the matrix and drops sin(theta) in row 2, which breaks energy conservation.
        """
        q = np.asarray(q, dtype=float)
        th, w = q[..., 2], np.asarray(q_dot, dtype=float)[..., 2]
        z = np.zeros(np.broadcast_shapes(th.shape, w.shape, np.shape(self.params.mass)))
        if self.model == "physical":
            return matrix([[z, z, z], [z, z, z], [z, z, z]])
        k = self.params.mass * self.params.com_offset * w
        return matrix([[z, z, k * np.cos(th)], [z, z, k * np.sin(th)], [z, z, z]])

    def input_matrix(self, q: ArrayLike) -> np.ndarray:
        """Input matrix ``E(q)`` of Eq. (1), shape (..., 3, 2)."""
        th = np.asarray(q, dtype=float)[..., 2]
        p = self.params
        c, s = np.cos(th) / p.wheel_radius, np.sin(th) / p.wheel_radius
        r = p.half_track / p.wheel_radius + 0 * th
        return matrix([[c, c], [s, s], [r, -r]])

    def constraint_matrix(self, q: ArrayLike) -> np.ndarray:
        """Constraint matrix ``A(q)`` of Eq. (2), shape (..., 1, 3): no lateral slip of the axle."""
        th = np.asarray(q, dtype=float)[..., 2]
        d = self.params.com_offset + 0 * th
        return matrix([[-np.sin(th), np.cos(th), -d]])

    def null_space(self, q: ArrayLike) -> np.ndarray:
        """Null space ``S(q)`` of ``A(q)``, Eq. (4)-(6), shape (..., 3, 2)."""
        th = np.asarray(q, dtype=float)[..., 2]
        d = self.params.com_offset
        s, c = np.sin(th), np.cos(th)
        return matrix([[c, -d * s], [s, d * c], [0.0 * th, 1.0 + 0 * th]])

    def null_space_rate(self, q: ArrayLike, V: ArrayLike) -> np.ndarray:
        """Time derivative ``S_dot(q, V)`` of ``S(q(t))`` along ``q_dot = S V``, shape (..., 3, 2)."""
        th = np.asarray(q, dtype=float)[..., 2]
        w = np.asarray(V, dtype=float)[..., 1]
        d = self.params.com_offset
        s, c = np.sin(th), np.cos(th)
        z = 0 * (th + w)
        return matrix([[-s * w, -d * c * w], [c * w, -d * s * w], [z, z]])

    def kinematics(self, q: ArrayLike, V: ArrayLike) -> np.ndarray:
        """Steering system ``q_dot = S(q) V``, Eq. (5)-(6), shape (..., 3)."""
        q = np.asarray(q, dtype=float)
        V = np.asarray(V, dtype=float)
        return _kinematics(q[..., 2], V[..., 0], V[..., 1], self.params.com_offset)

    def wheel_speeds(self, V: ArrayLike) -> np.ndarray:
        """Wheel angular speeds ``phi_dot = Bbar^T V`` (rad/s), right then left, shape (..., 2)."""
        V = np.asarray(V, dtype=float)
        p = self.params
        v, w = V[..., 0], V[..., 1]
        return vector(
            [(v + p.half_track * w) / p.wheel_radius, (v - p.half_track * w) / p.wheel_radius]
        )

    def wheel_friction(self, phi_dot: ArrayLike) -> np.ndarray:
        r"""Friction torque at each wheel (N m), shape (..., 2), opposing ``phi_dot`` (rad/s).

        .. math:: \tau_{f,i} = f\dot\varphi_i + c\tanh(\dot\varphi_i / w_c)

        viscous (``friction``) plus Coulomb (``coulomb``) smoothed over ``coulomb_width``
        (see :class:`~nonholo.models.params.PlatformParams`).
        """
        phi_dot = np.asarray(phi_dot, dtype=float)
        p = self.params
        out = np.asarray(p.friction)[..., None] * phi_dot
        if np.any(p.coulomb):
            c, wc = np.asarray(p.coulomb)[..., None], np.asarray(p.coulomb_width)[..., None]
            out = out + c * np.tanh(phi_dot / wc)
        return out

    def friction_force(self, q: ArrayLike, q_dot: ArrayLike) -> np.ndarray:
        """Generalised friction ``F(q, q_dot) = E tau_f(E^T q_dot)`` of Eq. (1), shape (..., 3).

        ``tau_f`` is :meth:`wheel_friction`; for viscous friction alone ``F = f E E^T q_dot``.
        """
        E = self.input_matrix(q)
        q_dot = np.asarray(q_dot, dtype=float)
        phi_dot = np.einsum("...ji,...j->...i", E, q_dot)
        return np.einsum("...ij,...j->...i", E, self.wheel_friction(phi_dot))

    # ------------------------------------------------------------------ reduced form, Eq. (7)-(9)
    def _reduced_inertia(self) -> tuple[float | np.ndarray, float | np.ndarray]:
        p = self.params
        if self.model == "physical":
            return p.mass, p.inertia + p.mass * p.com_offset**2
        return p.mass, p.inertia - p.mass * p.com_offset**2

    def reduced_mass_matrix(self, q: ArrayLike) -> np.ndarray:
        """``Mbar = S^T M S``, Eq. (8), shape (..., 2, 2) (constant for this platform)."""
        th = np.asarray(q, dtype=float)[..., 2]
        m11, m22 = self._reduced_inertia()
        z = 0 * th + 0 * np.asarray(m11)
        return matrix([[m11 + z, z], [z, m22 + z]])

    def reduced_coriolis_matrix(self, q: ArrayLike, V: ArrayLike) -> np.ndarray:
        """``Cbar = S^T (M S_dot + C S)``, Eq. (8), shape (..., 2, 2).

        ``m d [[0, -w], [w, 0]]`` for the physical model and zero for the paper model.
        """
        th = np.asarray(q, dtype=float)[..., 2]
        w = np.asarray(V, dtype=float)[..., 1]
        z = 0 * (th + w) + 0 * np.asarray(self.params.mass)
        if self.model == "paper":
            return matrix([[z, z], [z, z]])
        k = self.params.mass * self.params.com_offset * w
        return matrix([[z, -k], [k, z]])

    def reduced_input_matrix(self, q: ArrayLike) -> np.ndarray:
        """``Bbar = S^T E = (1/rho) [[1, 1], [R, -R]]``, Eq. (8), shape (..., 2, 2)."""
        th = np.asarray(q, dtype=float)[..., 2]
        p = self.params
        a = 1.0 / p.wheel_radius + 0 * th
        r = p.half_track / p.wheel_radius + 0 * th
        return matrix([[a, a], [r, -r]])

    def reduced_friction(self, q: ArrayLike, V: ArrayLike) -> np.ndarray:
        """``Fbar = S^T F = Bbar tau_f(Bbar^T V)``, Eq. (8), shape (..., 2).

        Viscous alone: ``f Bbar Bbar^T V = (2 f / rho^2) (v, R^2 w)``; the Coulomb part adds
        ``((c1 + c2) / rho, R (c1 - c2) / rho)`` with ``c_i = coulomb tanh(phi_dot_i / w_c)``.
        """
        V = np.asarray(V, dtype=float)
        th = np.asarray(q, dtype=float)[..., 2]
        b1, b2 = self._friction_terms(V)
        return vector([b1 + 0 * th, b2 + 0 * th])

    def _friction_terms(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Components of ``Fbar``: the viscous part as ``(2 f / rho^2) (v, R^2 w)``, plus Coulomb."""
        p = self.params
        v, w = V[..., 0], V[..., 1]
        k = 2.0 * p.friction / p.wheel_radius**2
        b1, b2 = k * v, k * p.half_track**2 * w
        if np.any(p.coulomb):
            phi = self.wheel_speeds(V)
            c1 = p.coulomb * np.tanh(phi[..., 0] / p.coulomb_width)
            c2 = p.coulomb * np.tanh(phi[..., 1] / p.coulomb_width)
            b1 = b1 + (c1 + c2) / p.wheel_radius  # Bbar row 1: (1, 1) / rho
            b2 = b2 + p.half_track * (c1 - c2) / p.wheel_radius  # row 2: (R, -R) / rho
        return b1, b2

    def _bias(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Components of ``Cbar V + Fbar``."""
        p = self.params
        v, w = V[..., 0], V[..., 1]
        b1, b2 = self._friction_terms(V)
        if self.model == "physical":
            md = p.mass * p.com_offset
            b1, b2 = b1 - md * w * w, b2 + md * v * w
        return b1, b2

    def forward_dynamics(self, q: ArrayLike, V: ArrayLike, tau: ArrayLike) -> np.ndarray:
        r"""Reduced dynamics, Eq. (8)-(9): :math:`\dot V = \bar M^{-1}(\bar B\tau - \bar C V - \bar F)`.

        Parameters
        ----------
        q : array_like, shape (..., 3)
            Configuration (unused: this platform's reduced dynamics do not depend on it).
        V : array_like, shape (..., 2)
            Reduced velocity (v, w).
        tau : array_like, shape (..., 2)
            Wheel torques.

        Returns
        -------
        ndarray, shape (..., 2)
            ``V_dot``.
        """
        V = np.asarray(V, dtype=float)
        tau = np.asarray(tau, dtype=float)
        p = self.params
        m11, m22 = self._reduced_inertia()
        b1, b2 = self._bias(V)
        u1 = (tau[..., 0] + tau[..., 1]) / p.wheel_radius
        u2 = p.half_track * (tau[..., 0] - tau[..., 1]) / p.wheel_radius
        del q  # the platform's reduced dynamics are invariant under planar motion
        return vector([(u1 - b1) / m11, (u2 - b2) / m22])

    def applied_torque(
        self, t: float | np.ndarray, q: ArrayLike, V: ArrayLike, tau: ArrayLike
    ) -> np.ndarray:
        """Torques that reach the wheels for commanded ``tau`` at time ``t``: ``tau`` itself.

        Plants with explicit torque terms between controller and wheels (a disturbance,
        actuator saturation; :class:`~nonholo.models.DisturbedPlatform`) override this; they
        may depend on the state ``(q, V)``. The simulator calls it between the controller and
        :meth:`forward_dynamics`.
        """
        del t, q, V
        return np.asarray(tau, dtype=float)

    def inverse_dynamics(self, q: ArrayLike, V: ArrayLike, V_dot: ArrayLike) -> np.ndarray:
        r"""Wheel torques that produce ``V_dot``: :math:`\tau = \bar B^{-1}(\bar M\dot V + \bar C V + \bar F)`.

        Returns
        -------
        ndarray, shape (..., 2)
        """
        V = np.asarray(V, dtype=float)
        V_dot = np.asarray(V_dot, dtype=float)
        p = self.params
        m11, m22 = self._reduced_inertia()
        b1, b2 = self._bias(V)
        u1 = m11 * V_dot[..., 0] + b1
        u2 = m22 * V_dot[..., 1] + b2
        del q
        half = 0.5 * p.wheel_radius
        return vector([half * (u1 + u2 / p.half_track), half * (u1 - u2 / p.half_track)])

    # ------------------------------------------------------------------ full system, Eq. (1)-(2)
    def constrained_dynamics(
        self, q: ArrayLike, q_dot: ArrayLike, tau: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""Solve Eq. (1)-(2) for the accelerations and the constraint multiplier.

        .. math::
            \begin{bmatrix} M & A^T \\ A & 0 \end{bmatrix}
            \begin{bmatrix} \ddot q \\ \lambda \end{bmatrix} =
            \begin{bmatrix} E\tau - C\dot q - F \\ -\dot A \dot q \end{bmatrix}

        Parameters
        ----------
        q, q_dot : array_like, shape (..., 3)
            Configuration and its rate (``q_dot`` should satisfy ``A(q) q_dot = 0``).
        tau : array_like, shape (..., 2)

        Returns
        -------
        q_ddot : ndarray, shape (..., 3)
        lam : ndarray, shape (...,)
            Constraint force multiplier (N), with the sign of Eq. (1).
        """
        q = np.asarray(q, dtype=float)
        q_dot = np.asarray(q_dot, dtype=float)
        tau = np.asarray(tau, dtype=float)
        M = self.mass_matrix(q)
        A = self.constraint_matrix(q)
        rhs_top = (
            np.einsum("...ij,...j->...i", self.input_matrix(q), tau)
            - np.einsum("...ij,...j->...i", self.coriolis_matrix(q, q_dot), q_dot)
            - self.friction_force(q, q_dot)
        )
        th, w = q[..., 2], q_dot[..., 2]
        # A_dot q_dot = -w (x_dot cos th + y_dot sin th)
        a_dot_qd = -w * (q_dot[..., 0] * np.cos(th) + q_dot[..., 1] * np.sin(th))
        shape = np.broadcast_shapes(M.shape[:-2], rhs_top.shape[:-1], a_dot_qd.shape)
        kkt = np.zeros((*shape, 4, 4))
        kkt[..., :3, :3] = M
        kkt[..., :3, 3] = A[..., 0, :]
        kkt[..., 3, :3] = A[..., 0, :]
        rhs = np.zeros((*shape, 4))
        rhs[..., :3] = rhs_top
        rhs[..., 3] = -a_dot_qd
        sol = np.linalg.solve(kkt, rhs[..., None])[..., 0]
        return sol[..., :3], sol[..., 3]

    def constraint_residual(self, q: ArrayLike, q_dot: ArrayLike) -> np.ndarray:
        """``A(q) q_dot`` (m/s), which Eq. (2) requires to be zero; shape (...,)."""
        q = np.asarray(q, dtype=float)
        q_dot = np.asarray(q_dot, dtype=float)
        th = q[..., 2]
        return (
            -np.sin(th) * q_dot[..., 0]
            + np.cos(th) * q_dot[..., 1]
            - self.params.com_offset * q_dot[..., 2]
        )

    def kinetic_energy(self, q: ArrayLike, V: ArrayLike) -> np.ndarray:
        """Kinetic energy ``V^T Mbar V / 2 = q_dot^T M q_dot / 2`` (J), shape (...,)."""
        V = np.asarray(V, dtype=float)
        m11, m22 = self._reduced_inertia()
        del q
        return 0.5 * (m11 * V[..., 0] ** 2 + m22 * V[..., 1] ** 2)

    def input_power(self, V: ArrayLike, tau: ArrayLike) -> np.ndarray:
        """Power delivered by the wheel torques, ``tau . phi_dot`` (W), shape (...,)."""
        return np.sum(np.asarray(tau, dtype=float) * self.wheel_speeds(V), axis=-1)

    def friction_power(self, V: ArrayLike) -> np.ndarray:
        """Power dissipated by wheel friction, ``tau_f(phi_dot) . phi_dot`` (W), shape (...,).

        ``f |phi_dot|^2`` for viscous friction alone; never negative (``x tanh(x) >= 0``).
        """
        phi_dot = self.wheel_speeds(V)
        return np.sum(self.wheel_friction(phi_dot) * phi_dot, axis=-1)

    def constraint_force(self, q: ArrayLike, V: ArrayLike, tau: ArrayLike) -> np.ndarray:
        """Constraint multiplier ``lam`` of Eq. (1) along ``q_dot = S V``, shape (...,).

        See :func:`constraint_force`.
        """
        return constraint_force(
            self, np.asarray(q, float), np.asarray(V, float), np.asarray(tau, float)
        )

    @property
    def com_offset(self) -> float | np.ndarray:
        """Distance from the axle midpoint to the tracked point (m)."""
        return self.params.com_offset

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int, coulomb: bool = True) -> Platform:
        """A random platform of n robots (per-robot parameters), for the form tests."""
        params = PlatformParams(
            mass=rng.uniform(5, 15, n),
            inertia=rng.uniform(3, 8, n),
            com_offset=rng.uniform(0, 0.4, n),
            wheel_radius=rng.uniform(0.1, 2, n),
            half_track=rng.uniform(0.2, 0.8, n),
            friction=rng.uniform(0, 0.5, n),
            coulomb=rng.uniform(0, 1, n) if coulomb else 0.0,
            coulomb_width=rng.uniform(0.05, 1, n),
        )
        return cls(params, model=str(rng.choice(MODELS)))

    def pack(self, b: Builder) -> int:
        """Pack the reduced-model coefficients into per-robot rows (layout: ``_P_*``)."""
        p = self.params
        m11, m22 = self._reduced_inertia()
        kf = 2.0 * p.friction / p.wheel_radius**2  # _friction_terms
        md = p.mass * p.com_offset if self.model == "physical" else 0.0 * p.mass  # _bias
        rho, R = p.wheel_radius, p.half_track
        return b.params(
            p.com_offset, 1.0 / rho, R / rho, 1.0 / m11, 1.0 / m22, kf, kf * R**2, md,
            m11, m22, 0.5 * rho, 1.0 / R, p.coulomb, p.coulomb_width, rho, R,
            1.0 / (rho * p.coulomb_width),
        )  # fmt: skip

    def compile_rate(self, b: Builder) -> Callable[[str, int, int, int], None]:
        """Compiled twin of ``kinematics`` + ``forward_dynamics(applied_torque(...))``.

        Returns ``emit(t, x, u, out)``: the rate of ``(q, V)`` (5 rows at ``out``) from the
        state at ``x`` and the commanded torque at ``u``.

        Raises
        ------
        NotCompilable
            When a subclass's ``compile_applied_torque`` returns None: only Platform's own
            None means "the commanded torque reaches the wheels"; an override's None means a
            part of its torque terms has no compiled form (the simulator then runs numpy).
        """
        applied = self.compile_applied_torque(b)
        if (
            applied is None
            and type(self).compile_applied_torque is not Platform.compile_applied_torque
        ):
            raise NotCompilable(
                f"plant {type(self).__name__}: a torque term (disturbance or actuator) has no "
                "compiled form"
            )
        p = self.pack(b)
        rate = _rate_coulomb if np.any(self.params.coulomb) else _rate_viscous
        tau = b.scratch(2) if applied is not None else -1

        def emit(t: str, x: int, u: int, out: int) -> None:
            if applied is None:
                b.call(rate, x, u, p, out)
            else:
                applied(t, x, u, tau)
                b.call(rate, x, tau, p, out)

        return emit

    def compile_applied_torque(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`applied_torque`: None, the commanded torque reaches the wheels.

        A plant with torque terms returns ``emit(t, x, u, out)`` writing the 2 applied torques.
        """
        del b
        return None

    def compile_inverse_dynamics(self, b: Builder) -> Callable[[int, int, int, int], None]:
        """Compiled twin of :meth:`inverse_dynamics`: ``emit(q, V, V_dot, out)`` (2 rows)."""
        p = self.pack(b)
        inverse = _inverse_coulomb if np.any(self.params.coulomb) else _inverse_viscous

        def emit(q: int, V: int, V_dot: int, out: int) -> None:
            del q  # as inverse_dynamics: invariant under planar motion
            b.call(inverse, V, V_dot, p, out)

        return emit


def _kinematics(th: np.ndarray, v: np.ndarray, w: np.ndarray, d: float | np.ndarray) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return vector([v * c - d * w * s, v * s + d * w * c, w + 0 * th])


# ---------------------------------------------------------------------- compiled forms
# Rows of Platform.pack, relative to its first row. Reciprocals, because a product is many
# times cheaper than a quotient in the robot loop and differs by at most an ulp.
_P_D, _P_INV_RHO, _P_R_RHO, _P_INV_M11, _P_INV_M22, _P_KF, _P_KR2, _P_MD = range(8)
_P_M11, _P_M22, _P_HALF, _P_INV_R, _P_C, _P_WC, _P_RHO, _P_R = range(8, 16)
_P_INV_RHO_WC = 16


@kernel
def kinematics_kernel(th, v, w, d):
    """``_kinematics`` of one robot: ``q_dot = S(q) V``, Eq. (6)."""
    c, s = sincos(th)
    return v * c - d * w * s, v * s + d * w * c, w


@kernel
def _bias_viscous(W, j, V, p):
    """``_bias`` (``Cbar V + Fbar``, Eq. (8)) with viscous friction only."""
    v, w, md = W[V, j], W[V + 1, j], W[p + _P_MD, j]
    return W[p + _P_KF, j] * v - md * w * w, W[p + _P_KR2, j] * w + md * v * w


@kernel
def _bias_coulomb(W, j, V, p):
    """``_bias`` with the smoothed Coulomb wheel friction of ``_friction_terms``."""
    v, w, md = W[V, j], W[V + 1, j], W[p + _P_MD, j]
    R, c, k = W[p + _P_R, j], W[p + _P_C, j], W[p + _P_INV_RHO_WC, j]
    c1 = c * tanh((v + R * w) * k)  # products with reciprocals: a quotient costs ten of them
    c2 = c * tanh((v - R * w) * k)
    b1 = W[p + _P_KF, j] * v + (c1 + c2) * W[p + _P_INV_RHO, j]
    b2 = W[p + _P_KR2, j] * w + (c1 - c2) * W[p + _P_R_RHO, j]
    return b1 - md * w * w, b2 + md * v * w


@kernel
def _forward(W, j, x, tau, p, out, b1, b2):
    """Kinematics, Eq. (6), and ``forward_dynamics``, Eq. (9), given the bias terms."""
    v, w = W[x + 3, j], W[x + 4, j]
    W[out, j], W[out + 1, j], W[out + 2, j] = kinematics_kernel(W[x + 2, j], v, w, W[p + _P_D, j])
    u1 = (W[tau, j] + W[tau + 1, j]) * W[p + _P_INV_RHO, j]  # Bbar tau, Eq. (8)
    u2 = (W[tau, j] - W[tau + 1, j]) * W[p + _P_R_RHO, j]
    W[out + 3, j] = (u1 - b1) * W[p + _P_INV_M11, j]  # Eq. (9)
    W[out + 4, j] = (u2 - b2) * W[p + _P_INV_M22, j]


@kernel
def _rate_viscous(W, j, x, tau, p, out):
    b1, b2 = _bias_viscous(W, j, x + 3, p)
    _forward(W, j, x, tau, p, out, b1, b2)


@kernel
def _rate_coulomb(W, j, x, tau, p, out):
    b1, b2 = _bias_coulomb(W, j, x + 3, p)
    _forward(W, j, x, tau, p, out, b1, b2)


@kernel
def _inverse(W, j, V_dot, p, out, b1, b2):
    """``inverse_dynamics`` given the bias terms."""
    u1 = W[p + _P_M11, j] * W[V_dot, j] + b1
    u2 = (W[p + _P_M22, j] * W[V_dot + 1, j] + b2) * W[p + _P_INV_R, j]
    half = W[p + _P_HALF, j]
    W[out, j], W[out + 1, j] = half * (u1 + u2), half * (u1 - u2)


@kernel
def _inverse_viscous(W, j, V, V_dot, p, out):
    b1, b2 = _bias_viscous(W, j, V, p)
    _inverse(W, j, V_dot, p, out, b1, b2)


@kernel
def _inverse_coulomb(W, j, V, V_dot, p, out):
    b1, b2 = _bias_coulomb(W, j, V, p)
    _inverse(W, j, V_dot, p, out, b1, b2)


def constraint_force(plant: Platform, q: np.ndarray, V: np.ndarray, tau: np.ndarray) -> np.ndarray:
    r"""Multiplier ``lam`` of Eq. (1) along a constrained motion, from the reduced dynamics.

    With :math:`\ddot q = S\dot V + \dot S V` and :math:`r = E\tau - C\dot q - F - M\ddot q`,
    Eq. (1) reads :math:`A^T\lambda = r`, so :math:`\lambda = A r / (A A^T)`. Cheaper than the
    4x4 solve of :meth:`Platform.constrained_dynamics` and equal to it (tested).
    """
    q = np.asarray(q, dtype=float)
    V = np.asarray(V, dtype=float)
    q_dot = plant.kinematics(q, V)
    V_dot = plant.forward_dynamics(q, V, tau)
    q_ddot = np.einsum("...ij,...j->...i", plant.null_space(q), V_dot) + np.einsum(
        "...ij,...j->...i", plant.null_space_rate(q, V), V
    )
    r = (
        np.einsum("...ij,...j->...i", plant.input_matrix(q), tau)
        - np.einsum("...ij,...j->...i", plant.coriolis_matrix(q, q_dot), q_dot)
        - plant.friction_force(q, q_dot)
        - np.einsum("...ij,...j->...i", plant.mass_matrix(q), q_ddot)
    )
    A = plant.constraint_matrix(q)[..., 0, :]
    return np.sum(A * r, axis=-1) / np.sum(A * A, axis=-1)
