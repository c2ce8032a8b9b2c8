"""Tracking metrics of a run, vectorised over a batch of robots.

Position error is :math:`|(e_1, e_2)|` and heading error :math:`|e_3|` of the reported tracking
error (axle midpoints, see :attr:`nonholo.SimResult.e`); the 2 % settling time is the first time
after which :math:`|e|` (all three components, e3 in rad) stays within 2 % of its peak over the
run, ``inf`` if it has not settled by the end. Torque figures are over both wheels:
peak :math:`\\max_{t,i}|\\tau_i|` and RMS :math:`\\sqrt{\\mathrm{mean}_{t,i}\\,\\tau_i^2}`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["min_clearance", "settling_time", "tracking_metrics"]


def _trapezoid(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.trapezoid(y, t, axis=-1)


def settling_time(t: np.ndarray, signal: np.ndarray, fraction: float = 0.02) -> np.ndarray:
    """First time after which ``|signal|`` stays within ``fraction`` of its peak.

    Parameters
    ----------
    t : ndarray, shape (T,)
    signal : ndarray, shape (..., T)
        Non-negative magnitude.
    fraction : float
        Band as a fraction of the peak.

    Returns
    -------
    ndarray, shape (...,)
        Settling time (s); ``inf`` where the signal is outside the band at the last sample;
        0 where it never leaves it.
    """
    signal = np.asarray(signal, dtype=float)
    band = fraction * np.max(signal, axis=-1, keepdims=True)
    outside = signal > band
    # index of the last sample outside the band; settled from the next sample on
    last = signal.shape[-1] - 1 - np.argmax(outside[..., ::-1], axis=-1)
    any_out = outside.any(axis=-1)
    idx = np.minimum(last + 1, len(t) - 1)
    ts = np.where(any_out, t[idx], t[0])
    return np.where(any_out & outside[..., -1], np.inf, ts)


def tracking_metrics(
    t: np.ndarray, e: np.ndarray, tau: np.ndarray | None = None, fraction: float = 0.02
) -> dict[str, Any]:
    """Metrics of a tracking run.

    Parameters
    ----------
    t : ndarray, shape (T,)
    e : ndarray, shape ([N,] T, 3)
        Tracking error.
    tau : ndarray or None, shape ([N,] T, 2)
        Wheel torques (None for a kinematic plant: torque metrics are left out).
    fraction : float
        Settling band.

    Returns
    -------
    dict
        Floats for one robot, arrays of shape (N,) for a batch: ``rms_position_error``,
        ``max_position_error``, ``final_position_error`` (m), ``iae_position`` (m s),
        ``rms_heading_error``, ``max_heading_error``, ``final_heading_error`` (rad),
        ``settling_time`` (s), and with torques ``peak_torque``, ``rms_torque`` (N m).
    """
    pos = np.hypot(e[..., 0], e[..., 1])
    head = np.abs(e[..., 2])
    total = np.sqrt(pos**2 + head**2)
    out: dict[str, Any] = {
        "rms_position_error": np.sqrt(np.mean(pos**2, axis=-1)),
        "max_position_error": np.max(pos, axis=-1),
        "final_position_error": pos[..., -1],
        "iae_position": _trapezoid(pos, t),
        "rms_heading_error": np.sqrt(np.mean(head**2, axis=-1)),
        "max_heading_error": np.max(head, axis=-1),
        "final_heading_error": head[..., -1],
        "settling_time": settling_time(t, total, fraction),
    }
    if tau is not None:
        out["peak_torque"] = np.max(np.abs(tau), axis=(-2, -1))
        out["rms_torque"] = np.sqrt(np.mean(tau**2, axis=(-2, -1)))
    return {k: (float(v) if np.ndim(v) == 0 else v) for k, v in out.items()}


def min_clearance(q: np.ndarray, obstacles: np.ndarray) -> np.ndarray | float:
    """Smallest distance (m) of the tracked point to any circular obstacle's edge over a run.

    Parameters
    ----------
    q : ndarray, shape ([N,] T, 3)
        Poses (only the positions are read).
    obstacles : ndarray, shape (n, 3)
        ``(x, y, radius)`` of each obstacle, n >= 1.

    Returns
    -------
    float or ndarray, shape (N,)
        ``min_t min_o (|p(t) - c_o| - r_o)``: negative when the point was inside an obstacle.
    """
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    p = np.asarray(q, dtype=float)[..., None, :2]
    gap = np.hypot(p[..., 0] - obs[:, 0], p[..., 1] - obs[:, 1]) - obs[:, 2]
    out = np.min(gap, axis=(-2, -1))
    return float(out) if np.ndim(out) == 0 else out
