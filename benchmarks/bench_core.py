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

    python benchmarks/bench_core.py [--quick] [--json FILE] [--only WORD ...]

``--only`` keeps the rows whose name holds one of the words (``--only path_follow neural``:
the path_follow scenario and the neural batch), each still against its own C run.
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


def median_time(fn: Any, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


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
    ap.add_argument("--json", help="also write the table as JSON to this file")
    ap.add_argument("--only", nargs="+", metavar="WORD",
                    help="only the rows whose name contains one of these words")  # fmt: skip
    args = ap.parse_args(argv)

    def wanted(name: str) -> bool:
        return not args.only or any(word in name for word in args.only)

    reps = 3 if args.quick else 5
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
    n_batch = 2000 if args.quick else 10_000
    name = f"paper loop, batch {n_batch}, 2 s, 2 threads"
    if wanted(name):
        plant, ctrl, ref, q0 = paper_setup(n_batch)
        run = lambda: nh.simulate(plant, ctrl, ref, q0, t_final=2.0, dt=1e-3, output_every=20)  # noqa: E731
        run()  # compile or load the cache
        ours = n_batch * 2000 / median_time(run, reps)
        c = run_c(exe, n_batch, 2000, 2, reps, 0.0)["robot_steps_per_s"]
        row(name, ours / c, ">= 0.5", f"{ours / 1e6:.1f} vs C {c / 1e6:.1f} M robot-steps/s")

    # 2. one robot, 20 s, every step (its C run is the single-robot rate of section 3 too)
    c1 = run_c(exe, 1, 20000, 1, reps, 0.0)
    name = "paper loop, one robot, 20 s at 1 ms (time / C time)"
    if wanted(name):
        plant, ctrl, ref, q0 = paper_setup(1)
        run = lambda: nh.simulate(plant, ctrl, ref, q0, t_final=20.0, dt=1e-3)  # noqa: E731
        run()
        ours_s = median_time(run, reps)
        row(name, ours_s / c1["wall_median"], "<= 2",
            f"{ours_s * 1e3:.1f} ms vs C {c1['wall_median'] * 1e3:.1f} ms")  # fmt: skip
    c_single = c1["robot_steps_per_s"]

    # 3. every shipped platform scenario, as shipped
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        if not wanted(f"{path.name} as shipped"):
            continue
        try:
            sc = load_scenario(path)
        except ScenarioError as exc:  # a study file (mm_robust.toml), not one scenario
            print(f"{path.name}: not a scenario ({exc}); skipped", flush=True)
            continue
        if not isinstance(sc.plant, nh.Platform | nh.KinematicPlatform):
            continue
        sc.run()
        secs = median_time(sc.run, reps)
        steps = round(sc.sim.get("t_final", 20.0) / sc.sim.get("dt", 1e-3))
        n = np.atleast_2d(np.asarray(sc.q0)).shape[0]
        rate = n * steps / secs
        kernel = sc.run().info["kernel"]
        row(f"{path.name} as shipped ({kernel})", rate / c_single, ">= 0.5",
            f"{rate / 1e6:.2f} M steps/s, {steps} steps x {n}")  # fmt: skip

    # 4. robust_circle under each compare controller, batch 2000 x 5 s
    sc = load_scenario(ROOT / "scenarios" / "robust_circle.toml")
    n_rc = 500 if args.quick else 2000
    rng = np.random.default_rng(2)
    q0 = np.asarray(sc.q0, dtype=float) + rng.normal(0, 0.2, (n_rc, 3))
    laws = [name for name in ("backstepping", "robust_damping", "sliding_mode", "adaptive", "neural")
            if wanted(f"robust_circle, {name}, batch")]  # fmt: skip
    c_batch = run_c(exe, n_rc, 5000, 2, reps, 0.0)["robot_steps_per_s"] if laws else 0.0
    for name in laws:
        p, k = cmp.CONTROLLERS[name](sc)
        batch = dataclasses.replace(sc, plant=p, controller=k, q0=q0)
        batch = dataclasses.replace(batch, V0=np.zeros((n_rc, 2)))
        run = lambda b=batch: b.run(t_final=5.0, output_every=20)  # noqa: E731
        res = run()
        ours = n_rc * 5000 / median_time(run, max(2, reps - 2))
        target = ">= 0.05" if name == "neural" else ">= 0.15"
        row(f"robust_circle, {name}, batch {n_rc} x 5 s ({res.info['kernel']})", ours / c_batch,
            target, f"{ours / 1e6:.2f} vs C {c_batch / 1e6:.1f} M robot-steps/s")  # fmt: skip

    # 5. first run in a fresh process: empty and warm cache, against a bare import
    if not wanted("robust_circle first run"):
        return _finish(rows, work, args.json)
    env = dict(os.environ)
    cold = Path(tempfile.mkdtemp())
    env["NONHOLO_CACHE_DIR"] = str(cold)
    env.pop("NUMBA_CACHE_DIR", None)
    code = (f"from nonholo.scenario import load_scenario; "
            f"load_scenario({str(ROOT / 'scenarios' / 'robust_circle.toml')!r}).run()")  # fmt: skip
    bare = "import numpy, scipy, matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot"
    t_bare = float(np.median([fresh_process(bare, env) for _ in range(3)]))
    t_cold = fresh_process(code, env)
    t_warm = float(np.median([fresh_process(code, env) for _ in range(3)]))
    row("robust_circle first run, empty cache (time / bare import)", t_cold / t_bare, "<= 10",
        f"{t_cold:.1f} s vs {t_bare:.2f} s")  # fmt: skip
    row("robust_circle first run, warm cache (time / bare import)", t_warm / t_bare, "<= 1.5",
        f"{t_warm:.2f} s vs {t_bare:.2f} s")  # fmt: skip
    shutil.rmtree(cold, ignore_errors=True)
    return _finish(rows, work, args.json)


def _finish(rows: list[dict[str, Any]], work: Path, json_file: str | None) -> int:
    shutil.rmtree(work, ignore_errors=True)
    if json_file:
        Path(json_file).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
