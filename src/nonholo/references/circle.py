"""The paper's reference cart on a circle (Section 5, Fig. 3), and a straight line."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, check_vector
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.references.base import Reference, RefSample, offset_point, write_block

__all__ = ["Circle", "Line"]


def _constant_velocity(
    t: np.ndarray | float, v: float, omega: float, start: np.ndarray, com_offset: float
) -> RefSample:
    """Exact solution of Eq. (11) for constant ``V_r = (v, omega)`` from ``q_r(0) = start``."""
    t = np.asarray(t, dtype=float)
    th0 = start[2]
    p0 = start[:2] - com_offset * np.array([np.cos(th0), np.sin(th0)])  # axle midpoint at t = 0
    th = th0 + omega * t
    wt = omega * t
    # (sin(th0 + wt) - sin th0) / omega, written to stay exact as omega -> 0
    with np.errstate(invalid="ignore", divide="ignore"):
        sinc_a = np.where(wt == 0, 1.0, np.sin(wt / 2) / (wt / 2 + (wt == 0)))
    mid = th0 + wt / 2
    chord = v * t * sinc_a
    px = p0[0] + chord * np.cos(mid)
    py = p0[1] + chord * np.sin(mid)
    q_r = offset_point(np.stack([px, py], axis=-1), th, com_offset)
    V_r = np.broadcast_to(np.array([v, omega]), (*t.shape, 2)).copy()
    return RefSample(q_r, V_r, np.zeros_like(V_r))


def _compile_constant_velocity(
    b: Builder, v: float, omega: float, start: np.ndarray, com_offset: Any
) -> Callable[[str, int], None]:
    """Compiled twin of :func:`_constant_velocity`: ``emit(t, out)`` writes the 9-row block."""
    th0 = start[2]
    d = np.asarray(com_offset, dtype=float)
    p0x = start[0] - d * np.cos(th0)  # as _constant_velocity's p0
    p0y = start[1] - d * np.sin(th0)
    p = b.params(v, omega, th0, p0x, p0y, d)

    def emit(t: str, out: int) -> None:
        b.call(_constant_velocity_kernel, t, p, out)

    return emit


@kernel
def _constant_velocity_kernel(W, j, t, p, out):
    """:func:`_constant_velocity` of robot j at time t (reference block rows)."""
    v, omega, th0, p0x, p0y, d = (
        W[p, j],
        W[p + 1, j],
        W[p + 2, j],
        W[p + 3, j],
        W[p + 4, j],
        W[p + 5, j],
    )
    th = th0 + omega * t
    wt = omega * t
    sinc_a = 1.0 if wt == 0 else math.sin(wt / 2) / (wt / 2)
    mid = th0 + wt / 2
    chord = v * t * sinc_a
    c_mid, s_mid = sincos(mid)
    px = p0x + chord * c_mid
    py = p0y + chord * s_mid
    write_block(W, j, out, px, py, th, d, v, omega, 0.0, 0.0)


@dataclass(frozen=True)
class Circle(Reference):
    """Reference cart with constant ``V_r = (v, omega)``: the paper's circle (Section 5).

    The cart's points move on circles of radius ``v / |omega|``.

    Parameters
    ----------
    v : float
        Forward speed ``v_r`` (m/s), > 0 (the velocity-gain law's convergence needs v_r > 0).
    omega : float
        Yaw rate ``w_r`` (rad/s); 0 gives a straight line.
    start : tuple of 3 floats
        ``q_r(0) = (x, y, theta)`` of the tracked point.

    Examples
    --------
    >>> ref = Circle(v=2.5, omega=1.0)
    >>> ref.radius, ref.center
    (2.5, (0.0, 2.5))
    """

    v: float = 2.5
    omega: float = 1.0
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "v", as_param("v", self.v))
        object.__setattr__(self, "omega", as_param("omega", self.omega))
        if np.ndim(self.v) or np.ndim(self.omega):
            raise ValueError("Circle v and omega must be scalars")
        check_param("v", self.v, lambda a: a > 0, "must be > 0")
        object.__setattr__(
            self, "start", tuple(float(s) for s in check_vector("start", self.start, 3))
        )

    @property
    def radius(self) -> float:
        """Radius (m) of the axle midpoint's circle (``inf`` for omega = 0)."""
        return float(self.v / abs(self.omega)) if self.omega else float("inf")

    @property
    def center(self) -> tuple[float, float]:
        """Centre of the circle traced by the tracked point at ``com_offset = 0`` (m)."""
        x, y, th = self.start
        r = self.v / self.omega if self.omega else float("inf")
        return (float(x - r * np.sin(th)), float(y + r * np.cos(th)))

    @property
    def period(self) -> float:
        """Time (s) of one lap, ``2 pi / |omega|``."""
        return float(2 * np.pi / abs(self.omega)) if self.omega else float("inf")

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """Evaluate the reference (see :meth:`Reference.sample`)."""
        return _constant_velocity(t, self.v, self.omega, np.array(self.start), com_offset)

    def compile_sample(self, b: Builder, com_offset: Any) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`sample`: ``emit(t, out)`` writes the reference block."""
        return _compile_constant_velocity(b, self.v, self.omega, np.array(self.start), com_offset)

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> Circle:
        """A random circle (or, one time in four, a straight line), for the form tests."""
        omega = 0.0 if rng.random() < 0.25 else float(rng.uniform(-2, 2))
        return cls(float(rng.uniform(0.5, 3)), omega, tuple(rng.uniform(-2, 2, 3)))


@dataclass(frozen=True)
class Line(Reference):
    """Reference cart driving a straight line at constant speed.

    Parameters
    ----------
    speed : float
        Forward speed (m/s), > 0.
    heading : float
        Direction of travel (rad).
    start : tuple of 2 floats
        Start of the tracked point (m).
    """

    speed: float = 1.0
    heading: float = 0.0
    start: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", as_param("speed", self.speed))
        object.__setattr__(self, "heading", as_param("heading", self.heading))
        if np.ndim(self.speed) or np.ndim(self.heading):
            raise ValueError("Line speed and heading must be scalars")
        check_param("speed", self.speed, lambda a: a > 0, "must be > 0")
        object.__setattr__(
            self, "start", tuple(float(s) for s in check_vector("start", self.start, 2))
        )

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """Evaluate the reference (see :meth:`Reference.sample`)."""
        start = np.array([*self.start, self.heading])
        return _constant_velocity(t, self.speed, 0.0, start, com_offset)

    def compile_sample(self, b: Builder, com_offset: Any) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`sample`: ``emit(t, out)`` writes the reference block."""
        start = np.array([*self.start, self.heading])
        return _compile_constant_velocity(b, self.speed, 0.0, start, com_offset)

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> Line:
        """A random line, for the form tests."""
        return cls(
            float(rng.uniform(0.5, 3)), float(rng.uniform(-4, 4)), tuple(rng.uniform(-2, 2, 2))
        )
