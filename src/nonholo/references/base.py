"""What every reference trajectory provides: the reference cart of Eq. (11).

A reference is a unicycle path for the reference cart's axle midpoint (its flat output). At time
t it gives the tracked point ``q_r`` (``com_offset`` ahead of the axle midpoint, so the two
coincide at ``com_offset = 0``), ``V_r = (v_r, w_r)`` and ``dV_r/dt``, and satisfies
Eq. (11), ``q_r' = S(q_r) V_r``, exactly.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from nonholo._validation import show
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos

__all__ = [
    "RefSample",
    "Reference",
    "flat_output_velocity",
    "flat_output_velocity_kernel",
    "offset_point",
    "sample_for",
    "write_block",
]


@dataclass(frozen=True, eq=False)
class RefSample:
    """The reference at one or more times.

    Attributes
    ----------
    q_r : ndarray, shape (..., 3)
        Reference pose of the tracked point (m, m, rad).
    V_r : ndarray, shape (..., 2)
        Reference forward speed of the axle midpoint and yaw rate (m/s, rad/s).
    dV_r : ndarray, shape (..., 2)
        Time derivative of ``V_r`` (m/s^2, rad/s^2).
    """

    q_r: np.ndarray
    V_r: np.ndarray
    dV_r: np.ndarray

    def __getitem__(self, index: int | slice | np.ndarray) -> RefSample:
        return RefSample(self.q_r[index], self.V_r[index], self.dV_r[index])


def flat_output_velocity(
    d1: np.ndarray, d2: np.ndarray, d3: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    r"""``V_r`` and ``dV_r/dt`` of a unicycle from the derivatives of its flat output.

    With the axle midpoint's velocity :math:`(\dot x, \dot y)` and its next two derivatives,
    :math:`v = |(\dot x, \dot y)|`, :math:`w = (\dot x\ddot y - \dot y\ddot x)/v^2`,
    :math:`\dot v = (\dot x\ddot x + \dot y\ddot y)/v` and
    :math:`\dot w = (\dot x\dddot y - \dot y\dddot x)/v^2 - 2(\dot x\ddot y - \dot y\ddot x)
    (\dot x\ddot x + \dot y\ddot y)/v^4` (Eq. (11) solved for ``V_r``; needs ``v > 0``).

    Parameters
    ----------
    d1, d2, d3 : ndarray, shape (..., 2)
        First, second and third time derivatives of the axle midpoint's position.

    Returns
    -------
    V_r, dV_r : ndarray, shape (..., 2)
    """
    xd, yd = d1[..., 0], d1[..., 1]
    xdd, ydd = d2[..., 0], d2[..., 1]
    xddd, yddd = d3[..., 0], d3[..., 1]
    v2 = xd**2 + yd**2
    cross = xd * ydd - yd * xdd
    dot = xd * xdd + yd * ydd
    v = np.sqrt(v2)
    w = cross / v2
    v_dot = dot / v
    w_dot = (xd * yddd - yd * xddd) / v2 - 2 * cross * dot / v2**2
    return np.stack([v, w], axis=-1), np.stack([v_dot, w_dot], axis=-1)


@kernel
def flat_output_velocity_kernel(xd, yd, xdd, ydd, xddd, yddd):
    """:func:`flat_output_velocity` of one time: ``(v, w, v_dot, w_dot)``, by the same formulas."""
    v2 = xd * xd + yd * yd  # products, not **: numba's power is a loop
    cross = xd * ydd - yd * xdd
    dot = xd * xdd + yd * ydd
    v = math.sqrt(v2)
    return v, cross / v2, dot / v, (xd * yddd - yd * xddd) / v2 - 2 * cross * dot / (v2 * v2)


@kernel
def write_block(W, j, out, px, py, th, d, v, w, v_dot, w_dot):
    """Robot j's reference block at row ``out`` (the rows of ``kernels.builder.REF_X ..``).

    From the axle midpoint ``(px, py)``, the heading ``th`` and the tracked point's offset
    ``d``: :func:`offset_point`, the heading's cosine and sine, ``V_r`` and ``dV_r``.
    """
    c, s = sincos(th)
    W[out, j], W[out + 1, j], W[out + 2, j] = px + d * c, py + d * s, th  # offset_point
    W[out + 3, j], W[out + 4, j] = c, s
    W[out + 5, j], W[out + 6, j], W[out + 7, j], W[out + 8, j] = v, w, v_dot, w_dot


def offset_point(p0: np.ndarray, theta: np.ndarray, com_offset: float | np.ndarray) -> np.ndarray:
    """Pose of the point ``com_offset`` ahead of an axle midpoint ``p0`` with heading theta."""
    return np.stack(
        [p0[..., 0] + com_offset * np.cos(theta), p0[..., 1] + com_offset * np.sin(theta), theta],
        axis=-1,
    )


class Reference(ABC):
    """Base class of reference trajectories (Eq. (11)).

    Subclasses are frozen dataclasses and implement :meth:`sample`.
    """

    #: Time (s) up to which the reference is defined; ``inf`` for periodic or unbounded ones.
    duration: float = float("inf")
    #: Floats of temporaries :meth:`sample` makes per sample time beyond the 8 it returns, at
    #: its peak (measured; :mod:`nonholo._memory` reads it before a run samples its grid).
    sample_floats: ClassVar[int] = 20

    def _times(self, t: np.ndarray | float) -> np.ndarray:
        """``t`` as an array, refusing any time outside ``[0, duration]`` (NaN included).

        Raises
        ------
        ValueError
            Naming the first such time and the range.
        """
        t = np.asarray(t, dtype=float)
        bad = ~((t >= 0) & (t <= self.duration))  # NaN fails both comparisons
        if np.any(bad):
            t_bad = float(t.ravel()[np.flatnonzero(bad.ravel())[0]])
            raise ValueError(
                f"t = {show(t_bad)}: outside the reference's time range [0, duration = "
                f"{show(self.duration)}] s"
            )
        return t

    @abstractmethod
    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """Evaluate the reference.

        Parameters
        ----------
        t : float or ndarray, shape (T,)
            Times (s).
        com_offset : float
            Distance (m) of the tracked point ahead of the axle midpoint (the plant's).

        Returns
        -------
        RefSample
            Arrays with a leading time axis when ``t`` is an array.
        """


def sample_for(reference: Reference, t: np.ndarray, com_offset: float | np.ndarray) -> RefSample:
    """Sample ``reference`` at times ``t`` for a scalar or per-robot ``com_offset``.

    Returns time-major arrays: ``q_r`` is (T, 3) for a scalar offset and (T, N, 3) for N
    offsets, so ``sample[k]`` is the reference at time ``t[k]`` for the whole batch.
    ``V_r`` and ``dV_r`` do not depend on the offset and are (T, 2).
    """
    if np.ndim(com_offset) == 0:
        return reference.sample(t, float(com_offset))
    d = np.asarray(com_offset, dtype=float)
    uniq, inverse = np.unique(d, return_inverse=True)
    samples = [reference.sample(t, float(u)) for u in uniq]
    q_r = np.stack([samples[i].q_r for i in inverse.ravel()], axis=-2)
    return RefSample(q_r, samples[0].V_r, samples[0].dV_r)
