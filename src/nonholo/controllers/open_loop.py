"""Open-loop inputs: constant wheel torques or a constant velocity command.

They ignore the reference; they exist to test the plants against analytic solutions (constant V
gives a circular arc; zero torque conserves energy) and to probe a plant by hand.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nonholo._validation import check_vector
from nonholo.controllers.base import KinematicController, TorqueController, TorqueOutput
from nonholo.kernels.builder import Builder, copy2
from nonholo.kernels.jit import kernel
from nonholo.references.base import RefSample

__all__ = ["ConstantTorque", "ConstantVelocity"]


@dataclass(frozen=True, eq=False)
class ConstantTorque(TorqueController):
    """Constant wheel torques ``tau`` (N m), shape (2,) or (N, 2)."""

    tau: tuple[float, float] | np.ndarray = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tau", check_vector("tau", self.tau, 2))

    @property
    def batch_size(self) -> int | None:
        """N for per-robot torques of shape (N, 2), else None."""
        return int(self.tau.shape[0]) if self.tau.ndim == 2 else None

    def output(
        self, t: float, q: np.ndarray, V: np.ndarray, z: np.ndarray, ref: RefSample
    ) -> TorqueOutput:
        """The constant torques; ``V_c`` is the measured ``V``."""
        V = np.asarray(V, dtype=float)
        tau = np.broadcast_to(self.tau, V.shape).copy()
        return TorqueOutput(tau, V, np.zeros((*V.shape[:-1], 0)))

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> ConstantTorque:
        """Random per-robot torques for n robots, for the form tests."""
        return cls(rng.uniform(-5, 5, (n, 2)))

    def compile_output(self, b: Builder) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`output`: ``emit(t, x, ref, out)`` writes ``tau, V_c = V``."""
        p = b.params(self.tau[..., 0], self.tau[..., 1])

        def emit(t: str, x: int, ref: int, out: int) -> None:
            b.call(copy2, p, out)  # the constant torques
            b.call(copy2, x + 3, out + 2)  # V_c is the measured V

        return emit


@dataclass(frozen=True, eq=False)
class ConstantVelocity(KinematicController):
    """Constant velocity command ``V = (v, w)`` (m/s, rad/s), shape (2,) or (N, 2)."""

    V: tuple[float, float] | np.ndarray = (1.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "V", check_vector("V", self.V, 2))

    @property
    def batch_size(self) -> int | None:
        """N for per-robot commands of shape (N, 2), else None."""
        return int(self.V.shape[0]) if self.V.ndim == 2 else None

    def command(
        self, t: float, q: np.ndarray, ref: RefSample, com_offset: float | np.ndarray
    ) -> np.ndarray:
        """The constant command, broadcast to the batch of ``q``."""
        return np.broadcast_to(self.V, (*np.shape(q)[:-1], 2)).copy()

    def command_rate(
        self,
        t: float,
        q: np.ndarray,
        V: np.ndarray,
        ref: RefSample,
        com_offset: float | np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The constant command and a zero rate."""
        V_c = self.command(t, q, ref, com_offset)
        return V_c, np.zeros_like(V_c)

    # ------------------------------------------------------------------ compiled form
    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> ConstantVelocity:
        """Random per-robot commands for n robots, for the form tests."""
        return cls(rng.uniform(-2, 2, (n, 2)))

    def compile_command(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int], None]:
        """Compiled twin of :meth:`command`: ``emit(t, q, ref, out)`` writes ``V_c`` (2 rows)."""
        p = b.params(self.V[..., 0], self.V[..., 1])

        def emit(t: str, q: int, ref: int, out: int) -> None:
            b.call(copy2, p, out)

        return emit

    def compile_command_rate(
        self, b: Builder, com_offset: float | np.ndarray
    ) -> Callable[[str, int, int, int, int], None]:
        """Compiled twin of :meth:`command_rate`: ``emit(t, q, V, ref, out)`` writes
        ``(v_c, w_c, 0, 0)`` (4 rows)."""
        p = b.params(self.V[..., 0], self.V[..., 1])

        def emit(t: str, q: int, V: int, ref: int, out: int) -> None:
            b.call(_constant_rate, p, out)

        return emit


# ---------------------------------------------------------------------- compiled form
@kernel
def _constant_rate(W, j, p, out):
    """``command_rate`` of robot j: the constant command (rows ``p, p + 1``) and a zero rate."""
    W[out, j], W[out + 1, j] = W[p, j], W[p + 1, j]
    W[out + 2, j], W[out + 3, j] = 0.0, 0.0
