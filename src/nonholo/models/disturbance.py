r"""Wheel-torque disturbances and actuators: explicit plant terms, never part of a controller.

:class:`DisturbedPlatform` is a :class:`~nonholo.models.Platform` whose wheels receive
``actuator(tau, phi_dot) + d(t)``: the controller commands ``tau`` and knows nothing of either.
The disturbance is a pure function of time (the random one too: its sinusoids are drawn once,
from its seed, when it is built), so the closed loop stays an ODE that any integrator can call.

Inputs
    commanded torques ``tau`` (N m); the plant's wheel speeds ``phi_dot`` (for the actuator).
Outputs
    applied torques ``actuator(tau, phi_dot) + d(t)`` (N m).
Parameters
    :class:`TorqueDisturbance`: ``kind`` ("constant" or "sinusoid"), ``amplitude`` (N m per
    wheel), ``frequency`` (Hz), ``phase`` (rad).
    :class:`RandomDisturbance`: ``bound`` (N m per wheel), ``bandwidth`` (Hz),
    ``n_components``, ``seed`` (an int, or one per robot).
    :class:`~nonholo.models.actuator.Actuator`: ``torque_limit`` (N m), ``speed_limit`` (rad/s).

The order is saturation first, then the disturbance: the disturbance stands for torques that
do not pass through the motors (ground contact, a bump, cable drag), so the motor limits do not
bound it and ``|applied - actuator(tau)| <= bound`` holds exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, check_vector, show
from nonholo.models.actuator import Actuator
from nonholo.models.platform import Platform

__all__ = ["DisturbedPlatform", "RandomDisturbance", "TorqueDisturbance", "check_seed"]

KINDS = ("constant", "sinusoid")


@dataclass(frozen=True, eq=False)
class TorqueDisturbance:
    r"""A deterministic wheel-torque disturbance :math:`d(t)`, bounded by ``|amplitude|``.

    ``constant``: :math:`d = a`; ``sinusoid``: :math:`d = a \sin(2\pi f t + \phi)`.

    Parameters
    ----------
    kind : {"constant", "sinusoid"}
    amplitude : tuple of 2 floats
        Per wheel (right, left), N m.
    frequency : float
        Hz, > 0 for a sinusoid.
    phase : float
        rad.

    Examples
    --------
    >>> TorqueDisturbance("sinusoid", (1.0, -1.0), frequency=0.25)(1.0)
    array([ 1., -1.])
    """

    kind: str = "constant"
    amplitude: tuple[float, float] | np.ndarray = (0.0, 0.0)
    frequency: float = 1.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind = {show(self.kind)}: must be one of {', '.join(KINDS)}")
        amp = check_vector("amplitude", self.amplitude, 2)
        if amp.ndim != 1:
            raise ValueError(f"amplitude has shape {amp.shape}: must be (right, left)")
        object.__setattr__(self, "amplitude", amp)
        f = as_param("frequency", self.frequency)
        check_param("frequency", f, lambda a: a > 0, "must be > 0")
        object.__setattr__(self, "frequency", f)
        object.__setattr__(self, "phase", as_param("phase", self.phase))

    @property
    def bound(self) -> np.ndarray:
        """Per-wheel bound of ``|d(t)|`` (N m)."""
        return np.abs(self.amplitude)

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """``d(t)``, shape (..., 2) for times of shape (...)."""
        t = np.asarray(t, dtype=float)
        if self.kind == "constant":
            return np.broadcast_to(self.amplitude, (*t.shape, 2)).copy()
        s = np.sin(2 * np.pi * self.frequency * t + self.phase)
        return s[..., None] * self.amplitude


def check_seed(name: str, seed: Any) -> int | np.ndarray:
    """A seed for :func:`numpy.random.default_rng`: an int >= 0, or a 1-D array of them.

    Raises
    ------
    ValueError
        Naming the field, the value and the rule.
    """
    if isinstance(seed, bool) or isinstance(seed, str):
        raise ValueError(f"{name} = {show(seed)}: must be a whole number >= 0 or a 1-D array of them")
    arr = np.asarray(seed)
    if arr.dtype.kind not in "iu" or arr.ndim > 1:
        raise ValueError(
            f"{name} = {show(seed)}: must be a whole number >= 0 or a 1-D array of them (one per robot)"
        )
    if np.any(arr < 0):
        bad = arr if arr.ndim == 0 else arr[np.flatnonzero(arr < 0)[0]]
        raise ValueError(f"{name} = {show(int(bad))}: a seed must be >= 0")
    if arr.ndim == 0:
        return int(arr)
    if arr.size == 0:
        raise ValueError(f"{name} = []: give at least one seed (one per robot)")
    out = arr.astype(np.int64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class RandomDisturbance:
    r"""A seeded band-limited random wheel-torque disturbance, bounded by ``bound``.

    Wheel :math:`i` (right, left) gets a sum of :math:`n` sinusoids,

    .. math::
        d_i(t) = \sum_{j=1}^{n} a_{ij} \sin(2\pi f_{ij} t + \phi_{ij}), \qquad
        a_{ij} = b_i \frac{r_{ij}}{\sum_k r_{ik}},

    with frequencies :math:`f_{ij}` uniform in (0, ``bandwidth``] Hz, phases uniform in
    [0, 2 pi) and weights :math:`r_{ij}` uniform in (0, 1], all drawn once from
    ``numpy.random.default_rng(seed)`` (frequencies, then phases, then weights, each of shape
    (2, n)). The amplitudes sum to :math:`b_i`, so :math:`|d_i(t)| \le b_i` for every t (the
    triangle inequality): the bound is proved, not sampled. Its spectrum lies in
    (0, ``bandwidth``] and it is a pure function of time.

    Parameters
    ----------
    bound : float or tuple of 2 floats
        Per wheel (right, left), N m, >= 0; a float applies to both.
    bandwidth : float
        Highest frequency (Hz), > 0.
    n_components : int
        Sinusoids per wheel, >= 1.
    seed : int or ndarray of int
        An int: one realisation (every robot of a batch gets it). A 1-D array of N seeds: robot
        ``i`` gets exactly the disturbance of ``seed=seed[i]``; then ``d(t)`` has shape
        (..., N, 2) and :attr:`batch_size` is N.

    Raises
    ------
    ValueError
        Naming the field, the value and the rule.

    Examples
    --------
    >>> d = RandomDisturbance(bound=(1.0, 0.5), bandwidth=2.0, n_components=8, seed=7)
    >>> bool(np.all(np.abs(d(np.linspace(0.0, 10.0, 1001))) <= d.bound))
    True
    """

    bound: float | tuple[float, float] | np.ndarray = 1.0
    bandwidth: float = 1.0
    n_components: int = 16
    seed: int | np.ndarray = 0

    def __post_init__(self) -> None:
        if np.ndim(self.bound) == 0:
            b0 = as_param("bound", self.bound)
            check_param("bound", b0, lambda a: a >= 0, "must be >= 0 (N m per wheel)")
            b = np.full(2, b0)
        else:
            b = check_vector("bound", self.bound, 2)
        if b.ndim != 1:
            raise ValueError(f"bound has shape {b.shape}: must be a number or (right, left)")
        check_param("bound", b, lambda a: a >= 0, "must be >= 0 (N m per wheel)")
        b.setflags(write=False)
        object.__setattr__(self, "bound", b)
        f = as_param("bandwidth", self.bandwidth)
        if np.ndim(f):
            raise ValueError(f"bandwidth = {show(self.bandwidth)}: must be one number (Hz)")
        check_param("bandwidth", f, lambda a: a > 0, "must be > 0 (Hz)")
        object.__setattr__(self, "bandwidth", f)
        n = self.n_components
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n_components = {show(n)}: must be a whole number >= 1")
        object.__setattr__(self, "n_components", int(n))
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        seeds = np.atleast_1d(self.seed)
        tables = [self._draw(int(s)) for s in seeds]
        freq, phase, amp = (np.stack([t[k] for t in tables]) for k in range(3))
        if np.ndim(self.seed) == 0:
            freq, phase, amp = freq[0], phase[0], amp[0]
        for a in (freq, phase, amp):
            a.setflags(write=False)
        # the drawn tables, shape ([N,] 2, n): (frequency Hz, phase rad, amplitude N m)
        object.__setattr__(self, "_table", (freq, phase, amp))

    def _draw(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        shape = (2, self.n_components)
        freq = self.bandwidth * (1.0 - rng.random(shape))  # (0, bandwidth]
        phase = 2.0 * np.pi * rng.random(shape)
        weight = 1.0 - rng.random(shape)  # (0, 1]
        amp = self.bound[:, None] * (weight / weight.sum(axis=1, keepdims=True))
        return freq, phase, amp

    @property
    def batch_size(self) -> int | None:
        """N for one seed per robot, else None."""
        return None if np.ndim(self.seed) == 0 else int(np.size(self.seed))

    @property
    def components(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(frequency, phase, amplitude)`` tables, each shape ([N,] 2, n_components)."""
        return self._table  # type: ignore[attr-defined,no-any-return]

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """``d(t)`` (N m): shape (..., 2) for times (...), or (..., N, 2) with per-robot seeds.

        With per-robot seeds, times must broadcast against the robot axis: a scalar, or an
        array whose last axis has length N or 1 (e.g. ``t[:, None]`` for a time series).
        """
        t = np.asarray(t, dtype=float)
        freq, phase, amp = self.components
        out_shape = np.broadcast_shapes(t[..., None].shape, freq.shape[:-1])
        if t.ndim == 0 or t.shape[0] != out_shape[0]:
            return self._sum(t, freq, phase, amp)
        out = np.empty(out_shape)
        # blocks along the first time axis keep the (..., 2, n) terms near a million numbers;
        # every block is summed as a single time is, so values agree bit for bit
        rows = max(1, 2**20 // max(1, out[0].size * self.n_components))
        for lo in range(0, t.shape[0], rows):
            out[lo : lo + rows] = self._sum(t[lo : lo + rows], freq, phase, amp)
        return out

    @staticmethod
    def _sum(t: np.ndarray, freq: np.ndarray, phase: np.ndarray, amp: np.ndarray) -> np.ndarray:
        """``sum_j a_j sin(2 pi f_j t + phi_j)`` with wheel and component axes appended to t."""
        arg = 2.0 * np.pi * freq * t[..., None, None] + phase
        return np.sum(amp * np.sin(arg), axis=-1)


@dataclass(frozen=True, eq=False)
class DisturbedPlatform(Platform):
    """A :class:`Platform` whose wheels receive ``actuator(tau, phi_dot) + disturbance(t)``.

    Parameters
    ----------
    params, model :
        As for :class:`Platform`.
    disturbance : TorqueDisturbance or RandomDisturbance or None
        Added at the wheels after the actuator (see the module docstring for the order).
        Default: a zero constant disturbance.
    actuator : Actuator or None
        Torque saturation and torque-speed envelope, evaluated at the plant's true wheel
        speeds. Default None: the commanded torque passes unchanged.

    Examples
    --------
    >>> import nonholo as nh
    >>> p = DisturbedPlatform(nh.PlatformParams(), disturbance=TorqueDisturbance("constant", (1.0, 1.0)))
    >>> p.applied_torque(0.0, np.zeros(3), np.zeros(2), np.zeros(2))
    array([1., 1.])
    >>> sat = DisturbedPlatform(nh.PlatformParams(), disturbance=None, actuator=Actuator(2.0))
    >>> sat.applied_torque(0.0, np.zeros(3), np.zeros(2), np.array([5.0, -1.0]))
    array([ 2., -1.])
    """

    disturbance: TorqueDisturbance | RandomDisturbance | None = TorqueDisturbance()
    actuator: Actuator | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.disturbance is not None and not isinstance(
            self.disturbance, TorqueDisturbance | RandomDisturbance
        ):
            raise ValueError(
                f"disturbance = {show(self.disturbance)}: must be a TorqueDisturbance, a "
                "RandomDisturbance or None"
            )
        if self.actuator is not None and not isinstance(self.actuator, Actuator):
            raise ValueError(f"actuator = {show(self.actuator)}: must be an Actuator or None")

    def applied_torque(
        self, t: float | np.ndarray, q: np.ndarray, V: np.ndarray, tau: np.ndarray
    ) -> np.ndarray:
        """Torques at the wheels: ``actuator(tau, wheel_speeds(V)) + disturbance(t)``.

        ``t`` must broadcast against ``tau[..., 0]`` (a scalar, or times shaped like the batch).
        """
        del q
        out = np.asarray(tau, dtype=float)
        if self.actuator is not None:
            out = self.actuator(out, self.wheel_speeds(V))
        if self.disturbance is not None:
            out = out + self.disturbance(t)
        return out
