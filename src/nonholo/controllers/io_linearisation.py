r"""Input-output linearisation of a point ahead of the axle (Yamamoto and Yun).

Inputs
    ``q`` (measured pose of the tracked point), the reference sample ``(q_r, V_r, dV_r)``.
Outputs
    ``V_c = (v_c, w_c)``, and its exact ``dV_c/dt`` for a torque loop.
Parameters
    ``b > 0`` (m): the controlled point's distance ahead of the axle midpoint; ``k > 0``
    (1/s): the gain of the linearised loop.

Output. With ``p`` the robot's axle midpoint and :math:`u(\theta) = (\cos\theta, \sin\theta)`,
:math:`n(\theta) = (-\sin\theta, \cos\theta)`, the output is the point
:math:`y = p + b\,u(\theta)`, and the reference cart's point is
:math:`y_r = p_r + b\,u(\theta_r)`. Along the steering system (6),

.. math::
    \dot y = T(\theta) V, \qquad
    T(\theta) = \begin{bmatrix} \cos\theta & -b\sin\theta \\ \sin\theta & b\cos\theta \end{bmatrix},
    \qquad \det T = b \ne 0,

so the input-output map is invertible for ``b > 0`` (at ``b = 0`` it is not: the axle midpoint
cannot move sideways). The law

.. math::
    V_c = T(\theta)^{-1}\big(\dot y_r + k\,(y_r - y)\big), \qquad
    T^{-1} = \begin{bmatrix} \cos\theta & \sin\theta \\ -\sin\theta/b & \cos\theta/b \end{bmatrix},
    \qquad \dot y_r = T(\theta_r) V_r,

gives the linear, decoupled :math:`\dot y_r - \dot y = -k(y_r - y)` on the kinematic loop
(``V = V_c``): the output error decays as :math:`e^{-kt}` from any start, for any reference
(:math:`V(y, t)` candidate :math:`|y_r - y|^2/2`, :math:`\dot{} = -k|y_r - y|^2`). Its rate,
:meth:`IOLinearisation.command_rate`, is exact by the chain rule: with the measured ``V``,
:math:`\dot y = T(\theta)V`,
:math:`\ddot y_r = \dot v_r u_r + v_r w_r n_r + b\dot w_r n_r - b w_r^2 u_r` and
:math:`dT^{-1}/dt = w\,\partial T^{-1}/\partial\theta`.

Internal dynamics (what this means for the heading). Two outputs take both inputs, so the
heading is not controlled: once :math:`y = y_r`, :math:`\dot y = \dot y_r` fixes
:math:`w = n(\theta)\cdot\dot y_r / b`, and with :math:`e_3 = \theta_r - \theta`

.. math::
    \dot e_3 = w_r(1 - \cos e_3) - \frac{v_r}{b}\sin e_3 .

For :math:`v_r > 0` the equilibrium :math:`e_3 = 0` is exponentially stable (rate
:math:`v_r/b`), the only other equilibrium :math:`\tan(e_3/2) = v_r/(b w_r)` is unstable, and
the heading, hence the axle-midpoint error :math:`p_r - p = (y_r - y) - b(u_r - u)`, converges
as well: the law tracks the heading only through these zero dynamics, which are stable when
driving forward and unstable in reverse (:math:`v_r < 0`). A smaller ``b`` makes them faster
and ``T`` nearer singular (larger ``w_c`` for the same error).

The errors reported (:meth:`~nonholo.controllers.KinematicController.errors`) are the usual
Eq. (12) errors between the axle midpoints.

References
----------
.. [1] Y. Yamamoto and X. Yun, "Coordinating locomotion and manipulation of a mobile
   manipulator", IEEE Trans. Automatic Control 39(6), 1994, pp. 1326-1332.
.. [2] B. Siciliano, L. Sciavicco, L. Villani and G. Oriolo, *Robotics: Modelling, Planning
   and Control*, Springer, 2009, Section 11.6.2 (input/output linearization).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import set_positive_params
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import Builder, law_emitters
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.references.base import RefSample

__all__ = ["IOLinearisation"]


@dataclass(frozen=True, eq=False)
class IOLinearisation(KinematicController):
    """Input-output linearisation of the point ``b`` ahead of the axle midpoint.

    Parameters
    ----------
    b : float or ndarray
        Distance (m) of the controlled point ahead of the axle midpoint, > 0.
    k : float or ndarray
        Gain (1/s) of the linear output-error loop, > 0.

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Circle
    >>> law = IOLinearisation(b=0.5, k=1.0)
    >>> ref = Circle(v=2.5, omega=1.0).sample(0.0)
    >>> law.command(0.0, np.zeros(3), ref, 0.0)  # on the reference: V_c = V_r
    array([2.5, 1. ])
    """

    b: float | np.ndarray = 0.5
    k: float | np.ndarray = 1.0

    def __post_init__(self) -> None:
        set_positive_params(self, ("b", "k"))

    def output_points(
        self, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``y`` and ``y_r``: the points ``b`` ahead of robot and cart axle midpoints, (..., 2)."""
        q, q_r = np.asarray(q, dtype=float), np.asarray(ref.q_r, dtype=float)
        shift = np.asarray(self.b) - np.asarray(com_offset)  # q holds the point d ahead
        y = q[..., :2] + shift[..., None] * _u(q[..., 2])
        y_r = q_r[..., :2] + shift[..., None] * _u(q_r[..., 2])
        return y, y_r

    def _parts(
        self, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> tuple[np.ndarray, ...]:
        q = np.asarray(q, dtype=float)
        V_r = np.asarray(ref.V_r, dtype=float)
        th, th_r = q[..., 2], np.asarray(ref.q_r, dtype=float)[..., 2]
        y, y_r = self.output_points(q, ref, com_offset)
        b = np.asarray(self.b)[..., None]
        u_r, n_r = _u(th_r), _n(th_r)
        y_r_dot = V_r[..., :1] * u_r + b * V_r[..., 1:] * n_r  # T(th_r) V_r
        return th, y, y_r, y_r_dot, u_r, n_r

    def _inverse(self, th: np.ndarray, r: np.ndarray) -> np.ndarray:
        """``T(th)^-1 r``, shape (..., 2)."""
        c, s = np.cos(th), np.sin(th)
        return np.stack(
            [c * r[..., 0] + s * r[..., 1], (-s * r[..., 0] + c * r[..., 1]) / self.b], axis=-1
        )

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """``V_c = T(theta)^-1 (y_r' + k (y_r - y))``, shape (..., 2)."""
        th, y, y_r, y_r_dot, _, _ = self._parts(q, ref, com_offset)
        return self._inverse(th, y_r_dot + np.asarray(self.k)[..., None] * (y_r - y))

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``V_c`` and its exact derivative along the motion with measured ``V``."""
        V = np.asarray(V, dtype=float)
        V_r, dV_r = np.asarray(ref.V_r, dtype=float), np.asarray(ref.dV_r, dtype=float)
        th, y, y_r, y_r_dot, u_r, n_r = self._parts(q, ref, com_offset)
        b = np.asarray(self.b)[..., None]
        k = np.asarray(self.k)[..., None]
        r = y_r_dot + k * (y_r - y)
        y_dot = V[..., :1] * _u(th) + b * V[..., 1:] * _n(th)  # T(th) V, the measured motion
        v_r, w_r = V_r[..., :1], V_r[..., 1:]
        y_r_ddot = (dV_r[..., :1] - b * w_r**2) * u_r + (v_r * w_r + b * dV_r[..., 1:]) * n_r
        r_dot = y_r_ddot + k * (y_r_dot - y_dot)
        c, s, w = np.cos(th), np.sin(th), V[..., 1]
        # d/dt T^-1 = w dT^-1/dth, dT^-1/dth = [[-s, c], [-c/b, -s/b]]
        dinv_r = np.stack(
            [w * (-s * r[..., 0] + c * r[..., 1]), -w * (c * r[..., 0] + s * r[..., 1]) / self.b],
            axis=-1,
        )
        return self._inverse(th, r), dinv_r + self._inverse(th, r_dot)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> IOLinearisation:
        """Random per-robot ``b`` and ``k`` for n robots, for the form tests."""
        return cls(b=rng.uniform(0.1, 1.0, n), k=rng.uniform(0.5, 3.0, n))

    def pack(self, b: Builder, com_offset: float | np.ndarray) -> int:
        """Pack ``b``, ``k`` and ``shift = b - com_offset``; returns the first row."""
        shift = np.asarray(self.b) - np.asarray(com_offset)
        return b.params(self.b, self.k, shift)

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows)."""
        p = self.pack(b, com_offset)
        return law_emitters(b, p, _command, _command_rate)[0]

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, v_c_dot, w_c_dot)`` (4 rows)."""
        p = self.pack(b, com_offset)
        return law_emitters(b, p, _command, _command_rate)[1]

    def lyapunov(self, e: np.ndarray) -> np.ndarray:
        r"""``|y_r - y|^2 / 2`` as a function of the axle-midpoint errors ``e``, shape (...,).

        In the robot frame :math:`y_r - y = (e_1 + b(\cos e_3 - 1),\; e_2 + b\sin e_3)`. On
        the kinematic loop it decays as :math:`e^{-2kt}`; it vanishes on the whole set
        :math:`y = y_r` (any heading), so it is the output's Lyapunov function, not the full
        error's: the heading converges through the zero dynamics.
        """
        z1, z2 = self._frame_output_error(np.asarray(e, dtype=float))
        return 0.5 * (z1**2 + z2**2)

    def lyapunov_rate(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        """Derivative of :meth:`lyapunov` for an error rate ``e_dot`` (chain rule), (...,)."""
        e, e_dot = np.asarray(e, dtype=float), np.asarray(e_dot, dtype=float)
        z1, z2 = self._frame_output_error(e)
        s3, c3 = np.sin(e[..., 2]), np.cos(e[..., 2])
        z1_dot = e_dot[..., 0] - self.b * s3 * e_dot[..., 2]
        z2_dot = e_dot[..., 1] + self.b * c3 * e_dot[..., 2]
        return z1 * z1_dot + z2 * z2_dot

    def _frame_output_error(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``y_r - y`` in the robot frame from the axle-midpoint errors of Eq. (12)."""
        e3 = e[..., 2]
        return e[..., 0] + self.b * (np.cos(e3) - 1.0), e[..., 1] + self.b * np.sin(e3)

    def zero_dynamics_rate(self, e3: np.ndarray, V_r: np.ndarray) -> np.ndarray:
        r"""Heading-error rate on :math:`y = y_r`: :math:`w_r(1 - \cos e_3) - (v_r/b)\sin e_3`."""
        e3 = np.asarray(e3, dtype=float)
        V_r = np.asarray(V_r, dtype=float)
        return V_r[..., 1] * (1 - np.cos(e3)) - V_r[..., 0] / self.b * np.sin(e3)


def _u(th: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(th), np.sin(th)], axis=-1)


def _n(th: np.ndarray) -> np.ndarray:
    return np.stack([-np.sin(th), np.cos(th)], axis=-1)


# ---------------------------------------------------------------------- compiled form
# Rows of IOLinearisation.pack: b, k, shift = b - com_offset.
@kernel
def _parts(W, j, q, ref, p):
    """``_parts`` of robot j: ``(c, s, r1, r2, y_r_dot)`` with ``r = y_r' + k (y_r - y)``."""
    bb, k, shift = W[p, j], W[p + 1, j], W[p + 2, j]
    c, s = sincos(W[q + 2, j])
    c_r, s_r = W[ref + 3, j], W[ref + 4, j]
    v_r, w_r = W[ref + 5, j], W[ref + 6, j]
    y1, y2 = W[q, j] + shift * c, W[q + 1, j] + shift * s
    y_r1, y_r2 = W[ref, j] + shift * c_r, W[ref + 1, j] + shift * s_r
    y_r_dot1 = v_r * c_r + bb * w_r * -s_r  # T(th_r) V_r
    y_r_dot2 = v_r * s_r + bb * w_r * c_r
    r1 = y_r_dot1 + k * (y_r1 - y1)
    r2 = y_r_dot2 + k * (y_r2 - y2)
    return c, s, r1, r2, y_r_dot1, y_r_dot2


@kernel
def _command(W, j, q, ref, p, out):
    """``command`` of robot j: ``V_c = T(theta)^-1 (y_r' + k (y_r - y))``."""
    c, s, r1, r2, _, _ = _parts(W, j, q, ref, p)
    W[out, j] = c * r1 + s * r2
    W[out + 1, j] = (-s * r1 + c * r2) / W[p, j]


@kernel
def _command_rate(W, j, q, V, ref, p, out):
    """``command_rate`` of robot j: ``V_c`` and its derivative with the measured V."""
    c, s, r1, r2, y_r_dot1, y_r_dot2 = _parts(W, j, q, ref, p)
    bb, k = W[p, j], W[p + 1, j]
    c_r, s_r = W[ref + 3, j], W[ref + 4, j]
    v_r, w_r, vd_r, wd_r = W[ref + 5, j], W[ref + 6, j], W[ref + 7, j], W[ref + 8, j]
    v, w = W[V, j], W[V + 1, j]
    y_dot1 = v * c + bb * w * -s  # T(th) V, the measured motion
    y_dot2 = v * s + bb * w * c
    a1, a2 = vd_r - bb * (w_r * w_r), v_r * w_r + bb * wd_r
    r_dot1 = (a1 * c_r + a2 * -s_r) + k * (y_r_dot1 - y_dot1)
    r_dot2 = (a1 * s_r + a2 * c_r) + k * (y_r_dot2 - y_dot2)
    # d/dt T^-1 = w dT^-1/dth, dT^-1/dth = [[-s, c], [-c/b, -s/b]]
    W[out, j] = c * r1 + s * r2
    W[out + 1, j] = (-s * r1 + c * r2) / bb
    W[out + 2, j] = w * (-s * r1 + c * r2) + (c * r_dot1 + s * r_dot2)
    W[out + 3, j] = -w * (c * r1 + s * r2) / bb + (-s * r_dot1 + c * r_dot2) / bb
