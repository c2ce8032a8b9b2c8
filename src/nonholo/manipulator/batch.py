r"""A batch of different mobile manipulators: per-robot parameters in one simulation.

:class:`ManipulatorBatch` holds N descriptions of one manipulator structure (the same plant
class, the same number and kind of joints, the same terms present) that differ in their
values: payload mass and inertia, link masses, inertias, lengths and centres of mass, wheel
and joint friction, platform mass and inertia, torque limits. It is a plant of
:func:`nonholo.simulate` like a single :class:`~nonholo.manipulator.MobileManipulator`; the
initial state then has one row per robot, robot ``i`` being ``robots[i]``.

States, inputs and outputs
    as for :class:`~nonholo.manipulator.MobileManipulator`, with a leading axis of N robots.
Parameters
    ``robots``: the N descriptions.

The two forms
    *numpy*: every method splits its arguments' leading axis by robot and asks robot ``i``'s
    own method of its row (kept as a batch of one, the shape a single run has), so robot
    ``i`` of the batch computes exactly what it computes alone.
    *compiled*: each ``compile_*`` method packs the rows robot 0's own compiled form packs,
    with each row a column of the N robots' values: the robots' forms are packed one by one
    into builders of one robot, which must lay out the same rows (the same structure), and
    robot 0's form, packed into the loop's builder, is then given those columns. So the
    compiled kernels are the single robot's, unchanged (``manipulator/_kernel.py``), reading
    robot ``j``'s parameters from column ``j`` as for the platform's per-robot
    :class:`~nonholo.models.PlatformParams`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.kernels.builder import Builder, NotCompilable
from nonholo.manipulator.model import MobileManipulator

__all__ = ["ManipulatorBatch"]

#: Fields whose presence (None or not) is part of a manipulator's structure.
_OPTIONAL = ("payload", "wheel_disturbance", "actuator", "joint_disturbance")


def _structure(robot: MobileManipulator) -> tuple[Any, ...]:
    """What robots of one batch share: the class, the arm's kind and size, the terms present."""
    terms = tuple(getattr(robot, k, None) is None for k in _OPTIONAL)
    kinds = tuple(type(getattr(robot, k, None)).__name__ for k in _OPTIONAL)
    return (type(robot), type(robot.arm), robot.n_joints, robot.task_dim, terms, kinds)


@dataclass(frozen=True, eq=False)
class ManipulatorBatch:
    """N mobile manipulators of one structure with per-robot values (module docstring).

    Parameters
    ----------
    robots : sequence of MobileManipulator
        At least one; the same class, arm kind, number of joints and terms present, and the
        same platform ``com_offset`` (the platform's reference cart is sampled at it).

    Raises
    ------
    ValueError
        Naming the first robot that differs from robot 0 in structure, and how.

    Examples
    --------
    >>> import nonholo as nh
    >>> from nonholo.manipulator import PlanarArm
    >>> arms = [PlanarArm(masses=[m, 1.0]) for m in (1.0, 2.0)]
    >>> batch = ManipulatorBatch(
    ...     [nh.MobileManipulator(nh.Platform(nh.PlatformParams()), a) for a in arms])
    >>> batch.batch_size, batch.n_q
    (2, 5)
    """

    robots: Sequence[MobileManipulator]

    def __post_init__(self) -> None:
        robots = tuple(self.robots)
        if not robots:
            raise ValueError("robots is empty: a batch needs at least one manipulator")
        for i, r in enumerate(robots):
            if not isinstance(r, MobileManipulator):
                raise ValueError(f"robots[{i}] = {show(r)}: must be a MobileManipulator")
        first = _structure(robots[0])
        d = robots[0].com_offset
        for i, r in enumerate(robots[1:], 1):
            if _structure(r) != first:
                raise ValueError(
                    f"robots[{i}]: a {type(r).__name__} with a {r.n_joints}-joint "
                    f"{type(r.arm).__name__} and other terms than robots[0] (a "
                    f"{type(robots[0]).__name__}, {robots[0].n_joints}-joint "
                    f"{type(robots[0].arm).__name__}): a batch shares one structure"
                )
            if r.com_offset != d:
                raise ValueError(
                    f"robots[{i}].platform com_offset = {show(r.com_offset)}: must equal "
                    f"robots[0]'s {show(d)} (the reference cart is sampled at one offset)"
                )
        object.__setattr__(self, "robots", robots)

    # ------------------------------------------------------------------ sizes
    @property
    def batch_size(self) -> int:
        """N, the number of robots."""
        return len(self.robots)

    @property
    def n_joints(self) -> int:
        """Arm joints ``n``."""
        return self.robots[0].n_joints

    @property
    def n_q(self) -> int:
        """Generalised coordinates, ``3 + n``."""
        return self.robots[0].n_q

    @property
    def n_nu(self) -> int:
        """Reduced velocities, ``2 + n``."""
        return self.robots[0].n_nu

    @property
    def task_dim(self) -> int:
        """End-effector coordinates tracked (2 or 3)."""
        return self.robots[0].task_dim

    @property
    def com_offset(self) -> float:
        """The platforms' common ``d`` (m)."""
        return self.robots[0].com_offset

    # ------------------------------------------------------------------ numpy form
    @property
    def platform(self) -> Any:
        """The N robots' platforms as one: a value the robots differ in is an (N,) array."""
        first = self.robots[0].platform
        changes = {}
        for f in dataclasses.fields(first.params):
            values = [getattr(r.platform.params, f.name) for r in self.robots]
            if any(np.any(np.asarray(v) != np.asarray(values[0])) for v in values[1:]):
                changes[f.name] = np.array(values, dtype=float)
        if not changes:
            return first
        return dataclasses.replace(first, params=dataclasses.replace(first.params, **changes))

    @property
    def arm(self) -> Any:
        """The robots' one arm.

        Raises
        ------
        ValueError
            If the robots' arms differ (their own results hold each one: ``robots[i]``).
        """
        from nonholo.engines.mujoco_arm import arm_definition

        first = arm_definition(self.robots[0])
        for i, r in enumerate(self.robots[1:], 1):
            if arm_definition(r) != first:
                raise ValueError(
                    f"robots[{i}].arm differs from robots[0].arm: a batch of different arms "
                    "has no one arm (take robot i's own, robots[i].arm)"
                )
        return self.robots[0].arm

    @property
    def joint_limits(self) -> np.ndarray:
        """Each robot's joint limits (rad), (N, n, 2)."""
        return np.stack([r.arm.joint_limits for r in self.robots])

    def _row(self, name: str, value: Any, i: int) -> np.ndarray:
        a = np.asarray(value, dtype=float)
        if a.ndim < 2 or a.shape[0] != len(self.robots):
            raise ValueError(
                f"{name} has shape {a.shape}: a batch of {len(self.robots)} manipulators needs "
                f"a leading axis of {len(self.robots)} robots"
            )
        return a[i : i + 1]

    def _each(self, method: str, names: tuple[str, ...], *args: Any, **kwargs: Any) -> Any:
        """``robots[i].<method>`` of row i of each argument, the results stacked again."""
        parts = [
            getattr(r, method)(
                *(self._row(k, a, i) for k, a in zip(names, args, strict=True)), **kwargs
            )
            for i, r in enumerate(self.robots)
        ]
        if isinstance(parts[0], tuple):
            return tuple(np.concatenate(p, axis=0) for p in zip(*parts, strict=True))
        return np.concatenate(parts, axis=0)

    def kinematics(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """``q_dot`` of each robot, shape (N, ..., 3 + n)."""
        return self._each("kinematics", ("q", "nu"), q, nu)

    def forward_dynamics(self, q: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``nu_dot`` of each robot for the applied ``tau``, shape (N, ..., 2 + n)."""
        return self._each("forward_dynamics", ("q", "nu", "tau"), q, nu, tau)

    def inverse_dynamics(self, q: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray) -> np.ndarray:
        """Torques giving ``nu_dot`` on each robot, shape (N, ..., 2 + n)."""
        return self._each("inverse_dynamics", ("q", "nu", "nu_dot"), q, nu, nu_dot)

    def reduced_dynamics(self, q: np.ndarray, nu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(M_tilde, b_tilde)`` of each robot."""
        return self._each("reduced_dynamics", ("q", "nu"), q, nu)

    def task_terms(
        self, q: np.ndarray, nu: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p_E, J, J_dot nu)`` of each robot."""
        return self._each("task_terms", ("q", "nu"), q, nu)

    def applied_torque(self, t: Any, q: np.ndarray, nu: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Torques reaching each robot's wheels and joints for the commanded ``tau``."""
        parts = [
            r.applied_torque(
                t, self._row("q", q, i), self._row("nu", nu, i), self._row("tau", tau, i)
            )
            for i, r in enumerate(self.robots)
        ]
        return np.concatenate([np.broadcast_to(p, (1, self.n_nu)) for p in parts], axis=0)

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector point of each robot (m), shape (N, ..., 3)."""
        return self._each("ee_position", ("q",), q)

    def constraint_residual(self, q: np.ndarray, q_dot: np.ndarray) -> np.ndarray:
        """``A(q) q_dot`` of each robot (m/s)."""
        return self._each("constraint_residual", ("q", "q_dot"), q, q_dot)

    def energy(self, q: np.ndarray, nu: np.ndarray) -> np.ndarray:
        """Mechanical energy of each robot (J)."""
        return self._each("energy", ("q", "nu"), q, nu)

    def manipulability(self, q: np.ndarray, *, whole_body: bool = False) -> np.ndarray:
        """Each robot's manipulability measure."""
        return self._each("manipulability", ("q",), q, whole_body=whole_body)

    def arm_points(self, q: np.ndarray) -> np.ndarray:
        """World points of each robot's mount, joints and end effector."""
        return self._each("arm_points", ("q",), q)

    # ------------------------------------------------------------------ compiled form
    def _stacked(self, b: Any, name: str) -> Any:
        """Robot 0's ``compile_<name>`` emitter, its packed rows made per-robot columns."""
        make0 = getattr(self.robots[0], name)
        if not isinstance(b, Builder):  # a stand-in asking whether the form exists
            return make0(b)
        half = b.half_steps
        subs = self._pack_each(name, b.next_row, half)
        if subs is None:  # no robot has the form (one structure: robot 0 says for all)
            return make0(b)
        if half and not all(_same_time_terms(subs[0], s) for s in subs[1:]):
            half = 0  # the robots' time-only terms differ: evaluate them in the loop, per robot
            subs = self._pack_each(name, b.next_row, half)
        k0, saved = len(b.param_rows), b.half_steps
        b.half_steps = half
        try:
            emit = make0(b)
        finally:
            b.half_steps = saved
        mine = b.param_rows[k0:]
        ref = subs[0]
        if (
            [r for r, _ in mine] != [r for r, _ in ref.param_rows] or b.next_row != ref.next_row
        ):  # cannot happen for robots of one structure: a form whose layout depends on values
            raise NotCompilable(
                f"{type(self.robots[0]).__name__}.{name}: its rows depend on the robot's values"
            )
        for j, (row, _) in enumerate(mine):
            column = np.array([float(np.ravel(s.param_rows[j][1])[0]) for s in subs])
            b.param_rows[k0 + j] = (row, column if np.any(column != column[0]) else column[0])
        return emit

    def _pack_each(self, name: str, first_row: int, half_steps: int) -> list[Builder] | None:
        """Every robot's ``compile_<name>`` packed into a builder of one robot of its own.

        None if robot 0's form is None (the robots share their structure, so all are).
        """
        subs: list[Builder] = []
        for i, r in enumerate(self.robots):
            sub = Builder(1, first_row, half_steps)
            if getattr(r, name)(sub) is None:
                if i == 0:
                    return None
                raise NotCompilable(f"robots[{i}].{name}: no compiled form, robots[0] has one")
            if sub.next_row != (subs[0].next_row if subs else sub.next_row) or (
                [row for row, _ in sub.param_rows] != [row for row, _ in subs[0].param_rows]
                if subs
                else False
            ):
                raise NotCompilable(f"robots[{i}].{name}: lays out other rows than robots[0]")
            if (
                sub.arrays
                and subs
                and not all(
                    np.array_equal(a, c) for a, c in zip(sub.arrays, subs[0].arrays, strict=True)
                )
            ):
                raise NotCompilable(f"robots[{i}].{name}: shared arrays differ from robots[0]'s")
            subs.append(sub)
        return subs

    def compile_rate(self, b: Builder) -> Any:
        """Compiled twin of ``kinematics`` + ``forward_dynamics(applied_torque(...))``."""
        return self._stacked(b, "compile_rate")

    def compile_applied_torque(self, b: Builder) -> Any:
        """Compiled twin of :meth:`applied_torque` (None: the commanded torque is applied)."""
        return self._stacked(b, "compile_applied_torque")

    def compile_forward_dynamics(self, b: Builder) -> Any:
        """Compiled twin of :meth:`forward_dynamics`: ``emit(q, nu, tau, out)``."""
        return self._stacked(b, "compile_forward_dynamics")

    def compile_inverse_dynamics(self, b: Builder) -> Any:
        """Compiled twin of :meth:`inverse_dynamics`: ``emit(q, nu, nu_dot, out)``."""
        return self._stacked(b, "compile_inverse_dynamics")

    def compile_reduced_dynamics(self, b: Builder) -> Any:
        """Compiled twin of :meth:`reduced_dynamics`: ``emit(q, nu, M, h)``."""
        return self._stacked(b, "compile_reduced_dynamics")

    def compile_bias_terms(self, b: Builder) -> Any:
        """Compiled ``b_tilde`` alone (``MobileManipulator.compile_bias_terms``): ``emit(q, nu, out)``."""
        return self._stacked(b, "compile_bias_terms")

    def compile_task_terms(self, b: Builder) -> Any:
        """Compiled twin of :meth:`task_terms`: ``emit(q, nu, p, J, drift)``."""
        return self._stacked(b, "compile_task_terms")

    @classmethod
    def example(cls, rng: np.random.Generator, n: int) -> ManipulatorBatch:
        """n random robots of one random structure, differing in every value they hold."""
        from nonholo.manipulator.nonideal import DisturbedManipulator

        first = DisturbedManipulator.example(rng, n)
        return cls([_perturbed(first, rng) for _ in range(n)])

    # ------------------------------------------------------------------ closed loop
    def closed_loop(self, controller: Any, reference: Any, q0: Any) -> Any:
        """The N robots' loop for :func:`nonholo.simulate`'s driver; ``q0`` must hold N rows
        (robot ``i`` starts from row ``i``). Otherwise as
        :meth:`MobileManipulator.closed_loop <nonholo.manipulator.MobileManipulator.closed_loop>`.
        """
        rows = np.shape(q0)
        if len(rows) != 2 or rows[0] != len(self.robots):
            raise ValueError(
                f"q0 has shape {rows}: a batch of {len(self.robots)} manipulators needs one "
                f"initial pose row per robot, shape ({len(self.robots)}, {self.n_q})"
            )
        return MobileManipulator.closed_loop(self, controller, reference, q0)  # type: ignore[arg-type]


def _same_time_terms(a: Builder, b: Builder) -> bool:
    return len(a.time_terms) == len(b.time_terms) and all(
        np.array_equal(x.sets, y.sets) for x, y in zip(a.time_terms, b.time_terms, strict=True)
    )


def _perturbed(robot: MobileManipulator, rng: np.random.Generator) -> MobileManipulator:
    """``robot`` with its masses, inertias, lengths, payload and friction scaled at random."""
    from nonholo.manipulator.arm import PlanarArm

    def s(x: Any) -> Any:
        return np.asarray(x, dtype=float) * rng.uniform(0.7, 1.3, np.shape(x))

    p = robot.platform.params
    params = dataclasses.replace(
        p, mass=float(s(p.mass)), inertia=float(s(p.inertia)),
        friction=float(s(p.friction)), coulomb=float(s(p.coulomb)),
    )  # fmt: skip
    arm = robot.arm
    if isinstance(arm, PlanarArm):
        arm = PlanarArm(
            lengths=s(arm.lengths), masses=s(arm.masses), com=s(arm.com),
            inertias=s(arm.link_inertias), joint_limits=arm.joint_limits,
        )  # fmt: skip
    payload = robot.payload
    if payload is not None:
        payload = dataclasses.replace(payload, mass=float(s(payload.mass)))
    return dataclasses.replace(
        robot, platform=dataclasses.replace(robot.platform, params=params), arm=arm,
        payload=payload, joint_friction=s(robot.joint_friction),
        joint_coulomb=s(robot.joint_coulomb),
    )  # fmt: skip
