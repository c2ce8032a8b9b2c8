"""Closed loop of the mobile manipulator: fixed-step RK4 over a batch of robots.

State per robot ``x = (q, nu, z)``: ``3 + n`` coordinates, ``2 + n`` reduced velocities and
the controller's ``n_states``. The controller runs at every RK4 stage (a smooth ODE, 4th
order), or is held over a ``control_period`` (zero-order hold), or is sampled: a ``sensor``
adds seeded noise to the ``q`` and ``nu`` it sees, a ``delay`` holds back its wheel and joint
torques (``simulate._rk4``'s sampled controller, numpy or compiled). The reference does not depend
on the state, so it is sampled once on the half-step grid, as :func:`nonholo.simulate` does.
Only ``method="rk4"`` is offered here: the integrator is :func:`nonholo.simulate`'s own (its
numpy ``_rk4``, or the compiled loop the core composes from the plant's and the controller's
compiled forms, :class:`~nonholo.manipulator.loop.ManipulatorLoop`).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from nonholo._memory import SIMULATION_REMEDY, check_memory, simulation_estimate
from nonholo._validation import show
from nonholo.controllers.base import TorqueController
from nonholo.exceptions import SimulationError
from nonholo.kernels.builder import NotCompilable
from nonholo.manipulator.loop import ManipulatorLoop
from nonholo.manipulator.references import WholeBodyReference
from nonholo.results import SimResult
from nonholo.sensing import Sensor
from nonholo.simulate import (
    _composed,
    _half_step_times,
    _rk4,
    check_delay,
    check_timing,
    compiled_sampled_loop,
    raise_first_nonfinite,
)

__all__ = ["simulate_manipulator"]


def _compiled_run(
    loop: ManipulatorLoop,
    reference: WholeBodyReference,
    x0: np.ndarray,
    dt: float,
    n_steps: int,
    hold: int | None,
    out_idx: np.ndarray,
) -> tuple[tuple[np.ndarray, np.ndarray] | None, str, int]:
    """The loop in the compiled core: ``((X, U), "", threads)``, or ``(None, why, 1)``."""
    from nonholo.kernels import compose, jit

    _first_control(loop, reference, x0)
    try:
        make_rate, make_control = loop.compiled_parts()
    except NotCompilable as exc:
        return None, str(exc), 1
    if not jit.numba_available():
        return None, "numba cannot be imported (pip install --force-reinstall numba)", 1
    n = x0.shape[0]
    try:
        composed = _composed(
            loop, ("every stage" if hold is None else "held", n, n_steps),
            lambda: compose.compose(
                n, loop.nq + loop.nn, loop.nz, loop.nu, loop.zdot_row, make_rate, make_control,
                hold is None, label=loop.label(n), ref_rows=loop.ref_rows,
            ),
        )  # fmt: skip
    except NotCompilable as exc:
        return None, str(exc), 1
    table = loop.reference_table(reference, dt, n_steps)
    idx = np.zeros(n, dtype=np.int64)
    out = np.ascontiguousarray(out_idx, dtype=np.int64)
    X, U, threads = composed.run(x0, table, idx, dt, n_steps, hold or 0, out)
    return (X, U), "", threads


def _first_control(loop: ManipulatorLoop, reference: WholeBodyReference, x0: np.ndarray) -> None:
    """The numpy form checks what the compiled one cannot report (a law's missing reference
    cart): one evaluation at the start raises its message before anything is compiled."""
    first = reference.sample(np.zeros(1), loop.plant.com_offset)[0]
    loop.control(0.0, x0[:1], first)


log = logging.getLogger(__name__)


def _state(name: str, value: Any, size: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {show(value)}: must be {size} real numbers (or N rows)") from None
    if arr.ndim not in (1, 2) or arr.shape[-1] != size:
        raise ValueError(f"{name} has shape {arr.shape}: must be ({size},) or (N, {size})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {show(value)}: must be finite")
    return arr


def simulate_manipulator(
    plant: Any,
    controller: TorqueController,
    reference: WholeBodyReference,
    q0: Any,
    V0: Any = None,
    *,
    t_final: float = 10.0,
    dt: float = 2e-3,
    method: str = "rk4",
    rtol: float | None = None,
    atol: float | None = None,
    control_period: float | None = None,
    output_every: int = 1,
    z0: Any = None,
    fast: bool | None = None,
    sensor: Sensor | None = None,
    delay: float = 0.0,
) -> Any:
    """Simulate one mobile manipulator or a batch in closed loop (see the module docstring).

    Called by :func:`nonholo.simulate` through
    :meth:`~nonholo.manipulator.MobileManipulator.simulate_closed_loop`; the arguments are
    those of :func:`nonholo.simulate`, with ``q0`` of shape (3 + n,) or (N, 3 + n) and ``V0``
    (the initial ``nu``) of shape (2 + n,) or (N, 2 + n). ``fast`` selects the compiled
    kinematics and dynamics kernels (default: when numba is importable); ``rtol``, ``atol``
    belong to adaptive methods and are ignored. ``sensor`` (a :class:`~nonholo.sensing.Sensor`
    with ``3 + n`` entries of ``q_std`` and ``2 + n`` of ``V_std``) and ``delay`` (s, a whole
    multiple of ``dt``) make the controller sampled, every ``control_period`` (default ``dt``).

    Returns
    -------
    SimResult
        With the arm's fields (:attr:`~nonholo.SimResult.has_arm`).

    Raises
    ------
    ValueError
        For inconsistent arguments, naming the argument, its value and the rule.
    SimulationError
        If a state or torque becomes non-finite (naming time, robot and quantity).
    """
    del rtol, atol
    if not isinstance(controller, TorqueController):
        raise ValueError(
            f"controller = {type(controller).__name__}: a MobileManipulator takes wheel and "
            "joint torques; use WholeBodyIOL or DecentralizedTracking"
        )
    if not isinstance(reference, WholeBodyReference):
        raise ValueError(
            f"reference = {show(reference)}: must be a WholeBodyReference (an end-effector "
            "reference, optionally with a reference cart for the platform)"
        )
    if method != "rk4":
        raise ValueError(f"method = {show(method)}: the mobile manipulator integrates with 'rk4' only")
    if fast is not None and not isinstance(fast, bool):
        raise ValueError(f"fast = {show(fast)}: must be true, false or none")
    t_final, dt, n_steps, hold = check_timing(reference, t_final, dt, control_period)
    if (
        isinstance(output_every, bool)
        or not isinstance(output_every, int | np.integer)
        or output_every < 1
    ):
        raise ValueError(f"output_every = {show(output_every)}: must be a whole number >= 1")

    nq, nn = plant.n_q, plant.n_nu
    if sensor is not None and not isinstance(sensor, Sensor):
        raise ValueError(f"sensor = {show(sensor)}: must be a nonholo.sensing.Sensor or None")
    if sensor is not None:
        sensor.check_plant(nq, nn, f"a MobileManipulator with {plant.n_joints} joints")
    n_delay = check_delay(delay, dt)
    sampled = sensor is not None or n_delay > 0
    q0a = _state("q0", q0, nq)
    V0a = np.zeros(nn) if V0 is None else _state("V0", V0, nn)
    nz = int(controller.n_states)
    sizes = {a.shape[0] for a in (q0a, V0a) if a.ndim == 2}
    z0a = None
    if z0 is not None:
        if nz == 0:
            raise ValueError("z0: this controller has no state (n_states = 0); omit z0")
        z0a = _state("z0", z0, nz)
        if z0a.ndim == 2:
            sizes.add(z0a.shape[0])
    if sensor is not None and sensor.batch_size is not None:
        sizes.add(sensor.batch_size)
    if len(sizes) > 1:
        raise ValueError(
            f"batch sizes disagree: q0, V0, z0 and the sensor's seeds have {sorted(sizes)} rows"
        )
    if 0 in sizes:
        raise ValueError("q0 holds no robot: a batch needs N >= 1")
    batched = bool(sizes)
    n = sizes.pop() if sizes else 1
    nx = nq + nn + nz
    x0 = np.zeros((n, nx))
    x0[:, :nq] = q0a
    x0[:, nq : nq + nn] = V0a
    x0[:, nq + nn :] = controller.initial_state(n) if z0a is None else z0a

    d = plant.com_offset
    # the peak memory checked before anything is allocated: the grid keeps the times, the
    # end-effector point, velocity and acceleration (9) and a base cart's 7 floats per time
    n_out = -(-n_steps // output_every) + 1
    estimate = simulation_estimate(
        n, n_steps, n_out, nx, 2 * nn + nz, reference_floats=10 if reference.base is None else 17
    )
    robots = f"{n} robot{'s' if n != 1 else ''}"
    check_memory(
        estimate,
        f"the run ({n_steps} steps, {n_out} recorded samples of {robots})",
        SIMULATION_REMEDY,
    )
    loop = ManipulatorLoop(plant, controller)
    out_idx = np.arange(0, n_steps + 1, output_every)
    if out_idx[-1] != n_steps:
        out_idx = np.append(out_idx, n_steps)
    t_out = np.minimum(out_idx * dt, reference.duration)
    started = time.perf_counter()
    kernel, why, threads = "numpy", "", 1
    arrays = seen = None
    if sampled and fast is not False:
        _first_control(loop, reference, x0)
        ran, why = compiled_sampled_loop(
            loop, lambda: (loop.reference_table(reference, dt, n_steps), np.zeros(n, np.int64)),
            x0, dt, n_steps, hold or 1, out_idx, sensor, n_delay,
            zdot_row=loop.zdot_row, label=loop.label(n), ref_rows=loop.ref_rows,
        )  # fmt: skip
        if ran is None and fast:
            raise ValueError(f"fast = True: {why}")
        if ran is not None:
            X_, U_, D_, Y_, threads = ran
            arrays, seen = (X_, U_), (D_, Y_)
        kernel = "compiled" if arrays is not None else "numpy"
    elif fast is not False:
        arrays, why, threads = _compiled_run(loop, reference, x0, dt, n_steps, hold, out_idx)
        if arrays is None and fast:
            raise ValueError(f"fast = True: {why}")
        kernel = "compiled" if arrays is not None else "numpy"
    if arrays is None:
        ref = reference.sample(_half_step_times(n_steps, dt, reference.duration), d)
        # Overflow and NaN are caught by the finiteness checks and reported as SimulationError
        # (time, robot, quantity); numpy's own warnings would only precede that message.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            try:
                if sampled:
                    noise = sensor.stream(n) if sensor is not None else None
                    *arrays, seen = _rk4(
                        loop, ref, x0, dt, n_steps, hold or 1, out_idx, noise, n_delay
                    )
                else:
                    arrays = _rk4(loop, ref, x0, dt, n_steps, hold, out_idx)[:2]
            except np.linalg.LinAlgError as exc:  # a stage state overflowed into the solves
                raise SimulationError(
                    f"simulation became non-finite: {exc} in a stage of an RK4 step (the "
                    "state left the finite numbers)",
                    time=float("nan"),
                    robot=0,
                    quantity="rate",
                ) from None
    X, U = arrays
    xn, un = loop.names()
    if not (np.isfinite(X).all() and np.isfinite(U).all()):
        bad_t = ~(np.isfinite(X).all(axis=(0, 2)) & np.isfinite(U).all(axis=(0, 2)))
        i = int(np.argmax(bad_t))
        raise_first_nonfinite(float(t_out[i]), [(X[:, i], xn), (U[:, i], un)])
    wall = time.perf_counter() - started
    log.info("manipulator: %d robots x %d steps in %.3g s", n, n_steps, wall)
    if not batched:
        X, U = X[0], U[0]
        seen = None if seen is None else (seen[0][0], seen[1][0])
    info = {
        "method": "rk4",
        "dt": dt,
        "t_final": t_final,
        "n_robots": n,
        "control_period": control_period,
        "output_every": int(output_every),
        "kernel": kernel,
        "threads": threads,
        "seconds": wall,
    }
    if why and kernel == "numpy":
        info["kernel_reason"] = why
    if sampled:
        info["delay"] = n_delay * dt
        info["sensor"] = None if sensor is None else sensor.as_dict()
    return SimResult.from_arrays(
        t_out, X, U, plant=plant, controller=controller, reference=reference, info=info,
        seen=seen,
    )  # fmt: skip
