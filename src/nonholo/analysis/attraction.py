r"""Region of attraction, estimated by bisection along directions in the space of starts.

Inputs
    a predicate ``converges(x0) -> bool`` over a batch of starts (for tracking: initial errors
    ``e(0)``), directions, and the largest radius worth trying.
Outputs
    per direction, the largest radius ``r`` at which the predicate was found true, to within
    ``tol``.

Bisection assumes the region is star-shaped about the origin along each direction (true for
the predicate at ``r``, false beyond a single boundary); where it is not, the result is one
boundary crossing, not necessarily the first. The estimate is conservative: the returned radius
was itself found to converge, the boundary lies within ``tol`` above it. A radius equal to
``r_max`` means no boundary was found up to there. Every bisection step evaluates all unsettled
directions as one batch, so a simulation-backed predicate runs one batched simulation a step.

:func:`tracking_converges` builds such a predicate from a closed loop: it starts the robot at
the pose whose tracking error (Eq. (12), between axle midpoints) is ``e(0)`` and tests
``|e(t_final)| < tol``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.exceptions import SimulationError
from nonholo.references.base import Reference, RefSample

__all__ = ["pose_from_error", "region_of_attraction", "tracking_converges"]


def region_of_attraction(
    converges: Callable[[np.ndarray], np.ndarray],
    directions: Any,
    r_max: float | Any,
    *,
    r_min: float = 0.0,
    tol: float = 1e-2,
    max_steps: int = 60,
) -> np.ndarray:
    """Largest radius along each direction from which ``converges`` holds, by bisection.

    Parameters
    ----------
    converges : callable
        ``converges(x0)`` with ``x0`` of shape (M, k) returns a bool array of shape (M,).
    directions : array_like, shape (M, k)
        Search directions; each is normalised to unit Euclidean length, so radii are in the
        units of ``x0`` (mix m and rad knowingly, or scale the directions' space yourself).
    r_max : float or array_like, shape (M,)
        Largest radius tried per direction, > ``r_min``.
    r_min : float
        Radius assumed to converge (not tested), >= 0.
    tol : float
        Width of the final bracket, > 0.
    max_steps : int
        Safety limit on bisection steps.

    Returns
    -------
    ndarray, shape (M,)
        The largest radius found to converge (``r_min`` if none above it did; ``r_max`` if
        ``r_max`` itself did).

    Examples
    --------
    >>> inside = lambda x: np.linalg.norm(x, axis=-1) < 2.0
    >>> region_of_attraction(inside, [[1.0, 0.0], [1.0, 1.0]], 5.0, tol=1e-6).round(4)
    array([2., 2.])
    """
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    norms = np.linalg.norm(d, axis=-1, keepdims=True)
    if d.ndim != 2 or not np.all(np.isfinite(d)) or np.any(norms == 0):
        raise ValueError(
            f"directions has shape {d.shape}: must be (M, k), finite and nonzero per row"
        )
    d = d / norms
    hi = np.broadcast_to(np.asarray(r_max, dtype=float), d.shape[:1]).copy()
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol = {show(tol)}: must be finite and > 0")
    if not (np.isfinite(r_min) and r_min >= 0):
        raise ValueError(f"r_min = {show(r_min)}: must be finite and >= 0")
    if not np.all(np.isfinite(hi)) or np.any(hi <= r_min):
        raise ValueError(f"r_max = {show(r_max)}: must be finite and > r_min = {show(r_min)}")
    lo = np.full(d.shape[0], float(r_min))
    at_max = _ask(converges, hi[:, None] * d)
    lo[at_max] = hi[at_max]
    for _ in range(max_steps):
        open_ = hi - lo > tol
        if not open_.any():
            break
        mid = 0.5 * (lo[open_] + hi[open_])
        ok = _ask(converges, mid[:, None] * d[open_])
        idx = np.flatnonzero(open_)
        lo[idx[ok]] = mid[ok]
        hi[idx[~ok]] = mid[~ok]
    return lo


def _ask(converges: Callable[[np.ndarray], np.ndarray], x0: np.ndarray) -> np.ndarray:
    ok = np.asarray(converges(x0), dtype=bool)
    if ok.shape != x0.shape[:1]:
        raise ValueError(
            f"converges returned shape {ok.shape} for {x0.shape[0]} starts: must be ({x0.shape[0]},)"
        )
    return ok


def pose_from_error(
    e: np.ndarray, q_r: np.ndarray, com_offset: float | np.ndarray = 0.0
) -> np.ndarray:
    r"""The robot pose whose tracking error (Eq. (12), axle midpoints) to ``q_r`` is ``e``.

    Inverts :func:`nonholo.tracking.tracking_error` at ``point_offset = 0``:
    :math:`\theta = \theta_r - e_3`, axle midpoint :math:`p = p_r - \mathrm{Rot}(\theta)(e_1, e_2)`,
    then the tracked point ``com_offset`` ahead of it.

    Parameters
    ----------
    e : ndarray, shape (..., 3)
    q_r : ndarray, shape (..., 3)
        Reference pose of the tracked point.
    com_offset : float or ndarray

    Returns
    -------
    ndarray, shape (..., 3)
    """
    e = np.asarray(e, dtype=float)
    q_r = np.asarray(q_r, dtype=float)
    d = np.asarray(com_offset, dtype=float)
    th_r = q_r[..., 2]
    th = th_r - e[..., 2]
    c, s = np.cos(th), np.sin(th)
    ax = q_r[..., 0] - d * np.cos(th_r) - (c * e[..., 0] - s * e[..., 1])
    ay = q_r[..., 1] - d * np.sin(th_r) - (s * e[..., 0] + c * e[..., 1])
    return np.stack([ax + d * c, ay + d * s, th + 0 * ax], axis=-1)


def tracking_converges(
    plant: Any,
    controller: Any,
    reference: Reference,
    *,
    t_final: float,
    dt: float = 0.01,
    tol: float = 1e-3,
    V0: Any = None,
    **simulate_kwargs: Any,
) -> Callable[[np.ndarray], np.ndarray]:
    """A predicate for :func:`region_of_attraction`: does the loop converge from ``e(0)``?

    Parameters
    ----------
    plant, controller, reference :
        The closed loop, as for :func:`nonholo.simulate`.
    t_final, dt :
        Horizon and step (s).
    tol : float
        Convergence means ``|e(t_final)| < tol`` (all three components, e3 in rad, wrapped).
    V0 : array_like, optional
        Initial velocity for a dynamic plant (default zero).
    **simulate_kwargs :
        Passed on to :func:`nonholo.simulate`.

    Returns
    -------
    callable
        ``converges(e0)``: ``e0`` of shape (M, 3) -> bool array (M,). A robot whose
        simulation leaves the finite numbers counts as not converged (the batch is then rerun
        one robot at a time).
    """
    from nonholo.simulate import simulate

    d = plant.com_offset
    ref0: RefSample = reference.sample(0.0, float(d))

    def run(q0: np.ndarray) -> np.ndarray:
        res = simulate(
            plant, controller, reference, q0, V0, t_final=t_final, dt=dt, **simulate_kwargs
        )
        return np.linalg.norm(res.e[..., -1, :], axis=-1) < tol

    def converges(e0: np.ndarray) -> np.ndarray:
        q0 = pose_from_error(np.atleast_2d(e0), ref0.q_r, d)
        try:
            return np.atleast_1d(run(q0))
        except SimulationError:
            out = np.zeros(q0.shape[0], dtype=bool)
            for i in range(q0.shape[0]):
                try:
                    out[i] = bool(run(q0[i : i + 1])[0])
                except SimulationError:
                    out[i] = False
            return out

    return converges
