"""One generation of ``nonholo tune``: where its time goes, and the previous way against today's.

``scenarios/robust_circle.toml`` (horizon cut to ``--t-final``), controller ``--controller``,
gains k1, k2, ky, k4: ``--population`` candidates x ``--draws`` draws, recorded every 10th
step as the search records. Timed in the same process, ``--repeat`` times alternately (the
minimum of each is reported), after a warm-up that compiles the loop:

* **generation**: :func:`nonholo.tune.evaluate` as the search runs it (the draws stacked once
  per population size, the candidates' gains set as per-robot arrays of the stacked law,
  every robot's records taken at once by :func:`nonholo.montecarlo.batch_records`);
* **... sampled anew**: the same generation after clearing the kept time-only tables
  (``compose._TIME_TABLES``): the disturbance's table sampled again, as every generation did
  before the tables were kept by their terms' values (the records checked equal);
* **previous way**: what ``evaluate`` did before: one scenario per robot (candidate x draw),
  stacked every generation, records taken robot by robot (``sample_record``);
* **compiled batch**: the generation's batch run alone (``Scenario.run`` with a new law object,
  as a generation has: the compiled loop, its packing, the disturbance's table on the
  half-step grid and the result's copies; no records), and the share of ``simulate``'s
  integration in it (``res.info["seconds"]``: packing, table and loop);
* **one disturbance seed**: the same batch with every robot on draw 0's disturbance seed (as
  ``benchmarks/bench_core.py``'s robust_circle batch): the cost of one seed per draw.

Reported: wall times, robot-steps per second (steps = t_final / dt), the ratios, and the full
search (51 populations) extrapolated from a generation. Speed is measured, never asserted;
the records of both ways are checked equal bit for bit.

Usage::

    python benchmarks/bench_tune.py                      # 16 x 50 draws, 20 s
    python benchmarks/bench_tune.py --draws 200          # the issue's population: 16 x 200
    python benchmarks/bench_tune.py --quick              # 8 x 10 draws, 2 s
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from nonholo.kernels import compose
from nonholo.montecarlo import sample_record, stack_scenarios
from nonholo.tune import (
    METRICS,
    TunePlan,
    _Draws,
    _scenarios,
    evaluate,
    search_indices,
    tune_from_text,
    with_gains,
)

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "robust_circle.toml"


def previous_way(plan: TunePlan, values: np.ndarray, draws: _Draws) -> np.ndarray:
    """``evaluate`` before the draws were stacked once: a scenario a robot, records one by one."""
    scenarios = _scenarios(plan, values, draws)
    stacked = stack_scenarios(scenarios)
    stacked = dataclasses.replace(stacked, sim={**stacked.sim, "output_every": plan.output_every})
    res = stacked.run()
    out = {k: np.full(len(scenarios), math.nan) for k in METRICS}
    for i in range(len(scenarios)):
        status, metrics = sample_record(res, i, plan.mc.settings)
        for k in METRICS:
            v = metrics.get(k, math.nan)
            out[k][i] = 1e6 if status == "diverged" or not math.isfinite(v) else v
    return out["rms_position_error"].reshape(values.shape[0], -1)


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
    D = args.draws
    batch = with_gains(
        draws.tiled(args.population), plan.gains, [np.repeat(v, D) for v in values.T]
    )
    batch = dataclasses.replace(batch, sim={**batch.sim, "output_every": plan.output_every})
    dist = batch.plant.disturbance
    one_seed = dataclasses.replace(
        batch,
        plant=dataclasses.replace(
            batch.plant, disturbance=dataclasses.replace(dist, seed=int(np.ravel(dist.seed)[0]))
        ),
    )
    evaluate(plan, values, draws)  # compile (the population's batch shape) and warm up
    one_seed.run()
    keys = ("generation", "resampled", "previous", "batch", "loop", "one_seed", "one_loop")
    best = dict.fromkeys(keys, 1e9)
    cpu = dict.fromkeys(("generation", "resampled"), 1e9)
    for _ in range(args.repeat):  # alternated, the minimum of each: the load of a shared machine
        t0, c0 = time.perf_counter(), time.process_time()
        now = evaluate(plan, values, draws)
        best["generation"] = min(best["generation"], time.perf_counter() - t0)
        cpu["generation"] = min(cpu["generation"], time.process_time() - c0)
        # as before the time tables were kept by their values: the disturbance sampled anew
        compose._TIME_TABLES.clear()
        t0, c0 = time.perf_counter(), time.process_time()
        again = evaluate(plan, values, draws)
        best["resampled"] = min(best["resampled"], time.perf_counter() - t0)
        cpu["resampled"] = min(cpu["resampled"], time.process_time() - c0)
        assert all(np.array_equal(now[k], again[k]) for k in now)
        t0 = time.perf_counter()
        before = previous_way(plan, values, draws)
        best["previous"] = min(best["previous"], time.perf_counter() - t0)
        for key, sc in (("batch", batch), ("one_seed", one_seed)):
            # a new law object, as a generation has: the loop is packed and the disturbance
            # tabulated anew (a run again with the same objects reuses both)
            sc = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller))
            t0 = time.perf_counter()
            res = sc.run()
            best[key] = min(best[key], time.perf_counter() - t0)
            loop = "loop" if key == "batch" else "one_loop"
            best[loop] = min(best[loop], res.info["seconds"])
    assert np.array_equal(now["rms_position_error"], before)
    steps = round(args.t_final / float(plan.mc.nominal.sim["dt"]))
    robot_steps = args.population * D * steps
    print(f"{args.controller}: {args.population} candidates x {D} draws x {steps} steps, "
          f"every {plan.output_every}th step recorded")  # fmt: skip
    print("| what | wall (s) | M robot-steps/s |\n|---|---:|---:|")
    rows = (
        ("generation (evaluate)", "generation"),
        ("... with the disturbance's table sampled anew (as before it was kept)", "resampled"),
        ("previous way (a scenario a robot, stacked each generation)", "previous"),
        ("compiled batch alone (Scenario.run)", "batch"),
        ("... of which simulate's integration (info['seconds'])", "loop"),
        ("the batch with one disturbance seed for every robot", "one_seed"),
        ("... of which simulate's integration", "one_loop"),
    )
    for label, key in rows:
        print(f"| {label} | {best[key]:.2f} | {robot_steps / best[key] / 1e6:.3g} |")
    print(f"ratio resampled / generation: {best['resampled'] / best['generation']:.3g} wall, "
          f"{cpu['resampled'] / cpu['generation']:.3g} CPU ({cpu['resampled']:.2f} / "
          f"{cpu['generation']:.2f} s)")  # fmt: skip
    print(f"ratio previous / generation: {best['previous'] / best['generation']:.3g}")
    print(f"compiled batch / generation: {best['batch'] / best['generation']:.3g}")
    # the per-seed disturbance's cost: its table, unless kept from an earlier batch (the same
    # plant and draws: every generation after the first)
    print(f"compiled batch / the one-seed batch: {best['batch'] / best['one_seed']:.3g}")
    full = 51 * best["generation"] * (16 * 200 * 4000) / robot_steps
    print(f"50 generations x 16 x 200 draws x 4000 steps at this generation's rate: {full:.0f} s")


if __name__ == "__main__":
    main()
