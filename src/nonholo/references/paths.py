r"""Geometric paths parameterised by arc length, and a nominal cart driving one (Eq. (11)).

A path is a plane curve :math:`p(s)` of the arc length ``s`` (m): :math:`|dp/ds| = 1`, heading
:math:`\theta_p(s)` the direction of :math:`dp/ds` (continuous, not wrapped), signed curvature
:math:`\kappa = d\theta_p/ds` (> 0 where the path turns left) and its rate
:math:`\kappa' = d\kappa/ds`. A path has no timing: that is what a path follower
(:class:`~nonholo.controllers.PathFollowing`) needs. :class:`PathReference` adds one, a cart
driving the path at constant speed, so that a path can be plotted and simulated like any other
reference.

Every path is defined on the whole real line: ``[0, length]`` is the path proper, and beyond
its ends a line continues straight on along its end tangent (the circle goes round again).
:meth:`Path.project` finds the closest point on this extended curve, so the Frenet errors of a
robot that starts behind the start or runs past the end stay defined and smooth (an
orthogonal projection, for which ``s_dot = v cos(theta_e) / (1 - kappa y)`` holds).

Classes
    :class:`LinePath` (closed-form projection), :class:`CirclePath` (closed form),
    :class:`SplinePath` (the quintic spline of :class:`~nonholo.references.Waypoints`,
    re-parameterised by arc length; projection by a dense-grid global search and safeguarded
    Newton refinement), :class:`PathReference`, and the factory :func:`path_reference`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from nonholo._validation import as_param, check_param, check_vector, show
from nonholo.kernels.builder import Builder, NotCompilable, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.references.base import Reference, RefSample, offset_point, write_block
from nonholo.references.waypoints import (
    Waypoints,
    _bisect_right,
    _interp,
    _spline_derivatives,
    _spline_sample,
    example_points,
)
from nonholo.tracking import wrap_angle, wrap_angle_kernel

__all__ = [
    "CirclePath",
    "LinePath",
    "Path",
    "PathReference",
    "PathSample",
    "SplinePath",
    "path_reference",
]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)  # Gauss-Legendre nodes/weights on [-1, 1]
_SUB_PER_CHORD = 64  # arc-length table and search grid: sub-intervals per waypoint chord
_N_CANDIDATES = 3  # grid local minima refined per point in the global search
_MAX_ITER = 60
_BLOCK = 2_000_000  # points x grid entries per distance block (memory of the global search)
_CERT_NODES = 16  # grid pieces per bounding disc of the compiled warm-started projection


def _scalar(name: str, value: Any) -> float:
    v = as_param(name, value)
    if np.ndim(v):
        raise ValueError(f"{name} = {show(value)}: must be a scalar")
    return float(v)


def _point2(name: str, value: Any) -> tuple[float, float]:
    v = check_vector(name, value, 2)
    if v.ndim != 1:
        raise ValueError(f"{name} has shape {v.shape}: must be one (x, y) point")
    return (float(v[0]), float(v[1]))


def _points_arg(p: Any) -> np.ndarray:
    """``p`` as a float array with a last axis of 2 (points to project)."""
    return check_vector("p", p, 2)


@dataclass(frozen=True, eq=False)
class PathSample:
    r"""A path's geometry at arc lengths ``s``.

    Attributes
    ----------
    point : ndarray, shape (..., 2)
        :math:`p(s)` (m).
    heading : ndarray, shape (...)
        :math:`\theta_p(s)` (rad), continuous along the path.
    curvature : ndarray, shape (...)
        :math:`\kappa(s)` (1/m), > 0 turning left.
    curvature_rate : ndarray, shape (...)
        :math:`d\kappa/ds` (1/m^2).
    """

    point: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    curvature_rate: np.ndarray


class Path(ABC):
    """Base class of arc-length parameterised paths.

    Subclasses are frozen dataclasses and implement :meth:`evaluate` and :meth:`project`.
    """

    #: Arc length (m) of the path proper; ``inf`` for an unbounded line or a circle.
    length: float = float("inf")

    @abstractmethod
    def evaluate(self, s: np.ndarray | float) -> PathSample:
        """Point, heading, curvature and curvature rate at arc lengths ``s`` (m), any shape."""

    @abstractmethod
    def project(self, p: np.ndarray, s_guess: np.ndarray | float | None = None) -> np.ndarray:
        """Arc length of the closest point of the (extended) path to each point ``p``.

        Parameters
        ----------
        p : ndarray, shape (..., 2)
            Points (m).
        s_guess : float or ndarray, shape (...), optional
            A previous projection, to follow one branch continuously (see the subclasses).

        Returns
        -------
        ndarray, shape (...)
            ``s*`` (m).
        """

    def closest(
        self, p: np.ndarray, s_guess: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, PathSample]:
        """``(s*, evaluate(s*))`` of :meth:`project` (subclasses may share the work)."""
        s = self.project(p, s_guess)
        return s, self.evaluate(s)

    def frenet(
        self, p: np.ndarray, theta: np.ndarray, s_guess: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, PathSample]:
        """Serret-Frenet coordinates of poses ``(p, theta)`` relative to the path.

        Parameters
        ----------
        p : ndarray, shape (..., 2)
            Points (m) (for a robot, its axle midpoint).
        theta : ndarray, shape (...)
            Headings (rad).
        s_guess : optional
            As for :meth:`project`.

        Returns
        -------
        s, y, theta_e : ndarray, shape (...)
            Arc length of the closest point (m); signed distance from it (m), > 0 left of the
            path; heading error ``theta - theta_p(s)`` (rad) wrapped to (-pi, pi].
        geometry : PathSample
            The path at ``s``.
        """
        p = _points_arg(p)
        s, g = self.closest(p, s_guess)
        hp = g.heading
        rel = p - g.point
        y = -rel[..., 0] * np.sin(hp) + rel[..., 1] * np.cos(hp)  # along N = (-sin, cos)
        return s, y, wrap_angle(np.asarray(theta, dtype=float) - hp), g

    def point(self, s: np.ndarray | float) -> np.ndarray:
        """:math:`p(s)`, shape (..., 2) (m)."""
        return self.evaluate(s).point

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """:math:`\\theta_p(s)`, continuous (rad)."""
        return self.evaluate(s).heading

    def curvature(self, s: np.ndarray | float) -> np.ndarray:
        """Signed curvature :math:`\\kappa(s)` (1/m), > 0 turning left."""
        return self.evaluate(s).curvature

    def curvature_rate(self, s: np.ndarray | float) -> np.ndarray:
        """:math:`d\\kappa/ds` (1/m^2)."""
        return self.evaluate(s).curvature_rate


# ---------------------------------------------------------------------- line
@dataclass(frozen=True)
class LinePath(Path):
    r"""A straight line :math:`p(s) = p_0 + s\,(\cos\alpha, \sin\alpha)`.

    Parameters
    ----------
    start : tuple of 2 floats
        :math:`p_0 = p(0)` (m).
    angle : float
        Direction of travel :math:`\alpha` (rad) (the path's heading; the field cannot be
        called ``heading``, the name of the method).
    length : float
        Length (m), > 0, ``inf`` by default. Only the reference cart and plots use it: the
        line is extended both ways and :meth:`project` does not clamp.

    Examples
    --------
    >>> float(LinePath((1.0, 0.0), angle=np.pi / 2).project(np.array([3.0, 2.0])))
    2.0
    """

    start: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0
    length: float = float("inf")

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _point2("start", self.start))
        object.__setattr__(self, "angle", _scalar("angle", self.angle))
        object.__setattr__(self, "length", _length("length", self.length))

    @property
    def tangent(self) -> np.ndarray:
        """Unit direction ``(cos angle, sin angle)``."""
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    def evaluate(self, s: np.ndarray | float) -> PathSample:
        """Geometry at ``s`` (see :meth:`Path.evaluate`)."""
        s = np.asarray(s, dtype=float)
        point = np.asarray(self.start) + s[..., None] * self.tangent
        zero = np.zeros_like(s)
        return PathSample(point, zero + self.angle, zero, zero.copy())

    def project(self, p: np.ndarray, s_guess: np.ndarray | float | None = None) -> np.ndarray:
        """Closed form ``(p - start) . tangent`` (unique; ``s_guess`` is not needed)."""
        p = _points_arg(p)
        return (p - np.asarray(self.start)) @ self.tangent

    # -- compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> LinePath:
        """A random line, for the form tests (a path is shared by the batch)."""
        return cls(tuple(rng.uniform(-2, 2, 2)), rng.uniform(-4, 4))

    def compile_frenet(self, b: Builder) -> Callable[[int, int], None]:
        """Compiled twin of :meth:`frenet` (by :meth:`project` and :meth:`evaluate`).

        ``emit(pose, out)``: from the pose ``(x, y, theta)`` at ``pose``, writes ``s, y,
        theta_e``, the curvature and its rate (5 rows at ``out``).
        """
        p = self._pack(b)

        def emit(pose: int, out: int) -> None:
            b.call(_line_frenet, pose, p, out)

        return emit

    def compile_evaluate(self, b: Builder) -> Callable[[int, int], None]:
        """Compiled twin of :meth:`evaluate`: ``emit(s, out)`` writes the point, heading,
        curvature and its rate (5 rows at ``out``) at the arc length in row ``s``."""
        p = self._pack(b)

        def emit(s: int, out: int) -> None:
            b.call(_line_evaluate, s, p, out)

        return emit

    def _pack(self, b: Builder) -> int:
        c, s = self.tangent
        return b.params(self.start[0], self.start[1], c, s, self.angle)


# ---------------------------------------------------------------------- circle
@dataclass(frozen=True)
class CirclePath(Path):
    r"""A circle driven counter-clockwise (``direction = 1``) or clockwise (``-1``).

    .. math::
        p(s) = c + R(\cos\varphi, \sin\varphi), \quad \varphi = \varphi_0 + \delta s/R, \quad
        \theta_p = \varphi + \delta\pi/2, \quad \kappa = \delta/R.

    Parameters
    ----------
    center : tuple of 2 floats
        :math:`c` (m).
    radius : float
        :math:`R` (m), > 0.
    start_angle : float
        :math:`\varphi_0` (rad): ``p(0)`` is at this polar angle about the centre.
    direction : {1, -1}
        :math:`\delta`: 1 counter-clockwise (left turn, ``kappa > 0``), -1 clockwise.

    Attributes
    ----------
    length : float
        ``inf``: the arc length grows lap after lap (one lap is :attr:`circumference`).

    Examples
    --------
    >>> c = CirclePath(center=(0.0, 0.0), radius=2.0)
    >>> float(c.curvature(1.0)), float(c.project(np.array([0.0, 5.0])))
    (0.5, 3.141592653589793)
    """

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 1.0
    start_angle: float = 0.0
    direction: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point2("center", self.center))
        radius = _scalar("radius", self.radius)
        check_param("radius", radius, lambda a: a > 0, "must be > 0")
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "start_angle", _scalar("start_angle", self.start_angle))
        d = self.direction
        if (
            isinstance(d, bool)
            or not isinstance(d, int | float | np.integer | np.floating)
            or (d not in (1, -1))
        ):
            raise ValueError(f"direction = {show(d)}: must be 1 (counter-clockwise) or -1 (clockwise)")
        object.__setattr__(self, "direction", int(d))

    @property
    def circumference(self) -> float:
        """Length of one lap, ``2 pi R`` (m)."""
        return 2 * math.pi * self.radius

    def evaluate(self, s: np.ndarray | float) -> PathSample:
        """Geometry at ``s`` (see :meth:`Path.evaluate`)."""
        s = np.asarray(s, dtype=float)
        R, dr = self.radius, self.direction
        phi = self.start_angle + dr * s / R
        point = np.asarray(self.center) + R * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        zero = np.zeros_like(s)
        return PathSample(point, phi + dr * np.pi / 2, zero + dr / R, zero)

    def project(self, p: np.ndarray, s_guess: np.ndarray | float | None = None) -> np.ndarray:
        """Closed form from the polar angle of ``p`` about the centre.

        Without ``s_guess``, ``s*`` is in ``[0, circumference)``; with it, the lap is chosen so
        that ``|s* - s_guess| <= circumference / 2`` (continuous along a motion). The centre
        itself is equidistant from every point; it projects to the polar angle 0.
        """
        p = _points_arg(p)
        rel = p - np.asarray(self.center)
        u = self.direction * (np.arctan2(rel[..., 1], rel[..., 0]) - self.start_angle)
        if s_guess is None:
            return self.radius * np.mod(u, 2 * np.pi)
        g = np.asarray(s_guess, dtype=float)
        return g + self.radius * wrap_angle(u - g / self.radius)

    # -- compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> CirclePath:
        """A random circle, for the form tests (a path is shared by the batch)."""
        return cls(
            tuple(rng.uniform(-1, 1, 2)), rng.uniform(0.5, 3), rng.uniform(-4, 4),
            int(rng.choice([1, -1])),
        )  # fmt: skip

    def compile_frenet(self, b: Builder) -> Callable[[int, int], None]:
        """Compiled twin of :meth:`frenet` (by :meth:`project` without a guess and
        :meth:`evaluate`): ``emit(pose, out)`` as :meth:`LinePath.compile_frenet`."""
        p = self._pack(b)

        def emit(pose: int, out: int) -> None:
            b.call(_circle_frenet, pose, p, out)

        return emit

    def compile_evaluate(self, b: Builder) -> Callable[[int, int], None]:
        """Compiled twin of :meth:`evaluate`: ``emit(s, out)`` as
        :meth:`LinePath.compile_evaluate`."""
        p = self._pack(b)

        def emit(s: int, out: int) -> None:
            b.call(_circle_evaluate, s, p, out)

        return emit

    def _pack(self, b: Builder) -> int:
        return b.params(self.center[0], self.center[1], self.radius, self.start_angle, self.direction)


# ---------------------------------------------------------------------- spline
class _ArcTable:
    """SplinePath's precomputed state: the spline, the arc-length table, the end tangents.

    A plain object, not a dataclass field of arrays, so that ``simulate`` does not take its
    arrays for per-robot parameters.
    """

    __slots__ = ("T", "T0", "TL", "discs", "half", "p", "p0", "pL", "ref", "s", "t", "th0", "thL")

    def __init__(
        self,
        ref: Waypoints,
        t: np.ndarray,
        s: np.ndarray,
        p: np.ndarray,
        end_points: np.ndarray,
        end_headings: np.ndarray,
        end_tangents: np.ndarray,
    ) -> None:
        for arr in (t, s, p):
            arr.setflags(write=False)
        self.ref, self.t, self.s, self.p = ref, t, s, p
        self.T = float(t[-1])
        self.p0, self.pL = end_points
        self.th0, self.thL = (float(a) for a in end_headings)
        self.T0, self.TL = end_tangents
        self.half, self.discs = _bounding_discs(p, s)


def _bounding_discs(p: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the curve between grid nodes, for the compiled projection's certificate.

    Every point of the piece between nodes i and i+1 lies within ``half[i] = (s_{i+1} - s_i)
    / 2`` of one of the two nodes (its arc distance to the nearer one, which bounds the
    straight distance). So the pieces of block b (nodes ``16 b .. 16 b + 16``) lie in the disc
    ``discs[b] = (cx, cy, r)`` centred at the block's node mean, of radius the farthest node
    plus the largest half piece (plus a rounding margin).
    """
    half = 0.5 * np.diff(s)
    G = p.shape[0]
    nb = -(-(G - 1) // _CERT_NODES)
    discs = np.empty((nb, 3))
    for b in range(nb):
        lo, hi = b * _CERT_NODES, min((b + 1) * _CERT_NODES, G - 1)
        nodes = p[lo : hi + 1]
        c = nodes.mean(axis=0)
        r = np.sqrt(np.max(np.sum((nodes - c) ** 2, axis=1))) + np.max(half[lo:hi])
        discs[b] = (c[0], c[1], r * (1.0 + 1e-9) + 1e-12)
    half.setflags(write=False)
    discs.setflags(write=False)
    return half, discs.ravel()


@dataclass(frozen=True)
class SplinePath(Path):
    r"""The quintic spline through waypoints of :class:`~nonholo.references.Waypoints`, by arc length.

    The curve is the axle-midpoint path of ``Waypoints(points, speed=1)``, :math:`x(t), y(t)`
    (the geometry does not depend on the timing's speed). Its arc length

    .. math::
        s(t) = \int_0^t \lVert (\dot x, \dot y)(\tau) \rVert \, d\tau

    is tabulated by 8-point Gauss-Legendre quadrature on 64 sub-intervals per waypoint chord
    (the speed is smooth on each sub-interval, so the rule converges fast; it agrees with
    adaptive quadrature to rounding), evaluated at
    any ``t`` by the same quadrature from the nearest table entry, and inverted by Newton's
    method (:math:`dt/ds = 1/v_r`) from linear interpolation in the table. Heading and
    curvature follow from the spline's derivatives,

    .. math::
        \theta_p = \theta_r, \qquad \kappa = w_r / v_r, \qquad
        \frac{d\kappa}{ds} = \frac{\dot w_r v_r - w_r \dot v_r}{v_r^3},

    with :math:`\theta_r, v_r, w_r` and their rates from :meth:`Waypoints.sample`. The spline
    starts and ends with zero curvature, so the straight extensions beyond the ends are C^2.

    Parameters
    ----------
    points : sequence of (x, y), shape (M, 2)
        Waypoints (m), validated as by :class:`~nonholo.references.Waypoints` (M >= 2, no two
        consecutive ones equal, no cusp).

    Attributes
    ----------
    length : float
        Arc length from the first to the last waypoint (m).

    Examples
    --------
    >>> path = SplinePath([(0.0, 0.0), (4.0, 0.0)])
    >>> round(path.length, 12)
    4.0
    """

    points: tuple[tuple[float, float], ...]
    length: float = field(init=False)
    _tab: _ArcTable = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        ref = Waypoints(self.points, speed=1.0)
        object.__setattr__(self, "points", ref.points)
        knots = ref.knot_times
        sub = np.linspace(0.0, 1.0, _SUB_PER_CHORD + 1)[:-1]
        t = np.concatenate([(knots[:-1, None] + np.diff(knots)[:, None] * sub).ravel(), knots[-1:]])
        a, b = t[:-1], t[1:]
        nodes = 0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * _GL_X
        ds = 0.5 * (b - a) * (ref.sample(nodes).V_r[..., 0] @ _GL_W)
        s = np.concatenate([[0.0], np.cumsum(ds)])
        end = ref.sample(np.array([0.0, t[-1]]))
        th = end.q_r[:, 2]
        tab = _ArcTable(
            ref,
            t,
            s,
            ref.sample(t).q_r[:, :2],
            end.q_r[:, :2],
            th,
            np.stack([np.cos(th), np.sin(th)], axis=-1),
        )
        object.__setattr__(self, "_tab", tab)
        object.__setattr__(self, "length", float(s[-1]))

    # -- the spline in its own parameter t (the Waypoints time at speed 1)
    def _speed(self, t: np.ndarray) -> np.ndarray:
        return self._tab.ref.sample(t).V_r[..., 0]

    def _arc(self, t: np.ndarray) -> np.ndarray:
        """``s(t)`` for ``t`` in ``[0, T]``: table value plus quadrature from the table node."""
        j = np.clip(np.searchsorted(self._tab.t, t, side="right") - 1, 0, self._tab.t.size - 2)
        a = self._tab.t[j]
        half = 0.5 * (t - a)
        nodes = a[..., None] + half[..., None] * (1.0 + _GL_X)
        return self._tab.s[j] + half * (self._speed(nodes) @ _GL_W)

    def _param(self, s: np.ndarray) -> np.ndarray:
        """``t(s)`` for ``s`` in ``[0, length]``: Newton on ``s(t) - s`` (``ds/dt = v_r``)."""
        T = float(self._tab.T)
        t = np.interp(s, self._tab.s, self._tab.t)
        tol = 1e-14 * max(1.0, self.length)
        for _ in range(_MAX_ITER):
            r = self._arc(t) - s
            t_new = np.clip(t - r / self._speed(t), 0.0, T)
            done = np.all(np.abs(t_new - t) <= tol)
            t = t_new
            if done:
                break
        return t

    def _geometry_t(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Point, heading, curvature and d kappa/ds at spline parameters ``t``."""
        smp = self._tab.ref.sample(t)
        v, w = smp.V_r[..., 0], smp.V_r[..., 1]
        v_dot, w_dot = smp.dV_r[..., 0], smp.dV_r[..., 1]
        kappa = w / v
        kappa_s = (w_dot * v - w * v_dot) / v**3
        return smp.q_r[..., :2], smp.q_r[..., 2], kappa, kappa_s

    def _sample_at(self, s: np.ndarray, t: np.ndarray | None) -> PathSample:
        """Geometry at ``s`` (with, optionally, the known ``t(s)`` for ``s`` inside)."""
        s = np.asarray(s, dtype=float)
        L = self.length
        inside = (s >= 0) & (s <= L)
        si = np.clip(s, 0.0, L)
        if t is None:
            t = self._param(si)
        point, heading, kappa, kappa_s = self._geometry_t(np.clip(t, 0.0, self._tab.T))
        tab = self._tab
        p0, pL, th0, thL, T0, TL = tab.p0, tab.pL, tab.th0, tab.thL, tab.T0, tab.TL
        before, after = s < 0, s > L
        ext_point = np.where(
            before[..., None], p0 + s[..., None] * T0, pL + (s - L)[..., None] * TL
        )
        point = np.where(inside[..., None], point, ext_point)
        heading = np.where(before, th0, np.where(after, thL, heading))
        kappa = np.where(inside, kappa, 0.0)
        kappa_s = np.where(inside, kappa_s, 0.0)
        return PathSample(point, heading, kappa, kappa_s)

    def evaluate(self, s: np.ndarray | float) -> PathSample:
        """Geometry at ``s`` (see :meth:`Path.evaluate`); straight extensions outside ``[0, length]``."""
        return self._sample_at(np.asarray(s, dtype=float), None)

    # -- projection
    def _refine(self, P: np.ndarray, t0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        r"""Safeguarded Newton for a zero of :math:`g(t) = (p(t) - P)\cdot\dot p(t)` in [lo, hi].

        :math:`g' = |\dot p|^2 + (p - P)\cdot\ddot p`; a step leaving the bracket, or taken where
        :math:`g' \le 0`, is replaced by bisection; the bracket shrinks on the sign of g (the
        distance decreases where g < 0), so the iteration ends at a local minimum of the
        distance in the bracket, possibly at one of its ends.
        """
        t = np.clip(t0, lo, hi)
        tol = 1e-15 * max(1.0, float(self._tab.T))
        pos, d1, d2 = self._tab.ref._spline[:3]
        for _ in range(_MAX_ITER):
            rel, p1, p2 = pos(t) - P, d1(t), d2(t)
            g = rel[..., 0] * p1[..., 0] + rel[..., 1] * p1[..., 1]
            gp = (p1[..., 0] * p1[..., 0] + p1[..., 1] * p1[..., 1]) + (
                rel[..., 0] * p2[..., 0] + rel[..., 1] * p2[..., 1]
            )
            lo = np.where(g < 0, t, lo)
            hi = np.where(g > 0, t, hi)
            with np.errstate(divide="ignore", invalid="ignore"):
                t_new = t - g / gp
            bad = ~(gp > 0) | ~(t_new >= lo) | ~(t_new <= hi)
            t_new = np.where(bad, 0.5 * (lo + hi), t_new)
            t_new = np.where(g == 0, t, t_new)
            done = np.all((np.abs(t_new - t) <= tol) | (hi - lo <= tol))
            t = t_new
            if done:
                break
        return t

    def _global(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s*, t*)`` of the closest points for points P, shape (n, 2) (t* = nan on the rays)."""
        n, G = P.shape[0], self._tab.t.size
        k = _N_CANDIDATES
        idx = np.empty((n, k), dtype=np.intp)
        valid = np.empty((n, k), dtype=bool)
        block = max(1, _BLOCK // G)
        for i0 in range(0, n, block):
            d2 = np.sum((P[i0 : i0 + block, None, :] - self._tab.p[None]) ** 2, axis=-1)
            pad = np.pad(d2, ((0, 0), (1, 1)), constant_values=np.inf)
            score = np.where((d2 <= pad[:, :-2]) & (d2 <= pad[:, 2:]), d2, np.inf)
            part = np.argpartition(score, k - 1, axis=1)[:, :k]
            idx[i0 : i0 + block] = part
            valid[i0 : i0 + block] = np.isfinite(np.take_along_axis(score, part, axis=1))
        # refine only the grid's local minima (every point has at least one)
        rows, cols = np.nonzero(valid)
        i = idx[rows, cols]
        Pv = P[rows]
        t_v = self._refine(
            Pv,
            self._tab.t[i],
            self._tab.t[np.maximum(i - 1, 0)],
            self._tab.t[np.minimum(i + 1, G - 1)],
        )
        t_c = np.zeros((n, k))
        d_c = np.full((n, k), np.inf)
        t_c[rows, cols] = t_v
        d_c[rows, cols] = np.sum((self._tab.ref._spline[0](t_v) - Pv) ** 2, axis=-1)
        best = np.argmin(d_c, axis=1)
        t_best = t_c[np.arange(n), best]
        d_best = d_c[np.arange(n), best]
        s_best = self._arc(t_best)
        # the straight extensions before the start and after the end
        p0, pL, T0, TL = self._tab.p0, self._tab.pL, self._tab.T0, self._tab.TL
        s0 = np.minimum((P - p0) @ T0, 0.0)
        d0 = np.sum((p0 + s0[:, None] * T0 - P) ** 2, axis=-1)
        sL = np.maximum((P - pL) @ TL, 0.0)
        dL = np.sum((pL + sL[:, None] * TL - P) ** 2, axis=-1)
        s_out = np.where(d0 < d_best, s0, s_best)
        t_out = np.where(d0 < d_best, np.nan, t_best)
        d_best = np.minimum(d0, d_best)
        use_end = dL < d_best
        s_out = np.where(use_end, self.length + sL, s_out)
        t_out = np.where(use_end, np.nan, t_out)
        # a ray point at its own end (s = 0 or length) is the spline's end point
        t_out = np.where(s_out == 0.0, 0.0, np.where(s_out == self.length, self._tab.T, t_out))
        return s_out, t_out

    def _local(
        self, P: np.ndarray, s_guess: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local closest points within two grid cells of ``s_guess``: (s, t, found)."""
        G = self._tab.t.size
        tg = self._param(np.clip(s_guess, 0.0, self.length))
        j = np.clip(np.searchsorted(self._tab.t, tg, side="right") - 1, 0, G - 2)
        lo0, hi0 = self._tab.t[np.maximum(j - 2, 0)], self._tab.t[np.minimum(j + 3, G - 1)]
        t = self._refine(P, tg, lo0, hi0)
        span = hi0 - lo0
        # a result at a bracket end is no local minimum inside it (or lies at the spline's
        # ends, where the straight extension may continue downhill): the global search decides
        found = (t > lo0 + 1e-9 * span) & (t < hi0 - 1e-9 * span)
        return self._arc(t), t, found

    def _closest_t(
        self, p: np.ndarray, s_guess: np.ndarray | float | None
    ) -> tuple[np.ndarray, np.ndarray]:
        p = _points_arg(p)
        shape = p.shape[:-1]
        P = p.reshape(-1, 2)
        if s_guess is None:
            s, t = self._global(P)
        else:
            g = np.broadcast_to(np.asarray(s_guess, dtype=float), shape).reshape(-1)
            s, t, found = self._local(P, g)
            if not np.all(found):
                miss = ~found
                s_g, t_g = self._global(P[miss])
                s, t = s.copy(), t.copy()
                s[miss], t[miss] = s_g, t_g
        return s.reshape(shape), t.reshape(shape)

    def project(self, p: np.ndarray, s_guess: np.ndarray | float | None = None) -> np.ndarray:
        """Closest point by a global search, refined by Newton's method.

        The distance to ``p`` is evaluated on the table grid (64 points per chord); its three
        smallest local minima are refined by safeguarded Newton iteration on the spline
        parameter, compared with the closest points on the two straight extensions, and the
        nearest wins. With ``s_guess``, the search is local: the closest point within about
        two grid cells (a chord / 32) of the guess, falling back to the global search where
        there is no local minimum there; use it to follow one branch of a path that passes
        close to itself.
        """
        return self._closest_t(p, s_guess)[0]

    def closest(
        self, p: np.ndarray, s_guess: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, PathSample]:
        """``(s*, evaluate(s*))``, reusing the projection's spline parameter."""
        s, t = self._closest_t(p, s_guess)
        t = np.where(np.isnan(t), 0.0, t)
        return s, self._sample_at(s, t)

    # -- compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> SplinePath:
        """A small random spline (4-5 waypoints marching right), for the form tests."""
        return cls(example_points(rng))

    def spline_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """``(breaks, coef)`` of the curve: :meth:`Waypoints.spline_tables` of its speed-1 timing."""
        return self._tab.ref.spline_tables()

    def compile_frenet(self, b: Builder) -> Callable[[int, int], None]:
        """Compiled twin of :meth:`frenet` without ``s_guess`` (the global search of
        :meth:`project`, then :meth:`closest`): ``emit(pose, out)`` as
        :meth:`LinePath.compile_frenet`. The tables are shared arrays (:func:`_spline_frenet`).

        Warm-started: a scratch row keeps the robot's last spline parameter, the closest point
        is first sought near it, and the grid's full scan runs only when that local minimum
        is not certified to be the nearest point (:func:`_spline_certified`); the hint changes
        the work, not the result.
        """
        tab = self._tab
        names = (b.array(tab.t), b.array(tab.s), b.array(tab.p[:, 0]), b.array(tab.p[:, 1]))
        names += (*tab.ref.spline_arrays(b), self._ends(b), b.array(tab.half))
        names += (b.array(tab.discs),)
        hint = b.scratch(1)

        def emit(pose: int, out: int) -> None:
            b.call(_spline_frenet, pose, out, hint, *names)

        return emit

    def compile_evaluate(self, b: Builder) -> Callable[[int, int], None]:
        """Compiled twin of :meth:`evaluate`: ``emit(s, out)`` as
        :meth:`LinePath.compile_evaluate` (the arc length inverted by Newton's method as in
        :meth:`_param`, per point)."""
        tab = self._tab
        names = (b.array(tab.t), b.array(tab.s), *tab.ref.spline_arrays(b), self._ends(b))

        def emit(s: int, out: int) -> None:
            b.call(_spline_evaluate, s, out, *names)

        return emit

    def _ends(self, b: Builder) -> str:
        """The kernels' ``ends``: T, length, p0, pL, T0, TL, th0, thL (a shared array)."""
        tab = self._tab
        ends = [tab.T, self.length, *tab.p0, *tab.pL, *tab.T0, *tab.TL, tab.th0, tab.thL]
        return b.array(np.array(ends, dtype=float))


def _length(name: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name} = {show(value)}: must be a real number, not a bool")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be a real number > 0") from None
    if not v > 0:  # also refuses nan
        raise ValueError(f"{name} = {show(value)}: must be > 0 (inf for an unbounded path)")
    return v


# ---------------------------------------------------------------------- reference cart
@dataclass(frozen=True)
class PathReference(Reference):
    r"""A reference cart driving a path at constant speed: ``s = speed * t``.

    The cart's axle midpoint is on the path, :math:`p_0(t) = p(s)`, heading
    :math:`\theta_r = \theta_p(s)`, and

    .. math::
        V_r = (u, u\,\kappa(s)), \qquad \dot V_r = (0, u^2 \kappa'(s)),

    with ``u = speed``, so that Eq. (11), :math:`\dot q_r = S(q_r) V_r`, holds exactly (the
    axle midpoint moves along the tangent at ``u``; :math:`\dot\theta_r = u\,d\theta_p/ds`).
    ``q_r`` is the tracked point ``com_offset`` ahead of the axle midpoint. A path follower
    ignores this timing; it lets the path be plotted and :func:`nonholo.simulate` run.

    Parameters
    ----------
    path : Path
    speed : float
        Nominal speed ``u`` (m/s), > 0.

    Attributes
    ----------
    duration : float
        ``path.length / speed`` (s); :meth:`sample` refuses times outside ``[0, duration]``.

    Examples
    --------
    >>> ref = PathReference(CirclePath(radius=2.0), speed=1.0)
    >>> ref.sample(0.0).V_r.tolist()
    [1.0, 0.5]
    """

    path: Path
    speed: float = 1.0
    duration: float = field(init=False)
    #: Floats of :meth:`sample`'s temporaries per time (measured: 161 on the shipped path).
    sample_floats: ClassVar[int] = 170

    def __post_init__(self) -> None:
        if not isinstance(self.path, Path):
            raise ValueError(
                f"path = {show(self.path)}: must be a nonholo.references.paths.Path "
                "(LinePath, CirclePath or SplinePath)"
            )
        speed = _scalar("speed", self.speed)
        check_param("speed", speed, lambda a: a > 0, "must be > 0")
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "duration", self.path.length / speed)

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> RefSample:
        """Evaluate the reference (see :meth:`Reference.sample`).

        Raises
        ------
        ValueError
            If any ``t`` lies outside ``[0, duration]`` or is not finite.
        """
        t = self._times(t)
        u = self.speed
        g = self.path.evaluate(u * t)
        q_r = offset_point(g.point, g.heading, com_offset)
        V_r = np.stack([np.full_like(t, u), u * g.curvature], axis=-1)  # Eq. (11)
        dV_r = np.stack([np.zeros_like(t), u**2 * g.curvature_rate], axis=-1)
        return RefSample(q_r, V_r, dV_r)

    def compile_sample(self, b: Builder, com_offset: Any) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`sample`: ``emit(t, out)`` writes the reference block.

        Raises :class:`~nonholo.kernels.builder.NotCompilable` for a path without a compiled
        :meth:`Path.evaluate` (the reference is then sampled in numpy).
        """
        evaluate = compiled_method(self.path, "compile_evaluate", "evaluate")
        if evaluate is None:
            raise NotCompilable(f"path {type(self.path).__name__} has no compiled form")
        emit_path = evaluate(b)
        p = b.params(self.speed, com_offset)
        s = b.scratch(6)  # the arc length, then the path's geometry there

        def emit(t: str, out: int) -> None:
            b.call(_arc_at_time, t, p, s)
            emit_path(s, s + 1)
            b.call(_path_reference_block, s + 1, p, out)

        return emit

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> PathReference:
        """A random line, circle or spline at a random speed, for the form tests."""
        kind = (LinePath, CirclePath, SplinePath)[int(rng.integers(3))]
        return cls(kind.example(rng, n), float(rng.uniform(0.5, 2.0)))


# ---------------------------------------------------------------------- factory
#: The keys of each shape of :func:`path_reference`, with their defaults.
SHAPE_KEYS: dict[str, dict[str, Any]] = {
    "line": {"start": (0.0, 0.0), "heading": 0.0, "length": float("inf")},
    "circle": {"center": (0.0, 0.0), "radius": 1.0, "start_angle": 0.0, "direction": 1},
    "waypoints": {"points": None},
}


def path_reference(
    shape: str,
    speed: float = 1.0,
    *,
    start: Sequence[float] | None = None,
    heading: float | None = None,
    length: float | None = None,
    center: Sequence[float] | None = None,
    radius: float | None = None,
    start_angle: float | None = None,
    direction: int | None = None,
    points: Sequence[Sequence[float]] | None = None,
) -> PathReference:
    """Build a :class:`PathReference` on a line, a circle or a waypoint spline.

    Parameters
    ----------
    shape : {"line", "circle", "waypoints"}
    speed : float
        Speed of the nominal cart (m/s), > 0.
    start, heading, length :
        ``shape = "line"``: :class:`LinePath` ``start``, ``angle`` and ``length``
        (defaults (0, 0), 0, inf).
    center, radius, start_angle, direction :
        ``shape = "circle"``: :class:`CirclePath` (defaults (0, 0), 1, 0, 1).
    points :
        ``shape = "waypoints"``: :class:`SplinePath` waypoints (required).

    A key of another shape must be left ``None`` (scenario files leave absent keys out).

    Raises
    ------
    ValueError
        Naming the key: an unknown shape, a key of another shape, a missing ``points``, or a
        value the path refuses.

    Examples
    --------
    >>> path_reference("circle", speed=2.0, radius=4.0).sample(0.0).V_r.tolist()
    [2.0, 0.5]
    """
    if shape not in SHAPE_KEYS:
        raise ValueError(f"shape = {show(shape)}: must be one of {', '.join(map(repr, SHAPE_KEYS))}")
    given = {
        "start": start,
        "heading": heading,
        "length": length,
        "center": center,
        "radius": radius,
        "start_angle": start_angle,
        "direction": direction,
        "points": points,
    }
    for other, keys in SHAPE_KEYS.items():
        if other == shape:
            continue
        for key in keys:
            value = given[key]
            if value is not None:
                raise ValueError(
                    f"{key} = {show(value)}: applies only to shape {show(other)}, not {show(shape)} "
                    f"(the keys of {show(shape)} are {', '.join(SHAPE_KEYS[shape])})"
                )
    kw = {k: (d if given[k] is None else given[k]) for k, d in SHAPE_KEYS[shape].items()}
    path: Path
    if shape == "line":
        path = LinePath(start=kw["start"], angle=kw["heading"], length=kw["length"])
    elif shape == "circle":
        path = CirclePath(
            center=kw["center"],
            radius=kw["radius"],
            start_angle=kw["start_angle"],
            direction=kw["direction"],
        )
    else:
        if points is None:
            raise ValueError("points is required for shape 'waypoints'")
        path = SplinePath(points)
    return PathReference(path, speed)


# ---------------------------------------------------------------------- compiled forms
@kernel
def _sq(x):
    """``x * x``: numba compiles ``x ** 2`` as a loop, which keeps a loop that calls it scalar."""
    return x * x


@kernel
def _frenet_at(W, j, pose, out, px, py, hp, kappa, kappa_s, s):
    """:meth:`Path.frenet` from the closest point: ``s, y, theta_e, kappa, kappa_s`` to out."""
    c, sn = sincos(hp)
    rx, ry = W[pose, j] - px, W[pose + 1, j] - py
    W[out, j] = s
    W[out + 1, j] = -rx * sn + ry * c  # along N = (-sin, cos)
    W[out + 2, j] = wrap_angle_kernel(W[pose + 2, j] - hp)
    W[out + 3, j], W[out + 4, j] = kappa, kappa_s


@kernel
def _line_evaluate(W, j, s_row, p, out):
    """``LinePath.evaluate`` at robot j's arc length in row ``s_row`` (rows of p as below)."""
    s = W[s_row, j]
    W[out, j], W[out + 1, j] = W[p, j] + s * W[p + 2, j], W[p + 1, j] + s * W[p + 3, j]
    W[out + 2, j], W[out + 3, j], W[out + 4, j] = W[p + 4, j], 0.0, 0.0


@kernel
def _line_frenet(W, j, pose, p, out):
    """``LinePath.frenet`` of robot j (rows of p: start x, y, cos, sin of the angle, angle)."""
    x0, y0, c, sn = W[p, j], W[p + 1, j], W[p + 2, j], W[p + 3, j]
    s = (W[pose, j] - x0) * c + (W[pose + 1, j] - y0) * sn  # project
    _frenet_at(W, j, pose, out, x0 + s * c, y0 + s * sn, W[p + 4, j], 0.0, 0.0, s)


@kernel
def _circle_frenet(W, j, pose, p, out):
    """``CirclePath.frenet`` of robot j (rows of p: centre x, y, radius, start angle,
    direction)."""
    cx, cy, R, phi0, dr = W[p, j], W[p + 1, j], W[p + 2, j], W[p + 3, j], W[p + 4, j]
    u = dr * (math.atan2(W[pose + 1, j] - cy, W[pose, j] - cx) - phi0)
    s = R * (u % (2 * np.pi))  # project, no guess
    x, y, hp, kappa = _circle_at(s, cx, cy, R, phi0, dr)
    _frenet_at(W, j, pose, out, x, y, hp, kappa, 0.0, s)


@kernel
def _circle_at(s, cx, cy, R, phi0, dr):
    """``CirclePath.evaluate`` at s: point, heading and curvature."""
    phi = phi0 + dr * s / R
    c, sn = sincos(phi)
    return cx + R * c, cy + R * sn, phi + dr * np.pi / 2, dr / R


@kernel
def _circle_evaluate(W, j, s_row, p, out):
    """``CirclePath.evaluate`` at robot j's arc length in row ``s_row``."""
    x, y, hp, kappa = _circle_at(
        W[s_row, j], W[p, j], W[p + 1, j], W[p + 2, j], W[p + 3, j], W[p + 4, j]
    )
    W[out, j], W[out + 1, j], W[out + 2, j], W[out + 3, j], W[out + 4, j] = x, y, hp, kappa, 0.0


@kernel
def _spline_speed(t, breaks, coef):
    """``SplinePath._speed``: ``v_r`` of the spline at t."""
    _, _, xd, yd, _, _, _, _ = _spline_derivatives(t, breaks, coef)
    return math.sqrt(xd * xd + yd * yd)


@kernel
def _spline_arc(t, t_tab, s_tab, breaks, coef):
    """``SplinePath._arc``: table value plus 8-point Gauss-Legendre from the table node."""
    j = min(max(_bisect_right(t_tab, t) - 1, 0), t_tab.shape[0] - 2)
    a = t_tab[j]
    half = 0.5 * (t - a)
    acc = 0.0
    for k in range(8):
        acc += _spline_speed(a + half * (1.0 + _GL_X[k]), breaks, coef) * _GL_W[k]
    return s_tab[j] + half * acc


@kernel
def _spline_refine(Px, Py, t0, lo, hi, T, breaks, coef):
    """``SplinePath._refine`` of one point: safeguarded Newton on ``(p(t) - P) . p'(t)``.

    It stops on its own convergence (the numpy form on the batch's: a converged point moves
    by less than the tolerance while the others finish).
    """
    t = min(max(t0, lo), hi)
    tol = 1e-15 * max(1.0, T)
    for _ in range(_MAX_ITER):
        x, y, xd, yd, xdd, ydd, _, _ = _spline_derivatives(t, breaks, coef)
        rx, ry = x - Px, y - Py
        g = rx * xd + ry * yd
        gp = (xd * xd + yd * yd) + (rx * xdd + ry * ydd)
        if g < 0:
            lo = t
        if g > 0:
            hi = t
        t_new = t - g / gp
        bad = (not (gp > 0)) | (not (t_new >= lo)) | (not (t_new <= hi))
        if bad:
            t_new = 0.5 * (lo + hi)
        if g == 0:
            t_new = t
        done = (abs(t_new - t) <= tol) | (hi - lo <= tol)
        t = t_new
        if done:
            break
    return t


@kernel
def _spline_scan(Px, Py, t_tab, px, py, T, breaks, coef):
    """``SplinePath._global``'s spline part for one point: ``(t, d)`` of the nearest refined
    candidate among the grid's (at most) three smallest local minima of the distance."""
    G = t_tab.shape[0]
    # the grid's local minima of the distance (pad inf at both ends), three smallest
    i0 = i1 = i2 = -1
    d0 = d1 = d2 = np.inf
    prev = np.inf
    cur = _sq(Px - px[0]) + _sq(Py - py[0])
    for k in range(G):
        nxt = _sq(Px - px[k + 1]) + _sq(Py - py[k + 1]) if k + 1 < G else np.inf
        if (cur <= prev) & (cur <= nxt) & (cur < d2):
            if cur < d0:
                i2, d2, i1, d1, i0, d0 = i1, d1, i0, d0, k, cur
            elif cur < d1:
                i2, d2, i1, d1 = i1, d1, k, cur
            else:
                i2, d2 = k, cur
        prev, cur = cur, nxt
    t_best, d_best = 0.0, np.inf
    for c in range(3):
        i = i0 if c == 0 else i1 if c == 1 else i2
        if i < 0:
            continue
        t_v = _spline_refine(
            Px, Py, t_tab[i], t_tab[max(i - 1, 0)], t_tab[min(i + 1, G - 1)], T, breaks, coef
        )
        x, y, _, _, _, _, _, _ = _spline_derivatives(t_v, breaks, coef)
        d = _sq(x - Px) + _sq(y - Py)
        if d < d_best:
            t_best, d_best = t_v, d
    return t_best, d_best


@kernel
def _spline_certified(Px, Py, d_loc, lo, hi, px, py, half, discs):
    """Whether no piece of the curve outside grid nodes ``lo..hi`` comes within ``sqrt(d_loc)``
    of P: then a local minimum inside them at that distance is the nearest point.

    A piece's distance is at least the nearer node's minus its half length, and a block's at
    least the distance to its disc minus the radius (:func:`_bounding_discs`); a block whose
    disc is too near is checked piece by piece. Strict inequalities: a tie is not certified.
    """
    r = math.sqrt(d_loc)
    for b in range(discs.shape[0] // 3):
        reach = r + discs[3 * b + 2]  # compared squared: no square root per disc
        if _sq(Px - discs[3 * b]) + _sq(Py - discs[3 * b + 1]) > reach * reach:
            continue
        first = b * _CERT_NODES
        last = min(first + _CERT_NODES, px.shape[0] - 1)
        for i in range(first, last):
            if lo <= i < hi:  # the local search's own pieces
                continue
            reach = r + half[i] * (1.0 + 1e-9) + 1e-12
            reach *= reach
            near = min(_sq(Px - px[i]) + _sq(Py - py[i]),
                       _sq(Px - px[i + 1]) + _sq(Py - py[i + 1]))  # fmt: skip
            if not (near > reach):
                return False
    return True


@kernel
def _spline_frenet(
    W, j, pose, out, hint, t_tab, s_tab, px, py, breaks, coef, hgrid, hval, ends, half, discs
):
    """``SplinePath.frenet`` of robot j without a guess: ``_global``, then ``closest``.

    The grid's (at most) three smallest local minima of the distance are refined, the nearest
    wins against the straight extensions (ends: T, length, p0, pL, T0, TL, th0, thL). Warm
    start: the safeguarded Newton first runs within two grid cells of the spline parameter in
    row ``hint`` (the robot's previous projection, as ``SplinePath._local``); a minimum inside
    that window which :func:`_spline_certified` shows no other piece can beat is the scan's
    result, and the full scan runs otherwise. The hint row then keeps this projection's
    parameter.
    """
    Px, Py = W[pose, j], W[pose + 1, j]
    G = t_tab.shape[0]
    T, L = ends[0], ends[1]
    t_best, d_best = 0.0, np.inf
    scan = True
    tg = W[hint, j]
    if 0.0 <= tg <= T:
        k = min(max(_bisect_right(t_tab, tg) - 1, 0), G - 2)
        lo, hi = max(k - 2, 0), min(k + 3, G - 1)
        t_lo, t_hi = t_tab[lo], t_tab[hi]
        t_v = _spline_refine(Px, Py, tg, t_lo, t_hi, T, breaks, coef)
        span = t_hi - t_lo
        if (t_v > t_lo + 1e-9 * span) & (t_v < t_hi - 1e-9 * span):
            x, y, _, _, _, _, _, _ = _spline_derivatives(t_v, breaks, coef)
            d = _sq(x - Px) + _sq(y - Py)
            if _spline_certified(Px, Py, d, lo, hi, px, py, half, discs):
                t_best, d_best, scan = t_v, d, False
    if scan:
        t_best, d_best = _spline_scan(Px, Py, t_tab, px, py, T, breaks, coef)
    W[hint, j] = t_best
    s_best = _spline_arc(t_best, t_tab, s_tab, breaks, coef)
    # the straight extensions before the start and after the end
    p0x, p0y, pLx, pLy = ends[2], ends[3], ends[4], ends[5]
    T0x, T0y, TLx, TLy = ends[6], ends[7], ends[8], ends[9]
    s0 = min((Px - p0x) * T0x + (Py - p0y) * T0y, 0.0)
    dist0 = _sq(p0x + s0 * T0x - Px) + _sq(p0y + s0 * T0y - Py)
    sL = max((Px - pLx) * TLx + (Py - pLy) * TLy, 0.0)
    distL = _sq(pLx + sL * TLx - Px) + _sq(pLy + sL * TLy - Py)
    s_out, t_out = (s0, np.nan) if dist0 < d_best else (s_best, t_best)
    d_best = min(dist0, d_best)
    if distL < d_best:
        s_out, t_out = L + sL, np.nan
    # a ray point at its own end (s = 0 or length) is the spline's end point
    t_out = 0.0 if s_out == 0.0 else T if s_out == L else t_out
    # closest: _sample_at(s, t) with t = 0 on the rays
    t_out = 0.0 if math.isnan(t_out) else t_out
    x, y, th, kappa, kappa_s = _spline_at(s_out, t_out, breaks, coef, hgrid, hval, ends)
    _frenet_at(W, j, pose, out, x, y, th, kappa, kappa_s, s_out)


@kernel
def _spline_at(s, t, breaks, coef, hgrid, hval, ends):
    """``SplinePath._sample_at`` of one arc length s with its spline parameter t:
    ``(x, y, heading, kappa, kappa_s)``, on the straight extensions outside the path."""
    T, L = ends[0], ends[1]
    x, y, th, v, w, v_dot, w_dot = _spline_sample(min(max(t, 0.0), T), breaks, coef, hgrid, hval)
    kappa = w / v
    kappa_s = (w_dot * v - w * v_dot) / (v * v * v)
    if s < 0:
        x, y, th, kappa, kappa_s = ends[2] + s * ends[6], ends[3] + s * ends[7], ends[10], 0.0, 0.0
    elif s > L:
        x, y = ends[4] + (s - L) * ends[8], ends[5] + (s - L) * ends[9]
        th, kappa, kappa_s = ends[11], 0.0, 0.0
    return x, y, th, kappa, kappa_s


@kernel
def _spline_param(s, t_tab, s_tab, breaks, coef, T, L):
    """``SplinePath._param`` of one arc length: Newton on ``s(t) - s`` from the table.

    It stops on its own convergence (the numpy form on the batch's, see _spline_refine).
    """
    t = _interp(s, s_tab, t_tab)
    tol = 1e-14 * max(1.0, L)
    for _ in range(_MAX_ITER):
        r = _spline_arc(t, t_tab, s_tab, breaks, coef) - s
        t_new = min(max(t - r / _spline_speed(t, breaks, coef), 0.0), T)
        done = abs(t_new - t) <= tol
        t = t_new
        if done:
            break
    return t


@kernel
def _spline_evaluate(W, j, s_row, out, t_tab, s_tab, breaks, coef, hgrid, hval, ends):
    """``SplinePath.evaluate`` at robot j's arc length in row ``s_row`` (5 rows at out)."""
    s = W[s_row, j]
    t = _spline_param(min(max(s, 0.0), ends[1]), t_tab, s_tab, breaks, coef, ends[0], ends[1])
    x, y, th, kappa, kappa_s = _spline_at(s, t, breaks, coef, hgrid, hval, ends)
    W[out, j], W[out + 1, j], W[out + 2, j], W[out + 3, j], W[out + 4, j] = x, y, th, kappa, kappa_s


@kernel
def _arc_at_time(W, j, t, p, out):
    """``PathReference``: the nominal cart's arc length ``s = speed * t`` into row out."""
    W[out, j] = W[p, j] * t


@kernel
def _path_reference_block(W, j, g, p, out):
    """``PathReference.sample`` from the path's geometry at row g (rows of p: speed, d)."""
    u, d = W[p, j], W[p + 1, j]
    kappa, kappa_s = W[g + 3, j], W[g + 4, j]
    write_block(W, j, out, W[g, j], W[g + 1, j], W[g + 2, j], d, u, u * kappa, 0.0, u * u * kappa_s)
