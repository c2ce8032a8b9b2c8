"""The mobile manipulator as one more closed loop of the simulation core.

States per robot ``x = (q, nu, z)``: ``3 + n`` coordinates, ``2 + n`` reduced velocities, the
controller's ``n_states``. The controller's output ``u = (tau, V_c, z_dot)`` (``2 + n``,
``2 + n``, ``n_states``). :class:`ManipulatorLoop` gives :func:`nonholo.simulate`'s integrators
(the numpy ``simulate._rk4`` and the composed compiled loop) what they ask of a loop:
``control``, ``rate``, ``compiled_parts`` and the names of the state's and the output's columns.
The reference is the whole-body block of ``references.MM_REF_ROWS`` rows.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nonholo.kernels.builder import Builder, loop_parts
from nonholo.manipulator.model import MobileManipulator
from nonholo.manipulator.references import MM_REF_ROWS, WholeBodySample

__all__ = ["ManipulatorLoop"]


#: :meth:`ManipulatorLoop.control`'s last one-robot evaluation: ``{key: (controller, u)}``.
_LAST_CONTROL: dict[tuple[Any, ...], tuple[Any, np.ndarray]] = {}


def _bytes(a: Any) -> bytes:
    """An array's shape and values as bytes (part of a memo key)."""
    arr = np.ascontiguousarray(a, dtype=float)
    return repr(arr.shape).encode() + arr.tobytes()


def _same_rows(a: MobileManipulator, b: MobileManipulator) -> bool:
    """Whether two models pack the same geometry rows (bit for bit): one block serves both."""
    if a.n_joints != b.n_joints:
        return False
    rows = []
    for m in (a, b):
        sub = Builder(1, 0)
        m.pack(sub)
        rows.append(np.array([float(np.ravel(v)[0]) for _, v in sub.param_rows]))
    return rows[0].shape == rows[1].shape and bool(np.array_equal(rows[0], rows[1]))


class ManipulatorLoop:
    """MobileManipulator + whole-body torque controller on ``x = (q, nu, z)``."""

    ref_rows = MM_REF_ROWS

    def __init__(self, plant: Any, controller: Any) -> None:
        self.plant, self.controller = plant, controller
        self.nq, self.nn = plant.n_q, plant.n_nu
        self.nz = int(controller.n_states)
        self.nx = self.nq + self.nn + self.nz
        self.nu = 2 * self.nn + self.nz
        self.zdot_row = 2 * self.nn
        self.n_inputs = self.nn  # wheel and joint torques reach the plant
        self.n_measured = self.nq + self.nn  # what a sampled controller sees: q and nu

    def control(self, t: float, x: np.ndarray, ref: WholeBodySample) -> np.ndarray:
        """The controller's output ``u = (tau, V_c, z_dot)`` at ``(t, x)``, (N, nu).

        A frozen controller's output is a function of its arguments: the last one-robot
        evaluation is kept by the controller's identity and the arguments' values, so that
        the check a run makes before its compiled loop (the numpy law once at the initial
        state: several ms) is not paid again when the same scenario runs again.
        """
        key = None
        if x.shape[0] == 1:
            parts = [ref.ee.p, ref.ee.p_dot, ref.ee.p_ddot, x]
            if ref.base is not None:
                parts += [ref.base.q_r, ref.base.V_r, ref.base.dV_r]
            key = (id(self.controller), float(t), b"".join(_bytes(a) for a in parts))
            hit = _LAST_CONTROL.get(key)
            if hit is not None and hit[0] is self.controller:
                return hit[1].copy()
        nq, nn = self.nq, self.nn
        out = self.controller.output(t, x[:, :nq], x[:, nq : nq + nn], x[:, nq + nn :], ref)
        u = np.empty((x.shape[0], self.nu))
        u[:, :nn] = out.tau
        u[:, nn : 2 * nn] = out.V_c
        u[:, 2 * nn :] = out.z_dot
        if key is not None:
            _LAST_CONTROL.clear()
            _LAST_CONTROL[key] = (self.controller, u.copy())
        return u

    def rate(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        nq, nn = self.nq, self.nn
        q, nu = x[:, :nq], x[:, nq : nq + nn]
        tau = self.plant.applied_torque(t, q, nu, u[:, :nn])
        out = np.empty_like(x)
        out[:, :nq] = self.plant.kinematics(q, nu)
        out[:, nq : nq + nn] = self.plant.forward_dynamics(q, nu, tau)
        out[:, nq + nn :] = u[:, 2 * nn :]
        return out

    def names(self) -> tuple[list[str], list[str]]:
        """Column names of the state and of the controller output (for failure messages)."""
        return (
            ["q"] * self.nq + ["nu"] * self.nn + ["z"] * self.nz,
            ["tau"] * self.nn + ["V_c"] * self.nn + ["z_dot"] * self.nz,
        )

    def compiled_parts(self) -> tuple[Any, Any]:
        """``(make_rate, make_control)`` for :func:`nonholo.kernels.compose.compose`.

        The plant's forms share one block of frames (``MobileManipulator.share_frames``), and
        so do the controller model's; one block for both when the controller's model packs
        the plant's rows (its exact model): the frames are then computed once a stage.
        """
        make_rate, make_control = loop_parts(
            self.plant,
            ("compile_rate", "kinematics", "forward_dynamics"),
            self.controller,
            ("compile_output", "output"),
        )
        plant, model = self.plant, getattr(self.controller, "model", None)
        if not isinstance(plant, MobileManipulator):  # a batch: each robot's forms their own
            return make_rate, make_control
        if not isinstance(model, MobileManipulator):
            model = None

        def make_shared_rate(b: Any) -> Any:
            if model is None or model is plant:
                plant.share_frames(b, plant=True)
            elif _same_rows(plant, model):
                plant.share_frames(b, model, plant=True)
            else:
                plant.share_frames(b, plant=True)
                model.share_frames(b)
            return make_rate(b)

        return make_shared_rate, make_control

    def reference_table(self, reference: Any, dt: float, n_steps: int) -> np.ndarray:
        """The whole-body block on the half-step grid, shape (1, 2 n_steps + 1, MM_REF_ROWS).

        Kept with the platform's tables (``simulate._REF_TABLES``) by the
        reference's identity, the platform's offset and the grid: a run again with the same
        reference (a scenario run twice, a benchmark) does not sample it again.
        """
        from nonholo.simulate import _REF_TABLES, _half_step_times, _reference_table

        d = self.plant.com_offset
        what = ("manipulator", np.asarray(d, float).tobytes(), float(dt), n_steps)
        table = _REF_TABLES.get((reference,), what)
        if table is not None:
            return table
        t = _half_step_times(n_steps, dt, reference.duration)
        table = np.zeros((1, t.size, MM_REF_ROWS))
        if reference.base is not None:
            table[:, :, :9] = _reference_table(reference.base, d, dt, n_steps, 1)[0][:1]
        ee = reference.end_effector.sample(t)
        table[0, :, 9:12], table[0, :, 12:15], table[0, :, 15:18] = ee.p, ee.p_dot, ee.p_ddot
        _REF_TABLES.put((reference,), what, table)
        return table

    def label(self, n: int) -> str:
        """The loop as the "compiling ..." notice names it."""
        robots = "one robot" if n == 1 else "a batch"
        return (
            f"the loop {type(self.plant).__name__} + {type(self.controller).__name__} ({robots})"
        )
