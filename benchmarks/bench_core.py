"""The compiled simulation core against the plain-C paper loop, measured in the same run.

Builds ``../shared/limit/paper_loop.c`` (its README: ``gcc -O3 -march=native -fopenmp``), runs
it next to nonholo, and reports every figure as a ratio to the C run of the same work. The
machine is shared and noisy: each timing is the median of several repetitions, and C and
nonholo alternate. Rows (the targets of the compiled-core issue):

1. the paper loop, a batch of 10 000 robots for 2 s (every 20th step recorded), 2 threads:
   robot-steps/s against ``paper_loop 10000 2000 2 3 0.0``;
2. the paper loop, one robot for 20 s at 1 ms, every step recorded: seconds against
   ``paper_loop 1 20000 1 5 0.0``;
3. every shipped platform scenario, run as shipped (warm): integration steps/s against the C
   single-robot rate;
4. scenarios/robust_circle.toml under each controller of ``nonholo compare``, a batch of 2 000
   robots for 5 s, every 20th step: robot-steps/s against the C batch rate;
5. the first run of robust_circle in a fresh process, with an empty and with a warm cache,
   against a process that only imports numpy, scipy and matplotlib.pyplot.

Usage::

    python benchmarks/bench_core.py [--quick] [--single] [--cpu] [--json FILE]

``--single`` runs rows 2 and 3 only (the single runs), with more repetitions; ``--cpu`` times
them (nonholo's and C's) by process CPU time instead of wall time, which a machine loaded by
other processes slows much less (it does not count the time the process waits for a core).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LIMIT = ROOT.parent / "shared" / "limit"


def build_c(folder: Path) -> Path:
    """Compile the C yardstick as its README says; returns the binary."""
    exe = folder / "paper_loop"
    cmd = ["gcc", "-O3", "-march=native", "-fopenmp", "-o", str(exe)]
    subprocess.run([*cmd, str(LIMIT / "paper_loop.c"), "-lm"], check=True, cwd=LIMIT)
    return exe


def run_c(exe: Path, *args: Any) -> dict[str, Any]:
    out = subprocess.run([str(exe), *map(str, args)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def median_time(fn: Any, reps: int, clock: Any = time.perf_counter) -> float:
    times = []
    for _ in range(reps):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return float(np.median(times))


def c_cpu_seconds(exe: Path, *args: Any) -> float:
    """CPU seconds (user + system) of one of the C program's repetitions.

    The program runs ``REPS + 1`` repetitions (one warm-up); its process's CPU time, from
    ``getrusage(RUSAGE_CHILDREN)``, over them (its start-up, about a millisecond, is included:
    the C figure errs on the slow side).
    """
    import resource

    def used() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    before = used()
    run_c(exe, *args)
    return (used() - before) / (int(args[3]) + 1)


def paper_setup(n: int) -> tuple[Any, Any, Any, np.ndarray]:
    import nonholo as nh

    plant = nh.Platform(nh.PlatformParams(mass=10.0, inertia=5.0, wheel_radius=2.0,
                                          half_track=0.5, com_offset=0.0))  # fmt: skip
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(2.0, 2.0), plant, k4=10.0)
    ref = nh.references.Circle(v=2.5, omega=1.0)
    if n == 1:
        return plant, ctrl, ref, np.array([-1.0, -1.0, 0.0])
    rng = np.random.default_rng(1)
    q0 = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(-0.5, 0.5, n)])
    q0[0] = (-1.0, -1.0, 0.0)
    return plant, ctrl, ref, q0


def fresh_process(code: str, env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=env, capture_output=True)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, smaller batches")
    ap.add_argument("--single", action="store_true", help="rows 2 and 3 only (the single runs)")
    ap.add_argument("--cpu", action="store_true", help="rows 2 and 3 by CPU time, not wall time")
    ap.add_argument("--scenarios", nargs="+", metavar="NAME", help="row 3 for these scenarios only")
    ap.add_argument("--json", help="also write the table as JSON to this file")
    args = ap.parse_args(argv)
    reps = 3 if args.quick else 9 if args.single else 5
    import nonholo as nh
    from nonholo import compare as cmp
    from nonholo.exceptions import ScenarioError
    from nonholo.scenario import load_scenario

    rows: list[dict[str, Any]] = []
    work = Path(tempfile.mkdtemp())
    exe = build_c(work)

    def row(name: str, ratio: float, target: str, detail: str) -> None:
        rows.append({"what": name, "ratio": ratio, "target": target, "detail": detail})
        print(f"{name:58s} {ratio:7.3f}  (target {target}; {detail})", flush=True)

    # 1. batch paper loop
    if not args.single:
        n_batch = 2000 if args.quick else 10_000
        plant, ctrl, ref, q0 = paper_setup(n_batch)
        run = lambda: nh.simulate(plant, ctrl, ref, q0, t_final=2.0, dt=1e-3, output_every=20)  # noqa: E731
        run()  # compile or load the cache
        ours = n_batch * 2000 / median_time(run, reps)
        c = run_c(exe, n_batch, 2000, 2, reps, 0.0)["robot_steps_per_s"]
        row(f"paper loop, batch {n_batch}, 2 s, 2 threads", ours / c, ">= 0.5",
            f"{ours / 1e6:.1f} vs C {c / 1e6:.1f} M robot-steps/s")  # fmt: skip

    # 2. one robot, 20 s, every step
    plant, ctrl, ref, q0 = paper_setup(1)
    run = lambda: nh.simulate(plant, ctrl, ref, q0, t_final=20.0, dt=1e-3)  # noqa: E731
    run()
    clock = time.process_time if args.cpu else time.perf_counter
    ours_s = median_time(run, 4 * reps if args.cpu else reps, clock)
    if args.cpu:
        c_s = c_cpu_seconds(exe, 1, 20000, 1, 4 * reps, 0.0)
    else:
        c_s = run_c(exe, 1, 20000, 1, reps, 0.0)["wall_median"]
    what = "CPU time" if args.cpu else "time"
    row(f"paper loop, one robot, 20 s at 1 ms ({what} / C {what})", ours_s / c_s,
        "<= 2", f"{ours_s * 1e3:.1f} ms vs C {c_s * 1e3:.1f} ms")  # fmt: skip
    c_single = 20000 / c_s

    # 3. every shipped platform scenario, as shipped
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        if args.scenarios and path.stem not in args.scenarios:
            continue
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:  # a study file (mm_robust.toml), not one scenario
            print(f"{path.name}: not a scenario ({exc}); skipped", flush=True)
            continue
        if not isinstance(sc.plant, nh.Platform | nh.KinematicPlatform):
            continue
        sc.run()
        secs = median_time(sc.run, 4 * reps if args.cpu else reps, clock)
        steps = round(sc.sim.get("t_final", 20.0) / sc.sim.get("dt", 1e-3))
        n = np.atleast_2d(np.asarray(sc.q0)).shape[0]
        rate = n * steps / secs
        kernel = sc.run().info["kernel"]
        row(f"{path.name} as shipped ({kernel})", rate / c_single, ">= 0.5",
            f"{rate / 1e6:.2f} M steps/s, {steps} steps x {n}")  # fmt: skip

    if args.single:
        return _finish(args, rows, work)

    # 4. robust_circle under each compare controller, batch 2000 x 5 s
    sc = load_scenario(ROOT / "scenarios" / "robust_circle.toml")
    n_rc = 500 if args.quick else 2000
    rng = np.random.default_rng(2)
    q0 = np.asarray(sc.q0, dtype=float) + rng.normal(0, 0.2, (n_rc, 3))
    # The scenario's own step (dt = 5 ms): 5 s is 1000 steps of it. The C loop's rate is per
    # robot-step whatever its dt, so it runs 5000 steps of 1 ms for a timing long enough to read.
    rc_steps = round(5.0 / sc.sim.get("dt", 1e-3))
    c_batch = run_c(exe, n_rc, 5000, 2, reps, 0.0)["robot_steps_per_s"]
    for name in ("backstepping", "robust_damping", "sliding_mode", "adaptive", "neural"):
        p, k = cmp.CONTROLLERS[name](sc)
        batch = dataclasses.replace(sc, plant=p, controller=k, q0=q0)
        batch = dataclasses.replace(batch, V0=np.zeros((n_rc, 2)))
        run = lambda b=batch: b.run(t_final=5.0, output_every=20)  # noqa: E731
        res = run()
        ours = n_rc * rc_steps / median_time(run, max(2, reps - 2))
        target = ">= 0.05" if name == "neural" else ">= 0.15"
        row(f"robust_circle, {name}, batch {n_rc} x 5 s ({res.info['kernel']})", ours / c_batch,
            target, f"{ours / 1e6:.2f} vs C {c_batch / 1e6:.1f} M robot-steps/s")  # fmt: skip

    # 5. first run in a fresh process: empty and warm cache, against a bare import. Without
    # PYTHONDONTWRITEBYTECODE (an installed package has its bytecode; with it, an editable
    # install recompiles nonholo's sources in every process while the baseline's libraries
    # load theirs); one warm-up process each first (bytecode written, the page cache filled).
    # benchmarks/bench_startup.py splits these runs into import, numba and compile times.
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cold = Path(tempfile.mkdtemp())
    env["NONHOLO_CACHE_DIR"] = str(cold)
    env.pop("NUMBA_CACHE_DIR", None)
    code = (f"from nonholo.scenario import load_scenario; "
            f"load_scenario({str(ROOT / 'scenarios' / 'robust_circle.toml')!r}).run()")  # fmt: skip
    bare = "import numpy, scipy, matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot"
    fresh_process(bare, env)
    fresh_process("import nonholo.scenario", env)
    t_cold = fresh_process(code, env)
    bares, warms = [], []
    for _ in range(3):  # alternated, so that both see the same load
        bares.append(fresh_process(bare, env))
        warms.append(fresh_process(code, env))
    t_bare, t_warm = float(np.median(bares)), float(np.median(warms))
    row("robust_circle first run, empty cache (time / bare import)", t_cold / t_bare, "<= 10",
        f"{t_cold:.1f} s vs {t_bare:.2f} s")  # fmt: skip
    row("robust_circle first run, warm cache (time / bare import)", t_warm / t_bare, "<= 1.5",
        f"{t_warm:.2f} s vs {t_bare:.2f} s")  # fmt: skip
    shutil.rmtree(cold, ignore_errors=True)
    return _finish(args, rows, work)


def _finish(args: argparse.Namespace, rows: list[dict[str, Any]], work: Path) -> int:
    """Remove the C build folder and write the JSON table if asked."""
    shutil.rmtree(work, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
