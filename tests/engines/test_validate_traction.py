"""``nonholo validate`` and traction: the estimate against the engine's loads, what validate
does with it, and what a divergence reports (issue "Nothing lost, nothing mixed, nothing
silent", points 3 and 9)."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

import nonholo as nh  # noqa: E402
from nonholo.cli import main  # noqa: E402
from nonholo.engines.mujoco import SLIP_TOLERANCE, MujocoPlatform  # noqa: E402
from nonholo.exceptions import SimulationError  # noqa: E402
from nonholo.scenario import load_scenario  # noqa: E402
from nonholo.validate import traction_estimate, validate, wheel_loads  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "scenarios/paper_circle.toml"
GENTLE = ROOT / "docs/validation/gentle_circle.toml"
G = 9.81


def _short(tmp_path: Path, source: Path, t_final: float, extra: str = "") -> Path:
    """A copy of ``source`` with ``t_final`` (and ``extra`` TOML appended)."""
    text, n = re.subn(r"(?m)^t_final = .*$", f"t_final = {t_final}", source.read_text())
    assert n == 1
    path = tmp_path / source.name
    path.write_text(text + extra)
    return path


def _analytic(sc, t_final: float) -> nh.SimResult:
    sim = {**sc.sim, "t_final": t_final, "control_period": sc.sim.get("dt", 1e-3)}
    sim.pop("fast", None)
    return nh.simulate(sc.plant, sc.controller, sc.reference, sc.q0, sc.V0, **sim)


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_wheel_loads_are_the_engines_share_of_the_weight():
    """The rest loads of the MJCF the engine builds: casters and wheels carry m g."""
    paper = MujocoPlatform.from_platform(load_scenario(PAPER).plant)
    N = wheel_loads(paper)
    assert N[0] == pytest.approx(N[1], rel=1e-9)  # symmetric robot
    # COM on the axle (d = 0): the wheels carry nearly all of it; the soft casters a little
    assert 0.9 * 10.0 * G / 2 < N[0] < 10.0 * G / 2
    gentle = MujocoPlatform.from_platform(load_scenario(GENTLE).plant)
    # COM 0.1 m ahead, casters 0.25 m out: statics puts m g d / L on the front caster
    assert wheel_loads(gentle) == pytest.approx([0.6 * 10.0 * G / 2] * 2, rel=1e-3)


def test_paper_scenario_is_diagnosed_as_slipping_at_mu_1():
    """Demand max|tau| / rho = 450 N against mu N = 46.3 N: rolling needs mu >= 9.72."""
    sc = load_scenario(PAPER)
    res = _analytic(sc, 0.2)
    engine = MujocoPlatform.from_platform(sc.plant)
    N = wheel_loads(engine)
    est = traction_estimate(res, N, engine.friction)
    assert est.slips
    assert est.peak_force == pytest.approx(900.0 / 2.0)
    assert est.friction_needed == pytest.approx(450.0 / N[0])
    assert 9.17 <= est.friction_needed < 9.8  # between m g / 2 and the engine's own loads
    assert est.grip_friction == 15.0


def test_gentle_circle_is_diagnosed_as_rolling():
    sc = load_scenario(GENTLE)
    res = _analytic(sc, float(sc.sim["t_final"]))
    engine = MujocoPlatform.from_platform(sc.plant)
    est = traction_estimate(res, wheel_loads(engine), engine.friction)
    assert not est.slips and est.friction_needed < 0.2  # 4.5 N against 29.4 N


def test_the_estimated_threshold_is_where_the_engine_starts_to_slip(tmp_path):
    """5 % below friction_needed the engine's wheels slip at the start; 1 % above they roll
    (measured: 2.8e-3 m/s against 2e-6 m/s over the first 0.05 s)."""
    sc = load_scenario(_short(tmp_path, PAPER, 0.05))
    res = _analytic(sc, 0.05)
    need = traction_estimate(
        res, wheel_loads(MujocoPlatform.from_platform(sc.plant)), 1.0
    ).friction_needed
    slip = {}
    for factor in (0.95, 1.01):
        run = nh.simulate(
            MujocoPlatform.from_platform(sc.plant, friction=factor * need),
            sc.controller,
            sc.reference,
            sc.q0,
            sc.V0,
            t_final=0.05,
            dt=1e-3,
        )
        slip[factor] = float(np.max(np.abs(run.slip_longitudinal)))
    assert slip[0.95] > SLIP_TOLERANCE and slip[1.01] < 1e-4
    assert slip[0.95] > 100 * slip[1.01]


@pytest.mark.slow
def test_validate_without_friction_raises_it_and_says_so(tmp_path, caplog):
    """The paper's start (2 s of it): validate picks mu = 15, warns, and the plants agree."""
    sc = load_scenario(_short(tmp_path, PAPER, 2.0))
    with caplog.at_level(logging.WARNING, logger="nonholo"):
        report = validate(sc)
    t = report["traction"]
    assert t["friction_source"] == "raised" and t["friction"] == 15.0
    assert report["settings"]["engine"]["friction"] == 15.0
    assert not t["slips"] and t["friction_needed"] == pytest.approx(450.0 / t["normal_force"][0])
    (note,) = [m for m in _warnings(caplog) if "friction raised" in m]
    assert "from the engine's default 1 to 15" in note and "peaks at 450 N" in note
    assert "rolling needs mu >= 9.73" in note and "--friction 1 runs that floor" in note
    assert note.endswith(t["note"])
    assert report["differences"]["position"]["max"] < 3e-3
    assert report["engine_diagnostics"]["slip"] == ""


def test_given_friction_is_kept_and_divergence_names_slip_and_traction(tmp_path, capsys, caplog):
    """--friction 1 on the paper's start: a warning first, then exit 1 with the slip the
    engine measured (when it began) and the traction estimate with its remedies."""
    path = _short(tmp_path, PAPER, 1.0)
    out = tmp_path / "out"
    argv = ["validate", str(path), "--engine", "mujoco", "--out", str(out), "--friction", "1"]
    with caplog.at_level(logging.WARNING, logger="nonholo"):
        assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and not out.exists()
    assert "MuJoCo reported an unstable step (bad qacc) before t = 0.36 s" in err
    assert "after the wheels began to slip at t = 0.001 s: the right wheel's contact point" in err
    assert "the right wheel lost contact (normal force 0) at t = 0.001 s" in err
    assert "a smaller timestep does not stop the slip" in err
    assert "try a smaller timestep" not in err
    assert "Traction: the wheel force the analytic run asks of the floor peaks at 450 N" in err
    assert "mu N = 46.3 N (mu = 1): the wheels will slip" in err and "--friction 15" in err
    assert any("will slip" in m for m in _warnings(caplog))  # said before the engine ran


@pytest.mark.slow
def test_the_one_flag_remedy_validates(tmp_path, capsys):
    """The remedy the error names, --friction 15, runs the paper's start to the end."""
    path = _short(tmp_path, PAPER, 1.0)
    out = tmp_path / "out"
    argv = ["validate", str(path), "--engine", "mujoco", "--out", str(out), "--friction", "15"]
    assert main(argv) == 0
    report = json.loads((out / "validation.json").read_text())
    assert report["traction"]["friction_source"] == "given"
    assert report["differences"]["position"]["max"] < 3e-3
    diag = report["engine_diagnostics"]
    assert diag["slip"] == "" and diag["max_longitudinal_slip"] < 1e-4


def test_slip_without_divergence_is_reported_after_the_run(tmp_path, caplog):
    """startup_slip at mu = 1: the engine survives but slips; the report and a warning say so."""
    sc = load_scenario(_short(tmp_path, ROOT / "docs/validation/startup_slip.toml", 0.5))
    with caplog.at_level(logging.WARNING, logger="nonholo"):
        report = validate(sc, friction=1.0)
    assert report["traction"]["slips"] and report["traction"]["friction_source"] == "given"
    slip = report["engine_diagnostics"]["slip"]
    assert slip.startswith("the wheels began to slip at t = ")
    assert any(m.endswith(slip) for m in _warnings(caplog))


def test_a_divergence_without_slip_still_advises_the_timestep(monkeypatch):
    """With no slip measured, the bad-qacc message keeps the timestep advice."""
    p = nh.PlatformParams(mass=10.0, inertia=5.0, com_offset=0.1, wheel_radius=0.2, half_track=0.25)
    engine = MujocoPlatform(p)
    ctrl = nh.controllers.ConstantTorque((0.5, 0.5))
    real_step = mujoco.mj_step
    calls = {"n": 0}

    def step(m, d, nstep=1):  # flag bad qacc on the 3rd control step, as MuJoCo would
        real_step(m, d, nstep=nstep)
        calls["n"] += 1
        if calls["n"] == 3:
            d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 1

    monkeypatch.setattr(mujoco, "mj_step", step)
    with pytest.raises(SimulationError) as info:
        nh.simulate(engine, ctrl, nh.references.Circle(), (0, 0, 0), t_final=0.01)
    message = str(info.value)
    assert "bad qacc" in message and "try a smaller timestep than 0.0005 s" in message
    assert "slip" not in message


@pytest.mark.slow
def test_paper_scenario_validates_from_the_command_line(tmp_path, capsys, caplog):
    """`nonholo validate scenarios/paper_circle.toml --engine mujoco --out D` exits 0."""
    out = tmp_path / "paper"
    with caplog.at_level(logging.WARNING, logger="nonholo"):
        assert main(["validate", str(PAPER), "--engine", "mujoco", "--out", str(out)]) == 0
    assert any("friction raised from the engine's default 1 to 15" in m for m in _warnings(caplog))
    report = json.loads((out / "validation.json").read_text())
    assert report["settings"]["simulation"]["t_final"] == 20.0
    assert report["traction"]["friction"] == 15.0
    assert report["differences"]["position"]["max"] < 2.5e-3  # measured 1.86 mm
    diag = report["engine_diagnostics"]
    assert diag["slip"] == ""
    assert diag["max_lateral_slip"] <= 1.01 * diag["max_soft_contact_creep"]  # the creep floor
    assert "max position difference" in capsys.readouterr().out
