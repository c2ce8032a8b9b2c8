"""One MPPI control cycle against the plain-C cycle ``../shared/limit/mppi_cycle.c``, same run.

Builds the C yardstick as its README says (``gcc -O3 -march=native -ffast-math
-fopenmp-simd``), runs ``./mppi_cycle K H 200``, and times nonholo on the same work on one
thread: K x H Gaussian (v, w) perturbations drawn in the cycle (counter-based, Box-Muller),
clamped, Euler rollout of the unicycle at 0.05 s, tracking of the C's circle (radius 1 m at
0.4 rad/s) + effort (0.1 w^2 and lambda u^T Sigma^-1 eps) + the C's four obstacles, softmin
weights (lambda 0.3), the weighted update and the warm-start shift, 200 cycles in closed loop
from (0, -0.2, 0). nonholo's cycle does a little more than the C's: it also evaluates the
heading and smoothness terms (at weight 0) and the acceleration diamond (at an infinite limit).

Rows, each the median cycle time of 200 cycles (and its ratio to C's median, same K x H; C
and nonholo's cycle are run twice, alternating, and the faster median of each is kept):

1. ``cycle``: :func:`nonholo.controllers.mppi.mppi_cycle` called from Python, the state
   stepped as the C does (what the C measures);
2. ``in the loop``: ``nh.simulate`` of the kinematic platform under :class:`MPPI`, compiled,
   one robot, ``dt = control_period = 0.05`` (the whole run's time / 200 cycles);
3. ``torque level``: ``nh.simulate`` of the dynamic platform under Backstepping(MPPI) at
   ``dt = 1 ms`` (50 torque-loop steps a cycle), compiled (run time / 200 cycles);
4. ``torque-level MPPI cycle``: :func:`nonholo.controllers.mppi_torque.mppi_torque_cycle`
   called from Python, the same K x H and costs, but wheel-torque samples (std 1 N m, clipped
   to 2 N m) rolled out on the platform's reduced dynamics (mass 10 kg, inertia 5 kg m^2,
   wheel radius 0.2 m, friction 0.05), the platform stepped by the same Euler between cycles;
5. ``torque-level MPPI in the loop``: ``nh.simulate`` of that platform under
   :class:`MPPITorque` at ``dt = control_period = 1 ms``, compiled (run time / 200 cycles).

The C cycle is the unicycle's: the torque-level rows do more work a sample-step (the actuator
clip of two torques and the reduced dynamics before the pose), so their ratio is an upper
bound on what the same C would take for them.

Usage::

    python benchmarks/bench_mppi.py [--cycles 200] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # one thread, as the C cycle

import numpy as np
from bench_core import LIMIT, run_c

OBSTACLES = [[1.0, 0.6, 0.3], [-0.8, 1.2, 0.25], [0.3, 2.1, 0.35], [1.5, 1.8, 0.2]]


def build_c(folder: Path) -> Path:
    """Compile mppi_cycle.c with its README's line; returns the binary."""
    exe = folder / "mppi_cycle"
    cmd = ["gcc", "-O3", "-march=native", "-ffast-math", "-fopenmp-simd", "-o", str(exe)]
    subprocess.run([*cmd, str(LIMIT / "mppi_cycle.c"), "-lm"], check=True, cwd=LIMIT)
    return exe


def law(K: int, H: int, span: float) -> Any:
    """MPPI set to the C cycle's work."""
    from nonholo.controllers import MPPI
    from nonholo.references import Circle

    return MPPI(
        Circle(v=0.4, omega=0.4), samples=K, horizon=H, model_dt=0.05, temperature=0.3,
        gamma=0.3, noise_std=(0.2, 0.4), v_min=-0.5, v_max=0.5, w_max=1.9, a_max=np.inf,
        alpha_max=np.inf, track_weight=5.0, twirl_weight=0.1, obstacles=OBSTACLES, span=span,
    )  # fmt: skip


def nonholo_cycle(K: int, H: int, cycles: int) -> tuple[float, float]:
    """Median cycle time (ms) of the compiled cycle called from Python, and the C's check."""
    from nonholo.controllers import mppi as M
    from nonholo.kernels import jit

    jit.ensure_compiled()
    mp = law(K, H, span=cycles * 0.05 + 1.0)
    prm = mp.parameters(1, 0.0)[0]
    tab, obs = mp.reference_table, mp.obstacles
    M.mppi_cycle(np.zeros(3), 0.0, 0, np.zeros((H, 2)), np.zeros(2), tab, obs, prm)  # compile
    x, y, th, check = 0.0, -0.2, 0.0, 0.0
    u, cmd = np.zeros((H, 2)), np.zeros(2)
    times = []
    for c in range(cycles):
        t0 = time.perf_counter()
        M.mppi_cycle(np.array([x, y, th]), c * 0.05, c, u, cmd, tab, obs, prm)
        u[:-1] = u[1:].copy()  # the warm-start shift, as the C does
        times.append(time.perf_counter() - t0)
        v, w = cmd
        x, y, th = x + v * np.cos(th) * 0.05, y + v * np.sin(th) * 0.05, th + w * 0.05
        check += x + y
    return float(np.median(times) * 1e3), check


PARAMS = dict(mass=10.0, inertia=5.0, wheel_radius=0.2, half_track=0.5, friction=0.05)


def torque_law(K: int, H: int, span: float) -> Any:
    """MPPITorque planning with :func:`law`, on the platform of the torque-level rows."""
    import nonholo as nh
    from nonholo.controllers import MPPITorque

    return MPPITorque(law(K, H, span), nh.Platform(nh.PlatformParams(**PARAMS)),
                      torque_std=(1.0, 1.0), torque_limit=2.0)  # fmt: skip


def nonholo_torque_cycle(K: int, H: int, cycles: int) -> tuple[float, float]:
    """Median cycle time (ms) of the compiled torque-level cycle called from Python."""
    from nonholo.controllers import mppi_torque as MT
    from nonholo.kernels import jit

    jit.ensure_compiled()
    mp = torque_law(K, H, span=cycles * 0.05 + 1.0)
    prm = mp.parameters(1)[0]
    rows: list[float] = []
    mp.model.pack(type("Rows", (), {"n": 1, "params": lambda _, *v: rows.extend(v) or 0})())
    cf = np.array(rows, dtype=float)
    tab, obs = mp.kinematic.reference_table, mp.kinematic.obstacles
    MT.mppi_torque_cycle(np.zeros(3), np.zeros(2), 0.0, 0, np.zeros((H, 2)), np.zeros(2),
                         tab, obs, prm, cf)  # compile  # fmt: skip
    q, V, check = np.array([0.0, -0.2, 0.0]), np.zeros(2), 0.0
    u, cmd = np.zeros((H, 2)), np.zeros(2)
    times = []
    for c in range(cycles):
        t0 = time.perf_counter()
        MT.mppi_torque_cycle(q, V, c * 0.05, c, u, cmd, tab, obs, prm, cf)
        u[:-1] = u[1:].copy()  # the warm-start shift
        times.append(time.perf_counter() - t0)
        V = V + 0.05 * mp.model.forward_dynamics(q, V, cmd)  # the rollout's own Euler step
        q = q + 0.05 * mp.model.kinematics(q, V)
        check += q[0] + q[1]
    return float(np.median(times) * 1e3), check


def torque_in_loop(K: int, H: int, cycles: int) -> float:
    """Run time (ms) per cycle of the compiled loop under MPPITorque (warm: second run)."""
    import nonholo as nh
    from nonholo.models import Actuator, DisturbedPlatform

    mp = torque_law(K, H, span=cycles * 0.05 + 1.0)
    plant = DisturbedPlatform(nh.PlatformParams(**PARAMS), disturbance=None,
                              actuator=Actuator(torque_limit=2.0))  # fmt: skip
    best = []
    for _ in range(2):  # the first run compiles (or loads) the loop
        t0 = time.perf_counter()
        res = nh.simulate(plant, mp, mp.kinematic.reference, (0.0, -0.2, 0.0), V0=(0.0, 0.0),
                          t_final=cycles * 0.05, dt=1e-3, control_period=1e-3, fast=True)  # fmt: skip
        best.append(time.perf_counter() - t0)
    assert res.info["kernel"] == "compiled"
    return best[-1] / cycles * 1e3


def in_loop(K: int, H: int, cycles: int, torque: bool) -> float:
    """Run time (ms) per cycle of a compiled closed loop under MPPI (warm: second run)."""
    import nonholo as nh

    mp = law(K, H, span=cycles * 0.05 + 1.0)
    t_final = cycles * 0.05
    if torque:
        plant = nh.Platform(nh.PlatformParams())
        ctrl = nh.controllers.Backstepping(mp, model=plant, k4=10.0)
        kw = dict(V0=(0.0, 0.0), dt=1e-3, control_period=1e-3)
    else:
        plant, ctrl, kw = nh.KinematicPlatform(), mp, dict(dt=0.05, control_period=0.05)
    best = []
    for _ in range(2):  # the first run compiles (or loads) the loop
        t0 = time.perf_counter()
        res = nh.simulate(plant, ctrl, mp.reference, (0.0, -0.2, 0.0), t_final=t_final,
                          fast=True, **kw)  # fmt: skip
        best.append(time.perf_counter() - t0)
    assert res.info["kernel"] == "compiled"
    return best[-1] / cycles * 1e3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=200)
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_c(Path(tmp))
        for K, H in ((2000, 56), (1000, 56)):
            # alternated twice, the faster of each kept: the machine is shared and noisy
            runs = [(run_c(exe, K, H, a.cycles), nonholo_cycle(K, H, a.cycles)) for _ in (1, 2)]
            c = min((r[0] for r in runs), key=lambda r: r["cycle_ms_median"])
            ms, check = min(r[1] for r in runs)
            rows.append(("cycle", K, H, ms, c["cycle_ms_median"], check, c["check"]))
            for torque in (False, True):
                what = "torque level (Backstepping(MPPI), 1 ms)" if torque else "in the loop"
                ms_loop = in_loop(K, H, a.cycles, torque)
                rows.append((what, K, H, ms_loop, c["cycle_ms_median"], None, None))
            ms_t, check_t = min(nonholo_torque_cycle(K, H, a.cycles) for _ in (1, 2))
            rows.append(("torque-level MPPI cycle", K, H, ms_t, c["cycle_ms_median"], check_t,
                         None))  # fmt: skip
            ms_tl = torque_in_loop(K, H, a.cycles)
            rows.append(("torque-level MPPI in the loop (1 ms)", K, H, ms_tl,
                         c["cycle_ms_median"], None, None))  # fmt: skip
    print("| what | K x H | nonholo (ms/cycle) | C (ms/cycle) | ratio nonholo / C |")
    print("|---|---|---:|---:|---:|")
    for what, K, H, ms, c_ms, *_ in rows:
        print(f"| {what} | {K} x {H} | {ms:.3f} | {c_ms:.3f} | {ms / c_ms:.3f} |")
    for _, K, H, _, _, check, c_check in rows:
        if check is not None and c_check is None:
            print(f"torque-level closed-loop check (sum of x + y), {K} x {H}: {check:.6f}")
        elif check is not None:
            print(f"closed-loop check (sum of x + y over the cycles), {K} x {H}: "
                  f"nonholo {check:.6f}, C {c_check:.6f} (different noise streams)")  # fmt: skip
    if a.json:
        keys = ("what", "K", "H", "nonholo_ms", "c_ms", "check", "c_check")
        a.json.write_text(json.dumps([dict(zip(keys, r, strict=True)) for r in rows], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
