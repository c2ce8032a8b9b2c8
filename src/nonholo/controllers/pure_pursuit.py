r"""Pure pursuit: steer on the arc through a goal point ahead on the reference (Coulter 1992).

Inputs
    ``q`` (measured pose of the tracked point), the reference sample at ``t`` and the
    reference itself (for the goal point).
Outputs
    ``V_c = (v_c, w_c)``, and its exact ``dV_c/dt`` for a torque loop.
Parameters
    ``reference``; ``lookahead > 0`` (s); ``k_along > 0`` (1/s).

Goal point. The reference cart's axle midpoint at the later time ``t + lookahead``,
:math:`g = p_r(t + T_L)` (clipped to the reference's duration): a point on the reference
path at a distance of about :math:`L = v_r T_L` ahead, so the look-ahead distance grows with
the speed, as industrial implementations scale it. In the frame of the robot's axle midpoint
``p`` (heading :math:`\theta`), :math:`x_L = u(\theta)\cdot(g - p)`,
:math:`y_L = n(\theta)\cdot(g - p)` with :math:`u = (\cos\theta, \sin\theta)`,
:math:`n = (-\sin\theta, \cos\theta)`.

Law. The arc through ``p``, tangent to the heading, that passes through the goal has curvature

.. math::
    \kappa = \frac{2 y_L}{x_L^2 + y_L^2}

(Coulter's :math:`\gamma = 2x/l^2` with ``l`` the distance to the goal and ``x`` its lateral
offset). The speed is the reference's with an along-track correction,

.. math::
    v_c = v_r + k_\mathrm{along}\, e_1, \qquad w_c = \kappa\, v_c,

with :math:`e_1` the longitudinal error of Eq. (12) between the axle midpoints at ``t``.

Stability. Near a straight reference at speed :math:`v_r`, with lateral offset ``y`` and
heading error :math:`\psi`, :math:`x_L \approx L`, :math:`y_L \approx -y - L\psi`, so
:math:`\dot y = v_r\psi`, :math:`\dot\psi = \kappa v_r` give

.. math::
    \ddot y + \frac{2}{T_L}\dot y + \frac{2}{T_L^2} y = 0, \qquad
    \dot e_1 = -k_\mathrm{along} e_1

to first order: locally exponentially stable, natural frequency :math:`\sqrt2/T_L`, damping
ratio :math:`1/\sqrt2`, independent of the speed. On a circle the robot on the cart's pose has
:math:`\kappa` exactly the circle's (the arc tangent to the circle through a later point of it
is the circle), so lines and circles are tracked without steady-state error. A path of varying
curvature is not: the chord's curvature is the path's averaged over the look-ahead, and a
residual error remains that shrinks as :math:`T_L \to 0` (measured in the tests), at the cost
of a less damped transient in distance terms. Pure pursuit has no global proof; it is the
industrial baseline. It assumes forward motion, :math:`v_c > 0`: a robot more than
:math:`v_r/k_\mathrm{along}` ahead of the cart reverses along the arc, away from the goal. The
law is singular only when the goal coincides with the robot's axle midpoint.

Smoothness. ``V_c`` is smooth in ``(t, q)`` away from that singularity, and
:meth:`PurePursuit.command_rate` is its exact derivative, except after the end of a finite
reference, where the goal stops (its velocity is then zero).

References
----------
.. [1] R. C. Coulter, "Implementation of the pure pursuit path tracking algorithm", Carnegie
   Mellon University, Robotics Institute, CMU-RI-TR-92-01, 1992.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import set_positive_params, show
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import REF_ROWS, Builder, NotCompilable, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.references.base import Reference, RefSample
from nonholo.references.circle import Circle
from nonholo.references.figure_eight import FigureEight
from nonholo.references.waypoints import Waypoints

__all__ = ["PurePursuit"]


@dataclass(frozen=True, eq=False)
class PurePursuit(KinematicController):
    """Pure pursuit of the reference cart's position ``lookahead`` seconds ahead.

    Parameters
    ----------
    reference : Reference
        The reference whose later position is the goal point.
    lookahead : float or ndarray
        Look-ahead time ``T_L`` (s), > 0: the goal is the cart's axle midpoint at ``t + T_L``.
    k_along : float or ndarray
        Along-track speed gain (1/s), > 0.

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Circle
    >>> ref = Circle(v=2.5, omega=1.0)
    >>> law = PurePursuit(ref, lookahead=0.5)
    >>> law.command(0.0, np.zeros(3), ref.sample(0.0), 0.0)  # on the cart: V_c = V_r
    array([2.5, 1. ])
    """

    reference: Reference
    lookahead: float | np.ndarray = 0.5
    k_along: float | np.ndarray = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.reference, Reference):
            raise ValueError(
                f"reference = {show(self.reference)}: must be a nonholo.references.Reference"
            )
        set_positive_params(self, ("lookahead", "k_along"))

    def goal(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Goal point ``g`` (the cart's axle midpoint at ``t + lookahead``) and its velocity.

        Shapes (..., 2). ``t`` is a time or an array of times (then the leading axis).
        """
        ahead = np.asarray(t, dtype=float) + np.asarray(self.lookahead)
        dur = self.reference.duration
        clipped = np.minimum(ahead, dur)
        s = self.reference.sample(clipped, 0.0)
        th = s.q_r[..., 2]
        speed = s.V_r[..., 0] * (ahead < dur)  # the goal rests after a finite reference ends
        return s.q_r[..., :2], speed[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)

    def _geometry(
        self, t: float | np.ndarray, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> tuple[np.ndarray, ...]:
        q = np.asarray(q, dtype=float)
        q_r = np.asarray(ref.q_r, dtype=float)
        d = np.asarray(com_offset)[..., None]
        th = q[..., 2]
        u, n = _u(th), _n(th)
        p = q[..., :2] - d * u  # axle midpoints
        p_r = q_r[..., :2] - d * _u(q_r[..., 2])
        g, g_dot = self.goal(t)
        rel = g - p
        x_l, y_l = np.sum(u * rel, axis=-1), np.sum(n * rel, axis=-1)
        e1 = np.sum(u * (p_r - p), axis=-1)
        e2 = np.sum(n * (p_r - p), axis=-1)
        return th, u, n, q_r, rel, g_dot, x_l, y_l, e1, e2

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """``(v_r + k_along e1, kappa v_c)``, shape (..., 2)."""
        _, _, _, _, _, _, x_l, y_l, e1, _ = self._geometry(t, q, ref, com_offset)
        v_c = np.asarray(ref.V_r, dtype=float)[..., 0] + self.k_along * e1
        kappa = 2.0 * y_l / (x_l**2 + y_l**2)
        return np.stack([v_c, kappa * v_c], axis=-1)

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
        th, u, n, q_r, _, g_dot, x_l, y_l, e1, e2 = self._geometry(t, q, ref, com_offset)
        v, w = V[..., 0], V[..., 1]
        rel_dot = g_dot - v[..., None] * u  # the axle midpoint moves along its heading
        x_l_dot = w * y_l + np.sum(u * rel_dot, axis=-1)
        y_l_dot = -w * x_l + np.sum(n * rel_dot, axis=-1)
        l2 = x_l**2 + y_l**2
        l2_dot = 2.0 * (x_l * x_l_dot + y_l * y_l_dot)
        kappa = 2.0 * y_l / l2
        kappa_dot = 2.0 * y_l_dot / l2 - 2.0 * y_l * l2_dot / l2**2
        c3 = np.cos(q_r[..., 2] - th)
        e1_dot = w * e2 + V_r[..., 0] * c3 - v  # Eq. (13), row 1
        v_c = V_r[..., 0] + self.k_along * e1
        v_c_dot = dV_r[..., 0] + self.k_along * e1_dot
        V_c = np.stack([v_c, kappa * v_c], axis=-1)
        return V_c, np.stack([v_c_dot, kappa_dot * v_c + kappa * v_c_dot], axis=-1)

    # ---------------------------------------------------------------- compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> PurePursuit:
        """A random reference (circle, figure eight or a finite spline) and per-robot gains."""
        kind = (Circle, FigureEight, Waypoints)[int(rng.integers(3))]
        return cls(kind.example(rng, n), rng.uniform(0.2, 1.5, n), rng.uniform(0.5, 2, n))

    def _compile(self, b: Builder, com_offset: float | np.ndarray) -> tuple[int, int, Callable]:
        """Packed ``(d, lookahead, k_along, duration)``, the goal rows (its time, then the
        reference block of the cart's axle midpoint there) and the reference's emitter."""
        sample = compiled_method(self.reference, "compile_sample", "sample")
        if sample is None:
            raise NotCompilable(
                f"PurePursuit: reference {type(self.reference).__name__} has no compiled form"
            )
        emit_goal = sample(b, 0.0)  # the axle midpoint: offset 0, as goal() samples it
        p = b.params(com_offset, self.lookahead, self.k_along, self.reference.duration)
        return p, b.scratch(1 + REF_ROWS), emit_goal

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows).

        The goal is the reference's own compiled form evaluated at ``t + lookahead`` in the
        loop (:meth:`Builder.value`); a reference without one raises
        :class:`~nonholo.kernels.builder.NotCompilable` (the numpy path runs).
        """
        p, g, emit_goal = self._compile(b, com_offset)

        def emit(t: str, q: int, ref: int, out: int) -> None:
            b.call(_pp_goal_time, t, p, g)
            emit_goal(b.value(g), g + 1)
            b.call(_pp_command, t, q, ref, p, g, out)

        return emit

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, v_c_dot, w_c_dot)`` (4 rows); raises as :meth:`compile_command`."""
        p, g, emit_goal = self._compile(b, com_offset)

        def emit(t: str, q: int, V: int, ref: int, out: int) -> None:
            b.call(_pp_goal_time, t, p, g)
            emit_goal(b.value(g), g + 1)
            b.call(_pp_command_rate, t, q, V, ref, p, g, out)

        return emit


def _u(th: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(th), np.sin(th)], axis=-1)


def _n(th: np.ndarray) -> np.ndarray:
    return np.stack([-np.sin(th), np.cos(th)], axis=-1)


# ---------------------------------------------------------------------- compiled form
# Rows of PurePursuit._compile: com_offset, lookahead, k_along, the reference's duration; the
# goal rows g: the goal's time, then the reference block there (offset 0: the axle midpoint).
@kernel
def _pp_goal_time(W, j, t, p, g):
    """``goal``'s sample time ``min(t + lookahead, duration)`` of robot j into row g."""
    W[g, j] = min(t + W[p + 1, j], W[p + 3, j])


@kernel
def _pp_geometry(W, j, t, q, ref, p, g):
    """``PurePursuit._geometry`` of robot j: ``(cos th, sin th, g_dot, x_L, y_L, e1, e2)``."""
    d = W[p, j]
    c, s = sincos(W[q + 2, j])
    px, py = W[q, j] - d * c, W[q + 1, j] - d * s  # axle midpoints
    prx, pry = W[ref, j] - d * W[ref + 3, j], W[ref + 1, j] - d * W[ref + 4, j]
    # the goal rests after a finite reference ends
    speed = W[g + 6, j] if t + W[p + 1, j] < W[p + 3, j] else 0.0
    gdx, gdy = speed * W[g + 4, j], speed * W[g + 5, j]
    rx, ry = W[g + 1, j] - px, W[g + 2, j] - py
    ex, ey = prx - px, pry - py
    return c, s, gdx, gdy, c * rx + s * ry, -s * rx + c * ry, c * ex + s * ey, -s * ex + c * ey


@kernel
def _pp_command(W, j, t, q, ref, p, g, out):
    """``PurePursuit.command`` of robot j."""
    _, _, _, _, x_l, y_l, e1, _ = _pp_geometry(W, j, t, q, ref, p, g)
    v_c = W[ref + 5, j] + W[p + 2, j] * e1
    kappa = 2.0 * y_l / (x_l * x_l + y_l * y_l)  # the arc through the goal (Coulter 1992)
    W[out, j], W[out + 1, j] = v_c, kappa * v_c


@kernel
def _pp_command_rate(W, j, t, q, V, ref, p, g, out):
    """``PurePursuit.command_rate`` of robot j: ``V_c`` and its exact derivative."""
    c, s, gdx, gdy, x_l, y_l, e1, e2 = _pp_geometry(W, j, t, q, ref, p, g)
    v, w = W[V, j], W[V + 1, j]
    rdx, rdy = gdx - v * c, gdy - v * s  # the axle midpoint moves along its heading
    x_l_dot = w * y_l + (c * rdx + s * rdy)
    y_l_dot = -w * x_l + (-s * rdx + c * rdy)
    l2 = x_l * x_l + y_l * y_l
    l2_dot = 2.0 * (x_l * x_l_dot + y_l * y_l_dot)
    kappa = 2.0 * y_l / l2
    kappa_dot = 2.0 * y_l_dot / l2 - 2.0 * y_l * l2_dot / (l2 * l2)
    c3, _ = sincos(W[ref + 2, j] - W[q + 2, j])
    e1_dot = w * e2 + W[ref + 5, j] * c3 - v  # Eq. (13), row 1
    k = W[p + 2, j]
    v_c = W[ref + 5, j] + k * e1
    v_c_dot = W[ref + 7, j] + k * e1_dot
    W[out, j], W[out + 1, j] = v_c, kappa * v_c
    W[out + 2, j], W[out + 3, j] = v_c_dot, kappa_dot * v_c + kappa * v_c_dot
