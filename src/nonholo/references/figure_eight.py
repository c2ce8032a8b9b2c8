"""A figure-eight reference whose speed and curvature vary along the path."""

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
from nonholo.references.base import (
    Reference,
    RefSample,
    flat_output_velocity,
    flat_output_velocity_kernel,
    offset_point,
    write_block,
)

__all__ = ["FigureEight"]


@dataclass(frozen=True)
class FigureEight(Reference):
    r"""Figure eight traced by the reference cart's axle midpoint.

    .. math::
        x = c_x + a \sin(2\pi t/T), \qquad y = c_y + \tfrac{a}{2}\sin(4\pi t/T),

    with :math:`\theta_r = \operatorname{atan2}(\dot y, \dot x)` made continuous,
    :math:`v_r = |(\dot x, \dot y)|` and
    :math:`w_r = (\dot x\ddot y - \dot y\ddot x)/v_r^2`. The speed never vanishes
    (:math:`\dot x = 0` only where :math:`\dot y = \mp a\Omega`), and the heading stays in
    :math:`[-5\pi/4, \pi/4]`, so a branch cut at :math:`\pi/2` keeps it continuous without
    unwrapping.

    Parameters
    ----------
    amplitude : float
        Half-width ``a`` (m), > 0.
    period : float
        Time ``T`` (s) of one figure eight, > 0.
    center : tuple of 2 floats
        Crossing point (m).
    """

    amplitude: float = 2.0
    period: float = 20.0
    center: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("amplitude", "period"):
            value = as_param(name, getattr(self, name))
            if np.ndim(value):
                raise ValueError(f"FigureEight {name} must be a scalar")
            check_param(name, value, lambda a: a > 0, "must be > 0")
            object.__setattr__(self, name, value)
        object.__setattr__(
            self, "center", tuple(float(c) for c in check_vector("center", self.center, 2))
        )

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """Evaluate the reference (see :meth:`Reference.sample`)."""
        t = np.asarray(t, dtype=float)
        a, W = self.amplitude, 2 * np.pi / self.period
        s1, c1 = np.sin(W * t), np.cos(W * t)
        s2, c2 = np.sin(2 * W * t), np.cos(2 * W * t)
        x, y = self.center[0] + a * s1, self.center[1] + 0.5 * a * s2
        xd, yd = a * W * c1, a * W * c2
        d1 = np.stack([xd, yd], axis=-1)
        d2 = np.stack([-a * W**2 * s1, -2 * a * W**2 * s2], axis=-1)
        d3 = np.stack([-a * W**3 * c1, -4 * a * W**3 * c2], axis=-1)
        V_r, dV_r = flat_output_velocity(d1, d2, d3)  # Eq. (11)
        th = np.mod(np.arctan2(yd, xd) + 1.5 * np.pi, 2 * np.pi) - 1.5 * np.pi
        q_r = offset_point(np.stack([x, y], axis=-1), th, com_offset)
        return RefSample(q_r, V_r, dV_r)

    def compile_sample(self, b: Builder, com_offset: Any) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`sample`: ``emit(t, out)`` writes the reference block."""
        p = b.params(self.amplitude, 2 * np.pi / self.period, *self.center, com_offset)

        def emit(t: str, out: int) -> None:
            b.call(_figure_eight_kernel, t, p, out)

        return emit

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> FigureEight:
        """A random figure eight, for the form tests."""
        return cls(float(rng.uniform(0.5, 3)), float(rng.uniform(5, 30)), tuple(rng.uniform(-2, 2, 2)))


@kernel
def _figure_eight_kernel(W, j, t, p, out):
    """:meth:`FigureEight.sample` of robot j at time t (rows of p: a, 2 pi / T, centre, d)."""
    a, Om, cx, cy, d = W[p, j], W[p + 1, j], W[p + 2, j], W[p + 3, j], W[p + 4, j]
    c1, s1 = sincos(Om * t)
    c2, s2 = sincos(2 * Om * t)
    xd, yd = a * Om * c1, a * Om * c2
    Om2 = Om * Om  # products, not **: numba's power is a loop
    Om3 = Om2 * Om
    v, w, v_dot, w_dot = flat_output_velocity_kernel(  # Eq. (11)
        xd, yd, -a * Om2 * s1, -2 * a * Om2 * s2, -a * Om3 * c1, -4 * a * Om3 * c2
    )
    th = (math.atan2(yd, xd) + 1.5 * np.pi) % (2 * np.pi) - 1.5 * np.pi  # the branch cut
    write_block(W, j, out, cx + a * s1, cy + 0.5 * a * s2, th, d, v, w, v_dot, w_dot)
