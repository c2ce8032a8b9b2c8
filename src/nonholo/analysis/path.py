r"""Path-following errors of a run: the Serret-Frenet errors of the axle midpoint along a path.

A :class:`~nonholo.SimResult`'s own errors (:attr:`~nonholo.SimResult.e`) are measured against
the reference cart at the same time; a path follower does not try to keep that timing, so its
quality is the distance to the path and the heading error relative to the path at the closest
point, whatever the time:

* ``s`` -- arc length of the axle midpoint's closest path point (m), continuous along a run
  (on a circle it keeps counting lap after lap);
* ``lateral`` -- signed distance ``y`` from the path (m), > 0 to its left;
* ``heading`` -- :math:`\theta - \theta_p(s)` (rad), wrapped to (-pi, pi].

Metrics over the run (floats for one robot, arrays of shape (N,) for a batch):
``rms_lateral_error``, ``max_lateral_error``, ``final_lateral_error`` (m) of ``|y|``, and
``rms_heading_error``, ``max_heading_error``, ``final_heading_error`` (rad) of
:math:`|\theta_e|`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.references.paths import CirclePath, Path

__all__ = ["path_errors", "path_metrics"]


def path_errors(result: Any, path: Path) -> dict[str, np.ndarray]:
    """Serret-Frenet errors of the axle midpoint along a run.

    Parameters
    ----------
    result : SimResult
        A run (one robot or a batch).
    path : Path
        The path to measure against (e.g. ``result.reference.path``).

    Returns
    -------
    dict
        ``s``, ``lateral`` (m) and ``heading`` (rad), each of shape ([N,] T).

    Raises
    ------
    ValueError
        If ``path`` is not a :class:`~nonholo.references.paths.Path`.
    """
    if not isinstance(path, Path):
        raise ValueError(f"path = {show(path)}: must be a nonholo.references.paths.Path")
    q = np.asarray(result.q, dtype=float)
    d = np.asarray(result.com_offset, dtype=float)
    if d.ndim == 1:  # per-robot offsets against (N, T, 3)
        d = d[:, None]
    th = q[..., 2]
    axle = q[..., :2] - d[..., None] * np.stack([np.cos(th), np.sin(th)], axis=-1)
    s, y, theta_e, _ = path.frenet(axle, th)
    if isinstance(path, CirclePath):  # count the laps: samples are far less than a lap apart
        s = np.unwrap(s, period=path.circumference, axis=-1)
    return {"s": s, "lateral": y, "heading": theta_e}


def path_metrics(
    result: Any, path: Path, errors: dict[str, np.ndarray] | None = None
) -> dict[str, Any]:
    """RMS, maximum and final lateral and heading errors of :func:`path_errors`.

    Parameters
    ----------
    result : SimResult
    path : Path
    errors : dict, optional
        A :func:`path_errors` result for the same run and path, to reuse.

    Returns
    -------
    dict
        See the module docstring.
    """
    err = path_errors(result, path) if errors is None else errors
    out: dict[str, Any] = {}
    for name in ("lateral", "heading"):
        a = np.abs(err[name])
        out[f"rms_{name}_error"] = np.sqrt(np.mean(a**2, axis=-1))
        out[f"max_{name}_error"] = np.max(a, axis=-1)
        out[f"final_{name}_error"] = a[..., -1]
    return {k: (float(v) if np.ndim(v) == 0 else v) for k, v in out.items()}
