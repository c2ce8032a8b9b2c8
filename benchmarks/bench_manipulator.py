"""The mobile manipulator on the compiled core, against the plain-C paper loop (same run).

For each shipped manipulator scenario (``scenarios/mm_*.toml``), a single warm run as
shipped (``Scenario.run()``, the compiled loop; its first run, which compiles or loads the
loop, is untimed; the median of ``--reps``), whole (validation, the loop, the result: what a
user waits for), reported as integration steps per second and as a ratio to the step rate of
``../shared/limit/paper_loop.c`` for one robot (``paper_loop 1 20000 1 5 0.0``), built and
run here right before each row's timed runs (the issue's target: >= 0.05; the C rate is in
the table: on a shared machine the load drifts within a run). The uncertainty study
``mm_robust.toml``, which ``nonholo compare`` runs law by law, is timed the same way under
each law of ``--laws`` (its ``Scenario.laws``: the uncertain plant, the law on the nominal
model; default all but ``neural``, whose loop takes minutes to compile; ``--laws none`` skips
the study); a Monte Carlo plan (``[montecarlo]``) is skipped. A numpy
run (``fast=False``) of the same run, shortened to a tenth of its horizon, gives the
speed-up. Speed is measured, never asserted.

Usage::

    python benchmarks/bench_manipulator.py [--reps 3] [--laws computed_torque,adaptive]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_core import ROOT, build_c, median_time, run_c

from nonholo.scenario import load_scenario
from nonholo.simulate import simulate

DEFAULT_LAWS = "computed_torque,robust_damping,sliding_mode,adaptive"


def _row(name: str, run: Any, reps: int, c_rate: Any) -> None:
    """Time ``run()`` (a single run), the C loop right before it, and print the table's row."""
    res = run()  # compiles (or loads) the loop: untimed
    assert res.info["kernel"] == "compiled", res.info.get("kernel_reason")
    steps = round(res.info["t_final"] / res.info["dt"])
    c = c_rate()  # the C loop at the load of this row (the load of a shared machine drifts)
    wall = median_time(run, reps)
    short = res.info["t_final"] / 10
    t0 = time.perf_counter()
    run(fast=False, t_final=short)
    numpy_rate = (steps / 10) / (time.perf_counter() - t0)
    ours = steps / wall
    print(f"| {name} | {steps} | {ours:.3g} | {c / 1e6:.2f} | {ours / c:.3g} | >= 0.05 | "
          f"{numpy_rate:.3g} |")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--laws", default=DEFAULT_LAWS, help="mm_robust's laws, or 'none'")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_c(Path(tmp))

        def c_rate() -> float:
            return float(run_c(exe, 1, 20000, 1, args.reps, 0.0)["robot_steps_per_s"])

        print("| scenario | steps | compiled steps/s | C M steps/s | ratio to C | target | "
              "numpy steps/s |")  # fmt: skip
        print("|---|---:|---:|---:|---:|---|---:|")
        for path in sorted((ROOT / "scenarios").glob("mm_*.toml")):
            if "[montecarlo]" in path.read_text():  # a Monte Carlo plan, not one run
                continue
            sc = load_scenario(path)
            if sc.laws:  # a robust study (its [robust] table): law by law
                if args.laws == "none":
                    continue
                for law in args.laws.split(","):

                    def run(sc: Any = sc, law: str = law, **kw: Any) -> Any:
                        return simulate(sc.plant, sc.laws[law], sc.reference, sc.q0, sc.V0,
                                        **{**sc.sim, **kw})  # fmt: skip

                    _row(f"{path.name} ({law})", run, args.reps, c_rate)
            else:
                _row(path.name, sc.run, args.reps, c_rate)


if __name__ == "__main__":
    main()
