r"""Tracking error of the robot relative to the reference cart, Eq. (12)-(13), (15)-(17).

The error is formed between two points, one on the robot and one on the reference cart, each
``point_offset`` ahead of its own axle midpoint:

.. math::
    e = \mathrm{Rot}(\theta)^T (p_r - p), \qquad e_3 = \theta_r - \theta.            \tag{12}

With ``point_offset = 0`` (the axle midpoints) both points move as unicycles with the same
``V``, and the error dynamics are exactly Eq. (13). With ``point_offset = delta`` they are

.. math::
    \dot e = \begin{bmatrix}
        v_r\cos e_3 - \delta w_r \sin e_3 + w e_2 - v \\
        v_r\sin e_3 + \delta w_r \cos e_3 - w e_1 - \delta w \\
        w_r - w \end{bmatrix},

which is Eq. (13) only at ``delta = 0`` (NOTES.md item 5). The printed (13) applied to errors at
the tracked points (``delta = com_offset != 0``) is therefore not exact; nonholo always uses the
exact form. ``e_3`` is wrapped to :math:`(-\pi, \pi]`. The velocity-gain law uses only its
sine and cosine, so for it wrapping changes nothing but the reported value; laws that use
``e_3`` itself (LQR, the posture and path-following laws) see the wrap as a switch at
:math:`\pm\pi`.
"""

from __future__ import annotations

import numpy as np

from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos

__all__ = ["error_rate", "lyapunov", "lyapunov_rate", "tracking_error", "wrap_angle"]


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) to the interval (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def tracking_error(
    q: np.ndarray,
    q_r: np.ndarray,
    com_offset: float | np.ndarray = 0.0,
    point_offset: float | np.ndarray = 0.0,
) -> np.ndarray:
    """Tracking error, Eq. (12), between points ``point_offset`` ahead of each axle midpoint.

    Parameters
    ----------
    q, q_r : ndarray, shape (..., 3)
        Poses of the robot's and the reference cart's tracked points (``com_offset`` ahead of
        their axle midpoints).
    com_offset : float or ndarray
        Where the tracked point is (m ahead of the axle midpoint).
    point_offset : float or ndarray
        Where the error is measured (m ahead of the axle midpoint): 0 for the axle midpoints,
        ``com_offset`` for the paper's literal errors at the tracked points.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(e1, e2, e3)``: longitudinal and lateral error in the robot frame (m), heading error
        (rad, wrapped).
    """
    q = np.asarray(q, dtype=float)
    q_r = np.asarray(q_r, dtype=float)
    e1, e2, _ = _position_error(q, q_r, com_offset, point_offset)
    return np.stack([e1, e2, wrap_angle(q_r[..., 2] - q[..., 2])], axis=-1)  # Eq. (12)


def _position_error(
    q: np.ndarray,
    q_r: np.ndarray,
    com_offset: float | np.ndarray,
    point_offset: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """``e1, e2`` of Eq. (12) and ``(cos th, sin th, cos th_r, sin th_r)``, for float arrays.

    The laws use ``e3`` only through its cosine and sine, which :func:`_heading_error_cos_sin`
    forms from these four at the cost of a few products (no wrap, no further sine).
    """
    th, th_r = q[..., 2], q_r[..., 2]
    c, s = np.cos(th), np.sin(th)
    c_r, s_r = np.cos(th_r), np.sin(th_r)
    shift = np.asarray(point_offset) - np.asarray(com_offset)
    dx = q_r[..., 0] - q[..., 0] + shift * (c_r - c)
    dy = q_r[..., 1] - q[..., 1] + shift * (s_r - s)
    return c * dx + s * dy, -s * dx + c * dy, (c, s, c_r, s_r)  # Eq. (12)


def _heading_error_cos_sin(trig: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``cos e3, sin e3`` with ``e3 = th_r - th`` from ``(cos th, sin th, cos th_r, sin th_r)``."""
    c, s, c_r, s_r = trig
    return c_r * c + s_r * s, s_r * c - c_r * s


def error_rate(
    e: np.ndarray, V: np.ndarray, V_r: np.ndarray, point_offset: float | np.ndarray = 0.0
) -> np.ndarray:
    """Time derivative of the tracking error, Eq. (13) generalised to ``point_offset``.

    Parameters
    ----------
    e : ndarray, shape (..., 3)
    V, V_r : ndarray, shape (..., 2)
        Robot and reference velocities ``(v, w)``.
    point_offset : float or ndarray
        As in :func:`tracking_error`.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    e = np.asarray(e, dtype=float)
    V = np.asarray(V, dtype=float)
    V_r = np.asarray(V_r, dtype=float)
    e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
    rows = _error_rate(e1, e2, np.cos(e3), np.sin(e3), V, V_r, point_offset)
    return np.stack(rows, axis=-1)


def _error_rate(
    e1: np.ndarray,
    e2: np.ndarray,
    c3: np.ndarray,
    s3: np.ndarray,
    V: np.ndarray,
    V_r: np.ndarray,
    dl: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows of :func:`error_rate` from ``e1, e2, cos e3, sin e3`` (float arrays)."""
    v, w, v_r, w_r = V[..., 0], V[..., 1], V_r[..., 0], V_r[..., 1]
    return (
        v_r * c3 - dl * w_r * s3 + w * e2 - v,  # Eq. (13), row 1
        v_r * s3 + dl * w_r * c3 - w * e1 - dl * w,  # Eq. (13), row 2
        w_r - w + 0 * e1,  # Eq. (13), row 3
    )


def lyapunov(e: np.ndarray, ky: float | np.ndarray = 1.0) -> np.ndarray:
    r"""Kanayama's Lyapunov function, Eq. (15): :math:`H = (e_1^2 + e_2^2)/2 + (1 - \cos e_3)/k_y`.

    The paper has ``ky = 1``. Returns shape (...,).
    """
    e = np.asarray(e, dtype=float)
    return 0.5 * (e[..., 0] ** 2 + e[..., 1] ** 2) + (1.0 - np.cos(e[..., 2])) / ky  # Eq. (15)


def lyapunov_rate(e: np.ndarray, e_dot: np.ndarray, ky: float | np.ndarray = 1.0) -> np.ndarray:
    r"""Derivative of :func:`lyapunov` along the motion, Eq. (16)-(17).

    :math:`\dot H = e_1\dot e_1 + e_2\dot e_2 + \dot e_3 \sin e_3 / k_y`. Returns shape (...,).
    """
    e = np.asarray(e, dtype=float)
    e_dot = np.asarray(e_dot, dtype=float)
    return (
        e[..., 0] * e_dot[..., 0]
        + e[..., 1] * e_dot[..., 1]
        + e_dot[..., 2] * np.sin(e[..., 2]) / ky
    )  # Eq. (16)


# ---------------------------------------------------------------------- compiled forms
# Reference block rows (nonholo.kernels.builder.REF_*): x_r, y_r, th_r, cos th_r, sin th_r,
# v_r, w_r, dv_r, dw_r.
@kernel
def position_error_kernel(W, j, q, ref, shift):
    """``_position_error`` and ``_heading_error_cos_sin`` of robot j, Eq. (12).

    Returns ``(e1, e2, cos th, sin th, cos e3, sin e3)``; ``shift`` is the error point minus
    the tracked point's offset (m).
    """
    c, s = sincos(W[q + 2, j])
    c_r, s_r = W[ref + 3, j], W[ref + 4, j]
    dx = W[ref, j] - W[q, j] + shift * (c_r - c)
    dy = W[ref + 1, j] - W[q + 1, j] + shift * (s_r - s)
    return c * dx + s * dy, -s * dx + c * dy, c, s, c_r * c + s_r * s, s_r * c - c_r * s


@kernel
def wrap_angle_kernel(a):
    """:func:`wrap_angle` of one angle: into (-pi, pi], by the same formula."""
    return np.pi - (np.pi - a) % (2 * np.pi)


@kernel
def tracking_error_kernel(W, j, q, ref, shift):
    """:func:`tracking_error` of robot j, Eq. (12): ``(e1, e2, e3)`` with e3 wrapped."""
    e1, e2, _, _, _, _ = position_error_kernel(W, j, q, ref, shift)
    return e1, e2, wrap_angle_kernel(W[ref + 2, j] - W[q + 2, j])


@kernel
def error_rate_kernel(e1, e2, c3, s3, v, w, v_r, w_r, dl):
    """``_error_rate`` of one robot: Eq. (13) generalised to the error point ``dl``."""
    return (
        v_r * c3 - dl * w_r * s3 + w * e2 - v,  # Eq. (13), row 1
        v_r * s3 + dl * w_r * c3 - w * e1 - dl * w,  # Eq. (13), row 2
        w_r - w,  # Eq. (13), row 3
    )
