"""Throughput of nonholo.simulate on the paper's closed loop, against scipy and python-control.

The loop (Section 5 of the paper): ``Platform`` (physical model, m = 10 kg, I = 5 kg m^2,
rho = 2 m, R = 0.5 m, d = 0) under ``Backstepping(VelocityGain(2, 2), model=plant, k4=10)``
tracking ``Circle(v=2.5, omega=1)`` from q0 = (-1, -1, 0); 20 s at dt = 1e-3 (20 000 RK4 steps).
Batches spread q0 with a seeded rng.

Rows:

* nonholo's numpy path (``fast=False``) and numba kernel (``fast=True``, 1 and 2 numba
  threads; compiled in a warm-up run that is not timed) for N = 1, 100, 10^4 robots;
* baselines for one robot on the same loop: ``scipy.integrate.solve_ivp`` (RK45, DOP853,
  rtol = 1e-9, atol = 1e-12) on a hand-written scalar right-hand side, and python-control's
  ``input_output_response`` on an interconnection of two ``nlsys`` (plant with torque input,
  static controller), same solver and tolerances; both report on the same 1 ms output grid.

"robot-steps/s" is N * (t_final / dt) / seconds for every row (for the adaptive baselines:
simulated 1 ms intervals per second). The ratio columns are throughputs relative to nonholo's
numpy and numba runs of one robot (higher is faster). Speed is measured, never asserted.

Usage::

    python benchmarks/bench_simulate.py            # full run, several minutes
    python benchmarks/bench_simulate.py --quick    # 0.5 s horizon, smoke test
"""

from __future__ import annotations

import argparse
import math
import os
import platform as host
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

import nonholo as nh
from nonholo.controllers import Backstepping, VelocityGain
from nonholo.kernels.compose import PARALLEL_MIN_WORK
from nonholo.references import Circle

# ---------------------------------------------------------------------- the paper's loop
MASS, INERTIA, RHO, HALF_TRACK = 10.0, 5.0, 2.0, 0.5
K1, K2, KY, K4 = 2.0, 2.0, 1.0, 10.0
V_R, W_R = 2.5, 1.0
Q0 = (-1.0, -1.0, 0.0)
DT = 1e-3
SIZES = (1, 100, 10_000)

PLANT = nh.Platform(
    nh.PlatformParams(
        mass=MASS, inertia=INERTIA, wheel_radius=RHO, half_track=HALF_TRACK, com_offset=0.0
    ),
    model="physical",
)
CONTROLLER = Backstepping(VelocityGain(K1, K2, ky=KY), model=PLANT, k4=K4)
REFERENCE = Circle(v=V_R, omega=W_R)


def initial_poses(n: int) -> np.ndarray:
    """q0 for one robot, or n robots spread around it (seeded)."""
    if n == 1:
        return np.array(Q0)
    rng = np.random.default_rng(20240601)
    spread = np.column_stack(
        [
            rng.uniform(-1.0, 1.0, n),
            rng.uniform(-1.0, 1.0, n),
            rng.uniform(-np.pi / 2, np.pi / 2, n),
        ]
    )
    return np.array(Q0) + spread


def run_nonholo(n: int, t_final: float, fast: bool) -> nh.SimResult:
    output_every = 1 if n == 1 else 1000  # large batches keep every 1000th step (memory)
    return nh.simulate(
        PLANT,
        CONTROLLER,
        REFERENCE,
        initial_poses(n),
        t_final=t_final,
        dt=DT,
        fast=fast,
        output_every=output_every,
    )


# ---------------------------------------------------------------------- hand-written loop
def reference(t: float) -> tuple[float, float, float]:
    """Circle(2.5, 1) from the origin at d = 0: q_r(t)."""
    th = W_R * t
    r = V_R / W_R
    return r * math.sin(th), r * (1.0 - math.cos(th)), th


def control(t: float, q: tuple[float, ...], V: tuple[float, ...]) -> tuple[float, float]:
    """Backstepping of Eq. (14) at d = 0, friction 0 (so Cbar V + Fbar = 0): wheel torques."""
    x, y, th = q
    v, w = V
    xr, yr, thr = reference(t)
    c, s = math.cos(th), math.sin(th)
    dx, dy = xr - x, yr - y
    e1, e2, e3 = c * dx + s * dy, -s * dx + c * dy, thr - th  # Eq. (12)
    s3, c3 = math.sin(e3), math.cos(e3)
    e1d, e2d, e3d = V_R * c3 + w * e2 - v, V_R * s3 - w * e1, W_R - w  # Eq. (13)
    v_c = K1 * e1 + V_R * c3  # Eq. (14)
    w_c = W_R + KY * e2 * V_R + K2 * V_R * s3
    v_c_dot = K1 * e1d - V_R * s3 * e3d  # dV_r = 0 on the circle
    w_c_dot = KY * e2d * V_R + K2 * V_R * c3 * e3d
    u1 = MASS * (v_c_dot + K4 * (v_c - v))  # Mbar (V_c_dot + k4 (V_c - V))
    u2 = INERTIA * (w_c_dot + K4 * (w_c - w))
    return 0.5 * RHO * (u1 + u2 / HALF_TRACK), 0.5 * RHO * (u1 - u2 / HALF_TRACK)  # Bbar^-1


def plant_rate(q: tuple[float, ...], V: tuple[float, ...], tau: tuple[float, float]) -> list[float]:
    """q_dot = S(q) V, V_dot = Mbar^-1 Bbar tau (d = 0, no friction)."""
    th, (v, w) = q[2], V
    return [
        v * math.cos(th),
        v * math.sin(th),
        w,
        (tau[0] + tau[1]) / RHO / MASS,
        HALF_TRACK * (tau[0] - tau[1]) / RHO / INERTIA,
    ]


def closed_loop_rhs(t: float, z: np.ndarray) -> list[float]:
    q, V = (z[0], z[1], z[2]), (z[3], z[4])
    return plant_rate(q, V, control(t, q, V))


def run_solve_ivp(method: str, t_final: float) -> tuple[np.ndarray, Any]:
    t_eval = np.arange(round(t_final / DT) + 1) * DT
    sol = solve_ivp(
        closed_loop_rhs,
        (0.0, t_final),
        [*Q0, 0.0, 0.0],
        method=method,
        t_eval=t_eval,
        rtol=1e-9,
        atol=1e-12,
    )
    assert sol.success, sol.message
    return sol.y[:, -1], sol


def run_python_control(t_final: float) -> tuple[np.ndarray, Any]:
    import control as ct

    plant = ct.nlsys(
        lambda t, x, u, p: np.array(plant_rate(x[:3], x[3:5], (u[0], u[1]))),
        lambda t, x, u, p: x,
        states=["x", "y", "th", "v", "w"],
        inputs=["tau1", "tau2"],
        outputs=["x", "y", "th", "v", "w"],
        name="platform",
    )
    ctrl = ct.nlsys(
        None,
        lambda t, x, u, p: np.array(control(t, (u[0], u[1], u[2]), (u[3], u[4]))),
        inputs=["x", "y", "th", "v", "w"],
        outputs=["tau1", "tau2"],
        name="backstepping",
    )
    loop = ct.interconnect([plant, ctrl], inplist=[], outlist=["x", "y", "th", "v", "w"])
    t_eval = np.arange(round(t_final / DT) + 1) * DT
    resp = ct.input_output_response(
        loop,
        t_eval,
        0.0,
        X0=[*Q0, 0.0, 0.0],
        solve_ivp_method="RK45",
        solve_ivp_kwargs={"rtol": 1e-9, "atol": 1e-12},
    )
    return np.asarray(resp.states)[:, -1], resp


# ---------------------------------------------------------------------- timing
def timed(fn: Callable[[], Any], min_total: float = 3.0, max_repeat: int = 5) -> tuple[float, Any]:
    """Best wall time of ``fn`` (repeated while the runs are short), and its last value."""
    best, total, k, value = math.inf, 0.0, 0, None
    while k < max_repeat and (k == 0 or total < min_total):
        t0 = time.perf_counter()
        value = fn()
        dt = time.perf_counter() - t0
        best, total, k = min(best, dt), total + dt, k + 1
    return best, value


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="0.5 s horizon (smoke test)")
    args = parser.parse_args(argv)
    t_final = 0.5 if args.quick else 20.0
    n_steps = round(t_final / DT)

    try:
        import numba
    except ImportError:
        numba = None
    rows: list[tuple[str, float, int]] = []  # (configuration, seconds, N)
    notes: list[str] = []
    load0 = os.getloadavg()

    # ---- numba: compile (or load the cache) outside the timings
    threads: list[int] = []
    if numba is not None:
        threads = [k for k in (1, 2) if k <= numba.config.NUMBA_NUM_THREADS]
        t0 = time.perf_counter()
        numba.set_num_threads(max(threads))
        for n in (1, 100):  # serial and threaded kernels
            run_nonholo(n, 0.2, fast=True)
        notes.append(f"numba warm-up (JIT compile or cache load): {time.perf_counter() - t0:.2f} s")
        # the kernels vectorise their own sine and cosine; SVML would only matter to libm's
        notes.append(f"numba SVML in use: {numba.config.USING_SVML}")

    # ---- nonholo
    final_numpy = q_numpy = tau_numpy = np.empty(0)
    for n in SIZES:
        log(f"numpy  N={n} ...")
        sec, res = timed(lambda n=n: run_nonholo(n, t_final, fast=False))
        assert res.info["kernel"] == "numpy"
        rows.append((f"nonholo numpy, N = {n}", sec, n))
        if n == 1:
            final_numpy = np.concatenate([res.q[-1], res.V[-1]])
            q_numpy, tau_numpy = res.q, res.tau
        serial = n == 1 or n * n_steps < PARALLEL_MIN_WORK
        for k in threads[:1] if serial else threads:  # the serial kernel ignores threads
            numba.set_num_threads(k)
            log(f"numba  N={n} threads={k} ...")
            sec, res = timed(lambda n=n: run_nonholo(n, t_final, fast=True))
            assert res.info["kernel"] == "numba"
            label = "serial kernel" if serial else f"{k} thread{'s' if k > 1 else ''}"
            rows.append((f"nonholo numba, {label}, N = {n}", sec, n))
            if n == 1:
                dq = np.max(np.abs(res.q - q_numpy))
                dtau = np.max(np.abs(res.tau - tau_numpy))
        if n == 1 and threads:
            notes.append(f"numba vs numpy, N = 1: max |dq| = {dq:.1e}, max |dtau| = {dtau:.1e}")
    if threads:
        numba.set_num_threads(max(threads))

    # ---- baselines, N = 1
    for method in ("RK45", "DOP853"):
        log(f"solve_ivp {method} ...")
        sec, (final, sol) = timed(lambda m=method: run_solve_ivp(m, t_final))
        rows.append((f"scipy solve_ivp {method} (rtol 1e-9), hand-written RHS, N = 1", sec, 1))
        dev = np.max(np.abs(final - final_numpy))
        notes.append(
            f"solve_ivp {method}: {sol.nfev} RHS calls, {sol.t.size - 1} output intervals; "
            f"final state differs from nonholo RK4 by {dev:.1e}"
        )
    try:
        import control

        log("python-control input_output_response ...")
        sec, (final, _) = timed(lambda: run_python_control(t_final), max_repeat=2)
        rows.append(
            (
                f"python-control {control.__version__} input_output_response (RK45, rtol 1e-9), "
                "N = 1",
                sec,
                1,
            )
        )
        dev = np.max(np.abs(final - final_numpy))
        notes.append(f"python-control: final state differs from nonholo RK4 by {dev:.1e}")
    except ImportError:
        notes.append("python-control not installed: its row is missing")

    # ---- table
    def rate(sec: float, n: int) -> float:
        return n * n_steps / sec

    base_numpy = next(rate(s, n) for c, s, n in rows if c == "nonholo numpy, N = 1")
    base_numba = next(
        (rate(s, n) for c, s, n in rows if c.startswith("nonholo numba") and n == 1), math.nan
    )
    print(
        f"\nClosed loop of the paper, {t_final:g} s at dt = {DT:g} s ({n_steps} RK4 steps); "
        f"{os.cpu_count()} CPUs ({host.processor() or host.machine()}), Python "
        f"{host.python_version()}, numpy {np.__version__}"
        + (f", numba {numba.__version__} ({numba.threading_layer()} threads)" if numba else "")
        + f"; load average {load0[0]:.1f} at start, {os.getloadavg()[0]:.1f} at end.\n"
    )
    print("| configuration | seconds | robot-steps/s | vs numpy N=1 | vs numba N=1 |")
    print("|---|---:|---:|---:|---:|")
    for conf, sec, n in rows:
        r = rate(sec, n)
        print(f"| {conf} | {sec:.4g} | {r:.3g} | {r / base_numpy:.3g}x | {r / base_numba:.3g}x |")
    print()
    for note in notes:
        print(f"- {note}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
