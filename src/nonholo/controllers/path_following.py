r"""Samson's path-following law on the Serret-Frenet errors: follow a path, not a timing.

Inputs
    ``q`` (measured pose of the tracked point; the errors are formed at the axle midpoint).
    The reference sample is ignored: the law needs only the geometric path.
Outputs
    ``V_c = (v_c, w_c)``, and ``dV_c/dt`` for a torque loop.
Parameters
    ``path``; ``speed`` (a number, or a speed profile ``t -> v``); ``k2 > 0`` (1/m^2),
    ``k3 > 0`` (1/m).

Errors. With ``p0`` the axle midpoint and ``s`` the arc length of its closest point on the path
(the orthogonal projection), ``y`` its signed distance from the path (left positive) and
:math:`\theta_e = \theta - \theta_p(s)` the heading error, a unicycle moving with
``V = (v, w)`` obeys exactly the Serret-Frenet kinematics

.. math::
    \dot s = \frac{v\cos\theta_e}{1 - \kappa(s) y}, \qquad \dot y = v\sin\theta_e, \qquad
    \dot\theta_e = w - \kappa(s)\,\dot s.

(From :math:`p_0 = p(s) + y N(s)`, :math:`dT/ds = \kappa N`, :math:`dN/ds = -\kappa T`.) The
closest point always has :math:`1 - \kappa y \ge 0` (the second-order condition of the
minimum distance), with equality only at a centre of curvature, where the projection is not
unique and the law is singular.

Law (Samson 1992, 1995; Micaelli & Samson 1993). With :math:`v` the chosen speed,

.. math::
    v_c = v(t), \qquad
    w_c = \frac{v\,\kappa(s)\cos\theta_e}{1 - \kappa(s) y}
          - k_2\, v\, y\, \frac{\sin\theta_e}{\theta_e} - k_3 |v|\, \theta_e.

The first term keeps the robot's Frenet frame turning with the path; with it,
:math:`\dot\theta_e = -k_2 v y \operatorname{sinc}\theta_e - k_3|v|\theta_e`, and
:math:`W = k_2 y^2/2 + \theta_e^2/2` decreases as :math:`\dot W = -k_3 |v| \theta_e^2 \le 0`
(:meth:`PathFollowing.frenet_lyapunov`). For :math:`|\theta_e| < \pi`, a bounded curvature
and :math:`\int |v| dt = \infty`, y and theta_e converge to 0. Divided by :math:`\dot s`, the
closed loop in the arc length,

.. math::
    \frac{dy}{ds} = (1 - \kappa y)\tan\theta_e, \qquad
    \frac{d\theta_e}{ds} = -\frac{1 - \kappa y}{\cos\theta_e}
        \big(k_2\, y \operatorname{sinc}\theta_e + k_3 \operatorname{sgn}(v)\,\theta_e\big),

does not involve v: for any positive speed profile the robot draws the same curve, and
convergence is geometric (per metre, not per second). Near the path on a straight line it is
:math:`y'' + k_3 y' + k_2 y = 0` in ``s``: ``k3 = 2 sqrt(k2)`` is critically damped.

References
----------
.. [1] C. Samson, "Path following and time-varying feedback stabilization of a wheeled mobile
   robot", Proc. Int. Conf. on Advanced Robotics and Computer Vision (ICARCV), Singapore,
   1992.
.. [2] A. Micaelli and C. Samson, "Trajectory tracking for unicycle-type and
   two-steering-wheels mobile robots", INRIA Research Report RR-2097, 1993.
.. [3] C. Samson, "Control of chained systems application to path following and time-varying
   point-stabilization of mobile robots", IEEE Trans. Automatic Control 40(1), 1995,
   pp. 64-77.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, set_positive_params, show
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import Builder, NotCompilable, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.references.base import Reference, RefSample
from nonholo.references.paths import (
    CirclePath,
    LinePath,
    Path,
    PathReference,
    PathSample,
    SplinePath,
)

__all__ = ["PathFollowing"]

SpeedProfile = Callable[[float], Any]


def _sinc(x: np.ndarray) -> np.ndarray:
    """``sin(x) / x``, 1 at 0."""
    return np.sinc(x / np.pi)


def _sinc_rate(x: np.ndarray) -> np.ndarray:
    """``d/dx (sin x / x) = (x cos x - sin x) / x^2``; its Taylor series near 0."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-2
    xs = np.where(small, 1.0, x)
    exact = (xs * np.cos(xs) - np.sin(xs)) / xs**2
    series = -x / 3 + x**3 / 30 - x**5 / 840  # truncation < 1e-18 for |x| < 0.01
    return np.where(small, series, exact)


@dataclass(frozen=True, eq=False)
class PathFollowing(KinematicController):
    """Samson's path-following law: drive at ``speed`` and steer onto the path.

    Parameters
    ----------
    path : Path
        The geometric path (:class:`~nonholo.references.paths.LinePath`,
        :class:`~nonholo.references.paths.CirclePath`,
        :class:`~nonholo.references.paths.SplinePath`).
    speed : float or callable
        The forward speed ``v`` (m/s): a number > 0, or a speed profile ``t -> v(t)`` (a float,
        or an (N,) array for a batch) chosen freely; the geometric convergence does not depend
        on it, as long as ``|v|`` does not fade (``int |v| dt`` grows without bound). A profile
        needs ``speed_rate``.
    k2 : float or ndarray
        Lateral gain (1/m^2), > 0.
    k3 : float or ndarray
        Heading gain (1/m), > 0. ``k3 = 2 sqrt(k2)`` is critically damped near a straight path.
    speed_rate : callable, optional
        ``t -> dv/dt`` (m/s^2) of a speed profile (required with one, refused with a number),
        for the exact :meth:`command_rate`.

    Examples
    --------
    >>> from nonholo.references.paths import LinePath
    >>> law = PathFollowing(LinePath(), speed=1.0, k2=1.0, k3=2.0)
    >>> law.command(0.0, np.array([0.0, 1.0, 0.0]), None, 0.0)  # 1 m left of the x axis
    array([ 1., -1.])
    """

    path: Path
    speed: float | np.ndarray | SpeedProfile = 1.0
    k2: float | np.ndarray = 1.0
    k3: float | np.ndarray = 2.0
    speed_rate: SpeedProfile | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.path, Path):
            raise ValueError(
                f"path = {show(self.path)}: must be a nonholo.references.paths.Path "
                "(LinePath, CirclePath or SplinePath)"
            )
        if callable(self.speed):
            if not callable(self.speed_rate):
                raise ValueError(
                    f"speed_rate = {show(self.speed_rate)}: must be a callable t -> dv/dt when "
                    "speed is a profile (command_rate is exact, not a finite difference)"
                )
        else:
            if self.speed_rate is not None:
                raise ValueError(
                    f"speed_rate = {show(self.speed_rate)}: applies only to a speed profile; "
                    f"speed is the constant {show(self.speed)}"
                )
            speed = as_param("speed", self.speed)
            check_param("speed", speed, lambda a: a > 0, "must be > 0 (or a profile t -> v)")
            object.__setattr__(self, "speed", speed)
        set_positive_params(self, ("k2", "k3"))

    @classmethod
    def from_reference(
        cls, reference: Reference, k2: float | np.ndarray = 1.0, k3: float | np.ndarray = 2.0
    ) -> PathFollowing:
        """The law for a :class:`~nonholo.references.paths.PathReference`'s path and speed."""
        if not isinstance(reference, PathReference):
            raise ValueError(
                f"reference = {type(reference).__name__}: path following needs a path "
                "reference (nonholo.references.PathReference; in a scenario, [reference] "
                "type = 'path')"
            )
        return cls(reference.path, reference.speed, k2, k3)

    # ---------------------------------------------------------------- errors
    def _speed(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(v, dv/dt)`` at time t."""
        if callable(self.speed):
            rate = self.speed_rate
            assert rate is not None  # checked in __post_init__
            return np.asarray(self.speed(t), dtype=float), np.asarray(rate(t), dtype=float)
        return np.asarray(self.speed), np.zeros_like(np.asarray(self.speed))

    def _frenet(
        self, q: np.ndarray, com_offset: float | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, PathSample]:
        q = np.asarray(q, dtype=float)
        th = q[..., 2]
        p0 = (
            q[..., :2]
            - np.stack([np.cos(th), np.sin(th)], axis=-1) * np.asarray(com_offset)[..., None]
        )  # the axle midpoint: unicycle kinematics hold there exactly
        s, y, theta_e, g = self.path.frenet(p0, th)
        return s, y, theta_e, g

    def frenet_errors(
        self, q: np.ndarray, com_offset: float | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Serret-Frenet errors of the axle midpoint.

        Parameters
        ----------
        q : ndarray, shape (..., 3)
            Pose of the tracked point (``com_offset`` ahead of the axle midpoint).
        com_offset : float or ndarray
            The robot's tracked-point offset (m).

        Returns
        -------
        s : ndarray, shape (...)
            Arc length of the closest path point (m).
        y : ndarray, shape (...)
            Signed lateral distance (m), > 0 left of the path.
        theta_e : ndarray, shape (...)
            Heading error ``theta - theta_p(s)`` (rad), wrapped to (-pi, pi].
        """
        s, y, theta_e, _ = self._frenet(q, com_offset)
        return s, y, theta_e

    def frenet_lyapunov(self, y: np.ndarray, theta_e: np.ndarray) -> np.ndarray:
        """``W = k2 y^2 / 2 + theta_e^2 / 2``; along the kinematic loop ``W' = -k3 |v| theta_e^2``."""
        return 0.5 * self.k2 * np.asarray(y) ** 2 + 0.5 * np.asarray(theta_e) ** 2

    # ---------------------------------------------------------------- law
    def command(
        self, t: float, q: np.ndarray, ref: RefSample | None, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """Velocity command ``(v(t), w_c)`` of Samson's law, shape (..., 2); ``ref`` is unused."""
        v, _ = self._speed(t)
        _, y, te, g = self._frenet(q, com_offset)
        kappa = g.curvature
        w = (
            v * kappa * np.cos(te) / (1 - kappa * y)  # the path's own turn rate
            - self.k2 * v * y * _sinc(te)
            - self.k3 * np.abs(v) * te
        )
        v, w = np.broadcast_arrays(v, w)
        return np.stack([v, w], axis=-1)

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample | None,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``V_c`` and its exact derivative along ``q_dot = S(q) V`` (Frenet kinematics, measured V)."""
        v, v_dot = self._speed(t)
        _, y, te, g = self._frenet(q, com_offset)
        V = np.asarray(V, dtype=float)
        v_m, w_m = V[..., 0], V[..., 1]  # measured: the Frenet errors move with them
        kappa, kappa_s = g.curvature, g.curvature_rate
        c, sn = np.cos(te), np.sin(te)
        D = 1 - kappa * y
        s_dot = v_m * c / D
        y_dot = v_m * sn
        te_dot = w_m - kappa * s_dot
        kappa_dot = kappa_s * s_dot
        D_dot = -(kappa_dot * y + kappa * y_dot)
        sc, sc_dot = _sinc(te), _sinc_rate(te)
        sign = np.sign(v)

        t1 = v * kappa * c / D
        t1_dot = (v_dot * kappa * c + v * kappa_dot * c - v * kappa * sn * te_dot) / D - (
            t1 * D_dot / D
        )
        t2 = self.k2 * v * y * sc
        t2_dot = self.k2 * (v_dot * y * sc + v * y_dot * sc + v * y * sc_dot * te_dot)
        t3 = self.k3 * np.abs(v) * te
        t3_dot = self.k3 * (sign * v_dot * te + np.abs(v) * te_dot)

        w_c, w_c_dot = t1 - t2 - t3, t1_dot - t2_dot - t3_dot
        v_c, w_c, v_c_dot, w_c_dot = np.broadcast_arrays(v, w_c, v_dot, w_c_dot)
        return np.stack([v_c, w_c], axis=-1), np.stack([v_c_dot, w_c_dot], axis=-1)

    # ---------------------------------------------------------------- compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> PathFollowing:
        """A small random path (line, circle or spline) and random per-robot speed and gains."""
        kind = (LinePath, CirclePath, SplinePath)[int(rng.integers(3))]
        return cls(
            kind.example(rng, n), rng.uniform(0.5, 2, n), rng.uniform(0.5, 2, n),
            rng.uniform(1, 3, n),
        )  # fmt: skip

    def _compile(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> tuple[Callable[[int, int], None], int, int]:
        """The path's compiled Frenet errors, the packed ``(d, v, k2, k3)`` and 8 scratch rows
        (the axle-midpoint pose, then ``s, y, theta_e, kappa, kappa_s``)."""
        if callable(self.speed):
            raise NotCompilable("PathFollowing with a speed profile has no compiled form")
        frenet = compiled_method(self.path, "compile_frenet", "project", "evaluate")
        if frenet is None:
            raise NotCompilable(f"path {type(self.path).__name__} has no compiled form")
        p = b.params(com_offset, self.speed, self.k2, self.k3)
        return frenet(b), p, b.scratch(8)

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows).

        Raises :class:`~nonholo.kernels.builder.NotCompilable` for a speed profile or a path
        without a compiled form (the numpy path runs).
        """
        frenet, p, s = self._compile(b, com_offset)

        def emit(t: str, q: int, ref: int, out: int) -> None:
            b.call(_axle_pose, q, p, s)
            frenet(s, s + 3)
            b.call(_pf_command, s + 3, p, out)

        return emit

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, v_c_dot, w_c_dot)`` (4 rows); raises as :meth:`compile_command`."""
        frenet, p, s = self._compile(b, com_offset)

        def emit(t: str, q: int, V: int, ref: int, out: int) -> None:
            b.call(_axle_pose, q, p, s)
            frenet(s, s + 3)
            b.call(_pf_command_rate, s + 3, V, p, out)

        return emit


# ---------------------------------------------------------------------- compiled form
# Rows of PathFollowing._compile: com_offset, speed, k2, k3.
@kernel
def _axle_pose(W, j, q, p, out):
    """The axle midpoint's pose of robot j into rows ``out .. out + 2``."""
    c, sn = sincos(W[q + 2, j])
    W[out, j] = W[q, j] - c * W[p, j]
    W[out + 1, j] = W[q + 1, j] - sn * W[p, j]
    W[out + 2, j] = W[q + 2, j]


@kernel
def _sinc_kernel(x):
    """``_sinc`` of one value: ``np.sinc(x / pi)``, by numpy's formula."""
    y = np.pi * (x / np.pi)
    y = np.pi * 1.0e-20 if y == 0 else y
    _, s = sincos(y)
    return s / y


@kernel
def _sinc_rate_kernel(x):
    """``_sinc_rate`` of one value."""
    if abs(x) < 1e-2:
        x2 = x * x  # products, not **: numba's power is a loop that keeps a loop scalar
        return x * (-1.0 / 3.0 + x2 * (1.0 / 30.0 - x2 / 840.0))
    c, s = sincos(x)
    return (x * c - s) / (x * x)


@kernel
def _pf_command(W, j, f, p, out):
    """``PathFollowing.command`` of robot j from the Frenet rows ``s, y, theta_e, kappa``."""
    v, k2, k3 = W[p + 1, j], W[p + 2, j], W[p + 3, j]
    y, te, kappa = W[f + 1, j], W[f + 2, j], W[f + 3, j]
    c, _ = sincos(te)
    W[out, j] = v
    W[out + 1, j] = (
        v * kappa * c / (1 - kappa * y)  # the path's own turn rate
        - k2 * v * y * _sinc_kernel(te)
        - k3 * abs(v) * te
    )


@kernel
def _pf_command_rate(W, j, f, V, p, out):
    """``PathFollowing.command_rate`` of robot j (constant speed: ``v_dot = 0``)."""
    v, k2, k3 = W[p + 1, j], W[p + 2, j], W[p + 3, j]
    v_dot = 0.0
    y, te, kappa, kappa_s = W[f + 1, j], W[f + 2, j], W[f + 3, j], W[f + 4, j]
    v_m, w_m = W[V, j], W[V + 1, j]  # measured: the Frenet errors move with them
    c, sn = sincos(te)
    D = 1 - kappa * y
    s_dot = v_m * c / D
    y_dot = v_m * sn
    te_dot = w_m - kappa * s_dot
    kappa_dot = kappa_s * s_dot
    D_dot = -(kappa_dot * y + kappa * y_dot)
    sc, sc_dot = _sinc_kernel(te), _sinc_rate_kernel(te)
    sign = np.sign(v)

    t1 = v * kappa * c / D
    t1_dot = (v_dot * kappa * c + v * kappa_dot * c - v * kappa * sn * te_dot) / D - (
        t1 * D_dot / D
    )
    t2 = k2 * v * y * sc
    t2_dot = k2 * (v_dot * y * sc + v * y_dot * sc + v * y * sc_dot * te_dot)
    t3 = k3 * abs(v) * te
    t3_dot = k3 * (sign * v_dot * te + abs(v) * te_dot)
    W[out, j], W[out + 1, j] = v, t1 - t2 - t3
    W[out + 2, j], W[out + 3, j] = v_dot, t1_dot - t2_dot - t3_dot
