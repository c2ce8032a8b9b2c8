r"""Posture stabilisation by smooth time-varying feedback, in the manner of Samson.

Inputs
    ``t``, ``q`` (measured pose of the tracked point), the goal sample ``q_r`` (a
    :class:`~nonholo.references.Pose`; ``V_r`` only enters the exact derivative).
Outputs
    ``V_c = (v_c, w_c)``, and ``dV_c/dt`` for a torque loop.
Parameters
    ``k1, k2, k3 > 0``; ``frequency > 0`` (rad/s).

No smooth time-invariant feedback stabilises the unicycle at a pose (Brockett's condition
fails); smooth feedback that depends on time periodically does [1, 2]. With ``e`` the error of
Eq. (12) between the axle midpoints (the goal's position in the robot frame, and
:math:`e_3 = \theta_r - \theta` wrapped to :math:`(-\pi, \pi]`), the law is

.. math::
    v_c = k_1 e_1, \qquad w_c = k_2 e_3 + k_3\, e_2 \sin(\nu t).                       \tag{S1}

It has the structure of Samson's time-varying point stabilisers for the chained form [1, 3]:
with :math:`z_1 = -e_3`, :math:`z_2 = -e_1`, :math:`z_3 = e_2` (the robot's pose in the goal
frame, seen from the robot), :math:`u_1 = w` and :math:`u_2 = v - z_3 w`, a goal with
``V_r = 0`` gives :math:`\dot z_1 = u_1, \dot z_2 = u_2, \dot z_3 = z_2 u_1`, and (S1) is
:math:`u_1 = -k_2 z_1 + h(t, z_3)`, :math:`u_2 = -k_1 z_2 - z_3 u_1`: a stable :math:`u_1` loop
driven by a smooth periodic excitation :math:`h(t, z_3) = k_3 z_3 \sin(\nu t)` that vanishes at
:math:`z_3 = 0`, and a :math:`u_2` that makes a quadratic form in :math:`(z_2, z_3)`
non-increasing. The particular ``h`` and ``u_2`` are this package's choice within that family
(an ``h`` linear in :math:`z_3` gives the :math:`O(t^{-1/2})` decay below, a quadratic one only
:math:`O(t^{-1/4})`), so the convergence argument is given here in full for them rather than
quoted from the print.

Convergence, Samson's argument [1, 3] for (S1): :math:`W = (e_1^2 + e_2^2)/2`, half the squared distance to
the goal, obeys

.. math::
    \dot W = -k_1 e_1^2 \le 0                                                          \tag{S2}

along the closed kinematic loop, so the distance never grows and everything stays bounded.
Barbalat's lemma gives :math:`e_1 \to 0` and then :math:`\dot e_1 = w e_2 - v \to 0`, so
:math:`w e_2 \to 0`. If the distance tended to :math:`c > 0`, :math:`e_2 \to \pm c` and
:math:`w \to 0`, hence :math:`e_3` would converge and :math:`w = k_2 e_3 + k_3 e_2\sin\nu t`
could not tend to 0: a contradiction. So the distance tends to 0, and then
:math:`\dot e_3 = -k_2 e_3 - k_3 e_2 \sin\nu t` takes :math:`e_3` to 0: global asymptotic
convergence of the pose to the goal, from every start.

The convergence is slow: not exponential. No smooth (Lipschitz) time-varying feedback makes the
unicycle exponentially stable [4]. Near the goal, averaging over the excitation gives
:math:`\dot e_2 \approx -c\, e_2^3` with

.. math::
    c = \frac{k_3^2 \nu^2 k_1}{2 (k_1^2 + \nu^2)(k_2^2 + \nu^2)},                        \tag{S3}

so :math:`e_2(t) \approx e_2(t_0) / \sqrt{1 + 2 c\, e_2(t_0)^2 (t - t_0)}`, about
:math:`(2ct)^{-1/2}`, with :math:`e_1 = O(e_2^2)` and :math:`e_3 = O(e_2)`. (S3) is largest at
:math:`\nu = \sqrt{k_1 k_2}`; it grows as :math:`k_3^2`, at the price of more weaving far away.

Smoothness: (S1) is smooth in ``(t, q)`` except where :math:`e_3` wraps. At
:math:`e_3 = \pm\pi` the closed loop has :math:`\dot e_3 = \mp k_2\pi - k_3 e_2\sin\nu t`, which
points inwards whenever :math:`k_3 |e_2| < k_2 \pi`; since :math:`|e_2|` never exceeds the start's
distance to the goal, a start closer than :math:`k_2\pi/k_3` never meets the wrap after
:math:`t = 0`.

Errors are formed between the axle midpoints of the robot and of the goal (the goal pose is
given for the tracked point, ``com_offset = d`` ahead of the axle, so the goal's axle midpoint is
``pose - d (cos th_r, sin th_r)``). The axle midpoint moves exactly as a unicycle with the
platform's ``V``, so the chained form and (S2) hold exactly for any ``d`` (NOTES.md item 5).

References
----------
.. [1] C. Samson, "Velocity and torque feedback control of a nonholonomic cart", in
   C. Canudas de Wit (ed.), Advanced Robot Control, Lecture Notes in Control and Information
   Sciences 162, Springer, 1991, pp. 125-151.
.. [2] J.-B. Pomet, "Explicit design of time-varying stabilizing control laws for a class of
   controllable systems without drift", Systems & Control Letters 18(2), 1992, pp. 147-158.
.. [3] C. Samson, "Control of chained systems: application to path following and
   time-varying point-stabilization of mobile robots", IEEE Trans. Automatic Control 40(1),
   1995, pp. 64-77.
.. [4] R. T. M'Closkey and R. M. Murray, "Exponential stabilization of driftless nonlinear
   control systems using homogeneous feedback", IEEE Trans. Automatic Control 42(5), 1997,
   pp. 614-628.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import set_positive_params
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import Builder, law_emitters
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos, wrap_pi
from nonholo.references.base import RefSample
from nonholo.tracking import (
    error_rate,
    error_rate_kernel,
    position_error_kernel,
)

__all__ = ["SamsonTimeVarying"]


@dataclass(frozen=True, eq=False)
class SamsonTimeVarying(KinematicController):
    r"""Smooth time-varying posture stabiliser (S1), Samson's chained-form design.

    Parameters
    ----------
    k1 : float or ndarray
        Longitudinal gain (1/s), > 0.
    k2 : float or ndarray
        Heading gain (1/s), > 0.
    k3 : float or ndarray
        Amplitude of the time-varying term (rad/(m s)), > 0.
    frequency : float or ndarray
        :math:`\nu` (rad/s), > 0, of the time-varying term.

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Pose
    >>> law = SamsonTimeVarying(k1=1.0, k2=1.0, k3=3.0, frequency=1.0)
    >>> goal = Pose((0.0, 0.0, 0.0)).sample(0.0)
    >>> law.command(np.pi / 2, np.array([0.0, 1.0, 0.0]), goal, 0.0)  # beside the goal
    array([ 0., -3.])
    """

    k1: float | np.ndarray = 1.0
    k2: float | np.ndarray = 1.0
    k3: float | np.ndarray = 3.0
    frequency: float | np.ndarray = 1.0

    def __post_init__(self) -> None:
        set_positive_params(self, ("k1", "k2", "k3", "frequency"))

    def law(self, t: float | np.ndarray, e: np.ndarray) -> np.ndarray:
        """(S1) as a function of time and the axle-midpoint error, shape (..., 2)."""
        e = np.asarray(e, dtype=float)
        v_c = self.k1 * e[..., 0]  # (S1)
        w_c = self.k2 * e[..., 2] + self.k3 * e[..., 1] * np.sin(self.frequency * t)  # (S1)
        return np.stack([v_c, w_c], axis=-1)

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """Velocity command (S1), shape (..., 2)."""
        return self.law(t, self.errors(q, ref, com_offset))

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``V_c`` and its exact derivative: the chain rule through Eq. (13) plus the explicit
        time derivative of the excitation ``sin(nu t)``."""
        e = self.errors(q, ref, com_offset)
        e_dot = error_rate(e, V, ref.V_r, 0.0)
        nu = self.frequency
        s, c = np.sin(nu * t), np.cos(nu * t)
        v_c_dot = self.k1 * e_dot[..., 0]
        w_c_dot = self.k2 * e_dot[..., 2] + self.k3 * (e_dot[..., 1] * s + e[..., 1] * nu * c)
        return self.law(t, e), np.stack([v_c_dot, w_c_dot], axis=-1)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> SamsonTimeVarying:
        """Random per-robot gains and frequencies for n robots, for the form tests."""
        return cls(
            rng.uniform(0.5, 2, n), rng.uniform(0.5, 2, n), rng.uniform(1, 4, n),
            rng.uniform(0.5, 3, n),
        )  # fmt: skip

    def pack(self, b: Builder, com_offset: float | np.ndarray) -> int:
        """Pack ``k1, k2, k3, frequency`` and ``shift = -com_offset`` (axle-midpoint errors)."""
        shift = -np.asarray(com_offset, dtype=float)
        return b.params(self.k1, self.k2, self.k3, self.frequency, shift)

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows)."""
        p = self.pack(b, com_offset)
        return law_emitters(b, p, _command, _command_rate, with_time=True)[0]

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, v_c_dot, w_c_dot)`` (4 rows)."""
        p = self.pack(b, com_offset)
        return law_emitters(b, p, _command, _command_rate, with_time=True)[1]

    def lyapunov(self, e: np.ndarray) -> np.ndarray:
        """(S2): ``W = (e1^2 + e2^2)/2``, shape (...,).

        Only positive semi-definite (it ignores the heading): it is the non-increasing function
        of Samson's argument, not a strict Lyapunov function.
        """
        e = np.asarray(e, dtype=float)
        return 0.5 * (e[..., 0] ** 2 + e[..., 1] ** 2)  # (S2)

    def lyapunov_rate(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        """Derivative of :meth:`lyapunov` for any error rate ``e_dot``, shape (...,)."""
        e = np.asarray(e, dtype=float)
        e_dot = np.asarray(e_dot, dtype=float)
        return e[..., 0] * e_dot[..., 0] + e[..., 1] * e_dot[..., 1]

    def averaged_decay_rate(self) -> float | np.ndarray:
        """``c`` of (S3) (1/(m^2 s)): near the goal ``e2' ~ -c e2^3`` on average."""
        k1, k2, k3, nu = self.k1, self.k2, self.k3, self.frequency
        return k3**2 * nu**2 * k1 / (2 * (k1**2 + nu**2) * (k2**2 + nu**2))  # (S3)


# ---------------------------------------------------------------------- compiled form
# Rows of SamsonTimeVarying.pack: k1, k2, k3, frequency, shift = -com_offset.
@kernel
def _command(W, j, q, ref, p, out, t):
    """``command`` of robot j at time t, (S1)."""
    e1, e2, _, _, _, _ = position_error_kernel(W, j, q, ref, W[p + 4, j])
    e3 = wrap_pi(W[ref + 2, j] - W[q + 2, j])  # Eq. (12)
    _, s = sincos(W[p + 3, j] * t)
    W[out, j] = W[p, j] * e1  # (S1)
    W[out + 1, j] = W[p + 1, j] * e3 + W[p + 2, j] * e2 * s  # (S1)


@kernel
def _command_rate(W, j, q, V, ref, p, out, t):
    """``command_rate`` of robot j at time t: (S1), its chain rule through Eq. (13) and the
    explicit time derivative of ``sin(nu t)``."""
    e1, e2, _, _, c3, s3 = position_error_kernel(W, j, q, ref, W[p + 4, j])
    e3 = wrap_pi(W[ref + 2, j] - W[q + 2, j])  # Eq. (12)
    k1, k2, k3, nu = W[p, j], W[p + 1, j], W[p + 2, j], W[p + 3, j]
    v_r, w_r = W[ref + 5, j], W[ref + 6, j]
    e1d, e2d, e3d = error_rate_kernel(e1, e2, c3, s3, W[V, j], W[V + 1, j], v_r, w_r, 0.0)
    c, s = sincos(nu * t)
    W[out, j] = k1 * e1  # (S1)
    W[out + 1, j] = k2 * e3 + k3 * e2 * s  # (S1)
    W[out + 2, j] = k1 * e1d
    W[out + 3, j] = k2 * e3d + k3 * (e2d * s + e2 * nu * c)
