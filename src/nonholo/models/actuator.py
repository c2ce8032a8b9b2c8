r"""Wheel actuators: torque saturation and the DC-motor torque-speed envelope.

An explicit plant term between the controller and the wheels (see
:class:`~nonholo.models.DisturbedPlatform`), never part of a controller: the controller commands
``tau`` and the wheels receive what the motors can give.

Inputs
    commanded torques ``tau`` (N m, right and left) and the wheel speeds ``phi_dot`` (rad/s)
    of the plant's true state.
Outputs
    delivered torques (N m), each within ``[-torque_limit, torque_limit]``.
Parameters
    ``torque_limit`` (N m, the stall torque), ``speed_limit`` (rad/s, the no-load speed),
    both per wheel, a float or one value per robot.

The envelope is the steady state of a voltage- and current-limited permanent-magnet DC motor
(geared into the wheel speed). With armature resistance :math:`R_a`, torque and back-EMF
constants :math:`k_t, k_e` and supply :math:`|U| \le U_{\max}`, the current is
:math:`i = (U - k_e\dot\varphi)/R_a` and the torque :math:`k_t i`, so at speed
:math:`\dot\varphi` the torque lies between :math:`-\tau_s(1 + \dot\varphi/\omega_0)` and
:math:`\tau_s(1 - \dot\varphi/\omega_0)`, with stall torque :math:`\tau_s = k_t U_{\max}/R_a` and
no-load speed :math:`\omega_0 = U_{\max}/k_e`. The current limit caps both at :math:`\tau_s`, and
past the no-load speed the driver may open the circuit (zero torque) rather than be forced to
brake:

.. math::
    \tau_{\max}(\dot\varphi) = \tau_s \min\bigl(1, \max(0, 1 - \dot\varphi/\omega_0)\bigr), \qquad
    \tau_{\min}(\dot\varphi) = -\tau_s \min\bigl(1, \max(0, 1 + \dot\varphi/\omega_0)\bigr),

and the delivered torque is the commanded one clipped to :math:`[\tau_{\min}, \tau_{\max}]`. So
a motor alone can never drive its wheel past :math:`\omega_0`: at :math:`|\dot\varphi| =
\omega_0` it can only brake. The wheels share one body, though: through the body's inertia the
other wheel's torque accelerates this one by
:math:`(1/m_{11} - R^2/m_{22})\tau_{\text{other}}/\rho^2`, so the speed bound is exact only when
that coupling vanishes (:math:`m_{22} = m_{11} R^2`, e.g. ``inertia = mass * half_track**2`` for
the physical model at ``com_offset = 0``, where the Coriolis term vanishes too) and otherwise
holds up to the other motor's push. A disturbance, which bypasses the motors, can push a wheel
past it as well.
Without a ``speed_limit`` (infinite) the actuator is a plain symmetric torque saturation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import check_param, show
from nonholo.kernels.builder import Builder
from nonholo.kernels.jit import kernel

__all__ = ["Actuator"]


def _limit(name: str, value: float | np.ndarray) -> float | np.ndarray:
    """A per-robot limit: ``inf`` or a positive finite number (or a 1-D array of them)."""
    if isinstance(value, bool):
        raise ValueError(f"{name} = {show(value)}: must be a number > 0 (or inf), not a bool")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be a number > 0 (or inf)") from None
    if arr.ndim > 1:
        raise ValueError(f"{name} has shape {arr.shape}: must be a number or a 1-D array")
    check_param(name, arr, lambda a: ~np.isnan(a), "must be a number > 0 (or inf), not nan")
    check_param(name, arr, lambda a: a > 0, "must be > 0 (inf: no limit)")
    if arr.ndim == 0:
        return float(arr)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Actuator:
    r"""Torque saturation and DC-motor torque-speed envelope of both wheel motors.

    Parameters
    ----------
    torque_limit : float or ndarray
        Stall torque :math:`\tau_s` (N m), > 0, or ``inf`` (no saturation) [inf]. The
        delivered torque never exceeds it in magnitude.
    speed_limit : float or ndarray
        No-load speed :math:`\omega_0` (rad/s), > 0, or ``inf`` (no back EMF) [inf]. A finite
        speed limit needs a finite ``torque_limit`` (the envelope is a line through both).

    Raises
    ------
    ValueError
        Naming the field, the value and the rule.

    Examples
    --------
    >>> act = Actuator(torque_limit=2.0, speed_limit=10.0)
    >>> act(np.array([5.0, -5.0]), np.array([5.0, 5.0]))  # half speed: half the drive torque
    array([ 1., -2.])
    """

    torque_limit: float | np.ndarray = np.inf
    speed_limit: float | np.ndarray = np.inf

    def __post_init__(self) -> None:
        tl = _limit("torque_limit", self.torque_limit)
        sl = _limit("speed_limit", self.speed_limit)
        if np.ndim(tl) and np.ndim(sl) and np.size(tl) != np.size(sl):
            raise ValueError(
                f"Actuator array fields have lengths {np.size(tl)} and {np.size(sl)}: "
                "they must have the same length"
            )
        tl_a, sl_a = np.broadcast_arrays(np.atleast_1d(tl), np.atleast_1d(sl))
        bad = np.flatnonzero(np.isfinite(sl_a) & ~np.isfinite(tl_a))
        if bad.size:
            i = int(bad[0])
            where = f"[{i}]" if np.ndim(sl) else ""
            raise ValueError(
                f"speed_limit{where} = {show(float(sl_a[i]))}: the DC-motor envelope needs a finite "
                "torque_limit (the stall torque) too"
            )
        object.__setattr__(self, "torque_limit", tl)
        object.__setattr__(self, "speed_limit", sl)

    def torque_bounds(self, phi_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""``(tau_min, tau_max)`` at wheel speeds ``phi_dot`` (rad/s), each shaped like it.

        Per-robot limits of shape (N,) broadcast against ``phi_dot`` of shape (..., N, 2).
        """
        phi_dot = np.asarray(phi_dot, dtype=float)
        ts = np.asarray(self.torque_limit)[..., None]
        if np.all(np.isinf(self.speed_limit)):
            hi = np.broadcast_to(ts, phi_dot.shape)
            return -hi, hi
        w0 = np.asarray(self.speed_limit)[..., None]
        ratio = phi_dot / w0  # 0 where w0 is inf: the full stall torque
        hi = ts * np.clip(1.0 - ratio, 0.0, 1.0)
        lo = -ts * np.clip(1.0 + ratio, 0.0, 1.0)
        return lo, hi

    def __call__(self, tau: np.ndarray, phi_dot: np.ndarray) -> np.ndarray:
        """Delivered torques: ``tau`` clipped to :meth:`torque_bounds`, shape (..., 2)."""
        tau = np.asarray(tau, dtype=float)
        lo, hi = self.torque_bounds(phi_dot)
        return np.minimum(np.maximum(tau, lo), hi)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> Actuator:
        """A random actuator of n robots (per-robot limits), for the form tests.

        A random choice of plain saturation (no speed limit), the DC-motor envelope, and the
        envelope with some robots' speed limits infinite.
        """
        torque_limit = rng.uniform(0.5, 5.0, n)
        mode = rng.integers(3)
        if mode == 0:
            return cls(torque_limit)
        speed_limit = rng.uniform(0.5, 4.0, n)
        if mode == 2:
            speed_limit[rng.random(n) < 0.3] = np.inf
        return cls(torque_limit, speed_limit)

    def compile_limit(self, b: Builder) -> Callable[[int, int, int], None]:
        """Compiled twin of :meth:`__call__` (with :meth:`torque_bounds`).

        Packs ``torque_limit`` and ``speed_limit`` (per-robot rows) and returns
        ``emit(tau, phi_dot, out)``: the 2 delivered torques at ``out`` from the commanded
        torques at ``tau`` and the wheel speeds at ``phi_dot`` (rows; ``out`` may be ``tau``).
        """
        p = b.params(self.torque_limit, self.speed_limit)
        # torque_bounds: with every speed limit infinite, the plain saturation
        limit = _saturate if np.all(np.isinf(self.speed_limit)) else _envelope

        def emit(tau: int, phi_dot: int, out: int) -> None:
            b.call(limit, tau, phi_dot, p, out)

        return emit


# ---------------------------------------------------------------------- compiled forms
# Rows of Actuator.compile_limit's parameters, relative to its first row.
_A_TS, _A_W0 = range(2)


@kernel
def _clip(x, lo, hi):
    """``np.minimum(np.maximum(x, lo), hi)`` of one number (nan propagates, as in numpy)."""
    return np.minimum(np.maximum(x, lo), hi)


@kernel
def _saturate(W, j, tau, phi_dot, p, out):
    """``__call__`` with every speed limit infinite: ``tau`` clipped to +-torque_limit."""
    hi = W[p + _A_TS, j]
    lo = -hi
    W[out, j], W[out + 1, j] = _clip(W[tau, j], lo, hi), _clip(W[tau + 1, j], lo, hi)


@kernel
def _envelope(W, j, tau, phi_dot, p, out):
    """``__call__``: ``tau`` clipped to the DC-motor bounds of ``torque_bounds`` per wheel."""
    ts, w0 = W[p + _A_TS, j], W[p + _A_W0, j]
    tau1, tau2 = W[tau, j], W[tau + 1, j]
    for i in range(2):
        ratio = W[phi_dot + i, j] / w0  # 0 where w0 is inf: the full stall torque
        hi = ts * _clip(1.0 - ratio, 0.0, 1.0)
        lo = -ts * _clip(1.0 + ratio, 0.0, 1.0)
        W[out + i, j] = _clip(tau1 if i == 0 else tau2, lo, hi)
