"""One generation of ``nonholo tune``: the population as one batch against a batch per candidate.

``scenarios/robust_circle.toml`` (horizon cut to ``--t-final``), controller ``--controller``,
gains k1, k2, ky, k4: ``--population`` candidates x ``--draws`` draws. A generation is timed
both ways in the same process, ``--repeat`` times alternately (the minimum of each is
reported), after a warm-up that compiles both batch shapes: as
:func:`nonholo.tune.evaluate` runs it (candidates x draws stacked into one population), and
as one :func:`~nonholo.tune.evaluate` call per candidate (the same work in ``population``
batches). Reported: both wall times, robot-steps per second, their ratio, and the time of the
full-size search (51 populations) extrapolated from the population rate. Speed is measured,
never asserted; the metrics of both ways are checked equal bit for bit.

Usage::

    python benchmarks/bench_tune.py                      # 16 x 50 draws, 20 s
    python benchmarks/bench_tune.py --t-final 5          # 16 x 50 draws, 5 s
    python benchmarks/bench_tune.py --draws 200          # the issue's population: 16 x 200
    python benchmarks/bench_tune.py --quick              # 8 x 10 draws, 2 s
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from nonholo.tune import _Draws, evaluate, search_indices, tune_from_text

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "robust_circle.toml"


def main() -> None:
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="sliding_mode")
    ap.add_argument("--population", type=int, default=16)
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--t-final", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=3, help="alternated timings of each way [3]")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.population, args.draws, args.t_final = 8, 10, 2.0
    text = SCENARIO.read_text().replace("t_final = 20.0", f"t_final = {args.t_final!r}")
    text = text.replace("settle_by = 10.0", f"settle_by = {args.t_final / 2!r}")
    plan = tune_from_text(
        text.encode(), str(SCENARIO), args.controller, ["k1", "k2", "ky", "k4"],
        draws=args.draws, held_out=1, population=args.population,
    )  # fmt: skip
    draws = _Draws(plan, search_indices(plan))
    rng = np.random.default_rng(0)
    values = plan.nominal * 10.0 ** rng.uniform(-0.3, 0.3, (args.population, len(plan.gains)))
    evaluate(plan, values[:2], draws)  # compile: the population's batch shape ...
    evaluate(plan, values[:1], draws)  # ... and a candidate's
    t_pop = t_each = float("inf")
    for _ in range(args.repeat):  # alternated, the minimum of each: the load of a shared machine
        t0 = time.perf_counter()
        together = evaluate(plan, values, draws)
        t_pop = min(t_pop, time.perf_counter() - t0)
        t0 = time.perf_counter()
        apart = [evaluate(plan, v, draws) for v in values]
        t_each = min(t_each, time.perf_counter() - t0)
    for c, rec in enumerate(apart):
        assert np.array_equal(rec["rms_position_error"][0], together["rms_position_error"][c])
    steps = round(args.t_final / float(plan.mc.nominal.sim["dt"]))
    robot_steps = args.population * args.draws * steps
    print(f"{args.controller}: {args.population} candidates x {args.draws} draws x {steps} steps")
    print("| way | wall (s) | M robot-steps/s |\n|---|---:|---:|")
    print(f"| population, one batch | {t_pop:.2f} | {robot_steps / t_pop / 1e6:.3g} |")
    print(f"| one batch per candidate | {t_each:.2f} | {robot_steps / t_each / 1e6:.3g} |")
    print(f"ratio (per candidate / population): {t_each / t_pop:.3g}")
    full = 51 * 16 * 200 * 4000 / (robot_steps / t_pop)
    print(f"50 generations x 16 x 200 draws x 4000 steps at the population rate: {full:.0f} s")


if __name__ == "__main__":
    main()
