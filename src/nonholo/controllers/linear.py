r"""Linear designs about the reference cart: LQR on Eq. (13), H-infinity on the torque loop.

Section 3 of the paper argues that nonlinear H-infinity design is impractical for this
parameter-dependent plant. This module is the linear counterpart, as a working comparison:
about the reference cart the error dynamics (13) are linear time-invariant for every constant
``V_r``, so linear LQR and H-infinity designs are routine there; a time-varying ``V_r`` is
handled by a gain schedule over a grid of ``(v_r, w_r)``.

Input convention (both designs)
    The linear laws act on a deviation ``u`` from Kanayama's feedforward velocity,

    .. math::
        V = V_\mathrm{ff}(e, V_r) + u, \qquad V_\mathrm{ff} = (v_r\cos e_3,\; w_r),

    the form of the paper's Eq. (14), which is the member
    :math:`u = (k_1 e_1,\; k_y v_r e_2 + k_2 v_r \sin e_3)` of this family. To first order
    :math:`V_\mathrm{ff} = V_r`, so the linearisation is the same as for ``u = V - V_r``;
    the convention matters only away from ``e = 0``.

Linearisation of Eq. (13) about ``e = 0`` (errors between axle midpoints, where (13) is exact)

    .. math::
        \dot e = A e + B u, \qquad
        A = \begin{bmatrix} 0 & w_r & 0 \\ -w_r & 0 & v_r \\ 0 & 0 & 0 \end{bmatrix}, \qquad
        B = \begin{bmatrix} -1 & 0 \\ 0 & 0 \\ 0 & -1 \end{bmatrix}.

    The lateral error ``e2`` has no input of its own: it is reached through ``v_r e3`` and
    ``w_r e1``. At ``v_r = w_r = 0`` the pair is not stabilisable; for ``v_r = 0, w_r != 0``
    it is controllable only through the ``w_r e1`` coupling. Schedules here require ``v_r > 0``,
    the paper's (and Eq. (18)'s) assumption.

:class:`LQRTracking` (a :class:`~nonholo.controllers.KinematicController`)
    Inputs ``q``, the reference sample; output ``V_c = V_ff + u``, ``u = -K(V_r) e``, with
    ``K`` from :func:`control.lqr` at each grid point and bilinear interpolation between them.
    Parameters: state and input weights, the :class:`GainSchedule`.

:class:`HInfTracking` (a :class:`~nonholo.controllers.TorqueController`)
    States of the linear model: ``x = (e, nu)``, ``nu = V - V_ff`` (5 states).
    Inputs: the torque deviation ``u`` from the feedforward torque (N m); the exogenous input
    is a wheel-torque disturbance ``w`` entering like ``u``, through :math:`\bar M^{-1}\bar B`,
    plus a small sensor-noise channel (weight ``noise_weight``) that the synthesis needs.
    Performance output ``z = (W_e e, r_u u)``; measurement ``y = x + noise_weight * n`` (the
    full state). Controller states: the 5 states of the H-infinity controller. Parameters:
    the controller's platform model, the weights, ``gamma_margin``, the schedule.

Why the H-infinity controller is designed at ``(1 + gamma_margin)`` times the optimal gamma:
the disturbance enters where the control does (it is matched), so the optimal gamma is
approached only by ever faster cancellation: :func:`control.hinfsyn` returns the gamma-optimal
central controller, whose fastest poles here are at 1e6-1e8 rad/s (a stiff loop no fixed-step
integrator can follow). The suboptimal central controller at ``(1 + gamma_margin) * gamma_opt``
has poles of at most ~15 rad/s at the default weights. Both ``gamma_opt`` and that controller
come from the routine ``hinfsyn`` wraps, slycot's ``sb10ad`` (see :func:`hinf_design`).

python-control (and slycot for H-infinity) are optional: ``pip install 'nonholo[control]'``.
They are imported when a design is computed, so ``import nonholo`` works without them.

References
----------
.. [1] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Section 3 and Eq. (13)-(14).
.. [2] K. Glover and J. C. Doyle, "State-space formulae for all stabilizing controllers that
   satisfy an H-infinity norm bound and relations to risk sensitivity", Systems & Control
   Letters 11, 1988, pp. 167-172.
.. [3] Y. Kanayama, Y. Kimura, F. Miyazaki and T. Noguchi, "A stable tracking control method
   for an autonomous mobile robot", Proc. IEEE ICRA 1990, pp. 384-389.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from nonholo._validation import positive_number, show
from nonholo.controllers.base import KinematicController, TorqueController, TorqueOutput
from nonholo.kernels.builder import Builder, compiled_method
from nonholo.kernels.jit import kernel
from nonholo.kernels.mathlib import sincos
from nonholo.models.params import PlatformParams
from nonholo.models.platform import MODELS, Platform
from nonholo.references.base import Reference, RefSample
from nonholo.tracking import _error_rate, error_rate_kernel, tracking_error, tracking_error_kernel

__all__ = [
    "GainSchedule",
    "HInfDesign",
    "HInfTracking",
    "LQRTracking",
    "hinf_design",
    "hinf_plant",
    "linearised_error_dynamics",
    "lqr_gain",
]

_EXTRA = "pip install 'nonholo[control]' (from a checkout: pip install '.[control]')"


def _control() -> Any:
    """python-control, imported on first use with a message naming the extra."""
    try:
        import control
    except ImportError as exc:
        raise ImportError(
            f"the linear designs of nonholo.controllers.linear need python-control: {_EXTRA}"
        ) from exc
    return control


def _sb10ad() -> Any:
    """slycot's H-infinity synthesis routine (what control.hinfsyn wraps)."""
    try:
        from slycot import sb10ad
    except ImportError as exc:
        raise ImportError(
            f"H-infinity synthesis needs slycot (with python-control): {_EXTRA}"
        ) from exc
    return sb10ad


def _positive_tuple(name: str, value: Any, size: int) -> tuple[float, ...]:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be {size} positive numbers") from None
    if arr.shape != (size,) or not np.all(np.isfinite(arr)) or not np.all(arr > 0):
        raise ValueError(f"{name} = {show(value)}: must be {size} finite numbers > 0")
    return tuple(float(a) for a in arr)


def _matvec(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.matmul(M, x[..., None])[..., 0]


# ---------------------------------------------------------------------- linear model, Eq. (13)
def linearised_error_dynamics(v_r: float, w_r: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Eq. (13) linearised about ``e = 0``: :math:`\dot e = A e + B u`.

    With ``V = (v_r cos e3, w_r) + u`` (the module's input convention; the same ``(A, B)``
    follows from ``u = V - V_r``), errors between the axle midpoints.

    Parameters
    ----------
    v_r, w_r : float
        Constant reference velocity (m/s, rad/s).

    Returns
    -------
    A : ndarray, shape (3, 3)
    B : ndarray, shape (3, 2)

    Examples
    --------
    >>> A, B = linearised_error_dynamics(2.5, 1.0)
    >>> A
    array([[ 0. ,  1. ,  0. ],
           [-1. ,  0. ,  2.5],
           [ 0. ,  0. ,  0. ]])
    """
    v_r, w_r = float(v_r), float(w_r)
    A = np.array([[0.0, w_r, 0.0], [-w_r, 0.0, v_r], [0.0, 0.0, 0.0]])  # Eq. (13), d/de at 0
    B = np.array([[-1.0, 0.0], [0.0, 0.0], [0.0, -1.0]])  # Eq. (13), d/du at 0
    return A, B


# ---------------------------------------------------------------------- gain schedule
def _cell(grid: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cell indices ``i, i + 1``, the fraction ``s`` in it and ``ds/dx`` (0 where clamped)."""
    n = grid.size
    if n == 1:
        zero = np.zeros(x.shape, dtype=int)
        return zero, zero, np.zeros(x.shape), np.zeros(x.shape)
    xc = np.clip(x, grid[0], grid[-1])
    i = np.clip(np.searchsorted(grid, xc, side="right") - 1, 0, n - 2)
    h = grid[i + 1] - grid[i]
    inside = (x >= grid[0]) & (x <= grid[-1])
    return i, i + 1, (xc - grid[i]) / h, np.where(inside, 1.0 / h, 0.0)


@dataclass(frozen=True)
class GainSchedule:
    """Grid of reference velocities at which linear designs are computed and interpolated.

    Between grid points a table of designs is interpolated bilinearly; outside the grid it is
    clamped to the nearest edge (constant there, so its derivative is zero). At a cell boundary
    the interpolant's derivative is one-sided (the cell above): a scheduled law's command rate,
    and so a torque loop built on it, jumps where ``V_r`` crosses a grid line.

    Parameters
    ----------
    v_r : tuple of float
        Strictly increasing forward speeds (m/s), all > 0.
    w_r : tuple of float
        Strictly increasing yaw rates (rad/s).

    Raises
    ------
    ValueError
        For an empty, unsorted or non-finite grid, or ``v_r <= 0`` (the lateral error ``e2``
        is then reached only through ``w_r e1``, and not at all at ``w_r = 0``).

    Examples
    --------
    >>> GainSchedule.from_range((0.4, 0.9), (-0.6, 0.6), n_v=3, n_w=2).v_r
    (0.4, 0.65, 0.9)
    """

    v_r: tuple[float, ...]
    w_r: tuple[float, ...]

    def __post_init__(self) -> None:
        for name in ("v_r", "w_r"):
            try:
                arr = np.atleast_1d(np.array(getattr(self, name), dtype=float))
            except (TypeError, ValueError):
                raise ValueError(
                    f"schedule {name} = {show(getattr(self, name))}: must be numbers"
                ) from None
            if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"schedule {name} = {show(getattr(self, name))}: must be a non-empty list of "
                    "finite numbers"
                )
            if np.any(np.diff(arr) <= 0):
                raise ValueError(f"schedule {name} = {arr.tolist()}: must be strictly increasing")
            object.__setattr__(self, name, tuple(float(a) for a in arr))
        if self.v_r[0] <= 0:
            raise ValueError(
                f"schedule v_r = {list(self.v_r)}: every grid speed must be > 0. The linearised "
                "error dynamics reach e2 only through v_r e3 and w_r e1: at v_r = 0 the lateral "
                "error is uncontrollable for w_r = 0 and barely controllable near it"
            )

    @classmethod
    def point(cls, v_r: float, w_r: float) -> GainSchedule:
        """A single design point: constant gains (the paper's circle: ``point(2.5, 1.0)``)."""
        return cls((v_r,), (w_r,))

    @classmethod
    def from_range(
        cls,
        v_range: tuple[float, float],
        w_range: tuple[float, float],
        n_v: int = 5,
        n_w: int = 5,
    ) -> GainSchedule:
        """Evenly spaced grid over ``[v_min, v_max] x [w_min, w_max]``.

        A degenerate range (``min == max``) gives one grid point on that axis.
        """
        axes = []
        for name, rng, n in (("v_range", v_range, n_v), ("w_range", w_range, n_w)):
            lo, hi = (float(a) for a in rng)
            if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
                raise ValueError(f"{name} = {show(rng)}: must be (min, max) with min <= max")
            if isinstance(n, bool) or not isinstance(n, numbers.Real) or n != int(n) or n < 2:
                raise ValueError(f"{name}: grid size {show(n)} must be a whole number >= 2")
            axes.append((lo,) if hi == lo else tuple(np.linspace(lo, hi, int(n)).tolist()))
        return cls(*axes)

    @classmethod
    def covering(
        cls,
        reference: Reference,
        t_final: float,
        n_v: int = 5,
        n_w: int = 5,
        dt: float = 0.01,
    ) -> GainSchedule:
        """Grid over the range of ``V_r`` that ``reference`` visits on ``[0, t_final]``."""
        t = np.arange(0.0, float(t_final) + 0.5 * dt, dt)
        V_r = reference.sample(t).V_r
        v, w = V_r[..., 0], V_r[..., 1]
        return cls.from_range((v.min(), v.max()), (w.min(), w.max()), n_v, n_w)

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_v, n_w)``."""
        return len(self.v_r), len(self.w_r)

    def points(self) -> np.ndarray:
        """The grid, shape (n_v, n_w, 2)."""
        v, w = np.meshgrid(self.v_r, self.w_r, indexing="ij")
        return np.stack([v, w], axis=-1)

    def interpolate(
        self, table: np.ndarray, V_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bilinear interpolant of ``table`` at ``V_r`` and its partial derivatives.

        Parameters
        ----------
        table : ndarray, shape (n_v, n_w, *S)
            One value per grid point.
        V_r : ndarray, shape (..., 2)

        Returns
        -------
        value, d_dv, d_dw : ndarray, shape (..., *S)
            The interpolant and its derivatives with respect to ``v_r`` and ``w_r``.
        """
        V_r = np.asarray(V_r, dtype=float)
        i0, i1, s, ds = _cell(np.asarray(self.v_r), V_r[..., 0])
        j0, j1, r, dr = _cell(np.asarray(self.w_r), V_r[..., 1])
        extra = (None,) * (table.ndim - 2)
        s, ds, r, dr = (a[(..., *extra)] for a in (s, ds, r, dr))
        t00, t10, t01, t11 = table[i0, j0], table[i1, j0], table[i0, j1], table[i1, j1]
        value = (1 - s) * (1 - r) * t00 + s * (1 - r) * t10 + (1 - s) * r * t01 + s * r * t11
        d_dv = ds * ((1 - r) * (t10 - t00) + r * (t11 - t01))
        d_dw = dr * ((1 - s) * (t01 - t00) + s * (t11 - t10))
        return value, d_dv, d_dw

    def pack_table(self, b: Builder, table: np.ndarray) -> tuple[str, str, str]:
        """Pass the grid and a table of designs to the compiled loop (:func:`schedule_cell`).

        Returns the names of the ``v_r`` grid, the ``w_r`` grid and the table flattened to
        ``(n_v * n_w * m,)``, ``m`` entries per grid point in C order (``table[i, j].ravel()``).
        """
        n_v, n_w = self.shape
        flat = np.asarray(table, dtype=float).reshape(n_v * n_w, -1).ravel()
        return b.array(np.asarray(self.v_r)), b.array(np.asarray(self.w_r)), b.array(flat)


PAPER_CIRCLE = GainSchedule.point(2.5, 1.0)  # the paper's V_r, Section 5


# ---------------------------------------------------------------------- LQR
def lqr_gain(
    v_r: float, w_r: float, q_weights: Any = (1.0, 1.0, 1.0), r_weights: Any = (1.0, 1.0)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""LQR gain of the linearised error dynamics at one ``(v_r, w_r)``.

    Minimises :math:`\int_0^\infty e^T Q e + u^T R u\,dt` with ``Q = diag(q_weights)``,
    ``R = diag(r_weights)`` for :func:`linearised_error_dynamics`, by :func:`control.lqr`.

    Returns
    -------
    K : ndarray, shape (2, 3)
        ``u = -K e``.
    P : ndarray, shape (3, 3)
        Stabilising solution of the Riccati equation.
    poles : ndarray, shape (3,)
        Eigenvalues of ``A - B K``.
    """
    ct = _control()
    A, B = linearised_error_dynamics(v_r, w_r)
    Q = np.diag(_positive_tuple("q_weights", q_weights, 3))
    R = np.diag(_positive_tuple("r_weights", r_weights, 2))
    K, P, _ = ct.lqr(A, B, Q, R)
    K = np.asarray(K, dtype=float)
    # eigenvalues recomputed: control.lqr returns them as complex64
    return K, np.asarray(P, dtype=float), np.linalg.eigvals(A - B @ K).astype(complex)


@dataclass(frozen=True, eq=False)
class LQRTracking(KinematicController):
    r"""Gain-scheduled LQR tracking law on the linearised Eq. (13).

    .. math::
        V_c = (v_r\cos e_3,\; w_r) - K(v_r, w_r)\, e,

    with ``K`` the LQR gain (:func:`lqr_gain`) at each point of ``schedule``, interpolated
    bilinearly in between. Errors are formed between the axle midpoints (where Eq. (13) is
    exact) whatever the robot's ``com_offset``.

    Parameters
    ----------
    q_weights : 3 floats
        Diagonal of ``Q`` (1/m^2, 1/m^2, 1/rad^2), > 0.
    r_weights : 2 floats
        Diagonal of ``R`` (s^2/m^2, s^2/rad^2), > 0.
    schedule : GainSchedule
        Where the gains are designed. Default: the paper's ``V_r = (2.5, 1)`` only; for any
        other reference give a schedule covering its ``V_r`` (e.g.
        :meth:`GainSchedule.covering`): outside the grid the gains are clamped.

    Attributes
    ----------
    gains : ndarray, shape (n_v, n_w, 2, 3)
    riccati : ndarray, shape (n_v, n_w, 3, 3)
    poles : ndarray, shape (n_v, n_w, 3)
        The design at every grid point.

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Circle
    >>> law = LQRTracking()
    >>> ref = Circle(v=2.5, omega=1.0).sample(0.0)
    >>> law.command(0.0, np.zeros(3), ref, 0.0)
    array([2.5, 1. ])
    """

    q_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    r_weights: tuple[float, float] = (1.0, 1.0)
    schedule: GainSchedule = PAPER_CIRCLE
    gains: np.ndarray = field(init=False, repr=False)
    riccati: np.ndarray = field(init=False, repr=False)
    poles: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # tuples, not 1-D arrays: simulate() reads 1-D array fields as per-robot parameters
        object.__setattr__(self, "q_weights", _positive_tuple("q_weights", self.q_weights, 3))
        object.__setattr__(self, "r_weights", _positive_tuple("r_weights", self.r_weights, 2))
        if not isinstance(self.schedule, GainSchedule):
            raise ValueError(f"schedule = {show(self.schedule)}: must be a GainSchedule")
        n_v, n_w = self.schedule.shape
        K, P, E = (
            np.empty((n_v, n_w, 2, 3)),
            np.empty((n_v, n_w, 3, 3)),
            np.empty((n_v, n_w, 3), complex),
        )
        for i, v in enumerate(self.schedule.v_r):
            for j, w in enumerate(self.schedule.w_r):
                K[i, j], P[i, j], E[i, j] = lqr_gain(v, w, self.q_weights, self.r_weights)
        for name, value in (("gains", K), ("riccati", P), ("poles", E)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_range(
        cls,
        q_weights: Any = (1.0, 1.0, 1.0),
        r_weights: Any = (1.0, 1.0),
        v_range: tuple[float, float] = (2.5, 2.5),
        w_range: tuple[float, float] = (1.0, 1.0),
        n_v: int = 5,
        n_w: int = 5,
    ) -> LQRTracking:
        """Build with :meth:`GainSchedule.from_range` (the scenario files' form)."""
        return cls(q_weights, r_weights, GainSchedule.from_range(v_range, w_range, n_v, n_w))

    def gain(self, V_r: np.ndarray) -> np.ndarray:
        """Scheduled gain ``K(v_r, w_r)``, shape (..., 2, 3)."""
        return self.schedule.interpolate(self.gains, V_r)[0]

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """``V_c = V_ff - K(V_r) e``, shape (..., 2)."""
        e = self.errors(q, ref, com_offset)
        V_r = np.asarray(ref.V_r, dtype=float)
        u = -_matvec(self.gain(V_r), e)  # LQR on the linearised Eq. (13)
        return np.stack([V_r[..., 0] * np.cos(e[..., 2]), V_r[..., 1] + 0 * e[..., 2]], -1) + u

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""``V_c`` and its exact derivative along the motion.

        .. math::
            \dot V_c = (\dot v_r\cos e_3 - v_r\sin e_3\,\dot e_3,\; \dot w_r)
              - \Big(\frac{\partial K}{\partial v_r}\dot v_r
                     + \frac{\partial K}{\partial w_r}\dot w_r\Big) e - K \dot e,

        with :math:`\dot e` from Eq. (13) at the measured ``V`` and the partial derivatives of
        the bilinear interpolant (not of the pointwise LQR gain).
        """
        e = self.errors(q, ref, com_offset)
        V_r = np.asarray(ref.V_r, dtype=float)
        dV_r = np.asarray(ref.dV_r, dtype=float)
        s3, c3 = np.sin(e[..., 2]), np.cos(e[..., 2])
        e_dot = np.stack(_error_rate(e[..., 0], e[..., 1], c3, s3, V, V_r, 0.0), axis=-1)  # (13)
        K, dK_dv, dK_dw = self.schedule.interpolate(self.gains, V_r)
        K_dot = dK_dv * dV_r[..., 0, None, None] + dK_dw * dV_r[..., 1, None, None]
        v_r, w_r, vd_r, wd_r = V_r[..., 0], V_r[..., 1], dV_r[..., 0], dV_r[..., 1]
        V_c = np.stack([v_r * c3, w_r + 0 * c3], -1) - _matvec(K, e)
        V_ff_dot = np.stack([vd_r * c3 - v_r * s3 * e_dot[..., 2], wd_r + 0 * c3], -1)
        return V_c, V_ff_dot - _matvec(K_dot, e) - _matvec(K, e_dot)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> LQRTracking:
        """Random weights and a random schedule (one point, or a grid the tests leave), for the
        form tests (the weights are shared by the batch: the design is one per grid point)."""
        if rng.uniform() < 0.3:
            schedule = GainSchedule.point(rng.uniform(0.5, 3), rng.uniform(-1, 1))
        else:
            schedule = GainSchedule.from_range(
                (1.0, 2.5), (-0.6, 0.5), n_v=int(rng.integers(2, 4)), n_w=int(rng.integers(2, 4))
            )
        return cls(tuple(rng.uniform(0.5, 3, 3)), tuple(rng.uniform(0.5, 3, 2)), schedule)

    def _compile(self, b: Builder, com_offset: float | np.ndarray) -> tuple[int, str, str, str]:
        """Pack ``shift = -com_offset`` (axle-midpoint errors); pass the grid and the gains."""
        p = b.params(-np.asarray(com_offset, dtype=float))
        return (p, *self.schedule.pack_table(b, self.gains))

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows)."""
        p, gv, gw, table = self._compile(b, com_offset)

        def emit(t: str, q: int, ref: int, out: int) -> None:
            b.call(_lqr_command, q, ref, p, out, gv, gw, table)

        return emit

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, v_c_dot, w_c_dot)`` (4 rows)."""
        p, gv, gw, table = self._compile(b, com_offset)

        def emit(t: str, q: int, V: int, ref: int, out: int) -> None:
            b.call(_lqr_command_rate, q, V, ref, p, out, gv, gw, table)

        return emit


# ---------------------------------------------------------------------- H-infinity
def _velocity_model(model: Platform, v_r: float, w_r: float) -> tuple[np.ndarray, np.ndarray]:
    r"""``(-Mbar^-1 D, Mbar^-1 Bbar)`` of the velocity dynamics linearised at ``V = V_r``.

    ``D`` is the Jacobian of :math:`b(V) = \bar C(V) V + \bar F(V)`. ``b`` is quadratic in
    ``V``, so the central difference below is exact for any step (1 is as good as any).
    """
    q0 = np.zeros(3)
    V_r = np.array([v_r, w_r])

    def bias(V: np.ndarray) -> np.ndarray:
        return _matvec(model.reduced_coriolis_matrix(q0, V), V) + model.reduced_friction(q0, V)

    D = np.stack([(bias(V_r + h) - bias(V_r - h)) / 2.0 for h in np.eye(2)], axis=-1)
    M_inv = np.linalg.inv(model.reduced_mass_matrix(q0))
    return -M_inv @ D, M_inv @ model.reduced_input_matrix(q0)


def hinf_plant(
    model: Platform,
    v_r: float,
    w_r: float,
    error_weights: Any = (1.0, 1.0, 1.0),
    torque_weight: float = 0.1,
    noise_weight: float = 0.01,
) -> Any:
    r"""Generalised plant of the H-infinity torque design at one ``(v_r, w_r)``.

    .. math::
        \dot x = \begin{bmatrix} A & B \\ 0 & -\bar M^{-1} D \end{bmatrix} x
          + \begin{bmatrix} 0 \\ \bar M^{-1}\bar B \end{bmatrix}(u + w), \qquad
        z = \begin{bmatrix} W_e e \\ r_u u \end{bmatrix}, \qquad
        y = x + \epsilon n,

    ``x = (e, nu)``, ``nu = V - V_ff``; ``(A, B)`` of :func:`linearised_error_dynamics`;
    ``D`` the Jacobian of :math:`\bar C V + \bar F` at ``V_r`` (zero for the paper's
    ``d = 0``, frictionless plant).

    Parameters
    ----------
    model : Platform
        The controller's model (scalar parameters).
    v_r, w_r : float
        Design point.
    error_weights : 3 floats
        ``W_e = diag(error_weights)`` (1/m, 1/m, 1/rad), > 0.
    torque_weight : float
        ``r_u`` (1/(N m)), > 0.
    noise_weight : float
        ``epsilon`` (m, m, rad, m/s, rad/s per unit noise), > 0: the synthesis needs a
        measurement with full-row-rank noise input (its assumption A2).

    Returns
    -------
    control.StateSpace
        Inputs ``w[0], w[1]`` (wheel-torque disturbance, N m), ``n[0..4]``, ``u[0], u[1]``
        (torque deviation, N m); outputs ``z[0..4]``, ``y[0..4]``.
    """
    ct = _control()
    if not isinstance(model, Platform):
        raise ValueError(f"model = {show(model)}: must be a nonholo.Platform")
    if model.params.batch_size is not None:
        raise ValueError(
            "model: an H-infinity design needs scalar platform parameters, not a batch of "
            f"{model.params.batch_size}"
        )
    W_e = np.diag(_positive_tuple("error_weights", error_weights, 3))
    r_u = positive_number("torque_weight", torque_weight)
    eps = positive_number("noise_weight", noise_weight)
    A_e, B_e = linearised_error_dynamics(v_r, w_r)
    A_v, B_v = _velocity_model(model, v_r, w_r)
    A = np.block([[A_e, B_e], [np.zeros((2, 3)), A_v]])
    B_u = np.vstack([np.zeros((3, 2)), B_v])
    B = np.hstack([B_u, np.zeros((5, 5)), B_u])  # [w, n, u]
    C = np.vstack([np.hstack([W_e, np.zeros((3, 2))]), np.zeros((2, 5)), np.eye(5)])
    D = np.zeros((10, 9))
    D[3:5, 7:9] = r_u * np.eye(2)  # z = r_u u
    D[5:10, 2:7] = eps * np.eye(5)  # y = x + eps n
    return ct.ss(
        A,
        B,
        C,
        D,
        inputs=["w[0]", "w[1]", *(f"n[{i}]" for i in range(5)), "u[0]", "u[1]"],
        outputs=[*(f"z[{i}]" for i in range(5)), *(f"y[{i}]" for i in range(5))],
        states=["e1", "e2", "e3", "nu_v", "nu_w"],
    )


@dataclass(frozen=True, eq=False)
class HInfDesign:
    """One H-infinity design: the generalised plant, the controller and their closed loop.

    Attributes
    ----------
    v_r, w_r : float
        Design point.
    plant : control.StateSpace
        :func:`hinf_plant`.
    controller : control.StateSpace
        ``u = K y`` (positive feedback), 5 states, inputs ``y``, outputs ``u``.
    closed_loop : control.StateSpace
        From ``(w, n)`` to ``z``, 10 states (plant then controller).
    gamma : float
        Design bound: the closed loop's H-infinity norm is below it.
    gamma_opt : float
        The optimal bound (what :func:`control.hinfsyn` reports).
    """

    v_r: float
    w_r: float
    plant: Any
    controller: Any
    closed_loop: Any
    gamma: float
    gamma_opt: float


def _lft(P: Any, K: Any) -> Any:
    """Lower LFT of the partitioned plant with ``u = K y`` (D22 = 0)."""
    ct = _control()
    A, B, C, D = (np.asarray(a) for a in (P.A, P.B, P.C, P.D))
    B1, B2 = B[:, :7], B[:, 7:]
    C1, C2 = C[:5], C[5:]
    D11, D12, D21 = D[:5, :7], D[:5, 7:], D[5:, :7]
    Ak, Bk, Ck, Dk = (np.asarray(a) for a in (K.A, K.B, K.C, K.D))
    Acl = np.block([[A + B2 @ Dk @ C2, B2 @ Ck], [Bk @ C2, Ak]])
    Bcl = np.vstack([B1 + B2 @ Dk @ D21, Bk @ D21])
    Ccl = np.hstack([C1 + D12 @ Dk @ C2, D12 @ Ck])
    Dcl = D11 + D12 @ Dk @ D21
    return ct.ss(Acl, Bcl, Ccl, Dcl, inputs=P.input_labels[:7], outputs=P.output_labels[:5])


def _admissible_gamma(P: Any) -> float:
    """An upper bound on the optimal gamma: the closed-loop norm under an LQR state feedback.

    The feedback ``u = -F y`` with ``F`` the LQR gain for ``z``'s weights stabilises the
    plant, so the norm it achieves is attainable and the central controller exists above it.
    """
    ct = _control()
    A, B, C, D = (np.asarray(a, dtype=float) for a in (P.A, P.B, P.C, P.D))
    B1, B2, C1, D11, D12, D21 = B[:, :7], B[:, 7:], C[:5], D[:5, :7], D[:5, 7:], D[5:, :7]
    F, _, _ = ct.lqr(A, B2, C1.T @ C1, D12.T @ D12)
    closed = ct.ss(A - B2 @ F, B1 - B2 @ F @ D21, C1 - D12 @ F, D11 - D12 @ F @ D21)
    return float(ct.linfnorm(closed)[0])


def hinf_design(
    model: Platform,
    v_r: float,
    w_r: float,
    error_weights: Any = (1.0, 1.0, 1.0),
    torque_weight: float = 0.1,
    noise_weight: float = 0.01,
    gamma_margin: float = 0.2,
) -> HInfDesign:
    """H-infinity torque design at one ``(v_r, w_r)``.

    The optimal bound ``gamma_opt`` is found by the bisection of slycot's ``sb10ad`` (the
    routine :func:`control.hinfsyn` wraps), started at twice the norm an LQR state feedback
    achieves; the controller is the central one at ``gamma = (1 + gamma_margin) * gamma_opt``
    (``sb10ad`` at a given gamma), because the gamma-optimal one is numerically singular here
    (see the module docstring). :func:`control.hinfsyn` itself would give the same
    ``gamma_opt`` (tested) but starts its bisection at gamma = 1e100, which cost 0.2-1.4 s a
    design point (more under load) against under 0.1 s from the LQR bound, and returns only the gamma-optimal
    controller.

    Parameters
    ----------
    model, v_r, w_r, error_weights, torque_weight, noise_weight :
        As in :func:`hinf_plant`.
    gamma_margin : float
        Relative distance of the design bound above the optimum, > 0.

    Returns
    -------
    HInfDesign

    Raises
    ------
    ValueError
        If the synthesis fails at this design point.
    """
    ct = _control()
    sb10ad = _sb10ad()
    margin = positive_number("gamma_margin", gamma_margin)
    P = hinf_plant(model, v_r, w_r, error_weights, torque_weight, noise_weight)
    A, B, C, D = (np.asarray(a, dtype=float) for a in (P.A, P.B, P.C, P.D))
    gamma = float("nan")
    try:
        gamma_opt = float(sb10ad(5, 9, 10, 2, 5, 2.0 * _admissible_gamma(P), A, B, C, D, job=1)[0])
        gamma = (1.0 + margin) * gamma_opt
        out = sb10ad(5, 9, 10, 2, 5, gamma, A, B, C, D, job=4)
    except (ValueError, ArithmeticError) as exc:
        raise ValueError(
            f"H-infinity synthesis failed at V_r = ({v_r}, {w_r}), gamma = {gamma:.6g}: {exc}"
        ) from exc
    K = ct.ss(*out[1:5], inputs=P.output_labels[5:], outputs=P.input_labels[7:])
    return HInfDesign(float(v_r), float(w_r), P, K, _lft(P, K), gamma, gamma_opt)


@dataclass(frozen=True, eq=False)
class HInfTracking(TorqueController):
    r"""Gain-scheduled H-infinity torque controller about the reference cart.

    .. math::
        \tau = \bar B^{-1}\big(\bar M\dot V_\mathrm{ff} + \bar C(V_\mathrm{ff}) V_\mathrm{ff}
               + \bar F(V_\mathrm{ff})\big) + C_k z + D_k y, \qquad
        \dot z = A_k z + B_k y, \qquad y = (e,\; V - V_\mathrm{ff}),

    with :math:`V_\mathrm{ff} = (v_r\cos e_3, w_r)` and its exact derivative along the motion
    (the feedforward is ``model.inverse_dynamics`` of the kinematic feedforward), and
    ``(A_k, B_k, C_k, D_k)`` the H-infinity controller of :func:`hinf_design` at each grid
    point of ``schedule``, interpolated bilinearly. With ``model`` equal to the plant the
    velocity error obeys the linear model of :func:`hinf_plant` to first order. The controller
    state starts at zero (:meth:`initial_state`); pass ``z0`` to :func:`nonholo.simulate` for
    another start. ``V_c`` reported is ``V_ff``.

    Parameters
    ----------
    model : Platform
        The controller's model of the plant (scalar parameters; may differ from the plant).
    error_weights, torque_weight, noise_weight, gamma_margin :
        As in :func:`hinf_design`.
    schedule : GainSchedule
        Where the controllers are designed (default: the paper's ``V_r = (2.5, 1)``).

    Attributes
    ----------
    designs : tuple of tuple of HInfDesign
        ``designs[i][j]`` at ``(schedule.v_r[i], schedule.w_r[j])``.
    gamma, gamma_opt : ndarray, shape (n_v, n_w)
        Design and optimal bounds per grid point.
    """

    model: Platform
    error_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    torque_weight: float = 0.1
    noise_weight: float = 0.01
    gamma_margin: float = 0.2
    schedule: GainSchedule = PAPER_CIRCLE
    designs: tuple[tuple[HInfDesign, ...], ...] = field(init=False, repr=False)

    n_states: ClassVar[int] = 5

    def __post_init__(self) -> None:
        if not isinstance(self.model, Platform):
            raise ValueError(f"model = {show(self.model)}: must be a nonholo.Platform")
        if not isinstance(self.schedule, GainSchedule):
            raise ValueError(f"schedule = {show(self.schedule)}: must be a GainSchedule")
        object.__setattr__(
            self, "error_weights", _positive_tuple("error_weights", self.error_weights, 3)
        )
        for name in ("torque_weight", "noise_weight", "gamma_margin"):
            object.__setattr__(self, name, positive_number(name, getattr(self, name)))
        designs = tuple(
            tuple(
                hinf_design(
                    self.model,
                    v,
                    w,
                    self.error_weights,
                    self.torque_weight,
                    self.noise_weight,
                    self.gamma_margin,
                )
                for w in self.schedule.w_r
            )
            for v in self.schedule.v_r
        )
        object.__setattr__(self, "designs", designs)
        for name in ("A", "B", "C", "D"):
            table = np.array(
                [[np.asarray(getattr(d.controller, name)) for d in row] for row in designs]
            )
            table.setflags(write=False)
            object.__setattr__(self, f"_K{name}", table)

    @property
    def gamma(self) -> np.ndarray:
        """Design bound per grid point, shape (n_v, n_w)."""
        return np.array([[d.gamma for d in row] for row in self.designs])

    @property
    def gamma_opt(self) -> np.ndarray:
        """Optimal bound per grid point, shape (n_v, n_w)."""
        return np.array([[d.gamma_opt for d in row] for row in self.designs])

    def controller_matrices(self, V_r: np.ndarray) -> tuple[np.ndarray, ...]:
        """Scheduled ``(A_k, B_k, C_k, D_k)`` at ``V_r`` (bilinear), each (..., rows, cols)."""
        return tuple(
            self.schedule.interpolate(getattr(self, f"_K{n}"), V_r)[0] for n in ("A", "B", "C", "D")
        )

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """Feedforward torque plus the H-infinity controller's output; its state rate."""
        V = np.asarray(V, dtype=float)
        z = np.asarray(z, dtype=float)
        e = tracking_error(q, ref.q_r, self.model.com_offset, 0.0)  # Eq. (12), axle midpoints
        V_r = np.asarray(ref.V_r, dtype=float)
        dV_r = np.asarray(ref.dV_r, dtype=float)
        s3, c3 = np.sin(e[..., 2]), np.cos(e[..., 2])
        V_ff = np.stack([V_r[..., 0] * c3, V_r[..., 1] + 0 * c3], -1)
        e3_dot = V_r[..., 1] - V[..., 1]  # Eq. (13), row 3
        V_ff_dot = np.stack(
            [dV_r[..., 0] * c3 - V_r[..., 0] * s3 * e3_dot, dV_r[..., 1] + 0 * c3], -1
        )
        y = np.concatenate([e, V - V_ff], axis=-1)
        Ak, Bk, Ck, Dk = self.controller_matrices(V_r)
        u = _matvec(Ck, z) + _matvec(Dk, y)
        z_dot = _matvec(Ak, z) + _matvec(Bk, y)
        tau = self.model.inverse_dynamics(q, V_ff, V_ff_dot) + u
        return TorqueOutput(tau, V_ff, z_dot)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> HInfTracking:
        """A random scalar model, weights and schedule (the design needs one model), for the
        form tests."""
        model = Platform(
            PlatformParams(
                mass=rng.uniform(5, 15), inertia=rng.uniform(3, 8),
                com_offset=rng.uniform(0, 0.4), wheel_radius=rng.uniform(0.1, 2),
                half_track=rng.uniform(0.2, 0.8), friction=rng.uniform(0, 0.5),
                coulomb=rng.choice([0.0, rng.uniform(0, 1)]), coulomb_width=rng.uniform(0.05, 1),
            ),
            model=str(rng.choice(MODELS)),
        )  # fmt: skip
        if rng.uniform() < 0.3:
            schedule = GainSchedule.point(rng.uniform(0.5, 3), rng.uniform(-1, 1))
        else:
            schedule = GainSchedule.from_range((1.0, 2.5), (-0.6, 0.5), n_v=2, n_w=2)
        return cls(
            model, tuple(rng.uniform(0.5, 2, 3)), rng.uniform(0.05, 0.2), schedule=schedule
        )

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None] | None:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c, z_dot``.

        None when the model has no compiled inverse dynamics (the numpy path runs).
        """
        inverse = compiled_method(self.model, "compile_inverse_dynamics", "inverse_dynamics")
        if inverse is None:
            return None
        emit_inverse = inverse(b)
        p = b.params(-np.asarray(self.model.com_offset, dtype=float))
        table = np.concatenate(
            [getattr(self, f"_K{n}").reshape(*self.schedule.shape, -1) for n in "ABCD"], axis=-1
        )
        gv, gw, tab = self.schedule.pack_table(b, table)
        s = b.scratch(9)  # V_ff, V_ff_dot, y

        def emit(t: str, x: int, ref: int, out: int) -> None:
            b.call(_hinf_feedforward, x, x + 3, ref, p, s)
            emit_inverse(x, s, s + 2, out)
            b.call(_hinf_feedback, x + 5, ref, s, out, gv, gw, tab)

        return emit


# ---------------------------------------------------------------------- compiled forms
@kernel
def schedule_cell(grid, x):
    """``_cell`` of one value: ``(i, i + 1, s, ds/dx)`` on a grid (a shared array)."""
    n = grid.shape[0]
    if n == 1:
        return 0, 0, 0.0, 0.0
    xc = min(max(x, grid[0]), grid[n - 1])
    i = 0
    for k in range(1, n - 1):  # searchsorted(grid, xc, "right") - 1, clipped to [0, n - 2]
        if grid[k] <= xc:
            i = k
    h = grid[i + 1] - grid[i]
    inside = (x >= grid[0]) & (x <= grid[n - 1])
    return i, i + 1, (xc - grid[i]) / h, 1.0 / h if inside else 0.0


@kernel
def schedule_entry(table, n_w, m, k, i0, i1, s, ds, j0, j1, r, dr):
    """Entry k of :meth:`GainSchedule.interpolate` (``m`` entries per grid point):
    ``(value, d_dv, d_dw)``."""
    t00, t10 = table[(i0 * n_w + j0) * m + k], table[(i1 * n_w + j0) * m + k]
    t01, t11 = table[(i0 * n_w + j1) * m + k], table[(i1 * n_w + j1) * m + k]
    value = (1 - s) * (1 - r) * t00 + s * (1 - r) * t10 + (1 - s) * r * t01 + s * r * t11
    d_dv = ds * ((1 - r) * (t10 - t00) + r * (t11 - t01))
    d_dw = dr * ((1 - s) * (t01 - t00) + s * (t11 - t10))
    return value, d_dv, d_dw


@kernel
def _lqr_gain_times(W, j, ref, gv, gw, table, e1, e2, e3, f1, f2, f3):
    """``(K e, K f, K_dot e)`` of robot j's scheduled gain (K_dot along ``dV_r``)."""
    i0, i1, s, ds = schedule_cell(gv, W[ref + 5, j])
    j0, j1, r, dr = schedule_cell(gw, W[ref + 6, j])
    n_w = gw.shape[0]
    vd_r, wd_r = W[ref + 7, j], W[ref + 8, j]
    Ke0 = Ke1 = Kf0 = Kf1 = Kde0 = Kde1 = 0.0
    for row in range(2):
        ke = kf = kde = 0.0
        for col in range(3):
            K, dK_dv, dK_dw = schedule_entry(
                table, n_w, 6, 3 * row + col, i0, i1, s, ds, j0, j1, r, dr
            )
            e = e1 if col == 0 else e2 if col == 1 else e3
            f = f1 if col == 0 else f2 if col == 1 else f3
            ke += K * e
            kf += K * f
            kde += (dK_dv * vd_r + dK_dw * wd_r) * e
        if row == 0:
            Ke0, Kf0, Kde0 = ke, kf, kde
        else:
            Ke1, Kf1, Kde1 = ke, kf, kde
    return Ke0, Ke1, Kf0, Kf1, Kde0, Kde1


@kernel
def _lqr_command(W, j, q, ref, p, out, gv, gw, table):
    """``LQRTracking.command`` of robot j: ``V_ff - K(V_r) e``."""
    e1, e2, e3 = tracking_error_kernel(W, j, q, ref, W[p, j])
    c3, _ = sincos(e3)
    Ke0, Ke1, _, _, _, _ = _lqr_gain_times(W, j, ref, gv, gw, table, e1, e2, e3, 0.0, 0.0, 0.0)
    W[out, j] = W[ref + 5, j] * c3 - Ke0  # LQR on the linearised Eq. (13)
    W[out + 1, j] = W[ref + 6, j] - Ke1


@kernel
def _lqr_command_rate(W, j, q, V, ref, p, out, gv, gw, table):
    """``LQRTracking.command_rate`` of robot j: ``V_c`` and its derivative along Eq. (13)."""
    e1, e2, e3 = tracking_error_kernel(W, j, q, ref, W[p, j])
    c3, s3 = sincos(e3)
    v_r, w_r, vd_r, wd_r = W[ref + 5, j], W[ref + 6, j], W[ref + 7, j], W[ref + 8, j]
    e1d, e2d, e3d = error_rate_kernel(e1, e2, c3, s3, W[V, j], W[V + 1, j], v_r, w_r, 0.0)  # (13)
    Ke0, Ke1, Kf0, Kf1, Kde0, Kde1 = _lqr_gain_times(
        W, j, ref, gv, gw, table, e1, e2, e3, e1d, e2d, e3d
    )
    W[out, j] = v_r * c3 - Ke0
    W[out + 1, j] = w_r - Ke1
    W[out + 2, j] = vd_r * c3 - v_r * s3 * e3d - Kde0 - Kf0
    W[out + 3, j] = wd_r - Kde1 - Kf1


@kernel
def _hinf_feedforward(W, j, q, V, ref, p, s):
    """``V_ff``, ``V_ff_dot`` and ``y = (e, V - V_ff)`` of robot j into rows ``s .. s + 8``."""
    e1, e2, e3 = tracking_error_kernel(W, j, q, ref, W[p, j])  # Eq. (12), axle midpoints
    c3, s3 = sincos(e3)
    v_r, w_r = W[ref + 5, j], W[ref + 6, j]
    e3_dot = w_r - W[V + 1, j]  # Eq. (13), row 3
    W[s, j], W[s + 1, j] = v_r * c3, w_r
    W[s + 2, j], W[s + 3, j] = W[ref + 7, j] * c3 - v_r * s3 * e3_dot, W[ref + 8, j]
    W[s + 4, j], W[s + 5, j], W[s + 6, j] = e1, e2, e3
    W[s + 7, j], W[s + 8, j] = W[V, j] - v_r * c3, W[V + 1, j] - w_r


@kernel
def _hinf_feedback(W, j, z, ref, s, out, gv, gw, table):
    """``tau += C_k z + D_k y``, ``V_c = V_ff``, ``z_dot = A_k z + B_k y`` of robot j.

    The table holds ``(A_k, B_k, C_k, D_k)`` flattened, 70 entries per grid point.
    """
    i0, i1, a, da = schedule_cell(gv, W[ref + 5, j])
    j0, j1, r, dr = schedule_cell(gw, W[ref + 6, j])
    n_w = gw.shape[0]
    for row in range(7):  # rows 0-4: A_k z + B_k y (z_dot); 5-6: C_k z + D_k y (u)
        first = 5 * row if row < 5 else 50 + 5 * (row - 5)  # C_k at 50, D_k at 60
        fz = 0.0
        for col in range(5):
            K, _, _ = schedule_entry(table, n_w, 70, first + col, i0, i1, a, da, j0, j1, r, dr)
            fz += K * W[z + col, j]
        first_y = first + 25 if row < 5 else first + 10  # B_k at 25, D_k at 60
        fy = 0.0
        for col in range(5):
            K, _, _ = schedule_entry(table, n_w, 70, first_y + col, i0, i1, a, da, j0, j1, r, dr)
            fy += K * W[s + 4 + col, j]
        if row < 5:
            W[out + 4 + row, j] = fz + fy
        else:
            W[out + row - 5, j] = W[out + row - 5, j] + (fz + fy)
    W[out + 2, j], W[out + 3, j] = W[s, j], W[s + 1, j]
