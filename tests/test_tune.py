"""Robust gain tuning (nonholo.tune): the objective, the search, resume, the run's files, the CLI."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from nonholo.cli import main
from nonholo.montecarlo import batch_records, build_samples, run_task, sample_record
from nonholo.scenario import load_scenario, parse_scenario
from nonholo.tune import (
    TuneError,
    _Draws,
    cvar,
    dumps_toml,
    evaluate,
    held_out_indices,
    reach_floor,
    run_tune,
    search,
    search_indices,
    tune_from_text,
    tuned_raw,
)
from nonholo.uncertainty import sample_raw, sample_sequence

#: A short robust-damping study: mismatch, a random disturbance, saturation, uncertain starts.
TEXT = b"""
[platform]
mass = 12.0
inertia = 6.0
wheel_radius = 0.2
half_track = 0.5
[reference]
type = "circle"
v = 1.0
omega = 0.5
[controller]
k1 = 2.0
k2 = 2.0
k4 = 10.0
[controller.model]
mass = 10.0
inertia = 5.0
[disturbance]
kind = "random"
bound = 0.3
seed = 1
[actuator]
torque_limit = 2.5
[initial]
q = [-0.3, -0.3, 0.0]
[simulation]
t_final = 1.0
dt = 0.01
[compare.robust_damping]
kappa = 0.5
disturbance_bound = 0.5
[uncertainty]
"platform.mass" = { dist = "uniform", low = 8.0, high = 13.0 }
"disturbance.seed" = { dist = "seed" }
"initial.q[0]" = { dist = "normal", mean = -0.3, std = 0.1 }
[montecarlo]
tolerance = 0.5
settle_by = 0.5
"""


def _plan(**kw):
    args = {"draws": 4, "held_out": 3, "generations": 1, "population": 5, "output_every": 1}
    return tune_from_text(TEXT, "t.toml", "robust_damping", ["k4", "kappa"], **{**args, **kw})


# ---------------------------------------------------------------------- the objective
def test_cvar_is_the_rockafellar_uryasev_minimum_and_the_tail_mean(rng):
    x = rng.normal(size=200)
    for alpha in (0.5, 0.9, 0.95, 0.97):
        # the minimum over t of a convex piecewise-linear function is at one of the values
        ru = min(t + np.maximum(x - t, 0).sum() / ((1 - alpha) * x.size) for t in x)
        assert cvar(x, alpha) == pytest.approx(ru, rel=1e-12)
    assert cvar(x, 0.9) == pytest.approx(np.sort(x)[-20:].mean(), rel=1e-12)
    assert cvar(np.arange(1.0, 11.0), 0.8) == pytest.approx(9.5)


# ---------------------------------------------------------------------- the search
def _quadratic(target):
    calls = []

    def f(Z):
        calls.append(Z.copy())
        return ((Z - target) ** 2).sum(axis=1), {"n": len(Z)}

    return f, calls


def test_search_finds_the_minimum_of_a_quadratic():
    target = np.array([0.3, -1.2])
    f, calls = _quadratic(target)
    low, high = np.full(2, -3.0), np.full(2, 3.0)
    z, best, records = search(f, low, high, None, population=8, generations=60, seed=1)
    assert np.abs(z - target).max() < 1e-3
    assert best == pytest.approx(((z - target) ** 2).sum())
    assert len(records) == len(calls) == 61  # the initial population, then one call a generation
    assert all(c.shape == (8, 2) for c in calls)


def test_search_keeps_the_shipped_gains_as_a_floor():
    f, _ = _quadratic(np.zeros(2))
    z, best, records = search(
        f, np.full(2, -1.0), np.full(2, 1.0), np.zeros(2), population=5, generations=1, seed=0
    )
    assert records[0]["z"][0] == [0.0, 0.0] and best == 0.0 and z.tolist() == [0.0, 0.0]


def test_resumed_search_replays_the_stored_generations_and_reaches_the_same_result(tmp_path):
    f, calls = _quadratic(np.array([0.5, 0.5]))
    kw = {"population": 6, "generations": 12, "seed": 3}
    bounds = (np.zeros(2), np.ones(2))
    full = search(f, *bounds, None, **kw, log_path=tmp_path / "a.jsonl")
    lines = (tmp_path / "a.jsonl").read_bytes().splitlines(keepends=True)
    assert len(lines) == 13
    # killed after generation 4, in the middle of writing generation 5
    (tmp_path / "b.jsonl").write_bytes(b"".join(lines[:5]) + lines[5][:17])
    calls.clear()
    again = search(f, *bounds, None, **kw, log_path=tmp_path / "b.jsonl")
    assert len(calls) == 8  # generations 5..12 only
    assert np.array_equal(again[0], full[0]) and again[1] == full[1]
    assert (tmp_path / "b.jsonl").read_bytes() == (tmp_path / "a.jsonl").read_bytes()
    with pytest.raises(TuneError, match="generation 0 holds other candidates"):
        search(f, *bounds, None, **{**kw, "seed": 4}, log_path=tmp_path / "b.jsonl")


# ---------------------------------------------------------------------- draws
def test_held_out_draws_are_disjoint_from_the_search_draws():
    plan = _plan(draws=6, held_out=4)
    s, h = search_indices(plan), held_out_indices(plan)
    assert set(s).isdisjoint(h) and len(s) == 6 and len(h) == 4
    masses = [x.values["platform.mass"] for x in build_samples(plan.mc, [*s, *h])]
    assert len(set(masses)) == 10  # no held-out draw repeats a search draw


@pytest.mark.slow
def test_every_candidate_sees_the_same_draws_and_a_robot_equals_its_own_run():
    plan = _plan()
    draws = _Draws(plan, search_indices(plan))
    assert draws.shared_controller  # no draw changes the law: it is built once a candidate
    values = np.array([[10.0, 0.5], [25.0, 2.0], [10.0, 0.5]])
    rec = evaluate(plan, values, draws)
    assert np.array_equal(rec["rms_position_error"][0], rec["rms_position_error"][2])
    assert not np.array_equal(rec["rms_position_error"][0], rec["rms_position_error"][1])
    # robot (candidate 1, draw k) of the population = sample k of the tuned scenario file, alone
    raw = tomllib.loads(dumps_toml(tuned_raw(plan, values[1])))
    for k in draws.indices:
        single, _ = sample_raw(raw, plan.mc.uncertain, sample_sequence(plan.seed, k))
        sc = parse_scenario(single, "tuned")
        assert sc.controller.k4 == 25.0 and sc.controller.kappa == 2.0
        alone = run_task(("single", [k], sc, plan.mc.settings))["records"][k]
        assert alone["metrics"]["rms_position_error"] == rec["rms_position_error"][1, k]
        assert alone["metrics"]["peak_torque"] == rec["peak_torque"][1, k]
    # the shipped gains are those nonholo montecarlo --controller robust_damping runs
    (s0,) = build_samples(plan.mc, [0])
    mc = run_task(("single", [0], s0.scenario, plan.mc.settings))["records"][0]
    shipped = evaluate(plan, plan.nominal, draws)
    assert mc["metrics"]["rms_position_error"] == shipped["rms_position_error"][0, 0]


@pytest.mark.slow
def test_batch_records_are_each_robots_sample_record():
    plan = _plan(draws=5)
    draws = _Draws(plan, search_indices(plan))
    tiled = draws.tiled(2)  # the draws twice over, as a population of two candidates runs them
    assert tiled.q0.shape == (10, 3)
    assert np.array_equal(tiled.q0[5:], tiled.q0[:5])
    res = tiled.run()
    late = batch_records(res, plan.mc.settings)[1]["late_position_error"]
    # a tolerance between the robots' late errors: some settle, some do not
    settings = dataclasses.replace(plan.mc.settings, tolerance=float(np.median(late[:5])))
    status, metrics = batch_records(res, settings)
    assert {"ok", "not_settled"} <= set(status.tolist())
    for i in range(10):
        alone_status, alone = sample_record(res, i, settings)
        assert alone_status == status[i]
        assert alone.keys() == metrics.keys()
        assert all(alone[k] == metrics[k][i] for k in alone)  # bit for bit


@pytest.mark.slow
def test_a_vector_gain_runs_a_batch_per_candidate_and_equals_the_single_runs():
    """adaptation_gains[1] is no per-robot field: each candidate's draws are one batch."""
    plan = tune_from_text(
        TEXT, "t.toml", "adaptive", ["adaptation_gains[1]", "k4"], draws=2, held_out=1,
        output_every=1,
    )  # fmt: skip
    draws = _Draws(plan, search_indices(plan))
    values = np.array([[0.5, 8.0], [4.0, 20.0]])
    rec = evaluate(plan, values, draws)
    for c, v in enumerate(values):
        raw = tomllib.loads(dumps_toml(tuned_raw(plan, v)))
        for k in draws.indices:
            single, _ = sample_raw(raw, plan.mc.uncertain, sample_sequence(plan.seed, k))
            sc = parse_scenario(single, "tuned")
            assert sc.controller.adaptation_gains[1] == v[0]
            alone = run_task(("single", [k], sc, plan.mc.settings))["records"][k]
            assert alone["metrics"]["rms_position_error"] == rec["rms_position_error"][c, k]
            assert alone["metrics"]["peak_torque"] == rec["peak_torque"][c, k]


def test_tuned_scenario_writes_and_reads_back_as_the_same_content():
    plan = _plan()
    raw = tuned_raw(plan, [12.5, 0.75])
    assert tomllib.loads(dumps_toml(raw, "a header\nof two lines")) == raw
    assert raw["controller"]["torque"] == "robust_damping" and raw["controller"]["kappa"] == 0.75
    assert "compare" not in raw  # its only table is now [controller]
    sc = parse_scenario(raw)
    assert (sc.controller.k4, sc.controller.kappa, sc.controller.disturbance_bound) == (
        12.5,
        0.75,
        0.5,
    )
    text = Path("scenarios/robust_circle.toml").read_bytes()
    shipped = tomllib.loads(text.decode())
    assert tomllib.loads(dumps_toml(shipped)) == shipped


# ---------------------------------------------------------------------- the run
@pytest.mark.slow
def test_run_writes_a_report_a_tuned_scenario_that_runs_and_resumes_to_the_same_result(tmp_path):
    plan = _plan()
    out = tmp_path / "run"
    summary = run_tune(plan, out, figures=False)
    for f in (
        "run.json",
        "scenario.toml",
        "generations.jsonl",
        "summary.json",
        "REPORT.md",
        "tuned.toml",
    ):
        assert (out / f).is_file(), f
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["kind"] == "tune"
    assert "| RMS position error, CVaR90 (m) |" in (out / "REPORT.md").read_text()
    assert summary["search"]["tuned"] <= summary["search"]["shipped"]
    sc = load_scenario(out / "tuned.toml")
    tuned = {g["name"]: g["tuned"] for g in summary["gains"]}
    assert (float(sc.controller.k4), float(sc.controller.kappa)) == (tuned["k4"], tuned["kappa"])
    assert (
        main(["simulate", str(out / "tuned.toml"), "--out", str(tmp_path / "sim"), "--quiet"]) == 0
    )
    assert (tmp_path / "sim" / "metrics.json").is_file()
    # killed after the initial population: the resumed run reaches the same result
    lines = (out / "generations.jsonl").read_bytes().splitlines(keepends=True)
    (out / "generations.jsonl").write_bytes(lines[0])
    (out / "summary.json").unlink()
    again = run_tune(plan, out, resume=True, figures=False)
    assert again == summary
    with pytest.raises(TuneError, match="--resume: seed differs"):
        run_tune(_plan(seed=1), out, resume=True, figures=False)


# ---------------------------------------------------------------------- the CLI
def _cli(tmp_path, *args, text=TEXT):
    path = tmp_path / "s.toml"
    path.write_bytes(text)
    return main(["tune", str(path), "--out", str(tmp_path / "out"), "--quiet", *args])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--controller", "nope", "--params", "k4"], "--controller 'nope': unknown controller"),
        (["--controller", "lqr", "--params", "k4"], "has no scenario keys to tune"),
        (["--controller", "hinf", "--params", "k4"], "has no scenario keys to tune"),
        (
            ["--controller", "robust_damping", "--params", "k9"],
            "--params 'k9': not a gain of robust_damping",
        ),
        (["--controller", "robust_damping", "--params", "k4", "--bounds", "k4=5:1"], "LOW < HIGH"),
        (["--controller", "robust_damping", "--params", "k4", "--bounds", "k4=-1:5"], "k4 = -1"),
        (
            ["--controller", "robust_damping", "--params", "k4", "--bounds", "kappa=1:5"],
            "not among --params",
        ),
        (["--controller", "robust_damping", "--params", "k4", "--draws", "0"], "--draws = 0"),
        (["--controller", "robust_damping", "--params", "k4", "--statistic", "max"], "--statistic"),
        (
            ["--controller", "robust_damping", "--params", "k4", "--metric", "actuator_energy"],
            "--metric 'actuator_energy': must be one of",
        ),
    ],
)
def test_cli_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path, capsys, args, message):
    assert _cli(tmp_path, *args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_cli_refuses_a_scenario_without_uncertainty(tmp_path, capsys):
    text = TEXT.split(b"[uncertainty]")[0]
    assert _cli(tmp_path, "--controller", "robust_damping", "--params", "k4", text=text) == 2
    assert "[uncertainty] table is required" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_no_law_beats_the_reach_floor_of_the_torque_limit():
    """reach_floor: the robot's speed grows by at most a = 2 (tau_max + d_max + c) / (rho m)."""
    sc = parse_scenario(tomllib.loads(TEXT.decode()), "reach.toml")
    res = sc.run()
    error = np.hypot(res.e[:, 0], res.e[:, 1])
    floor = reach_floor(sc, res.t)
    assert floor[0] == pytest.approx(error[0], abs=1e-12)  # at rest at t = 0 it is the error
    assert floor[50] > 0.1  # not trivial over the first half second ...
    assert np.all(error >= floor - 1e-12)  # ... and never beaten
    free = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, actuator=None))
    with pytest.raises(ValueError, match="finite torque_limit"):
        reach_floor(free, res.t)


@pytest.mark.slow
def test_a_draw_that_changes_the_law_keeps_its_own_law_under_every_candidate():
    text = TEXT.replace(
        b"[uncertainty]\n",
        b'[uncertainty]\n"controller.k1" = { dist = "uniform", low = 1.0, high = 3.0 }\n',
    )
    plan = tune_from_text(
        text, "t.toml", "robust_damping", ["k4"], draws=3, held_out=1, output_every=1
    )
    draws = _Draws(plan, search_indices(plan))
    assert not draws.shared_controller
    assert len({sc.controller.kinematic.k1 for sc in draws.scenarios}) == 3
    rec = evaluate(plan, [plan.nominal, [20.0]], draws)
    for k, s in enumerate(build_samples(plan.mc, list(draws.indices))):
        alone = run_task(("single", [k], s.scenario, plan.mc.settings))["records"][k]
        assert alone["metrics"]["rms_position_error"] == rec["rms_position_error"][0, k]
    assert not np.array_equal(rec["rms_position_error"][0], rec["rms_position_error"][1])


# ---------------------------------------------------------------------- the batches' paths
@pytest.mark.slow
def test_a_failed_batch_runs_robot_by_robot_and_marks_only_the_diverged_robots(caplog):
    """k4 dt = 100 without saturation: RK4's velocity loop diverges (its limit is k4 dt < 2.79).

    The candidates' batch fails; the fallback bisects down to single robots: the stable
    candidate's robots keep the records they have in a batch of their own, the unstable one's
    are failed and diverged.
    """
    text = TEXT.replace(b"[actuator]\ntorque_limit = 2.5\n", b"")
    plan = tune_from_text(
        text, "t.toml", "robust_damping", ["k4", "kappa"], draws=2, held_out=1, output_every=1
    )
    draws = _Draws(plan, search_indices(plan))
    with caplog.at_level("INFO", logger="nonholo.tune"):
        rec = evaluate(plan, [[10.0, 0.5], [1e4, 0.5]], draws)
    assert "robot by robot" in caplog.text
    assert rec["failed"].tolist() == [[False, False], [True, True]]
    assert rec["status"][1].tolist() == ["diverged", "diverged"]
    alone = evaluate(plan, [[10.0, 0.5]], draws)  # one candidate: one batch, no fallback
    assert not alone["failed"].any()
    for k in ("rms_position_error", "peak_torque", "peak_command"):
        assert np.array_equal(rec[k][0], alone[k][0]), k


@pytest.mark.slow
def test_more_draws_than_a_batch_holds_run_in_equal_batches_with_the_same_records(monkeypatch):
    import nonholo.tune as tune

    plan = _plan()  # 4 draws, 101 steps recorded
    draws = _Draws(plan, search_indices(plan))
    values = np.array([[10.0, 0.5], [25.0, 2.0]])
    whole = evaluate(plan, values, draws)  # the 8 robots as one batch
    # a batch of 3 robots (fewer than the 4 draws), whatever the memory limit's arithmetic
    monkeypatch.setattr(tune, "_batch_rows", lambda sc, n_out: 3)
    sizes = []
    run_rows = tune._run_rows

    def spy(scenarios, rows, *args):
        sizes.append(len(scenarios))
        return run_rows(scenarios, rows, *args)

    monkeypatch.setattr(tune, "_run_rows", spy)
    split = evaluate(plan, values, draws)
    assert sizes == [3, 3, 2]  # equal batches of robots across the candidates
    for k in whole:
        assert np.array_equal(whole[k], split[k]), k  # bit for bit, robot by robot
