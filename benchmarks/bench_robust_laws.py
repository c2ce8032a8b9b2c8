"""The whole-body robust laws on the compiled core against their numpy path (same run).

For each law of ``nonholo.manipulator.robust.ROBUST_LAWS``, the run of the uncertainty study
``scenarios/mm_robust.toml`` (``load_scenario``: the uncertain plant, each of its ``laws`` on
the nominal model): a warm compiled run (its first run, which compiles or loads the loop, is
untimed; median of ``--reps``) and one numpy run (``fast=False``) of the same horizon, as
integration steps per second and their ratio, with the largest difference of the two
trajectories (the end effector's path, m). Speed is measured, never asserted.

Usage::

    python benchmarks/bench_robust_laws.py [--reps 3] [--scenario scenarios/mm_robust.toml] [--laws neural]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_core import ROOT, median_time

from nonholo.scenario import load_scenario
from nonholo.simulate import simulate


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "mm_robust.toml"))
    parser.add_argument("--laws", default="", help="comma-separated law names [all]")
    args = parser.parse_args(argv)
    sc = load_scenario(args.scenario)

    def run(name: str, fast: bool) -> Any:
        return simulate(sc.plant, sc.laws[name], sc.reference, sc.q0, sc.V0, **sc.sim,
                        fast=fast)  # fmt: skip

    print(f"{Path(args.scenario).name}: compiled (warm, median of {args.reps}) vs numpy, same run")
    print("| law | steps | compiled steps/s | numpy steps/s | speed-up | max |q_c - q_np| |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in args.laws.split(",") if args.laws else sc.laws:
        res = run(name, True)  # compiles (or loads) the loop: untimed
        assert res.info["kernel"] == "compiled", res.info.get("kernel_reason")
        steps = round(res.info["t_final"] / res.info["dt"])
        wall = median_time(lambda name=name: run(name, True), args.reps)
        t0 = time.perf_counter()
        ref = run(name, False)
        numpy_wall = time.perf_counter() - t0
        assert ref.info["kernel"] == "numpy"
        diff = float(np.max(np.abs(res.q_full - ref.q_full)))
        print(f"| {name} | {steps} | {steps / wall:.3g} | {steps / numpy_wall:.3g} | "
              f"{numpy_wall / wall:.3g} | {diff:.2g} |")  # fmt: skip


if __name__ == "__main__":
    main()
