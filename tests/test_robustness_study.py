"""The shipped robustness study (docs/robustness.md): its scenarios run under every compared
controller, the robust laws' declared bounds hold for the plant they are run on, and
``nonholo montecarlo --controller`` runs, records, resumes and replays under that controller."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from nonholo.cli import main
from nonholo.compare import CONTROLLERS
from nonholo.montecarlo import MonteCarloError, plan_from_text, replay, run_montecarlo
from nonholo.scenario import load_scenario

ROOT = Path(__file__).parents[1]
STUDY = [ROOT / "scenarios" / "robust_circle.toml", ROOT / "scenarios" / "robust_figure_eight.toml"]
NAMES = ["backstepping", "robust_damping", "sliding_mode", "adaptive", "neural"]


def short(path: Path, t_final: float = 0.5) -> bytes:
    """The study file with a short horizon (and two samples a block)."""
    text = path.read_text()
    for old in ("t_final = 20.0", "t_final = 30.0"):
        text = text.replace(old, f"t_final = {t_final}")
    text = text.replace("settle_by = 10.0", "settle_by = 0.05").replace(
        "settle_by = 15.0", "settle_by = 0.05"
    )
    return text.replace("block = 100", "block = 2").encode()


def records(d: Path) -> list[dict]:
    return [json.loads(line) for line in (d / "samples.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("path", STUDY, ids=lambda p: p.stem)
def test_study_scenarios_run_a_few_steps_under_each_controller(path: Path) -> None:
    sc = load_scenario(path)
    limit, bound = sc.raw["actuator"]["torque_limit"], sc.raw["disturbance"]["bound"]
    for name in NAMES:
        plant, controller = CONTROLLERS[name](sc)
        res = dataclasses.replace(sc, plant=plant, controller=controller).run(t_final=0.05)
        assert res.q.shape == (11, 3) and np.all(np.isfinite(res.q)), name
        # saturation matters: every law commands more than the stall torque at the start, and
        # the wheels receive at most the stall torque plus the disturbance's bound
        assert np.max(np.abs(res.tau[0])) > limit, name
        assert np.max(np.abs(res.tau_applied)) <= limit + bound + 1e-12, name


def _extremes(raw: dict, key: str) -> list[float]:
    """The compare corner's value of ``platform.key`` and the ends of its Monte Carlo range."""
    u = raw["uncertainty"].get(f"platform.{key}")
    values = [raw["platform"][key]]
    if u is not None:
        assert u["dist"] == "uniform" and u.get("scale", "absolute") == "absolute"
        values += [u["low"], u["high"]]
    return values


@pytest.mark.parametrize("path", STUDY, ids=lambda p: p.stem)
def test_declared_bounds_hold_for_the_plant_at_the_corner_and_over_the_montecarlo_range(
    path: Path,
) -> None:
    raw = tomllib.loads(path.read_text())
    model = raw["controller"]["model"]
    mass, inertia = _extremes(raw, "mass"), _extremes(raw, "inertia")
    friction, coulomb = _extremes(raw, "friction"), _extremes(raw, "coulomb")
    dist = raw["disturbance"]
    assert dist["kind"] == "random"  # |d_i(t)| <= bound by construction
    # Coulomb friction c_i tanh(.) enters the reduced dynamics as B c (like d), |c_i| <= coulomb
    torque_gap = dist["bound"] + max(abs(c - model.get("coulomb", 0.0)) for c in coulomb)
    for name in ("robust_damping", "sliding_mode"):
        b = raw["compare"][name]
        assert b["mass_uncertainty"] >= max(abs(m / model["mass"] - 1) for m in mass) - 1e-12
        assert (
            b["inertia_uncertainty"] >= max(abs(i / model["inertia"] - 1) for i in inertia) - 1e-12
        )
        assert b["friction_bound"] >= max(abs(f - model.get("friction", 0.0)) for f in friction)
        assert b["disturbance_bound"] >= torque_gap
    a = raw["compare"]["adaptive"]
    for box, values in (
        (a["mass_bounds"], mass),
        (a["inertia_bounds"], inertia),
        (a["friction_bounds"], friction),
    ):
        assert box[0] <= min(values) and max(values) <= box[1]
    # the mismatch is the study's: +30 % at the corner, uniform +-30 % in the Monte Carlo
    assert mass == pytest.approx([1.3 * model["mass"], 0.7 * model["mass"], 1.3 * model["mass"]])
    assert inertia == pytest.approx(
        [1.3 * model["inertia"], 0.7 * model["inertia"], 1.3 * model["inertia"]]
    )


@pytest.mark.slow
def test_controller_backstepping_on_its_own_law_gives_identical_samples(tmp_path: Path) -> None:
    text = short(STUDY[0])
    own = run_montecarlo(
        plan_from_text(text, "rc.toml", 4, 0), tmp_path / "own", workers=1, figures=False
    )
    via = run_montecarlo(
        plan_from_text(text, "rc.toml", 4, 0, controller="backstepping"),
        tmp_path / "via",
        workers=1,
        figures=False,
    )
    assert records(tmp_path / "own") == records(tmp_path / "via")
    assert own["percentiles"] == via["percentiles"]
    assert json.loads((tmp_path / "via" / "run.json").read_text())["controller"] == "backstepping"
    assert json.loads((tmp_path / "own" / "run.json").read_text())["controller"] is None


@pytest.mark.slow
def test_controller_takes_its_compare_table_like_a_file_with_that_own_law(tmp_path: Path) -> None:
    text = short(STUDY[0])
    raw = tomllib.loads(text.decode())
    keys = "".join(f"{k} = {v!r}\n" for k, v in raw["compare"]["robust_damping"].items())
    own = text.replace(b'torque = "backstepping"\n', f'torque = "robust_damping"\n{keys}'.encode())
    assert own != text
    run_montecarlo(plan_from_text(own, "rc.toml", 4, 0), tmp_path / "own", workers=1, figures=False)
    run_montecarlo(
        plan_from_text(text, "rc.toml", 4, 0, controller="robust_damping"),
        tmp_path / "via",
        workers=1,
        figures=False,
    )
    a, b = records(tmp_path / "own"), records(tmp_path / "via")
    assert [r["metrics"] for r in a] == [r["metrics"] for r in b]
    plain = run_montecarlo(
        plan_from_text(text, "rc.toml", 4, 0), tmp_path / "bs", workers=1, figures=False
    )
    # the torque metrics are of the motor torque: its peak is the 2.5 N m limit under both laws,
    # but robust damping's larger command keeps the motors saturated longer (a larger RMS)
    via = json.loads((tmp_path / "via" / "summary.json").read_text())["percentiles"]
    assert (
        plain["percentiles"]["peak_torque"]
        == via["peak_torque"]
        == dict.fromkeys(("p5", "p25", "p50", "p75", "p95", "max"), 2.5)
    )
    assert via["rms_torque"]["p50"] > plain["percentiles"]["rms_torque"]["p50"]


@pytest.mark.parametrize("name", NAMES)
def test_every_study_controller_runs_its_samples_as_one_batch(name: str, tmp_path: Path) -> None:
    text = short(STUDY[1], t_final=0.1)
    run_montecarlo(
        plan_from_text(text, "r8.toml", 4, 0, controller=name),
        tmp_path / "r",
        workers=1,
        figures=False,
    )
    recs = records(tmp_path / "r")
    assert [r["mode"] for r in recs] == ["batch"] * 4
    assert len({r["values"]["platform.mass"] for r in recs}) == 4


def test_replay_of_a_controller_run_equals_the_stored_sample_and_resume_keeps_the_controller(
    tmp_path: Path,
) -> None:
    text = short(STUDY[0])
    out = tmp_path / "run"
    run_montecarlo(
        plan_from_text(text, "rc.toml", 3, 0, controller="sliding_mode"),
        out,
        workers=1,
        figures=False,
    )
    rep = replay(out, 2)
    assert rep.matches and rep.replayed["metrics"] == records(out)[2]["metrics"]
    assert type(rep.result.controller).__name__ == "SlidingMode"
    with pytest.raises(
        MonteCarloError,
        match=r"--resume: --controller differs .*'sliding_mode' there, 'adaptive' now",
    ):
        run_montecarlo(
            plan_from_text(text, "rc.toml", 3, 0, controller="adaptive"),
            out,
            resume=True,
            workers=1,
        )
    with pytest.raises(MonteCarloError, match=r"--resume: --controller differs .*None now"):
        run_montecarlo(plan_from_text(text, "rc.toml", 3, 0), out, resume=True, workers=1)


def test_an_unknown_or_unfit_controller_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = tmp_path / "rc.toml"
    sc.write_bytes(short(STUDY[0]))
    out = tmp_path / "out"
    argv = ["montecarlo", str(sc), "--n", "2", "--out", str(out), "--controller"]
    assert main([*argv, "robust"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "nonholo montecarlo: error: --controller 'robust': unknown controller (known: "
    )
    assert "\n" not in err and not out.exists()
    kinematic = tmp_path / "kin.toml"
    kinematic.write_text(
        '[reference]\ntype = "circle"\n[controller]\ntorque = "none"\n'
        "[initial]\nq = [-1.0, -1.0, 0.0]\n"
        '[uncertainty]\n"initial.q[0]" = { dist = "normal", mean = -1.0, std = 0.1 }\n'
    )
    assert (
        main(
            [
                "montecarlo",
                str(kinematic),
                "--n",
                "2",
                "--out",
                str(out),
                "--controller",
                "sliding_mode",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err == (
        "nonholo montecarlo: error: --controller sliding_mode: 'sliding_mode' is a torque "
        "controller: the scenario has torque = 'none'"
    )
    assert not out.exists()


def test_a_sample_the_controller_does_not_fit_names_the_sample_and_the_controller(
    tmp_path: Path,
) -> None:
    # the adaptive law's declared mass box [7, 13] must hold its model's mass: draw it outside
    text = short(STUDY[0]).replace(
        b"[uncertainty]\n",
        b'[uncertainty]\n"controller.model.mass" = { dist = "uniform", low = 13.5, high = 14.0 }\n',
    )
    run_montecarlo(plan_from_text(text, "rc.toml", 2, 0), tmp_path / "bs", workers=1, figures=False)
    assert len(records(tmp_path / "bs")) == 2  # backstepping takes any model mass
    out = tmp_path / "adaptive"
    with pytest.raises(MonteCarloError) as info:
        run_montecarlo(plan_from_text(text, "rc.toml", 2, 0, controller="adaptive"), out)
    msg = str(info.value)
    assert msg.startswith("sample 0 (controller.model.mass = 13.") and "\n" not in msg
    assert "rc.toml: [compare.adaptive] model mass = 13." in msg and "mass_bounds" in msg
    assert not out.exists()


@pytest.mark.slow
def test_saturated_batch_samples_replay_bit_for_bit_metrics_included(tmp_path: Path) -> None:
    # the torque metrics sum the motor (saturated) torque of one robot; a batch must sum it in
    # the same order as the sample's single run, or replay differs in the last bits
    plan = plan_from_text(short(STUDY[0], t_final=4.0), "rc.toml", 6, 0)
    run_montecarlo(plan, tmp_path / "r", workers=1, figures=False)
    assert {r["mode"] for r in records(tmp_path / "r")} == {"batch"}
    assert [replay(tmp_path / "r", k).matches for k in range(6)] == [True] * 6
