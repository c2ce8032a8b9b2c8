"""Monte Carlo of mobile manipulators: plans, per-robot batches, streaming, resume and replay."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nonholo.cli import main
from nonholo.compare import LAW_COLUMNS, law_metrics
from nonholo.exceptions import ScenarioError
from nonholo.manipulator.robust import RobustDampingWholeBody
from nonholo.montecarlo import (
    MonteCarloError,
    build_samples,
    manipulator_metrics,
    plan_from_text,
    read_samples,
    replay,
    run_montecarlo,
)

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "mm_robust_mc.toml"
#: The robust study's columns but its chattering measure: a sample's metrics.
METRICS = tuple(c for c in LAW_COLUMNS[1:] if c != "torque_variation")


def _text(t_final: float = 0.03, **replace: str) -> bytes:
    text = SCENARIO.read_text().replace("t_final = 4.0", f"t_final = {t_final}")
    text = text.replace("settle_by = 2.0", "settle_by = 0.0")
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text.encode()


def test_the_plan_runs_the_law_of_robust_with_the_nominal_model() -> None:
    plan = plan_from_text(_text(), "mc.toml", n=3, seed=0)
    assert plan.controller == "robust_damping"
    law = plan.nominal.controller
    assert isinstance(law, RobustDampingWholeBody)
    assert law.model.payload is None  # known = false: the law does not know the payload
    samples = build_samples(plan, range(3))
    # every sample runs under the one law of the nominal model, whatever its plant draws
    assert all(s.scenario.controller is law for s in samples)
    masses = {float(s.scenario.plant.arm.masses[0]) for s in samples}
    assert len(masses) == 3 and float(law.model.arm.masses[0]) == 2.0


@pytest.mark.parametrize(
    ("replace", "error", "message"),
    [
        ({'controller = "robust_damping"': 'controller = "pid"'}, MonteCarloError,
         r"--controller 'pid': not a whole-body law .*known: computed_torque, robust_damping"),
        ({'controller = "robust_damping"': "controller = 3"}, ScenarioError,
         r"\[montecarlo\] controller = 3: must be a name"),
        ({"[uncertainty]\n": '[uncertainty]\n"robust.kv" = { dist = "uniform", low = 5, high = 9 }\n'},
         ScenarioError, r"\[uncertainty\] 'robust.kv': \[robust\] declares the law's bounds"),
        ({"kappa = 0.05": "kappa = 0.05\ngain = 2.0"}, ScenarioError,
         r"\[robust\] unknown key 'gain'"),
    ],
)  # fmt: skip
def test_bad_manipulator_plans_are_refused_in_one_line(
    replace: dict[str, str], error: type, message: str
) -> None:
    with pytest.raises(error, match=message):
        plan_from_text(_text(**replace), "mc.toml", n=2, seed=0)


@pytest.mark.slow
def test_sample_metrics_are_the_study_metrics() -> None:
    plan = plan_from_text(_text(0.05), "mc.toml", n=1, seed=0)
    (sample,) = build_samples(plan, [0])
    res = sample.scenario.run()
    mine = manipulator_metrics(res, 0.0)
    study = law_metrics(res)
    for k in METRICS:
        assert mine[k] == pytest.approx(study[k], rel=1e-14, abs=1e-15), k
    assert mine["late_ee_error"] == mine["ee_max_error"]  # settle_by = 0: the whole run


@pytest.mark.slow
def test_montecarlo_streams_resumes_and_replays_a_manipulator_plan(tmp_path: Path) -> None:
    sc = tmp_path / "mm_mc.toml"
    sc.write_bytes(_text(0.03, **{"block = 64": "block = 2"}))
    out = tmp_path / "run"
    assert main(["montecarlo", str(sc), "--n", "5", "--out", str(out), "--workers", "1"]) == 0
    records, _ = read_samples(out / "samples.jsonl")
    assert [r["index"] for r in records] == list(range(5))
    assert {r["mode"] for r in records} == {"batch"}  # blocks of 2 (and 1) different robots
    assert all(set(METRICS) <= set(r["metrics"]) for r in records)
    payloads = {r["values"]["payload.mass"] for r in records}
    assert len(payloads) == 5
    summary = json.loads((out / "summary.json").read_text())
    assert set(METRICS) <= set(summary["percentiles"])
    assert "end-effector error" in summary["failure_definition"]
    assert (out / "histograms.png").stat().st_size > 0
    # a killed run: the last three samples and half a line lost; --resume completes it
    full = (out / "samples.jsonl").read_bytes()
    lines = full.splitlines(keepends=True)
    (out / "samples.jsonl").write_bytes(b"".join(lines[:2]) + lines[2][:20])
    (out / "manifest.json").write_text(
        (out / "manifest.json").read_text().replace('"complete": true', '"complete": false')
    )
    plan = plan_from_text(sc.read_bytes(), str(sc), n=5, seed=0)
    run_montecarlo(plan, out, resume=True, workers=1, figures=False)
    assert (out / "samples.jsonl").read_bytes() == full
    # a sample of a batch replays alone bit for bit
    rep = replay(out, 3)
    assert rep.matches and rep.result is not None
    np.testing.assert_array_equal(rep.result.tau.shape, (7, 4))
    assert main(["replay", str(out), "--sample", "4"]) == 0
    assert (out / "replay" / "sample_4" / "metrics.json").exists()
