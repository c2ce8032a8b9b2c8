"""A run's peak memory, estimated before anything is allocated, against what the machine has.

:func:`simulation_estimate` adds up what a fixed-step or adaptive run holds at its peak:

- the recorded state and control, ``N x T x (nx + nu)`` floats (``T`` output samples), and
  the sampled controller's delivered command and measurement beside them;
- the result assembly's contiguous copies of those columns (``q``, ``V``, ``tau``, ... are
  copied out of the packed arrays while the packed arrays are still alive): as much again;
- the reference sampled once on the RK4 half-step grid (``2 n_steps + 1`` times): the times,
  ``V_r`` and ``dV_r`` (5 floats a point) and ``q_r`` (3 floats a point per robot with
  per-robot offsets), kept for the whole run, and while it is being sampled the reference's
  own temporaries (``Reference.sample_floats`` floats a point, measured per reference class);
- the compiled core's reference table (9 floats a point per offset) and the adaptive solver's
  dense output (the state at every output time, and its reshaped copy).

:func:`available_memory` reads Linux's ``MemAvailable`` (``/proc/meminfo``), bounded by the
cgroup's limit where one is set (a container's ``memory.max`` minus ``memory.current``), and
falls back on ``os.sysconf`` (available physical pages) elsewhere. :func:`check_memory`
refuses a run whose estimate exceeds it, naming both and the remedies.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MemoryEstimate",
    "MemoryLimitError",
    "available_memory",
    "check_memory",
    "check_simulation",
    "simulation_estimate",
]

_FLOAT = 8  # bytes of a float64
#: Temporaries of ``Reference.sample`` per sample time (floats, beyond the 8 it returns) for a
#: reference that does not say (``sample_floats``): measured 7 for the circle and the line,
#: 0 for a pose, 19 for the figure eight.
DEFAULT_SAMPLE_FLOATS = 20
#: What to change when a run does not fit.
SIMULATION_REMEDY = (
    "raise output_every (fewer recorded samples), raise dt or shorten t_final (fewer steps: "
    "the reference is sampled on every half step), or split the batch into smaller ones"
)


class MemoryLimitError(ValueError):
    """A run would need more memory than the machine has available (one line: both amounts
    and the remedies)."""


@dataclass(frozen=True)
class MemoryEstimate:
    """Peak bytes of a run and what they are made of.

    Attributes
    ----------
    parts : tuple of (str, int)
        Named contributions (bytes) that are alive together at the peak.
    transient : tuple of (str, int)
        A contribution alive only before the peak parts exist (the reference's sampling
        temporaries); the peak is the larger of it and the sum of ``parts``.
    """

    parts: tuple[tuple[str, int], ...]
    transient: tuple[str, int] = ("", 0)

    @property
    def total(self) -> int:
        """Peak bytes."""
        return max(sum(b for _, b in self.parts), self.transient[1])

    def describe(self) -> str:
        """The contributions, largest first, e.g. ``6.71 GiB recorded state and control``."""
        items = sorted((p for p in self.parts if p[1] > 0), key=lambda p: -p[1])
        text = " + ".join(f"{format_bytes(b)} {name}" for name, b in items)
        if self.transient[1] > sum(b for _, b in self.parts):
            text = f"{format_bytes(self.transient[1])} {self.transient[0]}, then {text}"
        return text


def format_bytes(n: float) -> str:
    """``n`` bytes in a readable unit (``512 B``, ``3.2 MiB``, ``6.71 GiB``)."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def simulation_estimate(
    n_robots: int,
    n_steps: int,
    n_out: int,
    state_width: int,
    control_width: int,
    *,
    reference_grid: bool = True,
    sample_floats: int = DEFAULT_SAMPLE_FLOATS,
    pose_copies: int = 1,
    reference_floats: int = 8,
    measured_width: int = 0,
    adaptive: bool = False,
    kernel_table: bool = False,
) -> MemoryEstimate:
    """Estimate the peak memory of one simulation run (a batch of ``n_robots``).

    Parameters
    ----------
    n_robots : int
        Robots in the batch (N).
    n_steps : int
        Integration steps.
    n_out : int
        Recorded output samples (T, from ``output_every``).
    state_width, control_width : int
        Recorded columns of the state and of the control per robot (nx, nu).
    reference_grid : bool
        The reference is sampled on the ``2 n_steps + 1`` half-step times (RK4).
    sample_floats : int
        Temporaries of the reference's ``sample`` per time (floats).
    pose_copies : int
        Copies of the reference pose ``q_r`` kept per time: 1 for one offset, N for
        per-robot offsets.
    reference_floats : int
        Floats a sampled time keeps besides the extra pose copies (times, pose, velocity and
        acceleration: 8 for a platform reference).
    measured_width : int
        Extra recorded columns per robot (a sampled controller's delivered command and
        measurement).
    adaptive : bool
        ``solve_ivp``'s dense output (the state at every output time) and its reshaped copy.
    kernel_table : bool
        The compiled core's reference table (9 floats a time per offset).

    Returns
    -------
    MemoryEstimate
    """
    recorded = n_robots * n_out * (state_width + control_width + measured_width) * _FLOAT
    parts: list[tuple[str, int]] = [
        ("recorded state and control", recorded),
        ("result assembly copies", recorded),
        ("output grid", (n_steps + 1) + 2 * n_out * _FLOAT),
    ]
    transient = ("", 0)
    if reference_grid:
        grid = 2 * n_steps + 1
        kept = grid * (reference_floats + 3 * (pose_copies - 1)) * _FLOAT
        parts.append(("reference on the half-step grid", kept))
        if kernel_table:
            # the compiled core's reference table: 9 floats a time (pose, heading cos/sin, V_r,
            # dV_r) for each distinct tracked-point offset
            parts.append(("compiled reference table", 9 * grid * pose_copies * _FLOAT))
        transient = ("sampling the reference", kept + grid * sample_floats * _FLOAT)
    if adaptive:
        parts.append(("solver output", 2 * n_robots * n_out * state_width * _FLOAT))
    return MemoryEstimate(tuple(parts), transient)


def _meminfo_available(path: Path = Path("/proc/meminfo")) -> int | None:
    try:
        for line in path.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_available(root: Path = Path("/sys/fs/cgroup")) -> int | None:
    """Room left under a cgroup v2 memory limit (None without one)."""
    try:
        limit = (root / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return max(int(limit) - int((root / "memory.current").read_text().strip()), 0)
    except (OSError, ValueError):
        return None


def _sysconf_available() -> int | None:
    try:
        pages, size = os.sysconf("SC_AVPHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    return pages * size if pages > 0 and size > 0 else None


def available_memory() -> int | None:
    """Bytes of memory this process can still allocate without swapping, or None if unknown.

    Linux: ``MemAvailable`` of ``/proc/meminfo``, bounded by the cgroup v2 limit (a
    container's ``memory.max`` less ``memory.current``); elsewhere ``os.sysconf``'s available
    physical pages times the page size. A reading is reused for :data:`READING_AGE` seconds.
    """
    global _READING
    now = time.monotonic()
    if _READING is not None and now - _READING[0] < READING_AGE:
        return _READING[1]
    amounts = [a for a in (_meminfo_available(), _cgroup_available()) if a is not None]
    available = min(amounts) if amounts else _sysconf_available()
    _READING = (now, available)
    return available


#: Seconds a reading of :func:`available_memory` is reused: a scenario run again and again
#: (a benchmark, a study of short runs) does not read ``/proc`` and the cgroup at every run.
READING_AGE = 0.25
_READING: tuple[float, int | None] | None = None


def check_memory(estimate: MemoryEstimate, what: str, remedy: str) -> None:
    """Refuse a run whose estimated peak exceeds the memory available.

    Parameters
    ----------
    estimate : MemoryEstimate
        From :func:`simulation_estimate`.
    what : str
        The run, for the message (e.g. ``"100000001 samples of 1 robot"``).
    remedy : str
        What to change (e.g. ``"raise output_every, record fewer channels or split the
        batch"``).

    Raises
    ------
    MemoryLimitError
        ``<what> needs about <total> (<parts>); <available> is available: <remedy>``.
    """
    available = available_memory()
    if available is None or estimate.total <= available:
        return
    raise MemoryLimitError(
        f"{what} needs about {format_bytes(estimate.total)} of memory at its peak "
        f"({estimate.describe()}); {format_bytes(available)} is available: {remedy}"
    )


def check_simulation(
    loop: Any,
    reference: Any,
    com_offset: Any,
    n_robots: int,
    n_steps: int,
    n_out: int,
    method: str,
    sampled: bool,
    fast: bool | None,
) -> MemoryEstimate:
    """Estimate the peak memory of a :func:`nonholo.simulate` run and refuse it if it does not fit.

    Parameters
    ----------
    loop : object
        The closed loop, with the state and control widths ``nx``, ``nu`` (a dynamic loop
        also has ``nz``, the controller's states).
    reference : Reference
        Sampled on the half-step grid for ``method = "rk4"``; its ``sample_floats`` (default
        :data:`DEFAULT_SAMPLE_FLOATS`) counts its sampling temporaries.
    com_offset : float or ndarray
        A per-robot offset keeps one reference pose per robot.
    n_robots, n_steps, n_out : int
        Robots, integration steps and recorded samples.
    method : str
        ``"rk4"`` or an adaptive method.
    sampled : bool
        A sampled controller (sensor noise or delay) also records the delivered command and
        the measurement.
    fast : bool or None
        The compiled core may run (its reference table).

    Returns
    -------
    MemoryEstimate

    Raises
    ------
    MemoryLimitError
        If the estimate exceeds :func:`available_memory`.
    """
    per_robot_offset = np.ndim(com_offset) > 0
    rk4 = method == "rk4"
    measured = (2 + (5 if hasattr(loop, "nz") else 3)) if sampled else 0
    estimate = simulation_estimate(
        n_robots,
        n_steps,
        n_out,
        int(loop.nx),
        int(loop.nu),
        reference_grid=rk4,
        sample_floats=int(getattr(reference, "sample_floats", DEFAULT_SAMPLE_FLOATS)),
        pose_copies=n_robots if per_robot_offset else 1,
        measured_width=measured,
        adaptive=not rk4,
        kernel_table=rk4 and fast is not False,
    )
    robots = f"{n_robots} robot{'s' if n_robots != 1 else ''}"
    check_memory(
        estimate,
        f"the run ({n_steps} steps, {n_out} recorded samples of {robots})",
        SIMULATION_REMEDY,
    )
    return estimate
