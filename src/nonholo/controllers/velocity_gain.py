r"""The paper's velocity-gain tracking law, Eq. (14), with its Lyapunov function, Eq. (15)-(18).

Inputs
    ``q`` (measured pose of the tracked point), the reference sample ``(q_r, V_r, dV_r)``.
Outputs
    ``V_c = (v_c, w_c)``, and ``dV_c/dt`` for a torque loop.
Parameters
    ``k1, k2 > 0``; ``ky > 0`` (the paper has 1); ``error_point``.

.. math::
    v_c = k_1 e_1 + v_r\cos e_3, \qquad
    w_c = w_r + k_y e_2 v_r + k_2 v_r \sin e_3                                        \tag{14}

This is Kanayama et al.'s law with :math:`K_y = k_y`, :math:`K_\theta = k_2` (NOTES.md item 6).
With :math:`H = (e_1^2 + e_2^2)/2 + (1 - \cos e_3)/k_y` (Eq. (15) at ``ky = 1``), the closed
kinematic loop gives

.. math::
    \dot H = -k_1 e_1^2 - (k_2/k_y) v_r \sin^2 e_3 \le 0,                               \tag{18}

not ``< 0`` as the paper's theorem claims. Convergence of e to 0 needs ``v_r`` bounded away from
zero (and ``w_r``, ``v_r`` bounded with bounded derivatives) and Barbalat's lemma.

Departures from the print: for ``com_offset != 0`` the errors are by default formed between
the axle midpoints of robot and reference cart (``error_point="axle"``), where Eq. (13) and so
(18) hold exactly (NOTES.md item 5); ``error_point="tracked"`` selects the paper's literal
errors at the tracked points, for which the proof does not hold.

References
----------
.. [1] Y. Kanayama, Y. Kimura, F. Miyazaki and T. Noguchi, "A stable tracking control method for
   an autonomous mobile robot", Proc. IEEE ICRA 1990, pp. 384-389.
.. [2] The Robust Control of the Mobile Manipulator Controlled by Velocity Gain Method,
   NSC 92-2213-E-164-001, Eq. (14)-(18).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from nonholo._validation import set_positive_params, show
from nonholo.controllers.base import KinematicController
from nonholo.kernels.builder import Builder, law_emitters
from nonholo.kernels.jit import kernel
from nonholo.references.base import RefSample
from nonholo.tracking import (
    _error_rate,
    _heading_error_cos_sin,
    _position_error,
    error_rate_kernel,
    lyapunov,
    lyapunov_rate,
    position_error_kernel,
    tracking_error,
)

__all__ = ["VelocityGain"]

ERROR_POINTS = ("axle", "tracked")


@dataclass(frozen=True, eq=False)
class VelocityGain(KinematicController):
    """Velocity-gain (Kanayama) tracking law, Eq. (14).

    Parameters
    ----------
    k1, k2 : float or ndarray
        Longitudinal and heading gains, > 0 (1/s and 1/m).
    ky : float or ndarray
        Lateral gain (1/m^2), > 0; the paper's law has ``ky = 1``.
    error_point : {"axle", "tracked"}
        Where the errors of Eq. (12) are measured when ``com_offset != 0``: between the axle
        midpoints (default; the paper's proof holds) or between the tracked points (the paper's
        literal definition).

    Examples
    --------
    >>> import numpy as np
    >>> from nonholo.references import Circle
    >>> law = VelocityGain(k1=2.0, k2=2.0)
    >>> ref = Circle(v=2.5, omega=1.0).sample(0.0)
    >>> law.command(0.0, np.array([-1.0, -1.0, 0.0]), ref, 0.0)
    array([4.5, 3.5])
    """

    k1: float | np.ndarray = 2.0
    k2: float | np.ndarray = 2.0
    ky: float | np.ndarray = 1.0
    error_point: Literal["axle", "tracked"] = "axle"

    def __post_init__(self) -> None:
        set_positive_params(self, ("k1", "k2", "ky"))
        if self.error_point not in ERROR_POINTS:
            raise ValueError(
                f"error_point = {show(self.error_point)}: must be one of {', '.join(ERROR_POINTS)}"
            )

    def point_offset(self, com_offset: float | np.ndarray) -> float | np.ndarray:
        """Where the errors are measured (m ahead of the axle midpoint)."""
        return 0.0 if self.error_point == "axle" else com_offset

    def errors(self, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray) -> np.ndarray:
        """Tracking error of Eq. (12) at this law's error point, shape (..., 3)."""
        return tracking_error(q, ref.q_r, com_offset, self.point_offset(com_offset))

    def law(self, e: np.ndarray, V_r: np.ndarray) -> np.ndarray:
        """Eq. (14) as a function of the error and the reference velocity, shape (..., 2)."""
        e1, e2, e3 = e[..., 0], e[..., 1], e[..., 2]
        v_r, w_r = V_r[..., 0], V_r[..., 1]
        v_c = self.k1 * e1 + v_r * np.cos(e3)  # Eq. (14)
        w_c = w_r + self.ky * e2 * v_r + self.k2 * v_r * np.sin(e3)  # Eq. (14)
        return np.stack([v_c, w_c], axis=-1)

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """Velocity command of Eq. (14), shape (..., 2)."""
        return self.law(self.errors(q, ref, com_offset), ref.V_r)

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """``V_c`` and its exact derivative along the motion (chain rule through Eq. (13)).

        The errors of Eq. (12) at this law's error point, as :meth:`errors` gives them, except
        that ``e3`` enters only through its cosine and sine, which come from the headings'
        (this is the hot path of a simulation: no wrap, no further sine).
        """
        dl = self.point_offset(com_offset)
        q, V = np.asarray(q, dtype=float), np.asarray(V, dtype=float)
        V_r, dV_r = np.asarray(ref.V_r, dtype=float), np.asarray(ref.dV_r, dtype=float)
        e1, e2, trig = _position_error(q, np.asarray(ref.q_r, dtype=float), com_offset, dl)
        c3, s3 = _heading_error_cos_sin(trig)
        e1d, e2d, e3d = _error_rate(e1, e2, c3, s3, V, V_r, dl)  # Eq. (13), generalised
        v_r, w_r = V_r[..., 0], V_r[..., 1]
        vd_r, wd_r = dV_r[..., 0], dV_r[..., 1]
        v_c = self.k1 * e1 + v_r * c3  # Eq. (14)
        w_c = w_r + self.ky * e2 * v_r + self.k2 * v_r * s3  # Eq. (14)
        v_c_dot = self.k1 * e1d + vd_r * c3 - v_r * s3 * e3d
        w_c_dot = wd_r + self.ky * (e2d * v_r + e2 * vd_r) + self.k2 * (vd_r * s3 + v_r * c3 * e3d)
        return np.stack([v_c, w_c], axis=-1), np.stack([v_c_dot, w_c_dot], axis=-1)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> VelocityGain:
        """Random gains for n robots and a random error point, for the form tests."""
        return cls(
            rng.uniform(0.5, 3, n), rng.uniform(0.5, 3, n), rng.uniform(0.5, 2, n),
            error_point=str(rng.choice(ERROR_POINTS)),
        )  # fmt: skip

    def pack(self, b: Builder, com_offset: float | np.ndarray) -> int:
        """Pack ``k1, k2, ky``, the error point ``dl`` and ``shift = dl - com_offset``."""
        dl = self.point_offset(com_offset)
        shift = np.asarray(dl) - np.asarray(com_offset)
        return b.params(self.k1, self.k2, self.ky, dl, shift)

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows)."""
        p = self.pack(b, com_offset)
        return law_emitters(b, p, _command, _command_rate)[0]

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, v_c_dot, w_c_dot)`` (4 rows)."""
        p = self.pack(b, com_offset)
        return law_emitters(b, p, _command, _command_rate)[1]

    def lyapunov(self, e: np.ndarray) -> np.ndarray:
        """``H(e)``, Eq. (15) (with ``1 - cos e3`` divided by ``ky``), shape (...,)."""
        return lyapunov(e, self.ky)

    def lyapunov_rate(self, e: np.ndarray, e_dot: np.ndarray) -> np.ndarray:
        """``H'`` for any error rate, Eq. (16)-(17), shape (...,)."""
        return lyapunov_rate(e, e_dot, self.ky)

    def lyapunov_rate_closed_loop(self, e: np.ndarray, V_r: np.ndarray) -> np.ndarray:
        """``H'`` of the closed kinematic loop, Eq. (18): ``-k1 e1^2 - (k2/ky) v_r sin^2 e3``."""
        e = np.asarray(e, dtype=float)
        return -self.k1 * e[..., 0] ** 2 - self.k2 / self.ky * V_r[..., 0] * np.sin(e[..., 2]) ** 2


# ---------------------------------------------------------------------- compiled form
# Rows of VelocityGain.pack: k1, k2, ky, dl, shift.
@kernel
def _command(W, j, q, ref, p, out):
    """``command`` of robot j, Eq. (14)."""
    e1, e2, _, _, c3, s3 = position_error_kernel(W, j, q, ref, W[p + 4, j])
    v_r, w_r = W[ref + 5, j], W[ref + 6, j]
    W[out, j] = W[p, j] * e1 + v_r * c3  # Eq. (14)
    W[out + 1, j] = w_r + W[p + 2, j] * e2 * v_r + W[p + 1, j] * v_r * s3  # Eq. (14)


@kernel
def _command_rate(W, j, q, V, ref, p, out):
    """``command_rate`` of robot j: Eq. (14) and its derivative along Eq. (13)."""
    e1, e2, _, _, c3, s3 = position_error_kernel(W, j, q, ref, W[p + 4, j])
    k1, k2, ky, dl = W[p, j], W[p + 1, j], W[p + 2, j], W[p + 3, j]
    v_r, w_r, vd_r, wd_r = W[ref + 5, j], W[ref + 6, j], W[ref + 7, j], W[ref + 8, j]
    e1d, e2d, e3d = error_rate_kernel(e1, e2, c3, s3, W[V, j], W[V + 1, j], v_r, w_r, dl)
    W[out, j] = k1 * e1 + v_r * c3  # Eq. (14)
    W[out + 1, j] = w_r + ky * e2 * v_r + k2 * v_r * s3  # Eq. (14)
    W[out + 2, j] = k1 * e1d + vd_r * c3 - v_r * s3 * e3d
    W[out + 3, j] = wd_r + ky * (e2d * v_r + e2 * vd_r) + k2 * (vd_r * s3 + v_r * c3 * e3d)
