"""Simulation results: the recorded arrays, derived quantities, metrics and files.

One result type, :class:`SimResult`, for every plant :func:`nonholo.simulate` runs: the
platforms and the mobile manipulator (whose arm fields, ``joints``, ``ee``, ``ee_error``,
``manipulability``, ``arm_points``, ..., are None without an arm). Arrays have shape (T, ...)
for one robot and (N, T, ...) for a batch of N robots. Derived quantities (errors, Lyapunov
function, multiplier, energy, end-effector quantities, metrics) are computed on first access
from the recorded state, so a large batch pays only for what it reads.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from dataclasses import InitVar, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from nonholo.analysis.metrics import min_clearance, tracking_metrics
from nonholo.controllers.base import KinematicController
from nonholo.models.platform import Platform
from nonholo.references.base import RefSample, sample_for
from nonholo.tracking import error_rate, lyapunov, lyapunov_rate, tracking_error

__all__ = ["NPZ_FIELDS", "SimResult", "atomic_write_bytes", "atomic_write_text"]

#: Arrays written to result.npz, in this order (those a run does not have are left out: the
#: arm's only with an arm, ``tau`` only for a dynamic plant, ...).
NPZ_FIELDS = (
    "t",
    "q",
    "V",
    "joints",
    "joint_rates",
    "V_c",
    "tau",
    "z",
    "q_r",
    "V_r",
    "dV_r",
    "e",
    "H",
    "H_dot",
    "lam",
    "constraint_residual",
    "energy",
    # the arm: the end effector, its reference and error, the manipulability, and the world
    # points of the mount, every joint and the end effector, ([N,] T, n + 2, 3), which
    # ``nonholo animate`` draws
    "ee",
    "ee_ref",
    "ee_error",
    "manipulability",
    "arm_points",
    "platform",
    # the arm, its mount and gravity as JSON (nonholo.engines.mujoco_arm.arm_definition), from
    # which the robot is rebuilt (manipulator_from_definition, engines.mujoco_render.render_result)
    "arm",
    # the plant's geometry, so that a saved run can be drawn (nonholo.viz.animate)
    "com_offset",
    "half_track",
    "wheel_radius",
    # the scenario's circular obstacles (x, y, radius), when it has any
    "obstacles",
)


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once at import: os.umask can only be read by setting it


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (no half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file a normal mode
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def present_arrays(result: Any, fields: tuple[str, ...] | list[str]) -> dict[str, np.ndarray]:
    """``{name: array}`` for the attributes ``fields`` of ``result`` that are not None."""
    values = ((name, getattr(result, name)) for name in fields)
    return {name: np.asarray(value) for name, value in values if value is not None}


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None  # JSON has no inf: a settling time that was never reached is null
    return value


@dataclass(frozen=True, eq=False)
class SimResult:
    """Output of :func:`nonholo.simulate`.

    One type for every plant: a platform's run, and a mobile manipulator's, whose arm fields
    and properties (:attr:`joints`, :attr:`joint_rates`, :attr:`ee`, :attr:`ee_ref`,
    :attr:`ee_error`, :attr:`manipulability`, :attr:`arm_points`, :attr:`arm`) are None for a
    platform (:attr:`has_arm` tells which).

    Attributes
    ----------
    t : ndarray, shape (T,)
        Output times (s).
    q : ndarray, shape ([N,] T, 3)
        Poses of the tracked point (with an arm: the platform's pose).
    V : ndarray, shape ([N,] T, 2)
        Velocities (v, w); for a kinematic plant, the commanded ones.
    V_c : ndarray, shape ([N,] T, 2) or ([N,] T, 2 + n)
        Velocity command of the kinematic law (with an arm: what the controller steers the
        reduced velocities towards, see its ``output``).
    tau : ndarray or None, shape ([N,] T, 2) or ([N,] T, 2 + n)
        Wheel (then, with an arm, joint) torques commanded by the controller at t_k (None for
        a kinematic plant): held over [t_k, t_k+1) with a ``control_period``; without a plant
        term they are also the applied ones (a disturbance adds to them at the wheels; see
        :attr:`tau_applied`).
    z : ndarray, shape ([N,] T, n_states)
        Controller state.
    plant, controller, reference :
        What was simulated.
    info : dict
        Integrator settings and the run's choices (for reports).
    tau_delivered : ndarray or None, shape ([N,] T, 2)
        With a transport delay or sensor noise (a sampled controller): the command that had
        reached the plant at each output time (the torque computed ``delay`` earlier, zero
        before the first arrived). None otherwise: the plant got ``tau``.
    q_measured, V_measured : ndarray or None, shapes ([N,] T, 3) and ([N,] T, 2)
        With a sampled controller: the (noisy) measurement the held command came from. None
        otherwise (the controller saw the state).
    joints, joint_rates : ndarray or None, shape ([N,] T, n)
        The arm's joint angles (rad) and rates (rad/s); None without an arm.
    q_full, nu : ndarray, shapes ([N,] T, 3 + n) and ([N,] T, 2 + n), init only
        A mobile manipulator's generalised coordinates (x, y, theta, joint angles) and reduced
        velocities (v, w, joint rates), given instead of ``q``, ``V``, ``joints`` and
        ``joint_rates`` (:meth:`from_arrays`); read back as attributes for any result (for a
        platform, ``q`` and ``V``).
    """

    t: np.ndarray
    # Defaults only so that a manipulator's run can be given by q_full and nu instead of q, V,
    # joints and joint_rates; __post_init__ says which are missing.
    q: np.ndarray = None  # type: ignore[assignment]
    V: np.ndarray = None  # type: ignore[assignment]
    V_c: np.ndarray = None  # type: ignore[assignment]
    tau: np.ndarray | None = None
    z: np.ndarray = None  # type: ignore[assignment]
    plant: Any = None
    controller: Any = None
    reference: Any = None
    info: dict[str, Any] = field(default_factory=dict)
    tau_delivered: np.ndarray | None = None
    q_measured: np.ndarray | None = None
    V_measured: np.ndarray | None = None
    joints: np.ndarray | None = None
    joint_rates: np.ndarray | None = None
    q_full: InitVar[np.ndarray | None] = None
    nu: InitVar[np.ndarray | None] = None

    def __post_init__(self, q_full: np.ndarray | None, nu: np.ndarray | None) -> None:
        put = object.__setattr__  # frozen: the split is set once, here
        if (q_full is None) != (nu is None):
            raise TypeError("SimResult: q_full and nu go together (a manipulator's state)")
        if q_full is not None:
            put(self, "q", q_full[..., :3])
            put(self, "V", nu[..., :2])
            put(self, "joints", q_full[..., 3:])
            put(self, "joint_rates", nu[..., 2:])
        elif self.joints is not None:
            q_full = np.concatenate([self.q, self.joints], axis=-1)
            nu = np.concatenate([self.V, self.joint_rates], axis=-1)
        else:
            q_full, nu = self.q, self.V
        missing = [
            k for k in ("q", "V", "V_c", "z", "plant", "reference") if getattr(self, k) is None
        ]
        if missing:
            raise TypeError(f"SimResult: missing {', '.join(missing)} (or q_full and nu)")
        put(self, "q_full", q_full)
        put(self, "nu", nu)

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
    ) -> SimResult:
        """A mobile manipulator's result from its packed recording.

        ``X`` holds ``(q, nu, z)`` and ``U`` holds ``(tau, V_c, z_dot)`` at the output times,
        ([N,] T, ...), as :class:`~nonholo.manipulator.loop.ManipulatorLoop` packs them.
        ``seen``: a sampled controller's delivered torques and measurement ``(q, nu)``, kept
        as :attr:`tau_delivered`, :attr:`q_measured` (3 + n) and :attr:`V_measured` (2 + n).
        """
        nq, nn = plant.n_q, plant.n_nu
        extras = {}
        if seen is not None:
            D, Y = seen
            extras = {"tau_delivered": D, "q_measured": Y[..., :nq], "V_measured": Y[..., nq:]}
        return cls(
            t=t,
            V_c=U[..., nn : 2 * nn],
            tau=U[..., :nn],
            z=X[..., nq + nn :],
            plant=plant,
            controller=controller,
            reference=reference,
            info=info,
            q_full=X[..., :nq],
            nu=X[..., nq : nq + nn],
            **extras,
        )

    @property
    def has_arm(self) -> bool:
        """True for a mobile manipulator's run (the arm fields are set)."""
        return self.joints is not None

    @property
    def batched(self) -> bool:
        """True if the result holds a batch of robots (leading axis N)."""
        return self.q.ndim == 3

    @property
    def obstacles(self) -> np.ndarray | None:
        """Circular obstacles ``(x, y, radius)`` of the run, (n, 3); None without any."""
        obs = self.info.get("obstacles")
        return np.asarray(obs, dtype=float).reshape(-1, 3) if obs is not None and len(obs) else None

    @property
    def com_offset(self) -> float | np.ndarray:
        """The plant's tracked-point offset (m): a float, or (N,) per robot."""
        return self.plant.com_offset

    @property
    def _base(self) -> Any:
        """The wheeled platform: the plant itself, or a manipulator's platform."""
        return self.plant.platform if self.has_arm else self.plant

    @property
    def half_track(self) -> float | np.ndarray | None:
        """The plant's half track R (m), or (N,) per robot; None for a kinematic plant."""
        params = getattr(self._base, "params", None)
        return None if params is None else params.half_track

    @property
    def wheel_radius(self) -> float | np.ndarray | None:
        """The plant's wheel radius rho (m), or (N,) per robot; None for a kinematic plant."""
        params = getattr(self._base, "params", None)
        return None if params is None else params.wheel_radius

    # Derived quantities are computed time-major, (T, N, ...), so that per-robot parameters of
    # shape (N,) broadcast against the robot axis; results are returned as (N, T, ...).
    def _tm(self, a: np.ndarray) -> np.ndarray:
        if not self.batched:
            return a
        return np.swapaxes(a, 0, 1) if a.ndim == 3 else a[:, None]

    def _back(self, a: np.ndarray) -> np.ndarray:
        return np.swapaxes(a, 0, 1) if self.batched else a

    @cached_property
    def _whole_body(self) -> Any:
        """A manipulator's reference sample (end effector, and the platform's cart if any)."""
        return self.reference.sample(self.t, self.plant.com_offset)

    @cached_property
    def _ref(self) -> RefSample | None:
        if self.has_arm:
            return self._whole_body.base
        return sample_for(self.reference, self.t, self.plant.com_offset)

    @cached_property
    def q_r(self) -> np.ndarray | None:
        """Reference pose at the output times: (T, 3), or (N, T, 3) for per-robot offsets.

        With an arm, the platform's reference cart; None if the reference has none.
        """
        if self._ref is None:
            return None
        q_r = self._ref.q_r
        return np.swapaxes(q_r, 0, 1) if q_r.ndim == 3 else q_r

    @cached_property
    def V_r(self) -> np.ndarray | None:
        """Reference velocity, shape (T, 2) (None for an arm's run without a reference cart)."""
        return None if self._ref is None else self._ref.V_r

    @cached_property
    def dV_r(self) -> np.ndarray | None:
        """Reference acceleration, shape (T, 2) (None for an arm's run without a cart)."""
        return None if self._ref is None else self._ref.dV_r

    @property
    def _law(self) -> KinematicController | None:
        if isinstance(self.controller, KinematicController):
            return self.controller
        return getattr(self.controller, "kinematic", None)

    @cached_property
    def e(self) -> np.ndarray | None:
        """Tracking error (12) between the axle midpoints, shape ([N,] T, 3).

        At ``com_offset = 0`` these are the paper's errors; otherwise they are the errors for
        which Eq. (13) and the proof hold (NOTES.md item 5), whatever the law used. With an
        arm, the platform's error to its reference cart; None without a cart.
        """
        if self.q_r is None:
            return None
        return self._back(
            tracking_error(self._tm(self.q), self._tm(self.q_r), self.com_offset, 0.0)
        )

    @cached_property
    def e_dot(self) -> np.ndarray | None:
        """Rate of :attr:`e` along the motion, Eq. (13), shape ([N,] T, 3) (None without e)."""
        if self.e is None:
            return None
        return self._back(error_rate(self._tm(self.e), self._tm(self.V), self._tm(self.V_r), 0.0))

    @cached_property
    def H(self) -> np.ndarray | None:
        """Lyapunov function (15) of :attr:`e` (the law's own if it has one), ([N,] T)."""
        if self.e is None:
            return None
        law, e = self._law, self._tm(self.e)
        out = law.lyapunov(e) if law is not None else None
        return self._back(lyapunov(e) if out is None else out)

    @cached_property
    def H_dot(self) -> np.ndarray | None:
        """Derivative of :attr:`H` along the motion, Eq. (16)-(17), ([N,] T)."""
        if self.e is None:
            return None
        law, e, e_dot = self._law, self._tm(self.e), self._tm(self.e_dot)
        out = law.lyapunov_rate(e, e_dot) if law is not None else None
        return self._back(lyapunov_rate(e, e_dot) if out is None else out)

    @cached_property
    def tau_applied(self) -> np.ndarray | None:
        """Torques the wheels actually received (N m), ([N,] T, 2); None for a kinematic plant.

        ``plant.applied_torque`` (actuator limits, disturbance) of the command that reached the
        plant (:attr:`tau_delivered` with a delay, else :attr:`tau`), at the output times.
        """
        if not isinstance(self.plant, Platform) or self.tau is None:
            return None
        sent = self.tau if self.tau_delivered is None else self.tau_delivered
        q, V, tau = self._tm(self.q), self._tm(self.V), self._tm(sent)
        t = self.t[:, None] if self.batched else self.t
        return self._back(self.plant.applied_torque(t, q, V, tau))

    @cached_property
    def tau_motor(self) -> np.ndarray | None:
        """Torques the motors produced (N m), ([N,] T, 2); None for a kinematic plant.

        With an actuator (``plant.actuator``, torque and speed limits) the limited command that
        reached the plant, before any disturbance adds to it; without one, :attr:`tau`. The
        torque metrics (``peak_torque``, ``rms_torque``) are of this torque: under saturation
        the motor never delivers more than its limit, whatever the controller asked for.
        """
        actuator = getattr(self.plant, "actuator", None)
        if actuator is None or not isinstance(self.plant, Platform) or self.tau is None:
            return self.tau
        sent = self.tau if self.tau_delivered is None else self.tau_delivered
        V, tau = self._tm(self.V), self._tm(sent)
        # robot-major and contiguous, as tau is: the metrics' sums then run in the same order
        # for a robot of a batch as for its single run, so a replay equals it bit for bit
        return np.ascontiguousarray(self._back(actuator(tau, self.plant.wheel_speeds(V))))

    @cached_property
    def lam(self) -> np.ndarray | None:
        """Constraint multiplier of Eq. (1) (N), ([N,] T); None for a kinematic plant."""
        if self.tau_applied is None:
            return None
        q, V, tau = self._tm(self.q), self._tm(self.V), self._tm(self.tau_applied)
        return self._back(self.plant.constraint_force(q, V, tau))

    @cached_property
    def constraint_residual(self) -> np.ndarray:
        """``A(q) q_dot`` (m/s), ([N,] T): zero up to rounding in the reduced formulation."""
        if self.has_arm:
            q_dot = self.plant.kinematics(self.q_full, self.nu)
            return self.plant.constraint_residual(self.q_full, q_dot)
        q, V = self._tm(self.q), self._tm(self.V)
        q_dot = self.plant.kinematics(q, V)
        th = q[..., 2]
        return self._back(
            -np.sin(th) * q_dot[..., 0]
            + np.cos(th) * q_dot[..., 1]
            - self.com_offset * q_dot[..., 2]
        )

    @cached_property
    def platform(self) -> str | None:
        """The plant's model and parameters as JSON text (None for a kinematic plant).

        Saved in ``result.npz`` (a 0-d string array, loadable without pickle) so that a
        saved run can be replayed on the same robot, e.g. by
        :func:`nonholo.engines.mujoco_render.render_result`. With an arm, its platform's.
        """
        base = self._base
        if not isinstance(base, Platform):
            return None
        return json.dumps({"model": base.model, **base.params.as_dict()})

    @cached_property
    def energy(self) -> np.ndarray | None:
        """Kinetic energy (J), ([N,] T); None for a kinematic plant.

        With an arm, the mechanical energy: kinetic plus gravitational.
        """
        if self.has_arm:
            return self.plant.energy(self.q_full, self.nu)
        if not isinstance(self.plant, Platform):
            return None
        return self._back(self.plant.kinetic_energy(self._tm(self.q), self._tm(self.V)))

    # ------------------------------------------------------------------ the arm
    @cached_property
    def ee(self) -> np.ndarray | None:
        """End-effector position (m), ([N,] T, 3); None without an arm."""
        return self.plant.ee_position(self.q_full) if self.has_arm else None

    @cached_property
    def ee_ref(self) -> np.ndarray | None:
        """Reference end-effector position (m), (T, 3); None without an arm."""
        return self._whole_body.ee.p if self.has_arm else None

    @cached_property
    def ee_error(self) -> np.ndarray | None:
        """End-effector position error on the task coordinates, ``|p_d - p_E|`` (m), ([N,] T).

        None without an arm.
        """
        if not self.has_arm:
            return None
        k = self.plant.task_dim
        return np.linalg.norm(self.ee_ref[..., :k] - self.ee[..., :k], axis=-1)

    @cached_property
    def manipulability(self) -> np.ndarray | None:
        """The arm's manipulability measure over time, ([N,] T) (whole-body if the arm alone
        cannot span the task); None without an arm."""
        if not self.has_arm:
            return None
        whole = self.plant.n_joints < self.plant.task_dim
        return self.plant.manipulability(self.q_full, whole_body=whole)

    @cached_property
    def arm_points(self) -> np.ndarray | None:
        """World points of the mount, each joint and the end effector, ([N,] T, n + 2, 3)."""
        return self.plant.arm_points(self.q_full) if self.has_arm else None

    @cached_property
    def arm(self) -> str | None:
        """The arm, its mount and gravity as JSON text (for replaying the saved run in 3-D).

        :func:`nonholo.engines.mujoco_arm.manipulator_from_definition` rebuilds the plant from it and
        :attr:`platform`; None without an arm, or for a batch of robots whose arms differ
        (each robot's own run holds its arm).
        """
        if not self.has_arm:
            return None
        from nonholo.engines.mujoco_arm import arm_definition

        robots = getattr(self.plant, "robots", None)  # a ManipulatorBatch
        if robots is not None:
            first = arm_definition(robots[0])
            return first if all(arm_definition(r) == first for r in robots[1:]) else None
        return arm_definition(self.plant)

    @cached_property
    def joint_limit_violation(self) -> np.ndarray | None:
        """How far each joint went beyond its limits (rad, >= 0), ([N,] T, n); None without
        an arm."""
        if not self.has_arm:
            return None
        if hasattr(self.plant, "robots"):  # a ManipulatorBatch: each robot's own limits
            lim = self.plant.joint_limits[:, None]  # (N, 1, n, 2) against (N, T, n)
        else:
            lim = self.plant.arm.joint_limits
        lo, hi = lim[..., 0], lim[..., 1]
        return np.maximum(lo - self.joints, 0.0) + np.maximum(self.joints - hi, 0.0)

    @cached_property
    def metrics(self) -> dict[str, Any]:
        """Tracking metrics (see :func:`nonholo.analysis.tracking_metrics`).

        The torque metrics are of :attr:`tau_motor` (the actuator-limited torque the motors
        delivered), which is :attr:`tau` for a plant without an actuator.

        For a path reference (:class:`~nonholo.references.PathReference`) also the lateral and
        heading errors to the path (:func:`nonholo.analysis.path_metrics`), prefixed ``path_``.
        With obstacles (``info["obstacles"]``, set by a scenario's ``[[obstacle]]`` tables),
        ``min_clearance`` (:func:`nonholo.analysis.metrics.min_clearance`).

        With an arm, :meth:`_arm_metrics` instead.
        """
        if self.has_arm:
            return self._arm_metrics()
        out = tracking_metrics(self.t, self.e, self.tau_motor)  # what the motors delivered
        if self.obstacles is not None:  # a scenario with [[obstacle]] tables
            out["min_clearance"] = min_clearance(self.q, self.obstacles)
        path = getattr(self.reference, "path", None)
        if path is not None:
            # A path follower is judged by its distance to the path, not by the nominal
            # cart's timing: add the Frenet errors (nonholo.analysis.path).
            from nonholo.analysis.path import path_metrics

            out.update({f"path_{k}": v for k, v in path_metrics(self, path).items()})
        return out

    def _arm_metrics(self) -> dict[str, Any]:
        """A mobile manipulator's metrics (floats; arrays of shape (N,) for a batch).

        ``ee_rms_error``, ``ee_max_error``, ``ee_final_error`` and ``ee_rms_error_second_half``
        (over the run's second half, after the transient) (m) of :attr:`ee_error`;
        ``min_manipulability``; ``peak_torque``, ``rms_torque`` (N m, wheels and joints);
        ``max_joint_limit_violation`` (rad) with ``joint_limits_respected`` and, when violated,
        ``first_joint_limit_violation_time`` (s); ``max_constraint_residual`` (m/s); with a
        platform cart, the platform's :func:`~nonholo.analysis.tracking_metrics` prefixed
        ``base_``.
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
        """Every array of :data:`NPZ_FIELDS` that this run has (None ones left out)."""
        return present_arrays(self, NPZ_FIELDS)

    def _series(self) -> list[tuple[str, np.ndarray]]:
        """The columns of the time series (``timeseries.csv``, :meth:`to_dataframe`), by name."""
        if self.has_arm:
            return self._arm_series()
        cols: list[tuple[str, np.ndarray]] = []
        names = {
            "q": ("x", "y", "theta"),
            "V": ("v", "w"),
            "V_c": ("v_c", "w_c"),
            "tau": ("tau1", "tau2"),
            "e": ("e1", "e2", "e3"),
        }
        for key, labels in names.items():
            arr = getattr(self, key)
            if arr is None:
                continue
            cols += [(lab, arr[..., i]) for i, lab in enumerate(labels)]
        for key, lab in (("q_r", ("x_r", "y_r", "theta_r")), ("V_r", ("v_r", "w_r"))):
            arr = getattr(self, key)
            cols += [(name, arr[..., i]) for i, name in enumerate(lab)]
        cols += [("H", self.H), ("H_dot", self.H_dot)]
        if self.energy is not None:
            cols += [("energy", self.energy)]
        return cols

    def _arm_series(self) -> list[tuple[str, np.ndarray]]:
        """A mobile manipulator's columns: platform pose and velocity, joints, torques, the
        end effector and its reference, its error, the manipulability and the energy."""
        n = self.joints.shape[-1]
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
        return [*cols, ("energy", self.energy)]

    def _series_block(self, r: int, cols: list[tuple[str, np.ndarray]]) -> list[np.ndarray]:
        """Robot ``r``'s values of each column, each of shape (T,)."""
        return [
            np.broadcast_to(c[1][r] if (self.batched and c[1].ndim >= 2) else c[1], self.t.shape)
            for c in cols
        ]

    def to_dataframe(self) -> Any:
        """The time series as a :class:`pandas.DataFrame` (needs pandas: the ``pandas`` extra).

        The columns are those of ``timeseries.csv`` (``t``, ``x``, ``y``, ``theta``, ``v``,
        ``w``, ``v_c``, ``w_c``, ``tau1``, ``tau2`` for a dynamic plant, ``e1``-``e3``,
        ``x_r``, ``y_r``, ``theta_r``, ``v_r``, ``w_r``, ``H``, ``H_dot``, ``energy`` for a
        dynamic plant), at full precision; a batch adds a leading integer ``robot`` column, one
        block of T rows per robot (long format, as in the CSV).

        Raises
        ------
        ImportError
            If pandas is not installed, saying how to install it.

        Examples
        --------
        >>> import nonholo as nh
        >>> res = nh.simulate(nh.KinematicPlatform(), nh.controllers.VelocityGain(),
        ...                   nh.references.Circle(), q0=(-1.0, -1.0, 0.0), t_final=1.0, dt=0.1)
        >>> df = res.to_dataframe()
        >>> list(df.columns[:4]), len(df)
        (['t', 'x', 'y', 'theta'], 11)
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError(
                "SimResult.to_dataframe needs pandas: pip install 'nonholo[pandas]' "
                "(from a checkout: pip install '.[pandas]')"
            ) from None
        cols = self._series()
        n = self.q.shape[0] if self.batched else 1
        data: dict[str, np.ndarray] = {}
        if self.batched:
            data["robot"] = np.repeat(np.arange(n), self.t.size)
        data["t"] = np.tile(self.t, n)
        blocks = [self._series_block(r, cols) for r in range(n)]
        for j, (name, _) in enumerate(cols):
            data[name] = np.concatenate([np.asarray(b[j], dtype=float) for b in blocks])
        return pd.DataFrame(data)

    def timeseries_csv(self) -> str:
        """The main time series as CSV text (a ``robot`` column for batches).

        Numbers with 10 significant digits (``%.10g``), formatted a block of rows at a time by
        one ``%`` of a repeated row format: several times faster than a csv writer's per-value
        formatting, so that writing a result takes about as long as simulating it.
        """
        cols = self._series()
        n = self.q.shape[0] if self.batched else 1
        header = (["robot"] if self.batched else []) + ["t"] + [c[0] for c in cols]
        row = ",".join((["%d"] if self.batched else []) + ["%.10g"] * (1 + len(cols))) + "\n"
        parts = [",".join(header) + "\n"]
        block = 4096  # rows a format call
        for r in range(n):
            data = np.column_stack([self.t, *self._series_block(r, cols)])
            if self.batched:
                data = np.column_stack([np.full(len(data), r), data])
            for lo in range(0, len(data), block):
                chunk = data[lo : lo + block]
                values = chunk.tolist()
                if self.batched:
                    for v in values:
                        v[0] = int(v[0])
                parts.append((row * len(chunk)) % tuple(x for v in values for x in v))
        return "".join(parts)

    def save(self, directory: str | os.PathLike[str]) -> dict[str, Path]:
        """Write ``result.npz``, ``timeseries.csv`` and ``metrics.json`` atomically.

        Returns
        -------
        dict
            File role to path.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, **self.arrays())  # uncompressed: zlib would take 30x longer than the run
        paths = {
            "npz": directory / "result.npz",
            "csv": directory / "timeseries.csv",
            "metrics": directory / "metrics.json",
        }
        atomic_write_bytes(paths["npz"], buf.getvalue())
        atomic_write_text(paths["csv"], self.timeseries_csv())
        atomic_write_text(paths["metrics"], json.dumps(_jsonable(self.metrics), indent=2) + "\n")
        return paths

    def figures(self, max_robots: int = 50) -> dict[str, Any]:
        """This run's figures by name (:func:`nonholo.viz.plots.plot_result`)."""
        from nonholo.viz.plots import plot_result

        return plot_result(self, max_robots)
