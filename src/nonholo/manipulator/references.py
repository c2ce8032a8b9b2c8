r"""End-effector references in the world frame, and the whole-body reference.

Each gives the desired end-effector point :math:`p_d(t)` with its first two derivatives
(analytic, no finite differences), which input-output linearisation needs. A
:class:`WholeBodyReference` pairs one with an optional reference cart for the platform (any
:class:`~nonholo.references.Reference`), which the decentralised controller's velocity-gain
law tracks.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import check_vector, positive_number, show
from nonholo.references.base import Reference, RefSample, sample_for

__all__ = [
    "EE_P",
    "EE_PD",
    "EE_PDD",
    "MM_REF_ROWS",
    "EECircle",
    "EEFigureEight",
    "EELine",
    "EESample",
    "EEWaypoints",
    "EndEffectorReference",
    "WholeBodyReference",
    "WholeBodySample",
]

#: The whole-body reference block of the compiled loop: the platform cart's 9 rows in the
#: platform's layout (``kernels.builder.REF_X .. REF_DW``; zeros without a cart), then the
#: end-effector point, velocity and acceleration (3 rows each, world x y z).
EE_P, EE_PD, EE_PDD = 9, 12, 15
MM_REF_ROWS = 18


@dataclass(frozen=True, eq=False)
class EESample:
    """Desired end-effector point, velocity and acceleration, each (..., 3) (m, m/s, m/s^2)."""

    p: np.ndarray
    p_dot: np.ndarray
    p_ddot: np.ndarray

    def __getitem__(self, index: Any) -> EESample:
        return EESample(self.p[index], self.p_dot[index], self.p_ddot[index])


class EndEffectorReference(ABC):
    """Base class: :meth:`sample` gives an :class:`EESample` at times ``t``."""

    #: Time (s) up to which the reference is defined.
    duration: float = float("inf")

    @abstractmethod
    def sample(self, t: np.ndarray | float) -> EESample:
        """The reference at ``t`` (float or (T,)); arrays (..., 3) with t's shape in front."""


def _point(name: str, value: Any) -> tuple[float, float, float]:
    """A point of 2 or 3 finite numbers as (x, y, z), z defaulting to 0."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be 2 or 3 numbers") from None
    if arr.shape not in ((2,), (3,)):
        raise ValueError(f"{name} = {show(value)}: must be 2 or 3 numbers")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {show(value)}: must be finite")
    return (float(arr[0]), float(arr[1]), float(arr[2]) if arr.size == 3 else 0.0)


@dataclass(frozen=True)
class EECircle(EndEffectorReference):
    r"""A horizontal circle, optionally carried along at a constant ``drift`` velocity.

    .. math::
        p_d(t) = c + v_c t + r(\cos\phi, \sin\phi, 0),\quad \phi = \phi_0 + 2\pi t/T

    Parameters
    ----------
    center : 2 or 3 floats
        Centre at t = 0 (m); z defaults to 0.
    radius : float
        (m), > 0.
    period : float
        Time of one lap (s), > 0; the direction is counter-clockwise.
    phase : float
        Start angle ``phi_0`` (rad).
    drift : 2 or 3 floats
        Velocity of the centre (m/s): a circle drawn relative to a platform driving a line.
    """

    center: Any = (0.0, 0.0, 0.0)
    radius: float = 0.2
    period: float = 4.0
    phase: float = 0.0
    drift: Any = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("center", self.center))
        object.__setattr__(self, "drift", _point("drift", self.drift))
        object.__setattr__(self, "radius", positive_number("radius", self.radius))
        object.__setattr__(self, "period", positive_number("period", self.period))
        object.__setattr__(self, "phase", float(check_vector("phase", [self.phase], 1)[0]))

    def sample(self, t: np.ndarray | float) -> EESample:
        """See :meth:`EndEffectorReference.sample`."""
        t = np.asarray(t, dtype=float)[..., None]
        om = 2 * np.pi / self.period
        phi = self.phase + om * t[..., 0]
        u = np.stack([np.cos(phi), np.sin(phi), 0 * phi], axis=-1)
        du = np.stack([-np.sin(phi), np.cos(phi), 0 * phi], axis=-1)
        c, v = np.array(self.center), np.array(self.drift)
        r = self.radius
        return EESample(c + v * t + r * u, v + r * om * du + 0 * t, -r * om**2 * u)


@dataclass(frozen=True)
class EELine(EndEffectorReference):
    """A straight line at constant velocity: ``p_d = start + velocity t``."""

    start: Any = (0.0, 0.0, 0.0)
    velocity: Any = (0.2, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _point("start", self.start))
        object.__setattr__(self, "velocity", _point("velocity", self.velocity))

    def sample(self, t: np.ndarray | float) -> EESample:
        """See :meth:`EndEffectorReference.sample`."""
        t = np.asarray(t, dtype=float)[..., None]
        v = np.array(self.velocity)
        p = np.array(self.start) + v * t
        return EESample(p, v + 0 * t, 0 * p)


@dataclass(frozen=True)
class EEFigureEight(EndEffectorReference):
    r"""Horizontal figure eight: :math:`p_d = c + (a\sin\Omega t, \tfrac a2\sin 2\Omega t, 0)`, :math:`\Omega = 2\pi/T`."""

    center: Any = (0.0, 0.0, 0.0)
    amplitude: float = 0.5
    period: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("center", self.center))
        object.__setattr__(self, "amplitude", positive_number("amplitude", self.amplitude))
        object.__setattr__(self, "period", positive_number("period", self.period))

    def sample(self, t: np.ndarray | float) -> EESample:
        """See :meth:`EndEffectorReference.sample`."""
        t = np.asarray(t, dtype=float)
        a, om = self.amplitude, 2 * np.pi / self.period
        z = 0 * t
        p = np.stack([a * np.sin(om * t), a / 2 * np.sin(2 * om * t), z], -1) + self.center
        v = np.stack([a * om * np.cos(om * t), a * om * np.cos(2 * om * t), z], -1)
        acc = np.stack([-a * om**2 * np.sin(om * t), -2 * a * om**2 * np.sin(2 * om * t), z], -1)
        return EESample(p, v, acc)


@dataclass(frozen=True)
class EEWaypoints(EndEffectorReference):
    r"""Rest-to-rest moves through waypoints, each a quintic (minimum-jerk) blend, then hold.

    Segment ``k`` from :math:`P_k` to :math:`P_{k+1}` takes
    :math:`T_k = \tfrac{15}{8}|P_{k+1} - P_k|/v_{\max}`, so its peak speed is ``speed``;
    :math:`p = P_k + (P_{k+1} - P_k)\,s(\sigma)` with :math:`s = 10\sigma^3 - 15\sigma^4 +
    6\sigma^5`, :math:`\sigma = (t - t_k)/T_k` (velocity and acceleration vanish at every
    waypoint). After the last waypoint the reference holds still.

    Parameters
    ----------
    points : sequence of 2- or 3-float points
        At least two; z defaults to 0.
    speed : float
        Peak speed of each move (m/s), > 0.
    start_time : float
        Time (s) the first move starts, >= 0 (the reference holds the first point before it).
    """

    points: Any = ((0.0, 0.0), (1.0, 0.0))
    speed: float = 0.5
    start_time: float = 0.0

    def __post_init__(self) -> None:
        pts = [_point(f"points[{i}]", p) for i, p in enumerate(self.points)]
        if len(pts) < 2:
            raise ValueError(f"points = {show(self.points)}: needs at least two waypoints")
        object.__setattr__(self, "points", tuple(pts))
        object.__setattr__(self, "speed", positive_number("speed", self.speed))
        st = float(check_vector("start_time", [self.start_time], 1)[0])
        if st < 0:
            raise ValueError(f"start_time = {show(st)}: must be >= 0")
        object.__setattr__(self, "start_time", st)
        P = np.array(pts)
        lengths = np.linalg.norm(np.diff(P, axis=0), axis=1)
        if np.any(lengths == 0):
            i = int(np.flatnonzero(lengths == 0)[0])
            raise ValueError(f"points[{i + 1}] = {show(pts[i + 1])}: repeats the previous waypoint")

    @property
    def times(self) -> np.ndarray:
        """Arrival time at each waypoint (s), shape (K,)."""
        P = np.array(self.points)
        T = 15 / 8 * np.linalg.norm(np.diff(P, axis=0), axis=1) / self.speed
        return self.start_time + np.concatenate([[0.0], np.cumsum(T)])

    def sample(self, t: np.ndarray | float) -> EESample:
        """See :meth:`EndEffectorReference.sample`."""
        t = np.asarray(t, dtype=float)
        P = np.array(self.points)
        tk = self.times
        k = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(P) - 2)
        T = (tk[1:] - tk[:-1])[k]
        s = np.clip((t - tk[k]) / T, 0.0, 1.0)
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        D = P[k + 1] - P[k]
        return EESample(P[k] + D * pos[..., None], D * vel[..., None], D * acc[..., None])


@dataclass(frozen=True, eq=False)
class WholeBodySample:
    """The end-effector reference and, if any, the platform's reference cart at some times."""

    ee: EESample
    base: RefSample | None = None

    def __getitem__(self, index: Any) -> WholeBodySample:
        return WholeBodySample(self.ee[index], None if self.base is None else self.base[index])


@dataclass(frozen=True, eq=False)
class WholeBodyReference:
    """An end-effector reference, optionally with a reference cart for the platform.

    Parameters
    ----------
    end_effector : EndEffectorReference
    base : Reference, optional
        The platform's reference cart (needed by :class:`DecentralizedTracking`).
    """

    end_effector: EndEffectorReference
    base: Reference | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.end_effector, EndEffectorReference):
            raise ValueError(
                f"end_effector = {show(self.end_effector)}: must be an EndEffectorReference"
            )
        if self.base is not None and not isinstance(self.base, Reference):
            raise ValueError(f"base = {show(self.base)}: must be a nonholo.references.Reference")

    @property
    def duration(self) -> float:
        """The shorter of the two references' durations (s)."""
        d = self.end_effector.duration
        return d if self.base is None else min(d, self.base.duration)

    def sample(self, t: np.ndarray | float, com_offset: float = 0.0) -> WholeBodySample:
        """Both references at ``t`` (the cart for a platform with this ``com_offset``)."""
        base = None
        if self.base is not None:
            base = sample_for(self.base, np.asarray(t, dtype=float), com_offset)
        return WholeBodySample(self.end_effector.sample(t), base)
