r"""Posture stabilisation in polar coordinates: the law of Aicardi, Casalino, Bicchi and Balestrino.

Inputs
    ``q`` (measured pose of the tracked point), the goal sample ``q_r`` (a
    :class:`~nonholo.references.Pose`; ``V_r`` only enters the exact derivative).
Outputs
    ``V_c = (v_c, w_c)``, and ``dV_c/dt`` for a torque loop.
Parameters
    ``gamma, k, h > 0``; ``lyapunov_weight > 0`` (only in :meth:`PolarPosture.lyapunov`).

No smooth (indeed no continuous) time-invariant feedback of ``q`` stabilises the unicycle at a
pose (Brockett's condition fails). This law escapes the obstruction by a change of coordinates
that is singular at the goal: in the polar coordinates

.. math::
    \rho = \sqrt{e_1^2 + e_2^2}, \qquad \alpha = \operatorname{atan2}(e_2, e_1), \qquad
    \theta = \alpha - e_3                                                            \tag{P1}

(:math:`\rho` the distance to the goal, :math:`\alpha` the angle from the robot's heading to the
line towards the goal, :math:`\theta` the angle of that line measured from the goal's heading;
both angles wrapped to :math:`(-\pi, \pi]`; ``e`` the error of Eq. (12), the goal's position in
the robot frame and :math:`e_3 = \theta_r - \theta`) a goal pose with ``V_r = 0`` gives

.. math::
    \dot\rho = -v\cos\alpha, \qquad \dot\alpha = -w + v\frac{\sin\alpha}{\rho}, \qquad
    \dot\theta = v\frac{\sin\alpha}{\rho},                                           \tag{P2}

and the law, Aicardi et al.'s [1] with their :math:`(\gamma, k, h)`, is

.. math::
    v_c = \gamma\,\rho\cos\alpha \;(= \gamma e_1), \qquad
    w_c = k\alpha + \gamma\frac{\cos\alpha\sin\alpha}{\alpha}(\alpha + h\theta).     \tag{P3}

With :math:`V = (\lambda\rho^2 + \alpha^2 + h\theta^2)/2` (any :math:`\lambda > 0`) the closed
kinematic loop gives

.. math::
    \dot V = -\lambda\gamma\rho^2\cos^2\alpha - k\alpha^2 \le 0,                      \tag{P4}

and LaSalle's argument [1] gives convergence of :math:`(\rho, \alpha, \theta)` to 0, so the pose to
the goal, from every start off the goal (global asymptotic convergence; the goal itself is not
a smooth equilibrium in ``q``, which Brockett forbids). Near the goal the convergence is
exponential: :math:`\dot\rho = -\gamma\rho\cos^2\alpha`, and :math:`(\alpha, \theta)` linearise to
:math:`\ddot\alpha + k\dot\alpha + \gamma^2 h\,\alpha = 0` (poles -1 and -2 at the defaults).
The robot ends driving forward into the goal along the goal's heading; it backs up when the goal
is behind it (:math:`\cos\alpha < 0`).

Smoothness: the law is smooth in ``q`` away from the goal except where an angle wraps.
:math:`\sin\alpha/\alpha` is evaluated as a sinc, so :math:`\alpha \to 0` is regular. At
:math:`\alpha = \pm\pi` the closed loop has :math:`\dot\alpha = \mp k\pi`, so :math:`\alpha`
leaves that line at once and never returns to it (a start on it, the goal straight behind,
turns one way or the other as rounding of :math:`e_2` decides); :math:`\theta` may cross
:math:`\pm\pi`, where :math:`w_c` switches while :math:`V` is continuous and keeps decreasing.
At the goal (:math:`\rho = 0`, where :math:`\alpha, \theta` are undefined) the command is 0;
its rate is that of the smooth :math:`v_c = \gamma e_1`, :math:`-\gamma v`, and 0 for
:math:`w_c` (both 0 for a robot at rest there).

Errors are formed between the axle midpoints of the robot and of the goal (the goal pose is
given for the tracked point, ``com_offset = d`` ahead of the axle, so the goal's axle midpoint is
``pose - d (cos th_r, sin th_r)``). The axle midpoint moves exactly as a unicycle with the
platform's ``V``, so (P2) and (P4) hold exactly for any ``d`` (NOTES.md item 5); the robot parks
its tracked point at the goal pose because the headings agree at the end.

References
----------
.. [1] M. Aicardi, G. Casalino, A. Bicchi and A. Balestrino, "Closed loop steering of
   unicycle-like vehicles via Lyapunov techniques", IEEE Robotics & Automation Magazine 2(1),
   1995, pp. 27-35.
.. [2] R. W. Brockett, "Asymptotic stability and feedback stabilization", in Differential
   Geometric Control Theory, Birkhauser, 1983, pp. 181-191.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import set_positive_params
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import Builder, law_emitters
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import atan2, hypot, sincos, wrap_pi
from nonholo.references.base import RefSample
from nonholo.tracking import (
    error_rate,
    error_rate_kernel,
    position_error_kernel,
    wrap_angle,
)

__all__ = ["PolarPosture", "polar_coordinates"]

# Below this |alpha| the derivative of sin(a)/a is taken from its Taylor series: the closed form
# (a cos a - sin a)/a^2 cancels; at 1e-2 both are good to ~1e-14 and the series' next term is 2e-19.
_SERIES_BELOW = 1e-2


def _sinc(a: np.ndarray) -> np.ndarray:
    """``sin(a)/a``, 1 at 0."""
    return np.sinc(a / np.pi)


def _sinc_rate(a: np.ndarray) -> np.ndarray:
    """``d/da (sin(a)/a) = (a cos a - sin a)/a^2``, smooth through 0."""
    small = np.abs(a) < _SERIES_BELOW
    b = np.where(small, 1.0, a)
    closed = (b * np.cos(b) - np.sin(b)) / b**2
    series = a * (-1.0 / 3.0 + a**2 * (1.0 / 30.0 - a**2 / 840.0))
    return np.where(small, series, closed)


def polar_coordinates(e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rho, alpha, theta)`` of (P1) from the error ``e`` of Eq. (12), each shape (...,).

    At ``rho = 0`` the angles are undefined; this returns ``alpha = 0``, ``theta = -e3``.
    """
    e = np.asarray(e, dtype=float)
    e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
    rho = np.hypot(e1, e2)  # (P1)
    # (P1); wrapped so that a goal straight behind is alpha = +pi whatever the sign of a zero e2:
    # with theta also in (-pi, pi], a start facing straight away then never meets a wrap.
    alpha = wrap_angle(np.arctan2(e2, e1))
    theta = wrap_angle(alpha - e3)  # (P1)
    return rho, alpha, theta


def _polar_rates(
    e: np.ndarray, e_dot: np.ndarray, rho: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chain rule of (P1) for any error rate: ``(rho', alpha', theta')``; zeros at ``rho = 0``."""
    e1, e2 = e[..., 0], e[..., 1]
    e1d, e2d, e3d = e_dot[..., 0], e_dot[..., 1], e_dot[..., 2]
    at_goal = rho == 0
    r = np.where(at_goal, 1.0, rho)
    rho_dot = np.where(at_goal, 0.0, (e1 * e1d + e2 * e2d) / r)
    alpha_dot = np.where(at_goal, 0.0, (e1 * e2d - e2 * e1d) / r**2)
    theta_dot = np.where(at_goal, 0.0, alpha_dot - e3d)
    return rho_dot, alpha_dot, theta_dot


@dataclass(frozen=True, eq=False)
class PolarPosture(KinematicController):
    r"""Polar-coordinate posture stabiliser of Aicardi et al. (1995), (P3).

    Parameters
    ----------
    gamma : float or ndarray
        Distance gain :math:`\gamma` (1/s), > 0: ``v_c = gamma * rho * cos(alpha)``.
    k : float or ndarray
        Steering gain (1/s), > 0.
    h : float or ndarray
        Weight of the goal-heading angle :math:`\theta` against :math:`\alpha`, > 0.
    lyapunov_weight : float or ndarray
        :math:`\lambda` (1/m^2), > 0, of the Lyapunov function (P4); it does not enter the law.

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Pose
    >>> law = PolarPosture(gamma=1.0, k=3.0, h=2.0)
    >>> goal = Pose((0.0, 0.0, 0.0)).sample(0.0)
    >>> law.command(0.0, np.array([-1.0, 0.0, 0.0]), goal, 0.0)  # behind the goal, facing it
    array([1., 0.])
    """

    gamma: float | np.ndarray = 1.0
    k: float | np.ndarray = 3.0
    h: float | np.ndarray = 2.0
    lyapunov_weight: float | np.ndarray = 1.0

    def __post_init__(self) -> None:
        set_positive_params(self, ("gamma", "k", "h", "lyapunov_weight"))

    def law(self, e: np.ndarray) -> np.ndarray:
        """(P3) as a function of the axle-midpoint error, shape (..., 2); 0 at the goal."""
        e = np.asarray(e, dtype=float)
        rho, alpha, theta = polar_coordinates(e)
        return self._law(e, rho, alpha, theta, np.sin(alpha), np.cos(alpha), _sinc(alpha))

    def _law(
        self,
        e: np.ndarray,
        rho: np.ndarray,
        alpha: np.ndarray,
        theta: np.ndarray,
        s: np.ndarray,
        c: np.ndarray,
        sc: np.ndarray,
    ) -> np.ndarray:
        """(P3) from the polar coordinates and sin, cos, sinc of alpha (shared with the rate)."""
        v_c = self.gamma * e[..., 0]  # (P3): gamma rho cos(alpha)
        w_c = self.k * alpha + self.gamma * c * (s + self.h * theta * sc)  # (P3)
        return np.stack([v_c, np.where(rho == 0, 0.0, w_c)], axis=-1)

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """Velocity command (P3), shape (..., 2)."""
        return self.law(self.errors(q, ref, com_offset))

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``V_c`` and its exact derivative along ``q_dot = S(q) V`` (chain rule through (P1)).

        The error rate is Eq. (13) at the axle midpoints, with ``ref.V_r`` (zero for a goal).
        """
        e = self.errors(q, ref, com_offset)
        e_dot = error_rate(e, V, ref.V_r, 0.0)
        rho, alpha, theta = polar_coordinates(e)
        _, alpha_dot, theta_dot = _polar_rates(e, e_dot, rho)
        g, k, h = self.gamma, self.k, self.h
        s, c, sc = np.sin(alpha), np.cos(alpha), _sinc(alpha)
        V_c = self._law(e, rho, alpha, theta, s, c, sc)
        v_c_dot = g * e_dot[..., 0]
        # w_c = k alpha + g sin a cos a + g h theta cos(a) sinc(a)
        w_c_dot = (
            k * alpha_dot
            + g * np.cos(2 * alpha) * alpha_dot
            + g * h * (theta_dot * c * sc + theta * (c * _sinc_rate(alpha) - s * sc) * alpha_dot)
        )
        w_c_dot = np.where(rho == 0, 0.0, w_c_dot)
        return V_c, np.stack([v_c_dot, w_c_dot], axis=-1)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> PolarPosture:
        """Random per-robot gains for n robots, for the form tests."""
        return cls(
            rng.uniform(0.5, 2, n), rng.uniform(1, 4, n), rng.uniform(0.5, 3, n),
            rng.uniform(0.5, 2, n),
        )  # fmt: skip

    def pack(self, b: Builder, com_offset: float | np.ndarray) -> int:
        """Pack ``gamma, k, h`` and ``shift = -com_offset`` (errors at the axle midpoints)."""
        return b.params(self.gamma, self.k, self.h, -np.asarray(com_offset, dtype=float))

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
        r"""(P4): :math:`(\lambda\rho^2 + \alpha^2 + h\theta^2)/2` of the axle-midpoint error, (...,)."""
        rho, alpha, theta = polar_coordinates(e)
        return 0.5 * (self.lyapunov_weight * rho**2 + alpha**2 + self.h * theta**2)  # (P4)

    def lyapunov_rate(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        """Derivative of :meth:`lyapunov` for any error rate ``e_dot``, shape (...,)."""
        e = np.asarray(e, dtype=float)
        e_dot = np.asarray(e_dot, dtype=float)
        rho, alpha, theta = polar_coordinates(e)
        _, alpha_dot, theta_dot = _polar_rates(e, e_dot, rho)
        rho_rho_dot = e[..., 0] * e_dot[..., 0] + e[..., 1] * e_dot[..., 1]
        return self.lyapunov_weight * rho_rho_dot + alpha * alpha_dot + self.h * theta * theta_dot

    def lyapunov_rate_closed_loop(self, e: np.ndarray) -> np.ndarray:
        """(P4) of the closed kinematic loop at a goal: ``-lambda gamma e1^2 - k alpha^2``, (...,)."""
        e = np.asarray(e, dtype=float)
        _, alpha, _ = polar_coordinates(e)
        return -self.lyapunov_weight * self.gamma * e[..., 0] ** 2 - self.k * alpha**2  # (P4)


# ---------------------------------------------------------------------- compiled form
# Rows of PolarPosture.pack: gamma, k, h, shift = -com_offset.
# mathlib's atan2, hypot and wrap_pi, not libm's atan2, hypot and fmod (a floored %): no call,
# so the loop over a chunk's robots vectorises. Its hypot has no rescaling: exact to an ulp
# for distances in (1.5e-154, 9.4e153) m; below about 1e-162 m it returns 0 where np.hypot
# does not, and the law takes its at-goal branch there (numpy's form a step later).
@kernel
def _polar(W, j, q, ref, p):
    """Errors and polar coordinates of robot j: ``(e1, e2, cos e3, sin e3, rho, alpha, theta,
    cos alpha, sin alpha, sinc alpha)``, (P1)."""
    e1, e2, _, _, c3, s3 = position_error_kernel(W, j, q, ref, W[p + 3, j])
    e3 = wrap_pi(W[ref + 2, j] - W[q + 2, j])  # Eq. (12)
    rho = hypot(e1, e2)  # (P1)
    alpha = wrap_pi(atan2(e2, e1))  # (P1)
    theta = wrap_pi(alpha - e3)  # (P1)
    c, s = sincos(alpha)
    sc = s / alpha if alpha != 0.0 else 1.0
    return e1, e2, c3, s3, rho, alpha, theta, c, s, sc


@kernel
def _command(W, j, q, ref, p, out):
    """``command`` of robot j, (P3); ``w_c = 0`` at the goal."""
    e1, _, _, _, rho, alpha, theta, c, s, sc = _polar(W, j, q, ref, p)
    g, k, h = W[p, j], W[p + 1, j], W[p + 2, j]
    W[out, j] = g * e1  # (P3): gamma rho cos(alpha)
    w_c = k * alpha + g * c * (s + h * theta * sc)  # (P3)
    W[out + 1, j] = 0.0 if rho == 0.0 else w_c


@kernel
def _command_rate(W, j, q, V, ref, p, out):
    """``command_rate`` of robot j: (P3) and its derivative through (P1) and Eq. (13)."""
    e1, e2, c3, s3, rho, alpha, theta, c, s, sc = _polar(W, j, q, ref, p)
    g, k, h = W[p, j], W[p + 1, j], W[p + 2, j]
    v_r, w_r = W[ref + 5, j], W[ref + 6, j]
    e1d, e2d, e3d = error_rate_kernel(e1, e2, c3, s3, W[V, j], W[V + 1, j], v_r, w_r, 0.0)
    at_goal = rho == 0.0
    r = 1.0 if at_goal else rho
    # x * x, not x**2: numba's power is a loop, which stops the loop over robots vectorising
    alpha_dot = 0.0 if at_goal else (e1 * e2d - e2 * e1d) / (r * r)
    theta_dot = 0.0 if at_goal else alpha_dot - e3d
    # _sinc_rate, as a select (both sides computed; the closed form's nan at 0 is not taken)
    a2 = alpha * alpha
    series = alpha * (-1.0 / 3.0 + a2 * (1.0 / 30.0 - a2 / 840.0))
    sinc_rate = series if abs(alpha) < _SERIES_BELOW else (alpha * c - s) / a2
    c2, _ = sincos(2 * alpha)
    W[out, j] = g * e1  # (P3)
    w_c = k * alpha + g * c * (s + h * theta * sc)  # (P3)
    W[out + 1, j] = 0.0 if at_goal else w_c
    W[out + 2, j] = g * e1d
    # w_c = k alpha + g sin a cos a + g h theta cos(a) sinc(a)
    w_c_dot = (
        k * alpha_dot
        + g * c2 * alpha_dot
        + g * h * (theta_dot * c * sc + theta * (c * sinc_rate - s * sc) * alpha_dot)
    )
    W[out + 3, j] = 0.0 if at_goal else w_c_dot
