"""A reference cart through a list of waypoints, by differential flatness (Eq. (11)).

The reference cart's axle midpoint ``(x, y)`` (its flat output) passes through waypoints
``p_0, ..., p_{M-1}`` at knot times fixed by a timing law, ``t_i = (chord length from p_0 to
p_i) / speed``; ``x(t)`` and ``y(t)`` are quintic interpolating splines. Everything else follows
from the flat output: ``theta_r``, ``V_r = (v_r, w_r)`` and ``dV_r/dt``.

Parameters: ``points`` (waypoints, m) and ``speed`` (nominal speed, m/s). Outputs, from
:meth:`Waypoints.sample`: ``q_r`` (tracked point's pose), ``V_r`` and ``dV_r``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from nonholo._validation import as_param, check_param, show
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel
from nonholo.references.base import (
    Reference,
    RefSample,
    flat_output_velocity,
    flat_output_velocity_kernel,
    offset_point,
    write_block,
)
from nonholo.tracking import wrap_angle, wrap_angle_kernel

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


    # -- compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> Waypoints:
        """A small random spline (4-5 waypoints marching right) at a random speed."""
        return cls(example_points(rng), float(rng.uniform(0.5, 2.0)))

    def spline_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """``(breaks, coef)``: the position spline as a piecewise quintic for the kernels.

        ``breaks`` are the spline's distinct knots; on ``[breaks[i], breaks[i + 1])`` the
        position is ``sum_m coef[i, m] (t - breaks[i])**m`` (coef (n, 6, 2): the Taylor
        coefficients of the B-spline at the interval's start), what the B-spline is exactly.
        """
        tables = self.__dict__.get("_spline_tables")
        if tables is None:  # once per reference: every run packs them
            pos = self._spline[0]
            breaks = np.unique(pos.t)
            coef = np.array(
                [[pos(x, nu=m) / math.factorial(m) for m in range(6)] for x in breaks[:-1]]
            )
            tables = (breaks, coef)
            object.__setattr__(self, "_spline_tables", tables)
        return tables

    def spline_arrays(self, b: Builder) -> tuple[str, str, str, str]:
        """The names of ``breaks, coef`` and the heading grid in the loop (shared arrays)."""
        breaks, coef = self.spline_tables()
        return (
            b.array(breaks), b.array(coef.ravel()), b.array(self._grid),
            b.array(self._heading_grid),
        )  # fmt: skip

    def compile_sample(self, b: Builder, com_offset: Any) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`sample`: ``emit(t, out)`` writes the reference block (the
        spline's tables are shared arrays, :meth:`spline_arrays`)."""
        p = b.params(com_offset)
        names = self.spline_arrays(b)

        def emit(t: str, out: int) -> None:
            b.call(_waypoints_kernel, t, p, out, *names)

        return emit


def example_points(rng: np.random.Generator) -> tuple[tuple[float, float], ...]:
    """4 or 5 random waypoints marching right (x steps of 1 to 2 m), for the form tests."""
    m = int(rng.integers(4, 6))
    x = np.cumsum(rng.uniform(1.0, 2.0, m)) - 4.0
    return tuple(zip(x.tolist(), rng.uniform(-1.5, 1.5, m).tolist(), strict=True))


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


# ---------------------------------------------------------------------- compiled form
@kernel
def _bisect_right(a, x):
    """``np.searchsorted(a, x, side="right")`` of one value (a sorted)."""
    lo, hi = 0, a.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@kernel
def _interp(x, xp, fp):
    """``np.interp(x, xp, fp)`` of one value."""
    n = xp.shape[0]
    if x <= xp[0]:
        return fp[0]
    if x >= xp[n - 1]:
        return fp[n - 1]
    k = _bisect_right(xp, x) - 1
    slope = (fp[k + 1] - fp[k]) / (xp[k + 1] - xp[k])
    return slope * (x - xp[k]) + fp[k]


@kernel
def _spline_derivatives(t, breaks, coef):
    """The position spline and its first three derivatives at t (Horner on the piece)."""
    n = breaks.shape[0] - 1
    i = min(max(_bisect_right(breaks, t) - 1, 0), n - 1)
    h = t - breaks[i]
    out0 = out1 = out2 = out3 = 0.0
    x = y = xd = yd = xdd = ydd = xddd = yddd = 0.0
    for dim in range(2):
        base = i * 12 + dim
        c0, c1, c2 = coef[base], coef[base + 2], coef[base + 4]
        c3, c4, c5 = coef[base + 6], coef[base + 8], coef[base + 10]
        out0 = c0 + h * (c1 + h * (c2 + h * (c3 + h * (c4 + h * c5))))
        out1 = c1 + h * (2.0 * c2 + h * (3.0 * c3 + h * (4.0 * c4 + h * 5.0 * c5)))
        out2 = 2.0 * c2 + h * (6.0 * c3 + h * (12.0 * c4 + h * 20.0 * c5))
        out3 = 6.0 * c3 + h * (24.0 * c4 + h * 60.0 * c5)
        if dim == 0:
            x, xd, xdd, xddd = out0, out1, out2, out3
        else:
            y, yd, ydd, yddd = out0, out1, out2, out3
    return x, y, xd, yd, xdd, ydd, xddd, yddd


@kernel
def _spline_sample(t, breaks, coef, hgrid, hval):
    """``Waypoints.sample`` (axle midpoint) at t: ``(x, y, th, v, w, v_dot, w_dot)``."""
    x, y, xd, yd, xdd, ydd, xddd, yddd = _spline_derivatives(t, breaks, coef)
    v, w, v_dot, w_dot = flat_output_velocity_kernel(xd, yd, xdd, ydd, xddd, yddd)  # Eq. (11)
    th_grid = _interp(t, hgrid, hval)  # the dense unwrapped grid fixes the branch
    th = th_grid + wrap_angle_kernel(math.atan2(yd, xd) - th_grid)
    return x, y, th, v, w, v_dot, w_dot


@kernel
def _waypoints_kernel(W, j, t, p, out, breaks, coef, hgrid, hval):
    """:meth:`Waypoints.sample` of robot j at time t (row p: the tracked point's offset)."""
    x, y, th, v, w, v_dot, w_dot = _spline_sample(t, breaks, coef, hgrid, hval)
    write_block(W, j, out, x, y, th, W[p, j], v, w, v_dot, w_dot)
