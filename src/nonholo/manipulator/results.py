"""Results of a mobile-manipulator run: recorded arrays, derived quantities, metrics, files.

The sibling of :class:`nonholo.SimResult` with the same conventions: arrays of shape (T, ...)
for one robot and (N, T, ...) for a batch, derived quantities computed on first access,
``save()`` writing ``result.npz``, ``timeseries.csv`` and ``metrics.json`` atomically. Beyond
the platform's arrays (``q`` = the platform pose (x, y, theta), ``V`` = (v, w)), result.npz
holds ``joints``, ``joint_rates``, ``ee`` (end-effector position), ``ee_ref``, ``ee_error``,
``manipulability`` and ``arm_points`` (world points of the mount, every joint and the end
effector, shape ([N,] T, n + 2, 3), which ``nonholo animate`` draws), and, as JSON text
(0-d string arrays, loadable without pickle), ``platform`` (the platform's parameters, as
:class:`nonholo.SimResult` writes them) and ``arm`` (the arm, mount and gravity,
:func:`nonholo.engines.mujoco_arm.arm_definition`) from which
:func:`nonholo.engines.mujoco_render.render_result` rebuilds the robot.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from nonholo.analysis.metrics import tracking_metrics
from nonholo.results import _jsonable, atomic_write_bytes, atomic_write_text, present_arrays
from nonholo.tracking import tracking_error

__all__ = ["NPZ_FIELDS", "ManipulatorResult"]

#: Arrays written to result.npz, in this order (``q_r`` and ``e`` only with a platform cart).
NPZ_FIELDS = (
    "t",
    "q",
    "V",
    "joints",
    "joint_rates",
    "V_c",
    "tau",
    "z",
    "ee",
    "ee_ref",
    "ee_error",
    "manipulability",
    "arm_points",
    "constraint_residual",
    "energy",
    "q_r",
    "e",
    "platform",
    "arm",
    # the platform's geometry, so that a saved run is drawn to scale (nonholo.viz.animate)
    "com_offset",
    "half_track",
    "wheel_radius",
    # a sampled controller's (sensor noise or delay): what reached the plant, what it saw
    "tau_delivered",
    "q_measured",
    "nu_measured",
)


@dataclass(frozen=True, eq=False)
class ManipulatorResult:
    """Output of a closed-loop mobile-manipulator run (:func:`nonholo.simulate`).

    Attributes
    ----------
    t : ndarray, shape (T,)
    q_full : ndarray, shape ([N,] T, 3 + n)
        Generalised coordinates (x, y, theta, joint angles).
    nu : ndarray, shape ([N,] T, 2 + n)
        Reduced velocities (v, w, joint rates).
    V_c : ndarray, shape ([N,] T, 2 + n)
        What the controller steers towards (see its ``output``).
    tau : ndarray, shape ([N,] T, 2 + n)
        Commanded wheel then joint torques at the output times.
    z : ndarray, shape ([N,] T, n_states)
    plant, controller, reference :
        What was simulated.
    info : dict
    tau_delivered : ndarray, shape ([N,] T, 2 + n), optional
        Under sensor noise or a delay: the torques the plant received (the held command,
        ``delay`` late; zeros before the first arrives).
    q_measured, nu_measured : ndarray, shape ([N,] T, 3 + n) and ([N,] T, 2 + n), optional
        Under sensor noise or a delay: the measurement the held command came from.
    """

    t: np.ndarray
    q_full: np.ndarray
    nu: np.ndarray
    V_c: np.ndarray
    tau: np.ndarray
    z: np.ndarray
    plant: Any
    controller: Any
    reference: Any
    info: dict[str, Any] = field(default_factory=dict)
    tau_delivered: np.ndarray | None = None
    q_measured: np.ndarray | None = None
    nu_measured: np.ndarray | None = None

    @classmethod
    def from_arrays(
        cls,
        t: np.ndarray,
        X: np.ndarray,
        U: np.ndarray,
        *,
        plant: Any,
        controller: Any,
        reference: Any,
        info: dict[str, Any],
        seen: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> ManipulatorResult:
        """Split the packed state ``(q, nu, z)`` and control ``(tau, V_c, z_dot)``.

        ``seen``: a sampled controller's delivered torques and measurement ``(q, nu)``.
        """
        nq, nn = plant.n_q, plant.n_nu
        extras = {}
        if seen is not None:
            D, Y = seen
            extras = {"tau_delivered": D, "q_measured": Y[..., :nq], "nu_measured": Y[..., nq:]}
        return cls(
            t=t,
            q_full=X[..., :nq],
            nu=X[..., nq : nq + nn],
            V_c=U[..., nn : 2 * nn],
            tau=U[..., :nn],
            z=X[..., nq + nn :],
            plant=plant,
            controller=controller,
            reference=reference,
            info=info,
            **extras,
        )

    @property
    def batched(self) -> bool:
        """True if the result holds a batch of robots (leading axis N)."""
        return self.q_full.ndim == 3

    @property
    def com_offset(self) -> float:
        """The platform's ``d`` (m)."""
        return self.plant.com_offset

    @property
    def half_track(self) -> float | np.ndarray:
        """The platform's half track R (m), or (N,) per robot."""
        return self.plant.platform.params.half_track

    @property
    def wheel_radius(self) -> float | np.ndarray:
        """The platform's wheel radius rho (m), or (N,) per robot."""
        return self.plant.platform.params.wheel_radius

    @property
    def q(self) -> np.ndarray:
        """Platform pose (x, y, theta), ([N,] T, 3)."""
        return self.q_full[..., :3]

    @property
    def V(self) -> np.ndarray:
        """Platform velocity (v, w), ([N,] T, 2)."""
        return self.nu[..., :2]

    @property
    def joints(self) -> np.ndarray:
        """Joint angles (rad), ([N,] T, n)."""
        return self.q_full[..., 3:]

    @property
    def joint_rates(self) -> np.ndarray:
        """Joint rates (rad/s), ([N,] T, n)."""
        return self.nu[..., 2:]

    @cached_property
    def _sample(self) -> Any:
        return self.reference.sample(self.t, self.com_offset)

    @cached_property
    def ee(self) -> np.ndarray:
        """End-effector position (m), ([N,] T, 3)."""
        return self.plant.ee_position(self.q_full)

    @cached_property
    def ee_ref(self) -> np.ndarray:
        """Reference end-effector position (m), (T, 3)."""
        return self._sample.ee.p

    @cached_property
    def ee_error(self) -> np.ndarray:
        """End-effector position error on the task coordinates, ``|p_d - p_E|`` (m), ([N,] T)."""
        k = self.plant.task_dim
        return np.linalg.norm(self.ee_ref[..., :k] - self.ee[..., :k], axis=-1)

    @cached_property
    def manipulability(self) -> np.ndarray:
        """The arm's manipulability measure over time, ([N,] T) (whole-body if the arm alone
        cannot span the task)."""
        whole = self.plant.n_joints < self.plant.task_dim
        return self.plant.manipulability(self.q_full, whole_body=whole)

    @cached_property
    def arm_points(self) -> np.ndarray:
        """World points of the mount, each joint and the end effector, ([N,] T, n + 2, 3)."""
        return self.plant.arm_points(self.q_full)

    @cached_property
    def constraint_residual(self) -> np.ndarray:
        """``A(q) q_dot`` (m/s), ([N,] T): zero up to rounding in the reduced formulation."""
        return self.plant.constraint_residual(
            self.q_full, self.plant.kinematics(self.q_full, self.nu)
        )

    @cached_property
    def energy(self) -> np.ndarray:
        """Mechanical energy, kinetic plus gravitational (J), ([N,] T)."""
        return self.plant.energy(self.q_full, self.nu)

    @cached_property
    def q_r(self) -> np.ndarray | None:
        """The platform's reference cart pose (T, 3), if the reference has one."""
        base = self._sample.base
        return None if base is None else base.q_r

    @cached_property
    def e(self) -> np.ndarray | None:
        """Platform tracking error of Eq. (12) at the axle midpoints, ([N,] T, 3), if any."""
        if self.q_r is None:
            return None
        return tracking_error(self.q, self.q_r, self.com_offset, 0.0)

    @cached_property
    def platform(self) -> str:
        """The platform's model and parameters as JSON text (as :attr:`nonholo.SimResult.platform`)."""
        p = self.plant.platform
        return json.dumps({"model": p.model, **p.params.as_dict()})

    @cached_property
    def arm(self) -> str:
        """The arm, its mount and gravity as JSON text (for replaying the saved run in 3-D)."""
        from nonholo.engines.mujoco_arm import arm_definition

        return arm_definition(self.plant)

    @cached_property
    def joint_limit_violation(self) -> np.ndarray:
        """How far each joint went beyond its limits (rad, >= 0), ([N,] T, n)."""
        lim = self.plant.arm.joint_limits
        return np.maximum(lim[:, 0] - self.joints, 0.0) + np.maximum(self.joints - lim[:, 1], 0.0)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """End-effector and platform metrics (floats; arrays of shape (N,) for a batch).

        ``ee_rms_error``, ``ee_max_error``, ``ee_final_error`` and ``ee_rms_error_second_half``
        (over the run's second half, after the transient) (m) of :attr:`ee_error`;
        ``min_manipulability``; ``peak_torque``, ``rms_torque`` (N m, wheels and joints);
        ``max_joint_limit_violation`` (rad) with ``joint_limits_respected`` and, when violated,
        ``first_joint_limit_violation_time`` (s); with a platform cart, the platform's
        :func:`~nonholo.analysis.tracking_metrics` prefixed ``base_``.
        """
        err = self.ee_error
        half = 0.5 * (self.t[0] + self.t[-1])
        viol = self.joint_limit_violation.max(axis=-1)
        out: dict[str, Any] = {
            "ee_rms_error": np.sqrt(np.mean(err**2, axis=-1)),
            "ee_max_error": np.max(err, axis=-1),
            "ee_final_error": err[..., -1],
            # after the transient from the initial error: what the loops do in steady tracking
            "ee_rms_error_second_half": np.sqrt(np.mean(err[..., self.t >= half] ** 2, axis=-1)),
            "min_manipulability": np.min(self.manipulability, axis=-1),
            "peak_torque": np.max(np.abs(self.tau), axis=(-2, -1)),
            "rms_torque": np.sqrt(np.mean(self.tau**2, axis=(-2, -1))),
            "max_joint_limit_violation": np.max(viol, axis=-1),
            "max_constraint_residual": np.max(np.abs(self.constraint_residual), axis=-1),
        }
        out = {k: (float(v) if np.ndim(v) == 0 else v) for k, v in out.items()}
        respected = np.asarray(out["max_joint_limit_violation"]) == 0
        out["joint_limits_respected"] = bool(respected) if respected.ndim == 0 else respected
        if not np.all(respected):
            first = np.where(viol > 0, self.t, np.inf).min(axis=-1)
            out["first_joint_limit_violation_time"] = float(first) if np.ndim(first) == 0 else first
        if self.e is not None:
            base = tracking_metrics(self.t, self.e)
            out.update({f"base_{k}": v for k, v in base.items()})
        return out

    # ------------------------------------------------------------------ files
    def arrays(self) -> dict[str, np.ndarray]:
        """Every array of :data:`NPZ_FIELDS` that this run has."""
        return present_arrays(self, NPZ_FIELDS)

    def timeseries_csv(self) -> str:
        """The main time series as CSV text (a ``robot`` column for batches)."""
        n = self.plant.n_joints
        cols: list[tuple[str, np.ndarray]] = []
        cols += [(lab, self.q[..., i]) for i, lab in enumerate(("x", "y", "theta"))]
        cols += [(lab, self.V[..., i]) for i, lab in enumerate(("v", "w"))]
        cols += [(f"q{i + 1}", self.joints[..., i]) for i in range(n)]
        cols += [(f"qd{i + 1}", self.joint_rates[..., i]) for i in range(n)]
        cols += [(lab, self.tau[..., i]) for i, lab in enumerate(("tau1", "tau2"))]
        cols += [(f"tau_arm{i + 1}", self.tau[..., 2 + i]) for i in range(n)]
        cols += [(f"ee_{a}", self.ee[..., i]) for i, a in enumerate("xyz")]
        cols += [(f"ee_ref_{a}", self.ee_ref[..., i]) for i, a in enumerate("xyz")]
        cols += [("ee_error", self.ee_error), ("manipulability", self.manipulability)]
        cols += [("energy", self.energy)]
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        rows = self.q.shape[0] if self.batched else 1
        writer.writerow((["robot"] if self.batched else []) + ["t"] + [c[0] for c in cols])
        for r in range(rows):
            block = [
                np.broadcast_to(
                    c[1][r] if (self.batched and c[1].ndim >= 2) else c[1], self.t.shape
                )
                for c in cols
            ]
            data = np.column_stack([self.t, *block])
            for row in data:
                writer.writerow(([r] if self.batched else []) + [f"{x:.10g}" for x in row])
        return buf.getvalue()

    def save(self, directory: str | os.PathLike[str]) -> dict[str, Path]:
        """Write ``result.npz``, ``timeseries.csv`` and ``metrics.json`` atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez_compressed(buf, **self.arrays())
        npz, text = buf.getvalue(), self.timeseries_csv()
        metrics = json.dumps(_jsonable(self.metrics), indent=2) + "\n"
        paths = {
            "npz": directory / "result.npz",
            "csv": directory / "timeseries.csv",
            "metrics": directory / "metrics.json",
        }
        atomic_write_bytes(paths["npz"], npz)
        atomic_write_text(paths["csv"], text)
        atomic_write_text(paths["metrics"], metrics)
        return paths

    def figures(self) -> dict[str, Any]:
        """The manipulator's plots (:func:`nonholo.manipulator.plots.plot_result`)."""
        from nonholo.manipulator.plots import plot_result

        return plot_result(self)
