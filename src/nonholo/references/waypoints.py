"""A reference cart through a list of waypoints, by differential flatness (Eq. (11)).

The reference cart's axle midpoint ``(x, y)`` (its flat output) passes through waypoints
``p_0, ..., p_{M-1}`` at knot times fixed by a timing law, ``t_i = (chord length from p_0 to
p_i) / speed``; ``x(t)`` and ``y(t)`` are quintic interpolating splines. Everything else follows
from the flat output: ``theta_r``, ``V_r = (v_r, w_r)`` and ``dV_r/dt``.

Parameters: ``points`` (waypoints, m) and ``speed`` (nominal speed, m/s). Outputs, from
:meth:`Waypoints.sample`: ``q_r`` (tracked point's pose), ``V_r`` and ``dV_r``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from nonholo._validation import as_param, check_param, show
from nonholo.references.base import Reference, RefSample, flat_output_velocity, offset_point
from nonholo.tracking import wrap_angle

if TYPE_CHECKING:
    from scipy.interpolate import BSpline

__all__ = ["Waypoints"]

#: A path is refused where ``v_r < ZERO_SPEED_RTOL * speed`` (there theta_r and w_r are undefined).
ZERO_SPEED_RTOL = 1e-6
_MIN_CHORD_RTOL = 1e-9  # shorter chords count as zero-length (the spline system turns singular)
_GRID_PER_CHORD = 32  # base grid: sub-intervals per knot interval
_MAX_HEADING_STEP = 0.3  # rad; the dense heading grid is refined until no step exceeds this
_MAX_REFINE = 40


def _fmt(p: np.ndarray) -> str:
    """Waypoints on one line, the middle elided when there are many."""
    pts = [f"({x:g}, {y:g})" for x, y in np.asarray(p, dtype=float).reshape(-1, 2)]
    if len(pts) > 6:
        pts = [*pts[:3], "...", *pts[-2:]]
    return "[" + ", ".join(pts) + "]"


@dataclass(frozen=True)
class Waypoints(Reference):
    r"""Reference cart whose axle midpoint passes through waypoints at a nominal speed.

    The knot times are the cumulative chord lengths over ``speed``,

    .. math::
        t_0 = 0, \qquad t_{i} = t_{i-1} + \lVert p_i - p_{i-1} \rVert / s,

    so the mean speed is about ``s``. ``x(t)`` and ``y(t)`` are quintic (C^4) interpolating
    splines through ``(t_i, p_i)`` with, at each end, first derivative ``s`` times the unit
    direction of the end chord and second derivative 0 (the cart starts and stops on a
    straight line at speed ``s``, with ``w_r = 0`` and ``dv_r/dt = 0``). By differential
    flatness (Eq. (11)),

    .. math::
        \theta_r = \operatorname{atan2}(\dot y, \dot x), \quad
        v_r = \lVert(\dot x, \dot y)\rVert, \quad
        w_r = \frac{\dot x\ddot y - \dot y\ddot x}{v_r^2},

    .. math::
        \dot v_r = \frac{\dot x\ddot x + \dot y\ddot y}{v_r}, \quad
        \dot w_r = \frac{\dot x\dddot y - \dot y\dddot x}{v_r^2}
                 - 2\,\frac{(\dot x\ddot y - \dot y\ddot x)(\dot x\ddot x + \dot y\ddot y)}{v_r^4},

    with :math:`\theta_r` continuous: it is unwrapped on a dense grid (refined until no step
    exceeds 0.3 rad), and at any ``t`` the grid value, linearly interpolated, is corrected by
    the wrapped difference to ``atan2``. So ``theta_r`` is exact (equal to ``atan2`` mod
    2 pi) and continuous for any, even unsorted, ``t``, and may turn many times round.

    Parameters
    ----------
    points : sequence of (x, y), shape (M, 2)
        Waypoints of the axle midpoint (m), M >= 2 (two points give a single quintic), no two
        consecutive ones equal (a chord shorter than 1e-9 times the longest counts as zero).
    speed : float
        Nominal speed ``s`` (m/s), > 0.

    Attributes
    ----------
    duration : float
        Last knot time ``t_{M-1}`` (s); :meth:`sample` refuses times outside ``[0, duration]``.
    knot_times : ndarray, shape (M,)
        The ``t_i`` (s).

    Raises
    ------
    ValueError
        If ``points`` is not an (M, 2) finite array with M >= 2, has a zero-length chord, or
        gives a path whose speed ``v_r`` vanishes: ``v_r < 1e-6 * speed`` anywhere (the
        minimum is located on a dense grid and refined by bisection on
        ``d(v_r^2)/dt``). A path that doubles back on itself, such as
        ``[(0, 0), (1, 0), (0, 0)]``, stops at the cusp, where ``theta_r`` and ``w_r`` are
        undefined. Or if ``speed`` is not a finite number > 0.

    Examples
    --------
    >>> ref = Waypoints([(0.0, 0.0), (3.0, 0.0), (3.0, 4.0)], speed=2.0)
    >>> ref.duration
    3.5
    >>> ref.sample(0.0).V_r.tolist()
    [2.0, 0.0]
    """

    points: tuple[tuple[float, float], ...]
    speed: float = 1.0
    duration: float = field(init=False)
    _spline: tuple[BSpline, ...] = field(init=False, repr=False, compare=False)
    _knots: np.ndarray = field(init=False, repr=False, compare=False)
    _grid: np.ndarray = field(init=False, repr=False, compare=False)
    _heading_grid: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        speed = as_param("speed", self.speed)
        if np.ndim(speed):
            raise ValueError(f"speed = {show(self.speed)}: must be a scalar")
        check_param("speed", speed, lambda a: a > 0, "must be > 0")
        object.__setattr__(self, "speed", speed)

        p = _check_points(self.points)
        object.__setattr__(self, "points", tuple((float(x), float(y)) for x, y in p))

        chord = np.diff(p, axis=0)
        length = np.hypot(chord[:, 0], chord[:, 1])
        knots = np.concatenate([[0.0], np.cumsum(length)]) / speed  # timing law
        d_start = speed * chord[0] / length[0]
        d_end = speed * chord[-1] / length[-1]
        zero = np.zeros(2)
        # imported here: scipy.interpolate (and the scipy.optimize it loads) is a good part of
        # `import nonholo` otherwise, for every run that has no waypoints
        from scipy.interpolate import make_interp_spline

        pos = make_interp_spline(
            knots, p, k=5, bc_type=([(1, d_start), (2, zero)], [(1, d_end), (2, zero)])
        )
        spline = (pos, pos.derivative(1), pos.derivative(2), pos.derivative(3))
        knots.setflags(write=False)
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_knots", knots)
        object.__setattr__(self, "duration", float(knots[-1]))

        sub = np.linspace(0.0, 1.0, _GRID_PER_CHORD + 1)[:-1]
        grid = np.concatenate(
            [knots[:-1, None] + np.diff(knots)[:, None] * sub, knots[-1:, None]], axis=None
        )
        self._check_speed(grid)
        grid, heading = self._unwrap_heading(grid)
        grid.setflags(write=False)
        heading.setflags(write=False)
        object.__setattr__(self, "_grid", grid)
        object.__setattr__(self, "_heading_grid", heading)

    @property
    def knot_times(self) -> np.ndarray:
        """Times ``t_i`` (s) at which the axle midpoint is at ``points[i]``, shape (M,)."""
        return self._knots

    def _check_speed(self, grid: np.ndarray) -> None:
        """Refuse the path if ``v_r < ZERO_SPEED_RTOL * speed`` somewhere on ``[0, duration]``."""
        _, d1, d2, _ = self._spline
        v = np.hypot(*d1(grid).T)
        # Each interior local minimum of v on the grid brackets a zero of
        # g = d(v^2)/dt / 2 = x' x'' + y' y'', smooth even where v has a cusp-like V at 0.
        i = np.flatnonzero((v[1:-1] <= v[:-2]) & (v[1:-1] <= v[2:])) + 1
        lo, hi = grid[i - 1], grid[i + 1]

        def g(t: np.ndarray) -> np.ndarray:
            return np.sum(d1(t) * d2(t), axis=-1)

        ok = (g(lo) <= 0) & (g(hi) >= 0)
        lo, hi = lo[ok], hi[ok]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            left = g(mid) >= 0
            hi = np.where(left, mid, hi)
            lo = np.where(left, lo, mid)
        cand = np.concatenate([grid, 0.5 * (lo + hi)])
        v_cand = np.hypot(*d1(cand).T)
        j = int(np.argmin(v_cand))
        if v_cand[j] < ZERO_SPEED_RTOL * self.speed:
            t0 = float(cand[j])
            x0, y0 = self._spline[0](t0)
            raise ValueError(
                f"points = {_fmt(np.array(self.points))}: the path's speed v_r = "
                f"{v_cand[j]:.3g} m/s vanishes (< {ZERO_SPEED_RTOL:g} * speed) at t = {t0:.6g} s, "
                f"(x, y) = ({x0:.6g}, {y0:.6g}) m, where it doubles back (theta_r and w_r are "
                "undefined); move or add waypoints so the path does not reverse"
            )

    def _unwrap_heading(self, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Refine ``grid`` until the unwrapped heading steps stay below ``_MAX_HEADING_STEP``."""
        d1, d2 = self._spline[1], self._spline[2]
        for _ in range(_MAX_REFINE):
            xd, yd = d1(grid).T
            xdd, ydd = d2(grid).T
            heading = np.unwrap(np.arctan2(yd, xd))
            w = np.abs(xd * ydd - yd * xdd) / (xd**2 + yd**2)
            # |w| at the ends bounds the turn unless it spikes in between, which the wrapped
            # difference then shows.
            step = np.maximum(np.abs(np.diff(heading)), 0.5 * (w[:-1] + w[1:]) * np.diff(grid))
            n = np.minimum(np.ceil(step / _MAX_HEADING_STEP), 64).astype(int)
            if np.all(n <= 1):
                return grid, heading
            # Split interval i into n[i] equal pieces, all intervals at once.
            idx = np.repeat(np.arange(n.size), n)
            j = np.arange(idx.size) - np.repeat(np.cumsum(n) - n, n) + 1
            new = grid[:-1][idx] + np.diff(grid)[idx] * (j / n[idx])
            new[np.cumsum(n) - 1] = grid[1:]  # interval ends exactly, free of rounding
            grid = np.concatenate([grid[:1], new])
        raise ValueError(  # pragma: no cover - only for paths turning violently between grid points
            f"points = {_fmt(np.array(self.points))}: could not resolve the heading theta_r "
            f"on a grid of {grid.size} times; the path turns too sharply"
        )

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """Evaluate the reference (see :meth:`Reference.sample`).

        Raises
        ------
        ValueError
            If any ``t`` lies outside ``[0, duration]`` or is not finite.
        """
        t = self._times(t)
        pos, d1, d2, d3 = (s(t) for s in self._spline)
        V_r, dV_r = flat_output_velocity(d1, d2, d3)  # Eq. (11)
        xd, yd = d1[..., 0], d1[..., 1]
        # Continuous heading: the dense unwrapped grid fixes the branch, atan2 the value.
        th_grid = np.interp(t, self._grid, self._heading_grid)
        th = th_grid + wrap_angle(np.arctan2(yd, xd) - th_grid)
        q_r = offset_point(pos, th, com_offset)
        return RefSample(q_r, V_r, dV_r)


def _check_points(points: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """Return ``points`` as a finite (M, 2) float array, M >= 2, with no zero-length chord."""
    try:
        p = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"points = {show(points)}: must be an (M, 2) array of real (x, y) waypoints"
        ) from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points has shape {p.shape}: must be an (M, 2) array of (x, y) waypoints")
    if p.shape[0] < 2:
        raise ValueError(f"points = {_fmt(p)}: must have at least 2 waypoints, got {p.shape[0]}")
    bad = ~np.all(np.isfinite(p), axis=1)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"points[{i}] = {tuple(p[i].tolist())}: must be finite")
    length = np.hypot(*np.diff(p, axis=0).T)
    short = length <= _MIN_CHORD_RTOL * length.max()
    if np.any(short):
        i = int(np.flatnonzero(short)[0])
        raise ValueError(
            f"points[{i}] = {tuple(p[i].tolist())} and points[{i + 1}] = "
            f"{tuple(p[i + 1].tolist())}: consecutive waypoints must differ (chord length "
            f"{length[i]:.3g} m <= {_MIN_CHORD_RTOL:g} * longest chord; a zero-length chord "
            "has no direction and no time)"
        )
    return p
