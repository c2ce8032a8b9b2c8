"""The mobile manipulator on the compiled core, against the plain-C paper loop (same run).

For each shipped manipulator scenario (``scenarios/mm_*.toml``; the uncertainty studies under
their ``[controller]`` law, the nominal ``computed_torque``), a single warm run as shipped (``Scenario.run()``, the compiled loop; its first run, which compiles or loads the
loop, is untimed), reported as integration steps per second and as a ratio to the step rate
of ``../shared/limit/paper_loop.c`` for one robot (``paper_loop 1 20000 1 5 0.0``), built and
run here (the issue's target: >= 0.05). A numpy run (``fast=False``) of the same scenario,
shortened to a tenth of its horizon, gives the speed-up. Speed is measured, never asserted.

Usage::

    python benchmarks/bench_manipulator.py [--reps 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_core import ROOT, build_c, median_time, run_c

from nonholo.scenario import load_scenario


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_c(Path(tmp))
        c = run_c(exe, 1, 20000, 1, args.reps, 0.0)["robot_steps_per_s"]
    print(f"C paper loop, one robot: {c / 1e6:.2f} M steps/s")
    print("| scenario | steps | compiled steps/s | ratio to C | target | numpy steps/s |")
    print("|---|---:|---:|---:|---|---:|")
    for path in sorted((ROOT / "scenarios").glob("mm_*.toml")):
        sc = load_scenario(path)
        res = sc.run()  # compiles (or loads) the loop: untimed
        assert res.info["kernel"] == "compiled", res.info.get("kernel_reason")
        steps = round(res.info["t_final"] / res.info["dt"])
        wall = median_time(sc.run, args.reps)
        short = res.info["t_final"] / 10
        t0 = time.perf_counter()
        sc.run(fast=False, t_final=short)
        numpy_rate = (steps / 10) / (time.perf_counter() - t0)
        ours = steps / wall
        print(f"| {path.name} | {steps} | {ours:.3g} | {ours / c:.3g} | >= 0.05 | "
              f"{numpy_rate:.3g} |")  # fmt: skip


if __name__ == "__main__":
    main()
