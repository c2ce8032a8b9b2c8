r"""Measurement noise: what the controller sees is not the plant's state.

:class:`Sensor` describes seeded Gaussian noise on the measured coordinates ``q`` and
velocities ``V`` (the platform's pose and ``(v, w)``; the mobile manipulator's ``3 + n``
coordinates and ``2 + n`` reduced velocities ``nu``);
:func:`nonholo.simulate` adds it to the state it hands the controller (never to the plant
state) once per control sample. The description is immutable; the random stream that draws
from it (:class:`NoiseStream`) lives only inside one run, as a controller's state does.

Inputs
    the true state ``(q, V)`` at a control sample.
Outputs
    the measurement ``(q + n_q, V + n_V)``, with :math:`n_q \sim N(0, \mathrm{diag}(q_{std})^2)`
    and :math:`n_V \sim N(0, \mathrm{diag}(V_{std})^2)`, independent between samples, robots
    and components (white noise at the sampling rate).
Parameters
    ``q_std = (s_x, s_y, s_theta)`` (m, m, rad), ``V_std = (s_v, s_w)`` (m/s, rad/s), ``seed``;
    on the mobile manipulator ``q_std`` also has one entry per joint angle (rad) and ``V_std``
    one per joint rate (rad/s).

Reproducibility contract: robot ``i`` draws from its own ``numpy.random.default_rng(seed_i)``,
in chunks of :data:`CHUNK` samples of :attr:`Sensor.width` standard normals (``q`` then
``V``: x, y, theta, v, w on the platform), whatever the std values and the batch size. So a batch with ``seed = [s_0, ..., s_{N-1}]`` sees, robot by
robot, bit for bit the noise of N single runs with ``seed = s_i``; an int seed gives every
robot of a batch the same noise sequence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import check_vector, show
from nonholo.models.disturbance import check_seed

__all__ = ["CHUNK", "NoiseStream", "Sensor"]

#: Samples drawn per robot at a time (fixed, so that batches and single runs agree).
CHUNK = 1024


def _stds(name: str, value: Any, size: int) -> np.ndarray:
    """A 1-D array of at least ``size`` standard deviations, each >= 0."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be {size} or more numbers >= 0") from None
    if arr.ndim != 1 or arr.size < size:
        raise ValueError(
            f"{name} has shape {arr.shape}: must be {size} numbers (the platform), or one more a "
            "joint (the mobile manipulator)"
        )
    arr = check_vector(name, arr, arr.size)
    bad = np.flatnonzero(arr < 0)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}[{i}] = {show(float(arr[i]))}: a standard deviation must be >= 0")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Sensor:
    """Seeded white Gaussian noise on the measured ``q`` and ``V``.

    Parameters
    ----------
    q_std : tuple of 3 (or 3 + n) floats
        Standard deviations of the pose noise (m, m, rad), >= 0 [zeros]; on a mobile
        manipulator with n joints, then those of the joint angles (rad).
    V_std : tuple of 2 (or 2 + n) floats
        Standard deviations of the velocity noise (m/s, rad/s), >= 0 [zeros]; on a mobile
        manipulator, then those of the joint rates (rad/s). Must be zero for a
        :class:`~nonholo.models.KinematicPlatform`, which has no velocity state.
    seed : int or ndarray of int
        ``>= 0``; an int (one noise sequence, shared by every robot) or a 1-D array with one
        seed per robot (then :attr:`batch_size` is N).

    Raises
    ------
    ValueError
        For a negative, NaN or infinite std, or a bad seed, naming the field, the value and
        the rule.

    Examples
    --------
    >>> sensor = Sensor(q_std=(0.01, 0.01, 0.005), V_std=(0.02, 0.01), seed=3)
    >>> noise = sensor.stream(n_robots=2).next()
    >>> noise.shape, bool(np.array_equal(noise[0], noise[1]))  # an int seed: shared noise
    ((2, 5), True)
    """

    q_std: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0)
    V_std: tuple[float, float] | np.ndarray = (0.0, 0.0)
    seed: int | np.ndarray = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "q_std", _stds("q_std", self.q_std, 3))
        object.__setattr__(self, "V_std", _stds("V_std", self.V_std, 2))
        object.__setattr__(self, "seed", check_seed("seed", self.seed))

    @property
    def batch_size(self) -> int | None:
        """N for one seed per robot, else None."""
        return None if np.ndim(self.seed) == 0 else int(np.size(self.seed))

    @property
    def std(self) -> np.ndarray:
        """``(q_std, V_std)`` side by side, shape (:attr:`width`,)."""
        return np.concatenate([self.q_std, self.V_std])

    @property
    def width(self) -> int:
        """Measured components: ``len(q_std) + len(V_std)`` (5 on the platform)."""
        return int(self.q_std.size + self.V_std.size)

    def as_dict(self) -> dict[str, Any]:
        """The description as JSON-ready lists (a run's ``info["sensor"]``)."""
        return {
            "q_std": self.q_std.tolist(),
            "V_std": self.V_std.tolist(),
            "seed": np.asarray(self.seed).tolist(),
        }

    def check_plant(self, n_q: int, n_v: int, plant: str) -> None:
        """Raise unless ``q_std`` has ``n_q`` and ``V_std`` has ``n_v`` entries (``plant``'s)."""
        for name, arr, size in (("q_std", self.q_std, n_q), ("V_std", self.V_std, n_v)):
            if arr.size != size:
                raise ValueError(
                    f"{name} = {arr.tolist()}: has {arr.size} entries; {plant} measures {size}"
                )

    def stream(self, n_robots: int) -> NoiseStream:
        """A fresh noise stream for a run of ``n_robots`` (it must match a per-robot seed)."""
        return NoiseStream(self, n_robots)


class NoiseStream:
    """The noise samples of one run: :meth:`next` gives the next sample of every robot.

    Robot ``i`` draws from ``default_rng(seed_i)`` in chunks of :data:`CHUNK` x
    :attr:`Sensor.width` standard normals, scaled by :attr:`Sensor.std`.
    """

    def __init__(self, sensor: Sensor, n_robots: int) -> None:
        seeds = np.atleast_1d(sensor.seed)
        if sensor.batch_size is not None and sensor.batch_size != n_robots:
            raise ValueError(
                f"Sensor seed has {sensor.batch_size} entries for a run of {n_robots} robots: "
                "give one seed per robot, or one int"
            )
        self.std = sensor.std
        self.shared = sensor.batch_size is None
        self.n = n_robots
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]
        self.width = sensor.width
        self.buffer = np.empty((len(self.rngs), CHUNK, self.width))
        self.pos = CHUNK

    def next(self) -> np.ndarray:
        """The next noise sample, shape (n_robots, width): (x, y, theta, v, w) on the platform."""
        if self.pos == CHUNK:
            for i, rng in enumerate(self.rngs):
                self.buffer[i] = rng.standard_normal((CHUNK, self.width))
            self.pos = 0
        z = self.buffer[:, self.pos]
        self.pos += 1
        out = z * self.std
        return np.broadcast_to(out, (self.n, self.width)).copy() if self.shared else out
