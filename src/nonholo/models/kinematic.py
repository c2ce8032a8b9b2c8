"""The steering system, Eq. (5)-(6): the platform with V commanded directly.

States
    ``q = (x, y, theta)``.
Inputs
    ``V = (v, w)``: axle midpoint forward speed (m/s) and yaw rate (rad/s).
Parameters
    ``com_offset``: distance (m) from the axle midpoint forward to the tracked point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import as_param
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel
from nonholo.models._arrays import matrix
from nonholo.models.platform import _kinematics, kinematics_kernel

__all__ = ["KinematicPlatform"]


@dataclass(frozen=True, eq=False)
class KinematicPlatform:
    """Kinematic differential-drive platform ``q_dot = S(q) V``, Eq. (6).

    Parameters
    ----------
    com_offset : float or ndarray
        Distance ``d`` (m) from the axle midpoint to the tracked point.

    Examples
    --------
    >>> import numpy as np
    >>> KinematicPlatform().kinematics(np.zeros(3), np.array([1.0, 0.5]))
    array([1. , 0. , 0.5])
    """

    com_offset: float | np.ndarray = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "com_offset", as_param("com_offset", self.com_offset))

    def null_space(self, q: np.ndarray) -> np.ndarray:
        """``S(q)``, shape (..., 3, 2)."""
        th = np.asarray(q, dtype=float)[..., 2]
        d = self.com_offset
        return matrix(
            [[np.cos(th), -d * np.sin(th)], [np.sin(th), d * np.cos(th)], [0 * th, 1 + 0 * th]]
        )

    def kinematics(self, q: np.ndarray, V: np.ndarray) -> np.ndarray:
        """``q_dot = S(q) V``, shape (..., 3)."""
        q = np.asarray(q, dtype=float)
        V = np.asarray(V, dtype=float)
        return _kinematics(q[..., 2], V[..., 0], V[..., 1], self.com_offset)

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> KinematicPlatform:
        """A random steering system of n robots, for the form tests."""
        return cls(rng.uniform(0, 0.4, n))

    def compile_rate(self, b: Builder) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`kinematics`: ``emit(t, x, u, out)``, 3 rows at ``out``."""
        p = b.params(self.com_offset)

        def emit(t: str, x: int, u: int, out: int) -> None:
            del t
            b.call(_rate, x, u, p, out)

        return emit


@kernel
def _rate(W, j, x, u, p, out):
    """``q_dot = S(q) V_c`` of one robot, Eq. (6)."""
    W[out, j], W[out + 1, j], W[out + 2, j] = kinematics_kernel(
        W[x + 2, j], W[u, j], W[u + 1, j], W[p, j]
    )
