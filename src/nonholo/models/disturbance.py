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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import as_param, check_param, check_vector, show
from nonholo.kernels.builder import Builder, compiled_method, copy2
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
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

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> TorqueDisturbance:
        """A random disturbance (either kind; per-robot frequency and phase), for the form tests."""
        kind = str(rng.choice(KINDS))
        amplitude = rng.uniform(-2.0, 2.0, 2)
        return cls(kind, amplitude, rng.uniform(0.1, 3.0, n), rng.uniform(-np.pi, np.pi, n))

    def compile_torque(self, b: Builder) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`__call__`: ``emit(t, out)`` writes ``d(t)`` (2 rows at ``out``).

        Packs the amplitudes and ``2 pi frequency`` and ``phase`` (per-robot rows).
        """
        # 2 * np.pi * frequency is __call__'s first product, so the packed row is bit-identical
        p = b.params(self.amplitude[0], self.amplitude[1], 2 * np.pi * self.frequency, self.phase)
        torque = _constant_torque if self.kind == "constant" else _sinusoid_torque

        def emit(t: str, out: int) -> None:
            b.call(torque, t, p, out)

        return emit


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

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> RandomDisturbance:
        """A random disturbance (one seed per robot, or one for all), for the form tests."""
        seed = rng.integers(0, 2**31, n) if rng.random() < 0.7 else int(rng.integers(2**31))
        return cls(
            bound=rng.uniform(0.0, 2.0, 2),
            bandwidth=float(rng.uniform(0.5, 5.0)),
            n_components=int(rng.integers(1, 20)),
            seed=seed,
        )

    def compile_torque(self, b: Builder) -> Callable[[str, int], None]:
        """Compiled twin of :meth:`__call__`: ``emit(t, out)`` writes ``d(t)`` (2 rows at ``out``).

        Packs the drawn sinusoids as rows (per-robot ones for per-robot seeds): for wheel i and
        component k, the rows ``3 (i n + k) + (0, 1, 2)`` hold ``2 pi f_ik``, ``phi_ik`` and
        ``a_ik`` (layout: ``_R_*``).
        """
        freq, phase, amp = self.components
        omega = 2.0 * np.pi * freq  # _sum's first product: the packed rows are bit-identical
        rows = [
            a[..., i, k]
            for i in range(2)
            for k in range(self.n_components)
            for a in (omega, phase, amp)
        ]
        p = b.params(*rows)
        n = self.n_components

        def emit(t: str, out: int) -> None:
            b.call(_random_torque, t, p, n, out)

        return emit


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

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> DisturbedPlatform:  # type: ignore[override]
        """A random disturbed platform of n robots, for the form tests.

        The platform of :meth:`Platform.example`; a random disturbance kind (constant,
        sinusoid, random, or none) and an actuator (any mode of :meth:`Actuator.example`) or
        none.
        """
        base = Platform.example(rng, n)
        kind = rng.integers(4)
        disturbance: TorqueDisturbance | RandomDisturbance | None = (
            TorqueDisturbance.example(rng, n) if kind < 2
            else RandomDisturbance.example(rng, n) if kind == 2
            else None
        )  # fmt: skip
        actuator = Actuator.example(rng, n) if rng.random() < 0.7 else None
        return cls(base.params, base.model, disturbance=disturbance, actuator=actuator)

    def compile_applied_torque(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`applied_torque`: ``emit(t, x, u, out)`` (2 rows at ``out``).

        As :meth:`applied_torque`: the actuator (its ``compile_limit``) at the wheel speeds of
        the state's V (``x + 3``), then the disturbance's ``compile_torque`` added. None when
        the disturbance or the actuator has no compiled form (a user's own class):
        :meth:`Platform.compile_rate` then refuses the compiled loop, and the numpy loop runs.
        """
        limit = None
        if self.actuator is not None:
            make = compiled_method(self.actuator, "compile_limit", "__call__", "torque_bounds")
            if make is None:
                return None
            limit = make(b)
        torque = None
        if self.disturbance is not None:
            make = compiled_method(self.disturbance, "compile_torque", "__call__")
            if make is None:
                return None
            # d(t) depends on time only: tabulated on the half-step grid when robots share it
            torque = b.time_function(2, make)
        p = b.params(self.params.wheel_radius, self.params.half_track) if limit is not None else -1
        phi = b.scratch(2) if limit is not None else -1

        def emit(t: str, x: int, u: int, out: int) -> None:
            if limit is None:
                b.call(copy2, u, out)
            else:
                b.call(_wheel_speeds, x + 3, p, phi)
                limit(u, phi, out)
            if torque is not None:
                b.call(_add2, torque(t), out)

        return emit


# ---------------------------------------------------------------------- compiled forms
# Rows of TorqueDisturbance.compile_torque's parameters, relative to its first row.
_T_A1, _T_A2, _T_OMEGA, _T_PHASE = range(4)
# Rows of one sinusoid of RandomDisturbance.compile_torque, relative to its first row.
_R_OMEGA, _R_PHASE, _R_AMP = range(3)


@kernel
def _constant_torque(W, j, t, p, out):
    """``TorqueDisturbance.__call__`` of the constant kind: ``d = a``."""
    W[out, j], W[out + 1, j] = W[p + _T_A1, j], W[p + _T_A2, j]


@kernel
def _sinusoid_torque(W, j, t, p, out):
    """``TorqueDisturbance.__call__`` of the sinusoid kind: ``d = a sin(2 pi f t + phi)``."""
    _, s = sincos(W[p + _T_OMEGA, j] * t + W[p + _T_PHASE, j])
    W[out, j], W[out + 1, j] = s * W[p + _T_A1, j], s * W[p + _T_A2, j]


@kernel
def _random_torque(W, j, t, p, n, out):
    """``RandomDisturbance.__call__``: ``d_i = sum_k a_ik sin(2 pi f_ik t + phi_ik)``."""
    for i in range(2):
        total = 0.0
        for k in range(n):
            r = p + 3 * (i * n + k)
            _, s = sincos(W[r + _R_OMEGA, j] * t + W[r + _R_PHASE, j])
            total += W[r + _R_AMP, j] * s
        W[out + i, j] = total


@kernel
def _wheel_speeds(W, j, V, p, out):
    """``Platform.wheel_speeds``: ``phi_dot = ((v + R w) / rho, (v - R w) / rho)``."""
    v, w, rho, R = W[V, j], W[V + 1, j], W[p, j], W[p + 1, j]
    W[out, j], W[out + 1, j] = (v + R * w) / rho, (v - R * w) / rho


@kernel
def _add2(W, j, src, dst):
    """Add two rows of robot j to two others (``out = out + disturbance(t)``)."""
    W[dst, j], W[dst + 1, j] = W[dst, j] + W[src, j], W[dst + 1, j] + W[src + 1, j]
