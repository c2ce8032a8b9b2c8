"""A goal pose: the reference cart parked at ``pose`` (posture stabilisation).

``q_r(t) = pose``, ``V_r = 0``, ``dV_r/dt = 0`` for all t, which satisfies Eq. (11) trivially.
Tracking laws that need ``v_r != 0`` (the velocity-gain law, Eq. (14)) do not converge to it;
the posture-stabilising laws do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import check_vector
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel
from nonholo.references.base import Reference, RefSample, write_block

__all__ = ["Pose"]


@dataclass(frozen=True)
class Pose(Reference):
    """A fixed goal pose of the tracked point.

    Parameters
    ----------
    pose : tuple of 3 floats
        Goal ``(x, y, theta)`` (m, m, rad) of the tracked point.

    Examples
    --------
    >>> Pose((1.0, 2.0, 0.5)).sample(3.0).q_r
    array([1. , 2. , 0.5])
    """

    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        vec = check_vector("pose", self.pose, 3)
        if vec.ndim != 1:
            raise ValueError(f"pose has shape {vec.shape}: must be (x, y, theta)")
        object.__setattr__(self, "pose", tuple(float(v) for v in vec))

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """The goal at every time (``com_offset`` does not move a goal given for the tracked point)."""
        shape = np.shape(t)
        q_r = np.broadcast_to(np.array(self.pose), (*shape, 3)).copy()
        zeros = np.zeros((*shape, 2))
        return RefSample(q_r, zeros, zeros.copy())

    def compile_sample(self, b: Builder, com_offset: Any) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`sample`: ``emit(t, out)`` writes the goal's block (the
        offset does not move it)."""
        p = b.params(*self.pose)

        def emit(t: str, out: int) -> None:
            b.call(_pose_kernel, p, out)

        return emit

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> Pose:
        """A random goal, for the form tests."""
        return cls(tuple(rng.uniform(-2, 2, 3)))


@kernel
def _pose_kernel(W, j, p, out):
    """:meth:`Pose.sample` of robot j: the goal (rows of p: x, y, theta), at rest."""
    write_block(W, j, out, W[p, j], W[p + 1, j], W[p + 2, j], 0.0, 0.0, 0.0, 0.0, 0.0)
