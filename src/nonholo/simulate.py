"""The one place that integrates: closed-loop simulation of a batch of robots.

Fixed-step classical RK4 (default) or adaptive :func:`scipy.integrate.solve_ivp` (DOP853,
RK45). The controller is evaluated at every integrator stage (the closed loop is then a smooth
ODE and RK4 keeps its 4th order), or held over a ``control_period`` (zero-order hold, as a
digital controller would). The reference does not depend on the state, so for RK4 it is
sampled once on the half-step grid before the loop.

Measurement noise (a :class:`~nonholo.sensing.Sensor`) and a transport ``delay`` make the
controller a sampled one, as on a computer: it is evaluated once per control sample (every
``control_period``, or every ``dt`` step when no period is given) on the noisy measurement, and
its output is held until the next sample. The torque it computes at ``t_k`` reaches the
plant at ``t_k + delay``; before the first command arrives the plant receives zero
torque (a kinematic plant: zero velocity). The controller's own state integrates its
``z_dot`` without delay (it runs in the controller). Only the fixed-step RK4 path does this.

State layout, per robot: ``(q, V, z)`` for a dynamic :class:`~nonholo.models.Platform` under a
:class:`~nonholo.controllers.TorqueController`; ``q`` for a
:class:`~nonholo.models.KinematicPlatform` under a :class:`~nonholo.controllers.KinematicController`;
``(q, nu, z)`` for a plant that supplies its own loop, ``plant.closed_loop(controller,
reference, q0)`` (the mobile manipulator's :class:`~nonholo.manipulator.loop.ManipulatorLoop`:
``3 + n`` coordinates, ``2 + n`` reduced velocities; method "rk4" only), which this driver then
validates, checks for memory, runs compiled or in numpy, sampled or not, like the platform's.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import inspect
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from nonholo import _memory
from nonholo._validation import (
    batch_size,
    check_vector,
    controller_expected,
    per_robot_lengths,
    positive_number,
    show,
)
from nonholo.controllers.base import KinematicController, TorqueController
from nonholo.exceptions import SimulationError
from nonholo.kernels.builder import REF_ROWS, NotCompilable, compiled_method, loop_parts
from nonholo.models.kinematic import KinematicPlatform
from nonholo.models.platform import Platform
from nonholo.references.base import Reference, RefSample, sample_for
from nonholo.results import SimResult
from nonholo.sensing import NoiseStream, Sensor

__all__ = ["METHODS", "check_delay", "simulate"]

log = logging.getLogger(__name__)

METHODS = ("rk4", "dop853", "rk45")


# ---------------------------------------------------------------------- closed loops
class _DynamicLoop:
    """Platform + torque controller on packed states ``x = (q, V, z)``, shape (N, 5 + nz)."""

    def __init__(self, plant: Platform, controller: TorqueController) -> None:
        self.plant, self.controller = plant, controller
        self.nz = controller.n_states
        self.nx = 5 + self.nz
        self.nu = 4 + self.nz
        # a sampled controller sees (q, V) and sends the wheel torques to the plant
        self.n_inputs, self.n_measured = 2, 5

    def control(self, t: float, x: np.ndarray, ref: RefSample) -> np.ndarray:
        out = self.controller.output(t, x[:, :3], x[:, 3:5], x[:, 5:], ref)
        return _pack(x.shape[0], self.nu, [out.tau, out.V_c, out.z_dot])

    def compiled_parts(self) -> tuple[Any, Any]:
        """``(make_rate, make_control)`` for :func:`nonholo.kernels.compose.compose`."""
        if compiled_method(self.plant, "compile_applied_torque", "applied_torque") is None:
            raise NotCompilable(f"plant {type(self.plant).__name__} has no compiled form")
        return loop_parts(
            self.plant,
            ("compile_rate", "kinematics", "forward_dynamics"),
            self.controller,
            ("compile_output", "output"),
            name=_describe(self.controller),
        )

    def rate(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        q, V = x[:, :3], x[:, 3:5]
        return _pack(
            x.shape[0],
            self.nx,
            [
                self.plant.kinematics(q, V),
                # explicit plant terms (a torque disturbance) act between controller and wheels
                self.plant.forward_dynamics(q, V, self.plant.applied_torque(t, q, V, u[:, :2])),
                u[:, 4:],
            ],
        )


def _pack(n: int, width: int, blocks: list[np.ndarray]) -> np.ndarray:
    """Blocks of shape (k,) or (N, k) side by side in an (N, width) array.

    What ``np.concatenate(..., axis=1)`` of the broadcast blocks gives, copied column by
    column: for narrow blocks that is several times faster.
    """
    out = np.empty((n, width))
    col = 0
    for block in blocks:
        block = np.asarray(block, dtype=float)
        for i in range(block.shape[-1]):
            out[:, col] = block[..., i]
            col += 1
    return out


class _KinematicLoop:
    """Kinematic platform + velocity law on states ``x = q``, shape (N, 3)."""

    nx, nu, nz = 3, 2, 0
    # a sampled controller sees q and sends the velocity (V = V_c) to the plant
    n_inputs, n_measured = 2, 3

    def __init__(self, plant: KinematicPlatform, controller: KinematicController) -> None:
        self.plant, self.controller = plant, controller

    def control(self, t: float, x: np.ndarray, ref: RefSample) -> np.ndarray:
        V_c = self.controller.command(t, x, ref, self.plant.com_offset)
        return np.broadcast_to(V_c, (x.shape[0], 2))

    def compiled_parts(self) -> tuple[Any, Any]:
        """``(make_rate, make_control)`` for :func:`nonholo.kernels.compose.compose`."""
        return loop_parts(
            self.plant,
            ("compile_rate", "kinematics"),
            self.controller,
            ("compile_command", "command"),
            self.plant.com_offset,
            name=_describe(self.controller),
        )

    def rate(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.plant.kinematics(x, u)


def _layout(loop: Any) -> tuple[int, int]:
    """``(nq, nn)``: a loop's coordinates and velocities, the first columns of its state."""
    if isinstance(loop, _DynamicLoop):
        return 3, 2
    if isinstance(loop, _KinematicLoop):
        return 3, 0
    return int(loop.nq), int(loop.nn)  # a plant's own loop (manipulator.loop.ManipulatorLoop)


def _zdot_row(loop: Any) -> int:
    """The first column of the controller's ``z_dot`` in the loop's output ``u``."""
    if isinstance(loop, _DynamicLoop):
        return 4
    if isinstance(loop, _KinematicLoop):
        return 2
    return int(loop.zdot_row)


def _table(loop: Any, reference: Any, dt: float, n_steps: int, n: int) -> tuple[Any, Any]:
    """The compiled loop's reference ``(table, index)`` on the half-step grid."""
    if isinstance(loop, _DynamicLoop | _KinematicLoop):
        return _reference_table(reference, loop.plant.com_offset, dt, n_steps, n)
    return loop.reference_table(reference, dt, n_steps), np.zeros(n, np.int64)


def _first_control(loop: Any, reference: Any, x0: np.ndarray) -> None:
    """One numpy evaluation at the start, before a plant's own loop is compiled: it raises
    what the compiled form cannot report (a whole-body law's missing reference cart)."""
    first = reference.sample(np.zeros(1), loop.plant.com_offset)[0]
    loop.control(0.0, x0[:1], first)


@contextlib.contextmanager
def _solves_finite() -> Any:
    """A linear solve of a stage state that overflowed (a plant with its own mass matrix)
    raises LinAlgError: reported as the :class:`SimulationError` of a non-finite run."""
    try:
        yield
    except np.linalg.LinAlgError as exc:
        raise SimulationError(
            f"simulation became non-finite: {exc} in a stage of an RK4 step (the state left "
            "the finite numbers)",
            time=float("nan"),
            robot=0,
            quantity="rate",
        ) from None


def _label(loop: Any, n: int) -> str:
    """The loop as the "compiling ..." notice names it."""
    if not isinstance(loop, _DynamicLoop | _KinematicLoop):
        return str(loop.label(n))
    robots = "one robot" if n == 1 else "a batch"
    return f"the loop {type(loop.plant).__name__} + {_describe(loop.controller)} ({robots})"


def _describe(obj: Any) -> str:
    """``Backstepping(VelocityGain, model=Platform)``-style name of a composite component."""
    parts = [
        type(getattr(obj, f.name)).__name__
        for f in dataclasses.fields(obj)
        if dataclasses.is_dataclass(getattr(obj, f.name)) or hasattr(getattr(obj, f.name), "output")
    ] if dataclasses.is_dataclass(obj) else []
    return f"{type(obj).__name__}({', '.join(parts)})" if parts else type(obj).__name__


# ---------------------------------------------------------------------- validation
#: The annotation that marks a dataclass field as a per-robot parameter: a float, or a 1-D
#: array with one value per robot (gains, masses, ...). Other array fields (a disturbance's
#: two wheel amplitudes, a path's tables) are not batch axes.
PER_ROBOT = "float | np.ndarray"


def _is_per_robot(f: dataclasses.Field[Any]) -> bool:
    return str(f.type).replace("numpy.", "np.") == PER_ROBOT


def _batch_size(obj: Any, seen: set[int] | None = None) -> set[int]:
    """Lengths of per-robot parameter arrays anywhere inside ``obj``.

    An object with an integer ``batch_size`` says so itself; otherwise fields annotated
    :data:`PER_ROBOT` holding a 1-D array count, and nested dataclasses are searched.
    """
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return set()
    seen.add(id(obj))
    sizes: set[int] = set()
    n = getattr(obj, "batch_size", None)
    if isinstance(n, int):
        sizes.add(n)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                sizes |= _batch_size(v, seen)
            elif (
                isinstance(v, np.ndarray)
                and v.ndim == 1
                and not hasattr(obj, "batch_size")
                and _is_per_robot(f)
            ):
                sizes.add(int(v.size))
    return sizes


#: Most integration steps one run may take (a guard against a typo'd dt, not a memory model).
MAX_STEPS = 10**9


def _n_steps(name: str, span: float, dt: float) -> int:
    ratio = span / dt
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        raise ValueError(
            f"{name} = {span!r}: with dt = {dt!r} that is {ratio:.3g} steps; at most {MAX_STEPS:.0e}"
        )
    n = round(ratio)
    if n < 1 or abs(n * dt - span) > 1e-9 * max(span, dt):
        raise ValueError(f"{name} = {span!r}: must be a whole multiple of dt = {dt!r}")
    return n


def check_timing(
    reference: Reference, t_final: Any, dt: Any, control_period: Any = None
) -> tuple[float, float, int, int | None]:
    """Validate a run's times: ``(t_final, dt, n_steps, hold)``.

    ``t_final`` and ``control_period`` must be positive whole multiples of ``dt`` (at most
    :data:`MAX_STEPS` steps), and ``t_final`` within the reference's duration; ``hold`` is the
    control period in steps (None: every stage). Scenario files run the same checks.

    Raises
    ------
    ValueError
        Naming the argument, its value and the rule.
    """
    dt = positive_number("dt", dt)
    t_final = positive_number("t_final", t_final)
    n_steps = _n_steps("t_final", t_final, dt)
    if t_final > reference.duration + 1e-12:
        raise ValueError(
            f"t_final = {t_final!r}: exceeds the reference's duration {reference.duration:.6g} s"
        )
    hold = None
    if control_period is not None:
        hold = _n_steps("control_period", positive_number("control_period", control_period), dt)
    return t_final, dt, n_steps, hold


def check_delay(delay: Any, dt: float) -> int:
    """Validate a transport delay (s): ``>= 0`` and a whole multiple of ``dt``; returns its steps.

    Raises
    ------
    ValueError
        Naming ``delay``, its value and the rule.
    """
    if isinstance(delay, bool) or isinstance(delay, str):
        raise ValueError(f"delay = {delay!r}: must be a number >= 0 (s)")
    try:
        value = float(delay)
    except (TypeError, ValueError):
        raise ValueError(f"delay = {delay!r}: must be a number >= 0 (s)") from None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"delay = {delay!r}: must be finite and >= 0 (s)")
    if value == 0:
        return 0
    return _n_steps("delay", value, dt)


def _half_step_times(n_steps: int, dt: float, duration: float) -> np.ndarray:
    """RK4 stage times ``k dt / 2``, clipped to the reference's ``duration``.

    ``t_final`` is a whole multiple of ``dt`` only to rounding, so ``n_steps * dt`` can exceed
    a finite reference's duration by an ulp; the clip keeps every sample inside it.
    """
    return np.minimum(np.arange(2 * n_steps + 1) * (dt / 2), duration)


# ---------------------------------------------------------------------- public entry
def simulate(
    plant: Platform | KinematicPlatform,
    controller: TorqueController | KinematicController,
    reference: Reference,
    q0: Any,
    V0: Any = None,
    *,
    t_final: float = 20.0,
    dt: float = 1e-3,
    method: str = "rk4",
    rtol: float = 1e-9,
    atol: float = 1e-12,
    control_period: float | None = None,
    output_every: int = 1,
    z0: Any = None,
    fast: bool | None = None,
    sensor: Sensor | None = None,
    delay: float = 0.0,
) -> SimResult:
    """Simulate one robot or a batch of N robots in closed loop.

    Parameters
    ----------
    plant : Platform, KinematicPlatform or MobileManipulator
        What moves. A :class:`Platform` takes torques (pair it with a torque controller such as
        :class:`~nonholo.controllers.Backstepping`); a :class:`KinematicPlatform` takes a
        velocity law directly (``V = V_c``); a
        :class:`~nonholo.manipulator.MobileManipulator` takes wheel and joint torques, with
        ``3 + n`` entries in ``q0`` and ``2 + n`` in ``V0``.
    controller : TorqueController or KinematicController
    reference : Reference
    q0 : array_like, shape (3,) or (N, 3)
        Initial pose(s) of the tracked point. Shape (N, 3) runs N robots; so do per-robot
        parameter arrays of length N in the plant or the controller.
    V0 : array_like, shape (2,) or (N, 2), optional
        Initial velocity (dynamic plant only); default zero.
    t_final : float
        Horizon (s), a whole multiple of ``dt``.
    dt : float
        RK4 step, and the output interval of every method (s).
    method : {"rk4", "dop853", "rk45"}
        Fixed-step RK4, or adaptive ``solve_ivp`` with ``rtol``/``atol``.
    rtol, atol : float
        Tolerances of the adaptive methods.
    control_period : float, optional
        Zero-order hold of the controller output over this period (a whole multiple of
        ``dt``). Default: the controller is evaluated at every integrator stage.
    output_every : int
        Keep every k-th step in the result (memory for large batches); the final time is
        always kept.
    z0 : array_like, optional
        Initial controller state, shape (n_states,) or (N, n_states).
    fast : bool, optional
        Use the compiled numba kernel (``fast`` extra) for the combinations it supports.
        ``None`` (default): when numba is importable and the combination is supported;
        ``True``: require it; ``False``: never.
    sensor : Sensor, optional
        Seeded Gaussian noise on the ``q`` and ``V`` the controller sees (never on the plant
        state); makes the controller sampled (module docstring). Method "rk4" only.
    delay : float
        Transport delay (s) from the controller's output to the plant, a whole multiple of
        ``dt``, >= 0 [0]. A positive delay makes the controller sampled; the plant receives
        zero torque until the first command arrives. Method "rk4" only.

    Returns
    -------
    SimResult
        Arrays of shape (T, ...) for a single robot, (N, T, ...) for a batch.

    Raises
    ------
    ValueError
        For inconsistent arguments, naming the argument, its value and the rule.
    SimulationError
        If the state or the control becomes non-finite (naming time, robot and quantity).

    Examples
    --------
    >>> import nonholo as nh
    >>> plant = nh.Platform(nh.PlatformParams())
    >>> law = nh.controllers.VelocityGain(k1=2.0, k2=2.0)
    >>> ctrl = nh.controllers.Backstepping(law, model=plant, k4=10.0)
    >>> ref = nh.references.Circle(v=2.5, omega=1.0)
    >>> res = nh.simulate(plant, ctrl, ref, q0=(-1.0, -1.0, 0.0), t_final=2.0, dt=1e-2)
    >>> res.q.shape
    (201, 3)
    """
    # ---- what is being simulated
    # A plant that integrates itself (a physics engine; a plant with its own state layout)
    # provides ``simulate_closed_loop`` with this function's signature after ``plant``.
    external = getattr(plant, "simulate_closed_loop", None)
    if callable(external):
        extra: dict[str, Any] = {}
        for name, value, default in (("sensor", sensor, None), ("delay", delay, 0.0)):
            if value is default or (name == "delay" and value == 0.0):
                continue
            if name not in inspect.signature(external).parameters:
                raise ValueError(
                    f"{name} = {value!r}: {type(plant).__name__} integrates itself and takes "
                    f"no {name}"
                )
            extra[name] = value
        return external(
            controller,
            reference,
            q0,
            V0,
            t_final=t_final,
            dt=dt,
            method=method,
            rtol=rtol,
            atol=atol,
            control_period=control_period,
            output_every=output_every,
            z0=z0,
            fast=fast,
            **extra,
        )
    # A plant with its own state layout (the mobile manipulator) supplies its loop: it checks
    # the controller, the reference and the start it takes; the rest of the run is this one's.
    own_loop = getattr(plant, "closed_loop", None)
    own = callable(own_loop)
    if own:
        loop: Any = own_loop(controller, reference, q0)
    elif isinstance(plant, Platform):
        if not isinstance(controller, TorqueController):
            raise ValueError(controller_expected(controller, "torque"))
        loop = _DynamicLoop(plant, controller)
    elif isinstance(plant, KinematicPlatform):
        if not isinstance(controller, KinematicController):
            raise ValueError(controller_expected(controller, "velocity"))
        if V0 is not None:
            raise ValueError("V0: a KinematicPlatform has no velocity state (V = V_c); omit V0")
        loop = _KinematicLoop(plant, controller)
    else:
        raise ValueError(f"plant = {plant!r}: must be a Platform or a KinematicPlatform")
    if not own and not isinstance(reference, Reference):
        raise ValueError(f"reference = {reference!r}: must be a nonholo.references.Reference")
    nq, nn = _layout(loop)
    nv = nn or 2  # a kinematic platform: V0 was refused above; a sensor's V_std has 2 entries

    # ---- times
    t_final, dt, n_steps, hold = check_timing(reference, t_final, dt, control_period)
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: must be one of {', '.join(METHODS)}")
    if own and method != "rk4":
        raise ValueError(
            f"method = {show(method)}: a {type(plant).__name__} integrates with 'rk4' only"
        )
    if method != "rk4":
        rtol = positive_number("rtol", rtol)
        atol = positive_number("atol", atol)
    if (
        isinstance(output_every, bool)
        or not isinstance(output_every, int | np.integer)
        or output_every < 1
    ):
        raise ValueError(f"output_every = {output_every!r}: must be a whole number >= 1")

    # ---- sensor and delay: a sampled controller on the RK4 grid
    if sensor is not None and not isinstance(sensor, Sensor):
        raise ValueError(f"sensor = {sensor!r}: must be a nonholo.sensing.Sensor or None")
    if sensor is not None:
        joints = getattr(plant, "n_joints", None)
        sensor.check_plant(
            nq, nv, f"a {type(plant).__name__}" + (f" with {joints} joints" if own else "")
        )
    n_delay = check_delay(delay, dt)
    sampled = sensor is not None or n_delay > 0
    if sampled:
        what = "sensor noise" if sensor is not None else f"delay = {delay!r}"
        if method != "rk4":
            raise ValueError(
                f"method = {method!r}: {what} needs method 'rk4' (the controller is sampled "
                "on the fixed dt grid)"
            )
    if (
        sensor is not None
        and isinstance(loop, _KinematicLoop)
        and np.any(np.asarray(sensor.V_std) != 0)
    ):
        raise ValueError(
            f"V_std = {sensor.V_std.tolist()}: a KinematicPlatform has no velocity state to "
            "measure; give V_std = (0, 0)"
        )

    # ---- initial state and batch size
    q0a = check_vector("q0", q0, nq)
    if q0a.ndim > 2:
        raise ValueError(f"q0 has shape {q0a.shape}: must be ({nq},) or (N, {nq})")
    lengths = {"q0": q0a.shape[0]} if q0a.ndim == 2 else {}
    lengths |= _component_lengths(plant, controller, sensor)
    V0a = np.zeros(nv) if V0 is None else check_vector("V0", V0, nv)
    if V0a.ndim == 2:
        lengths["V0"] = V0a.shape[0]
    if V0a.ndim > 2:
        raise ValueError(f"V0 has shape {V0a.shape}: must be ({nv},) or (N, {nv})")
    z0a = None
    if z0 is not None:
        if loop.nz == 0:
            raise ValueError("z0: this controller has no state (n_states = 0); omit z0")
        z0a = check_vector("z0", z0, loop.nz)
        if z0a.ndim > 2:
            raise ValueError(f"z0 has shape {z0a.shape}: must be (n_states,) or (N, n_states)")
        if z0a.ndim == 2:
            lengths["z0"] = z0a.shape[0]
    n_batch = batch_size(lengths)  # one message naming every argument with its length
    batched = n_batch is not None
    n = n_batch or 1
    x0 = np.zeros((n, loop.nx))
    x0[:, :nq] = q0a
    if nn:
        x0[:, nq : nq + nn] = V0a
        x0[:, nq + nn :] = controller.initial_state(n) if z0a is None else z0a
    d = plant.com_offset

    info: dict[str, Any] = {
        "method": method,
        "dt": dt,
        "t_final": t_final,
        "n_robots": n,
        "control_period": control_period,
        "output_every": int(output_every),
        "rtol": rtol if method != "rk4" else None,
        "atol": atol if method != "rk4" else None,
    }
    if sampled:
        info["delay"] = n_delay * dt
        info["sensor"] = None if sensor is None else sensor.as_dict()

    # ---- integrate (the peak memory checked first: ceil(n_steps / output_every) + 1 samples)
    n_out = -(-n_steps // output_every) + 1
    _memory.check_simulation(loop, reference, d, n, n_steps, n_out, method, sampled, fast)
    started = time.perf_counter()
    out_idx = np.arange(0, n_steps + 1, output_every)
    if out_idx[-1] != n_steps:
        out_idx = np.append(out_idx, n_steps)
    # k * dt can round past a finite reference's duration, which refuses later times
    t_out = np.minimum(out_idx * dt, reference.duration)
    arrays = None
    seen = None
    if own and fast is not False:
        _first_control(loop, reference, x0)
    if sampled and fast is not False:
        compiled, why = compiled_sampled_loop(
            loop, lambda: _table(loop, reference, dt, n_steps, n),
            x0, dt, n_steps, hold or 1, out_idx, sensor, n_delay,
            zdot_row=_zdot_row(loop), label=lambda: _label(loop, n),
            ref_rows=getattr(loop, "ref_rows", REF_ROWS),
        )  # fmt: skip
        if compiled is None:
            if fast:
                raise ValueError(f"fast = True: {why}")
            info["kernel_reason"] = why
        else:
            X_, U_, D_, Y_, info["threads"] = compiled
            arrays, seen = [X_, U_], (D_, Y_)
            info["kernel"] = "compiled"
    if sampled and arrays is None:
        ref_grid = sample_for(reference, _half_step_times(n_steps, dt, reference.duration), d)
        noise = sensor.stream(n) if sensor is not None else None
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"), _solves_finite():
            *arrays, seen = _rk4(
                loop, ref_grid, x0, dt, n_steps, hold or 1, out_idx, noise, n_delay
            )
        info["kernel"] = "numpy"
    elif method == "rk4" and fast is not False and not sampled:
        compiled, why = _compiled_run(loop, reference, x0, dt, n_steps, hold, out_idx)
        if compiled is None:
            if fast:
                raise ValueError(f"fast = True: {why}")
            info["kernel"] = "numpy"
            info["kernel_reason"] = why
        else:
            *arrays, info["threads"] = compiled
            info["kernel"] = "compiled"
    elif fast:
        raise ValueError(
            f"fast = True: the compiled core supports method 'rk4' only, not {show(method)}"
        )
    if arrays is None:
        # Overflow and NaN are caught by the finiteness checks and reported as SimulationError
        # (time, robot, quantity); numpy's own warnings would only precede that message.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"), _solves_finite():
            if method == "rk4":
                ref_grid = sample_for(
                    reference, _half_step_times(n_steps, dt, reference.duration), d
                )
                arrays = _rk4(loop, ref_grid, x0, dt, n_steps, hold, out_idx)[:2]
            else:
                arrays = _adaptive(
                    loop, reference, d, x0, method, rtol, atol, dt, n_steps, hold, t_out, out_idx
                )
        info.setdefault("kernel", "numpy")
    X, U = arrays[0], arrays[1]
    info["seconds"] = time.perf_counter() - started
    log.info(
        "simulated %d robot(s) x %d steps (%s, %s kernel) in %.3g s",
        n,
        n_steps,
        method,
        info["kernel"],
        info["seconds"],
    )
    _check_finite(X, U, t_out, loop)

    # ---- assemble: the result's arrays are views of the records (no copy of every step)
    if own:  # the plant's layout: (q, nu, z) and (tau, V_c, z_dot), arm fields set
        if not batched:
            X, U = X[0], U[0]
            seen = None if seen is None else (seen[0][0], seen[1][0])
        return SimResult.from_arrays(
            t_out, X, U, plant=plant, controller=controller, reference=reference, info=info,
            seen=seen,
        )  # fmt: skip

    def part(a: np.ndarray, lo: int, hi: int) -> np.ndarray:
        return a[:, :, lo:hi] if batched else a[0, :, lo:hi]

    extras: dict[str, Any] = {}
    if isinstance(loop, _DynamicLoop):
        q, V, z = part(X, 0, 3), part(X, 3, 5), part(X, 5, loop.nx)
        tau, V_c = part(U, 0, 2), part(U, 2, 4)
        if seen is not None:
            delivered, measured = seen
            extras = {
                "tau_delivered": part(delivered, 0, 2),
                "q_measured": part(measured, 0, 3),
                "V_measured": part(measured, 3, 5),
            }
    else:
        q = part(X, 0, 3)
        V = V_c = part(U, 0, 2)
        tau, z = None, part(X, 3, 3)
        if seen is not None:
            delivered, measured = seen
            V = part(delivered, 0, 2)  # what the kinematic plant moved with
            extras = {"q_measured": part(measured, 0, 3)}
    return SimResult(t_out, q, V, V_c, tau, z, plant, controller, reference, info, **extras)


# ---------------------------------------------------------------------- integrators
def _reference_table(
    reference: Reference, com_offset: Any, dt: float, n_steps: int, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """The reference on the half-step grid for the compiled loop: ``(table, index)``.

    ``table[o, r]`` is the block (x_r, y_r, th_r, cos th_r, sin th_r, v_r, w_r, dv_r, dw_r) at
    half step r for the o-th distinct tracked-point offset, with the values
    ``sample_for(reference, t, offset)`` gives the numpy path; ``index[i]`` is robot i's offset.
    """
    if np.ndim(com_offset) == 0:
        uniq, idx = np.atleast_1d(float(com_offset)), np.zeros(n, dtype=np.int64)
    else:
        uniq, inv = np.unique(np.asarray(com_offset, dtype=float), return_inverse=True)
        idx = np.broadcast_to(inv.ravel(), (n,)).astype(np.int64)
    what = (uniq.tobytes(), float(dt), int(n_steps))
    table = _REF_TABLES.get((reference,), what)
    if table is None:
        t = _half_step_times(n_steps, dt, reference.duration)
        table = _REF_TABLES.put((reference,), what, _sample_reference_table(reference, uniq, t))
    return table, idx


def _sample_reference_table(reference: Reference, uniq: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The table of :func:`_reference_table` for the offsets ``uniq`` at the times ``t``."""
    sample = compiled_method(reference, "compile_sample", "sample")
    if sample is not None:  # the reference's compiled form fills the table
        from nonholo.kernels import compose

        try:
            return compose.tabulator(uniq, lambda b: sample(b, uniq))(t)
        except NotCompilable:  # a part of it has none (a user's path): sampled in numpy
            pass
    table = np.empty((uniq.size, t.size, 9))
    block = 1 << 15  # times a sample call: its temporaries stay small beside the table
    for o, offset in enumerate(uniq):
        for lo in range(0, t.size, block):
            tb = t[lo : lo + block]
            s = sample_for(reference, tb, float(offset))
            q_r = np.broadcast_to(np.asarray(s.q_r, dtype=float), (tb.size, 3))
            rows = table[o, lo : lo + block]
            rows[:, :3] = q_r
            rows[:, 3] = np.cos(q_r[:, 2])
            rows[:, 4] = np.sin(q_r[:, 2])
            rows[:, 5:7] = np.broadcast_to(np.asarray(s.V_r, dtype=float), (tb.size, 2))
            rows[:, 7:9] = np.broadcast_to(np.asarray(s.dV_r, dtype=float), (tb.size, 2))
    return table


def _noise(sensor: Sensor | None, n: int, n_samples: int, n_meas: int) -> np.ndarray:
    """Every measurement-noise sample of a run, (1 or N, samples, width): ``NoiseStream``'s draws.

    Robot i's (or the shared) generator ``default_rng(seed_i)`` gives its standard normals in
    sequence, so drawing them at once gives the numbers the stream draws chunk by chunk. The
    width is the sensor's (:attr:`Sensor.width`, at least ``n_meas``); ``n_meas`` without one.
    """
    if sensor is None:
        return np.zeros((1, n_samples, n_meas))
    noise = _NOISE.get((sensor,), (n, n_samples))
    if noise is None:
        stream = sensor.stream(n)
        width = stream.std.size
        draws = [rng.standard_normal((n_samples, width)) * stream.std for rng in stream.rngs]
        noise = np.stack(draws)
        if noise.nbytes <= NOISE_KEPT_BYTES:  # a large batch's draws are not kept
            _NOISE.put((sensor,), (n, n_samples), noise)
    return noise


#: Largest draw of measurement noise :func:`_noise` keeps for a run again (bytes).
NOISE_KEPT_BYTES = 1 << 23


def compiled_sampled_loop(
    loop: Any,
    reference_table: Callable[[], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    dt: float,
    n_steps: int,
    hold: int,
    out_idx: np.ndarray,
    sensor: Sensor | None,
    n_delay: int,
    *,
    zdot_row: int,
    label: str | Callable[[], str],
    ref_rows: int = REF_ROWS,
) -> tuple[tuple[np.ndarray, ...] | None, str]:
    """Any loop's ``_rk4`` with a sampled controller, compiled: ``((X, U, D, Y, threads), "")``.

    ``(None, why)`` when a part has no compiled form. The loop declares its ``n_measured``
    and ``n_inputs`` columns; ``reference_table()`` gives its ``(table, index)`` on the
    half-step grid (blocks of ``ref_rows``), built only once the loop has compiled. ``label``
    (or its callable's result, asked for only when the loop is composed) names the loop.
    """
    from nonholo.kernels import compose

    n = x0.shape[0]
    n_meas, n_in = loop.n_measured, loop.n_inputs
    composed, why = _compose_kept(
        loop, ("sampled", n, n_steps),
        lambda make_rate, make_control: compose.compose_sampled(
            n, loop.nx - loop.nz, loop.nz, loop.nu, zdot_row, n_meas, n_in, make_rate,
            make_control,
            label=(label() if callable(label) else label) + " with a sampled controller",
            half_steps=2 * n_steps + 1, ref_rows=ref_rows,
        ),
    )  # fmt: skip
    if composed is None:
        return None, why
    table, idx = reference_table()
    n_samples = len(range(0, n_steps, hold)) + (n_steps % hold == 0)
    noise = _noise(sensor, n, n_samples, n_meas)
    out = np.ascontiguousarray(out_idx, dtype=np.int64)
    result = compose.run_sampled(
        composed, x0, table, idx, noise, dt, n_steps, hold, n_delay, out, n_meas, n_in
    )
    return result, ""


class _Kept:
    """The last values computed from some objects, by the objects' identity and a key.

    Strong references to the objects are kept with each entry, so an id is not reused while
    its entry lives; at most ``kept`` entries, the least recently used dropped first.
    Components are frozen dataclasses; one changed with ``dataclasses.replace`` is a new
    object, hence a new entry.
    """

    def __init__(self, kept: int = 16) -> None:
        self.kept = kept
        self.entries: collections.OrderedDict[tuple[Any, ...], tuple[tuple[Any, ...], Any]] = (
            collections.OrderedDict()
        )

    def get(self, objs: tuple[Any, ...], what: tuple[Any, ...] = ()) -> Any:
        """The value kept for these objects and ``what``, or None."""
        memo = (*map(id, objs), *what)
        hit = self.entries.get(memo)
        if hit is None or any(a is not b for a, b in zip(hit[0], objs, strict=True)):
            return None
        self.entries.move_to_end(memo)
        return hit[1]

    def put(self, objs: tuple[Any, ...], what: tuple[Any, ...], value: Any) -> Any:
        """Keep ``value`` for these objects and ``what``; returns it."""
        self.entries[(*map(id, objs), *what)] = (objs, value)
        while len(self.entries) > self.kept:
            self.entries.popitem(last=False)
        return value

    def clear(self) -> None:
        self.entries.clear()


#: The last compiled loops composed, by their components' identity, the robots, the hold and
#: the steps: a scenario run again skips the packing and the loop's source.
_COMPOSED = _Kept()
#: :func:`_reference_table`'s last tables, by the reference's identity, its tracked-point
#: offsets and the grid.
_REF_TABLES = _Kept()
#: :func:`_component_lengths`'s last answers, by the components' identity.
_LENGTHS = _Kept()
#: :func:`_noise`'s last draws, by the sensor's identity and the run's shape (at most 4 of
#: at most ``NOISE_KEPT_BYTES`` each: 32 MB).
_NOISE = _Kept(kept=4)


def _composed(loop: Any, what: tuple[Any, ...], build: Any) -> Any:
    """``build()``'s composed loop, or the one kept for the same plant and controller objects."""
    composed = _composed_hit(loop, what)
    if composed is None:
        composed = _COMPOSED.put((loop.plant, loop.controller), (type(loop), *what), build())
    return composed


def _composed_hit(loop: Any, what: tuple[Any, ...]) -> Any:
    """The composed loop kept for the same plant and controller objects, or None."""
    return _COMPOSED.get((loop.plant, loop.controller), (type(loop), *what))


def _compose_kept(loop: Any, what: tuple[Any, ...], build: Any) -> tuple[Any, str]:
    """``(composed loop, "")``: the one kept for the same components, else
    ``build(make_rate, make_control)`` of the loop's compiled parts; ``(None, why)`` when a
    part has no compiled form or numba cannot be imported (a kept loop skips those checks:
    they passed when it was composed).
    """
    from nonholo.kernels import jit

    composed = _composed_hit(loop, what)
    if composed is not None:
        return composed, ""
    try:
        make_rate, make_control = loop.compiled_parts()
        if not jit.numba_available():
            return None, "numba cannot be imported (a broken install: pip install --force-reinstall numba)"
        return _composed(loop, what, lambda: build(make_rate, make_control)), ""
    except NotCompilable as exc:
        return None, str(exc)


def _component_lengths(plant: Any, controller: Any, sensor: Sensor | None) -> dict[str, int]:
    """:func:`per_robot_lengths` of the plant, the controller and the sensor (kept)."""
    objs = (plant, controller, sensor)
    lengths = _LENGTHS.get(objs)
    if lengths is None:
        seen: set[int] = set()
        lengths = per_robot_lengths(plant, "plant", seen)
        lengths |= per_robot_lengths(controller, "controller", seen)
        if sensor is not None:
            lengths |= per_robot_lengths(sensor, "sensor", seen)
        _LENGTHS.put(objs, (), lengths)
    return dict(lengths)


def _compiled_run(
    loop: _DynamicLoop | _KinematicLoop,
    reference: Reference,
    x0: np.ndarray,
    dt: float,
    n_steps: int,
    hold: int | None,
    out_idx: np.ndarray,
) -> tuple[tuple[np.ndarray, np.ndarray, int] | None, str]:
    """``simulate._rk4`` in the compiled core; ``(None, why)`` when a part has no compiled form."""
    from nonholo.kernels import compose

    n = x0.shape[0]
    composed, why = _compose_kept(
        loop, ("every stage" if hold is None else "held", n, n_steps),
        lambda make_rate, make_control: compose.compose(
            n, loop.nx - loop.nz, loop.nz, loop.nu, _zdot_row(loop), make_rate, make_control,
            hold is None, label=_label(loop, n), half_steps=2 * n_steps + 1,
            ref_rows=getattr(loop, "ref_rows", REF_ROWS),
        ),
    )  # fmt: skip
    if composed is None:
        return None, why
    table, idx = _table(loop, reference, dt, n_steps, n)
    out = np.ascontiguousarray(out_idx, dtype=np.int64)
    X, U, threads = composed.run(x0, table, idx, dt, n_steps, hold or 0, out)
    return (X, U, threads), ""


def _rk4(
    loop: _DynamicLoop | _KinematicLoop,
    ref: RefSample,
    x: np.ndarray,
    dt: float,
    n_steps: int,
    hold: int | None,
    out_idx: np.ndarray,
    noise: NoiseStream | None = None,
    n_delay: int = 0,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Classical RK4, the one numpy integrator of the platform's closed loops.

    ``hold = None``: the controller at every stage (a smooth ODE). Otherwise a sampled
    controller: every ``hold`` steps it sees ``x + noise`` on the loop's first ``n_measured``
    state columns (the platform's q and V, the kinematic platform's q, the manipulator's q and
    nu; no noise without a stream); its output ``u`` is held, and its plant part, the first
    ``loop.n_inputs`` columns (wheel torques; a kinematic plant's velocity; wheel and joint
    torques), reaches the plant ``n_delay`` steps later; until the first arrival the plant gets
    zeros. With neither noise nor delay that is the zero-order hold.
    Returns ``(X, U, (D, Y))``: state, commanded control, delivered plant input and the
    measurement the held command came from, at ``out_idx`` steps, shape (N, T, n) (D and Y
    only filled for a held controller).
    """
    n = x.shape[0]
    n_meas, n_in = loop.n_measured, loop.n_inputs
    T = len(out_idx)
    X, U = np.empty((n, T, loop.nx)), np.empty((n, T, loop.nu))
    D, Y = np.empty((n, T, n_in)), np.empty((n, T, n_meas))
    is_out = np.zeros(n_steps + 1, dtype=bool)
    is_out[out_idx] = True
    slot = 0
    h2, h6 = dt / 2, dt / 6
    pending: collections.deque[tuple[int, np.ndarray]] = collections.deque()
    delivered = np.zeros((n, n_in))
    u_ctrl = measured = None

    def sample(k: int) -> None:
        nonlocal u_ctrl, measured
        measured = x[:, :n_meas].copy()
        if noise is not None:
            measured += noise.next()[:, :n_meas]
        xm = x.copy()
        xm[:, :n_meas] = measured
        u_ctrl = np.array(loop.control(k * dt, xm, ref[2 * k]), dtype=float)
        pending.append((k + n_delay, u_ctrl[:, :n_in].copy()))

    def arrive(k: int) -> None:
        nonlocal delivered
        while pending and pending[0][0] <= k:
            delivered = pending.popleft()[1]

    def record(u: np.ndarray) -> None:
        nonlocal slot
        X[:, slot], U[:, slot] = x, u
        if hold is not None:
            D[:, slot], Y[:, slot] = delivered, measured
        slot += 1

    every_stage = hold is None
    for k in range(n_steps):
        t = k * dt
        if every_stage:
            u = u_sent = loop.control(t, x, ref[2 * k])
        else:
            if k % hold == 0:
                sample(k)
            arrive(k)
            assert u_ctrl is not None and measured is not None
            u_sent = u_ctrl
            u = u_ctrl.copy()
            u[:, :n_in] = delivered
        k1 = loop.rate(t, x, u)
        if is_out[k]:
            record(u_sent)
        if not np.isfinite(k1).all():
            _raise_nonfinite(t, x, u_sent, loop, k1)
        xm = x + h2 * k1
        if every_stage:
            u = loop.control(t + h2, xm, ref[2 * k + 1])
        k2 = loop.rate(t + h2, xm, u)
        xm = x + h2 * k2
        if every_stage:
            u = loop.control(t + h2, xm, ref[2 * k + 1])
        k3 = loop.rate(t + h2, xm, u)
        xm = x + dt * k3
        if every_stage:
            u = loop.control((k + 1) * dt, xm, ref[2 * k + 2])
        k4 = loop.rate((k + 1) * dt, xm, u)  # (k + 1) dt: the grid's time (half_step_grid)
        x = x + h6 * (k1 + 2.0 * (k2 + k3) + k4)
    if every_stage:
        u_end = loop.control(n_steps * dt, x, ref[2 * n_steps])
    else:  # a sample at t_final only when it starts a new period
        if n_steps % hold == 0:
            sample(n_steps)
        arrive(n_steps)
        u_end = u_ctrl
    record(u_end)
    return X, U, (D, Y)


def _adaptive(
    loop: _DynamicLoop | _KinematicLoop,
    reference: Reference,
    d: float | np.ndarray,
    x0: np.ndarray,
    method: str,
    rtol: float,
    atol: float,
    dt: float,
    n_steps: int,
    hold: int | None,
    t_out: np.ndarray,
    out_idx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Adaptive ``solve_ivp`` over the whole batch at once; outputs at ``t_out`` (steps ``out_idx``)."""
    from scipy.integrate import solve_ivp  # only the adaptive methods need it: a lazy import

    n, nx = x0.shape
    scipy_method = {"dop853": "DOP853", "rk45": "RK45"}[method]

    def ref_at(t: float) -> RefSample:
        return sample_for(reference, np.asarray(t), d)

    def solve(
        fun: Callable[[float, np.ndarray], np.ndarray],
        y0: np.ndarray,
        t0: float,
        t1: float,
        t_eval: np.ndarray,
    ) -> np.ndarray:
        sol = solve_ivp(fun, (t0, t1), y0, method=scipy_method, t_eval=t_eval, rtol=rtol, atol=atol)
        if not sol.success:
            raise SimulationError(
                f"solve_ivp ({scipy_method}) failed at t = {sol.t[-1]:.6g} s: {sol.message}",
                time=float(sol.t[-1]) if sol.t.size else t0,
                robot=0,
                quantity="state",
            )
        return sol.y.T.reshape(len(t_eval), n, nx)

    X = np.empty((n, len(t_out), nx))
    U = np.empty((n, len(t_out), loop.nu))
    if hold is None:

        def fun(t: float, y: np.ndarray) -> np.ndarray:
            x = y.reshape(n, nx)
            return loop.rate(t, x, loop.control(t, x, ref_at(t))).ravel()

        Y = solve(fun, x0.ravel(), 0.0, float(t_out[-1]), t_out)
        for i, t in enumerate(t_out):
            X[:, i] = Y[i]
            U[:, i] = loop.control(float(t), Y[i], ref_at(float(t)))
        return X, U
    x = x0
    n_periods = -(-n_steps // hold)
    for j in range(n_periods):
        # period bounds on the same k * dt grid as the output times
        t0, t1 = (j * hold) * dt, min(min((j + 1) * hold, n_steps) * dt, float(t_out[-1]))
        u = loop.control(t0, x, ref_at(t0))
        # output samples in [t0, t1) by step index (exact), plus t_final in the last period
        lo, hi = j * hold, min((j + 1) * hold, n_steps)
        mask = (out_idx >= lo) & (out_idx < hi)
        if j == n_periods - 1:
            mask |= out_idx == n_steps
        t_eval = np.unique(np.concatenate([t_out[mask], [t1]]))

        def fun_held(t: float, y: np.ndarray, u: np.ndarray = u) -> np.ndarray:
            return loop.rate(t, y.reshape(n, nx), u).ravel()

        Y = solve(fun_held, x.ravel(), t0, t1, t_eval)
        for i in np.flatnonzero(mask):
            k = int(np.searchsorted(t_eval, t_out[i]))  # t_eval holds t_out[mask] and t1, sorted
            X[:, i], U[:, i] = Y[k], u
        x = Y[-1]
        if not np.isfinite(x).all():
            _raise_nonfinite(t1, x, u, loop)
    if n_steps % hold == 0:  # t_final starts a new period: record its control, as _rk4 does
        U[:, -1] = loop.control(float(t_out[-1]), X[:, -1], ref_at(float(t_out[-1])))
    return X, U


# ---------------------------------------------------------------------- failures
def _names(loop: _DynamicLoop | _KinematicLoop) -> tuple[list[str], list[str]]:
    names = getattr(loop, "names", None)
    if names is not None:  # a loop with its own layout (manipulator.loop.ManipulatorLoop)
        return names()
    if isinstance(loop, _DynamicLoop):
        return (
            ["q"] * 3 + ["V"] * 2 + ["z"] * loop.nz,
            ["tau"] * 2 + ["V_c"] * 2 + ["z_dot"] * loop.nz,
        )
    return ["q"] * 3, ["V_c"] * 2


def _raise_nonfinite(
    t: float,
    x: np.ndarray,
    u: np.ndarray,
    loop: _DynamicLoop | _KinematicLoop,
    rate: np.ndarray | None = None,
) -> None:
    xn, un = _names(loop)
    checks = [(x, xn), (u, un)]
    if rate is not None:
        checks.append((rate, [f"rate of {name}" for name in xn]))
    raise_first_nonfinite(t, checks)
    raise SimulationError(
        f"simulation became non-finite at t = {t:.6g} s (a state rate)",
        time=float(t),
        robot=0,
        quantity="rate",
    )


def raise_first_nonfinite(t: float, checks: list[tuple[np.ndarray, list[str]]]) -> None:
    """Raise :class:`SimulationError` for the first non-finite entry of the (N, k) arrays.

    ``checks`` pairs each array with its column names; the message names the time, the robot
    and the quantity. Returns quietly when every entry is finite. Loops with their own state
    layout (the mobile manipulator) share it.
    """
    for arr, names in checks:
        bad = ~np.isfinite(arr)
        if bad.any():
            robot, col = (int(i) for i in np.argwhere(bad)[0])
            raise SimulationError(
                f"simulation became non-finite at t = {t:.6g} s: {names[col]} of robot {robot} "
                f"is {show(arr[robot, col])}",
                time=float(t),
                robot=robot,
                quantity=names[col],
            )


def _check_finite(
    X: np.ndarray, U: np.ndarray, t_out: np.ndarray, loop: _DynamicLoop | _KinematicLoop
) -> None:
    # the usual case, at a fraction of the cost: a sum is finite when every term is (a sum of
    # finite terms that overflows falls through to the exact check below)
    with np.errstate(over="ignore", invalid="ignore"):
        if math.isfinite(float(X.sum()) + float(U.sum())):
            return
    bad_t = ~(np.isfinite(X).all(axis=(0, 2)) & np.isfinite(U).all(axis=(0, 2)))
    if bad_t.any():
        i = int(np.argmax(bad_t))
        _raise_nonfinite(float(t_out[i]), X[:, i], U[:, i], loop)
