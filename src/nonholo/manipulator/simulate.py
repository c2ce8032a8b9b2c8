"""Closed loop of the mobile manipulator: fixed-step RK4 over a batch of robots.

State per robot ``x = (q, nu, z)``: ``3 + n`` coordinates, ``2 + n`` reduced velocities and
the controller's ``n_states``. The controller runs at every RK4 stage (a smooth ODE, 4th
order), or is held over a ``control_period`` (zero-order hold). The reference does not depend
on the state, so it is sampled once on the half-step grid, as :func:`nonholo.simulate` does.
Only ``method="rk4"`` is offered here.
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
from nonholo.manipulator.references import WholeBodyReference
from nonholo.simulate import _half_step_times, check_timing, raise_first_nonfinite

__all__ = ["simulate_manipulator"]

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


def _rk4_step(
    t: float,
    x: np.ndarray,
    u: np.ndarray,
    dt: float,
    hold: int | None,
    step: int,
    control: Any,
    rate: Any,
) -> np.ndarray:
    """One classical RK4 step; the controller at every stage, or ``u`` held (``hold``)."""
    if hold is None:  # each stage state formed once, for the law and for the rate
        k1 = rate(t, x, u)
        x2 = x + dt / 2 * k1
        k2 = rate(t + dt / 2, x2, control(t + dt / 2, x2, 2 * step + 1))
        x3 = x + dt / 2 * k2
        k3 = rate(t + dt / 2, x3, control(t + dt / 2, x3, 2 * step + 1))
        x4 = x + dt * k3
        k4 = rate(t + dt, x4, control(t + dt, x4, 2 * step + 2))
    else:
        k1 = rate(t, x, u)
        k2 = rate(t + dt / 2, x + dt / 2 * k1, u)
        k3 = rate(t + dt / 2, x + dt / 2 * k2, u)
        k4 = rate(t + dt, x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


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
) -> Any:
    """Simulate one mobile manipulator or a batch in closed loop (see the module docstring).

    Called by :func:`nonholo.simulate` through
    :meth:`~nonholo.manipulator.MobileManipulator.simulate_closed_loop`; the arguments are
    those of :func:`nonholo.simulate`, with ``q0`` of shape (3 + n,) or (N, 3 + n) and ``V0``
    (the initial ``nu``) of shape (2 + n,) or (N, 2 + n). ``fast`` selects the compiled
    kinematics and dynamics kernels (default: when numba is importable); ``rtol``, ``atol``
    belong to adaptive methods and are ignored.

    Returns
    -------
    ManipulatorResult

    Raises
    ------
    ValueError
        For inconsistent arguments, naming the argument, its value and the rule.
    SimulationError
        If a state or torque becomes non-finite (naming time, robot and quantity).
    """
    from nonholo.manipulator.results import ManipulatorResult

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
    model = getattr(controller, "model", None)
    if fast is not None and model is not None:
        model._use_kernel(fast)  # raises if fast=True and numba is missing
    t_final, dt, n_steps, hold = check_timing(reference, t_final, dt, control_period)
    if (
        isinstance(output_every, bool)
        or not isinstance(output_every, int | np.integer)
        or output_every < 1
    ):
        raise ValueError(f"output_every = {show(output_every)}: must be a whole number >= 1")

    nq, nn = plant.n_q, plant.n_nu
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
    if len(sizes) > 1:
        raise ValueError(f"batch sizes disagree: q0, V0 and z0 have {sorted(sizes)} rows")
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
    ref = reference.sample(_half_step_times(n_steps, dt, reference.duration), d)
    use_fast = plant._use_kernel(fast)

    def control(t: float, x: np.ndarray, k: int) -> np.ndarray:
        out = controller.output(t, x[:, :nq], x[:, nq : nq + nn], x[:, nq + nn :], ref[k])
        u = np.empty((n, 2 * nn + nz))
        u[:, :nn] = out.tau
        u[:, nn : 2 * nn] = out.V_c
        u[:, 2 * nn :] = out.z_dot
        return u

    def rate(t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        q, nu = x[:, :nq], x[:, nq : nq + nn]
        tau = plant.applied_torque(t, q, nu, u[:, :nn])
        out = np.empty_like(x)
        out[:, :nq] = plant.kinematics(q, nu)
        out[:, nq : nq + nn] = plant.forward_dynamics(q, nu, tau, fast=use_fast)
        out[:, nq + nn :] = u[:, 2 * nn :]
        return out

    out_idx = np.arange(0, n_steps + 1, output_every)
    if out_idx[-1] != n_steps:
        out_idx = np.append(out_idx, n_steps)
    t_out = np.minimum(out_idx * dt, reference.duration)
    X = np.empty((n, out_idx.size, nx))
    U = np.empty((n, out_idx.size, 2 * nn + nz))
    names = ["q"] * nq + ["nu"] * nn + ["z"] * nz
    unames = ["tau"] * nn + ["V_c"] * nn + ["z_dot"] * nz

    def check(t: float, x: np.ndarray, u: np.ndarray) -> None:
        raise_first_nonfinite(t, [(x, names), (u, unames)])

    started = time.perf_counter()
    # Overflow and NaN are caught by the finiteness checks and reported as SimulationError
    # (time, robot, quantity); numpy's own warnings would only precede that message.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        x = x0
        j = 0
        u = np.empty(0)
        for step in range(n_steps + 1):
            t = step * dt
            if hold is None or step % hold == 0:
                u = control(min(t, reference.duration), x, 2 * step)
            if j < out_idx.size and out_idx[j] == step:
                check(t, x, u)
                X[:, j], U[:, j] = x, u
                j += 1
            if step == n_steps:
                break
            try:
                x = _rk4_step(t, x, u, dt, hold, step, control, rate)
            except np.linalg.LinAlgError as exc:  # a stage state overflowed into the solves
                raise SimulationError(
                    f"simulation became non-finite at t = {t:.6g} s: {exc} in a stage of the "
                    "RK4 step (the state left the finite numbers)",
                    time=float(t),
                    robot=0,
                    quantity="rate",
                ) from None
            if not np.isfinite(x).all():
                check(t + dt, x, u)
    wall = time.perf_counter() - started
    log.info("manipulator: %d robots x %d steps in %.3g s", n, n_steps, wall)
    if not batched:
        X, U = X[0], U[0]
    info = {
        "method": "rk4",
        "dt": dt,
        "t_final": t_final,
        "n_robots": n,
        "control_period": control_period,
        "output_every": int(output_every),
        "kernel": "numba" if use_fast else "numpy",
        "seconds": wall,
    }
    return ManipulatorResult.from_arrays(
        t_out, X, U, plant=plant, controller=controller, reference=reference, info=info
    )
