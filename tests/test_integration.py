"""Cross-feature seams: Monte Carlo over non-idealities, compare and validate with them, the
adapters' plants, animation of batches and arms."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from nonholo.montecarlo import (
    build_samples,
    plan_from_text,
    replay,
    run_montecarlo,
    stack_scenarios,
)
from testdeps import require

NONIDEAL = """
[platform]
mass = 10.0
inertia = 5.0
wheel_radius = 0.2
half_track = 0.5
friction = 0.05
coulomb = 0.3
coulomb_width = 0.01
[reference]
type = "circle"
v = 1.0
omega = 0.5
[controller]
k1 = 2.0
k2 = 2.0
k4 = 10.0
[disturbance]
kind = "random"
bound = [0.5, 0.5]
bandwidth = 1.0
n_components = 8
seed = 7
[actuator]
torque_limit = 6.0
speed_limit = 20.0
[sensor]
q_std = [0.005, 0.005, 0.002]
V_std = [0.01, 0.01]
seed = 1
[initial]
q = [-0.5, -0.5, 0.0]
[simulation]
t_final = 1.0
dt = 0.01
control_period = 0.02
delay = 0.02
"""
MC_UNC = """
[uncertainty]
"sensor.seed" = { dist = "seed" }
"disturbance.seed" = { dist = "seed" }
"platform.coulomb" = { dist = "uniform", low = 0.1, high = 0.5 }
"actuator.torque_limit" = { dist = "uniform", low = 4.0, high = 8.0 }
[montecarlo]
block = 3
"""


def test_montecarlo_over_nonidealities_stacks_and_equals_single_runs_and_replay(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    text = (NONIDEAL + MC_UNC).encode()
    plan = plan_from_text(text, "nonideal.toml", n=3, seed=0)
    samples = build_samples(plan, range(3))
    stacked = stack_scenarios([s.scenario for s in samples])
    # per-robot sensor seeds (in [simulation]), disturbance seeds, Coulomb levels and limits
    assert stacked is not None
    sensor = stacked.sim["sensor"]
    assert sensor.seed.tolist() == [s.values["sensor.seed"] for s in samples]
    plant = stacked.plant
    assert plant.disturbance.seed.tolist() == [s.values["disturbance.seed"] for s in samples]
    assert plant.params.coulomb.tolist() == [s.values["platform.coulomb"] for s in samples]
    assert plant.actuator.torque_limit.tolist() == [
        s.values["actuator.torque_limit"] for s in samples
    ]
    batch = stacked.run()
    for i, s in enumerate(samples):
        single = s.scenario.run()
        for name in ("q", "V", "tau", "tau_delivered", "q_measured", "tau_applied", "tau_motor"):
            assert np.array_equal(getattr(single, name), getattr(batch, name)[i]), name
    with caplog.at_level(logging.WARNING, logger="nonholo"):
        run_montecarlo(plan, tmp_path / "run", workers=1, figures=False)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    recs = [json.loads(x) for x in (tmp_path / "run" / "samples.jsonl").read_text().splitlines()]
    assert {r["mode"] for r in recs} == {"batch"}
    # every sample, metrics included (the torque metrics sum the motor torque of one robot)
    assert all(replay(tmp_path / "run", k).matches for k in range(3))


def test_montecarlo_reports_a_fallback_to_single_runs(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # a vector-valued draw (one of the disturbance's bounds) cannot become a per-robot value
    text = (
        NONIDEAL
        + '[uncertainty]\n"disturbance.bound[0]" = { dist = "uniform", low = 0.1, high = 0.5 }\n'
    ).encode()
    plan = plan_from_text(text, "nonideal.toml", n=2, seed=0)
    with caplog.at_level(logging.WARNING, logger="nonholo"):
        run_montecarlo(plan, tmp_path / "run", workers=1, figures=False)
    msgs = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(msgs) == 1 and "disturbance.bound" in msgs[0] and "one by one" in msgs[0]


def test_mujoco_refuses_coulomb_friction_it_cannot_model() -> None:
    require("mujoco")
    from nonholo.engines.mujoco import MujocoPlatform
    from nonholo.models import DisturbedPlatform, PlatformParams
    from nonholo.models.actuator import Actuator

    params = PlatformParams(mass=10.0, inertia=5.0, coulomb=0.3)
    with pytest.raises(ValueError, match=r"coulomb = 0.3: the MuJoCo plant has no Coulomb"):
        MujocoPlatform(params)
    plant = DisturbedPlatform(params, actuator=Actuator(torque_limit=6.0))
    with pytest.raises(ValueError, match=r"coulomb = 0.3"):
        MujocoPlatform.from_platform(plant)
    # without dry friction the actuator is honoured through the torque terms
    ok = PlatformParams(mass=10.0, inertia=5.0)
    engine = MujocoPlatform.from_platform(
        DisturbedPlatform(ok, actuator=Actuator(torque_limit=6.0))
    )
    assert engine.torque_terms is not None


def test_torque_metrics_are_of_the_saturated_motor_torque() -> None:
    import tomllib

    from nonholo.compare import comparison_metrics
    from nonholo.scenario import parse_scenario

    res = parse_scenario(tomllib.loads(NONIDEAL), "nonideal.toml").run()
    limit = res.plant.actuator.torque_limit
    # the controller asks for more than the motor can give; the metric is what it gave
    assert np.max(np.abs(res.tau)) > limit
    assert res.metrics["peak_torque"] <= limit
    assert res.metrics["peak_torque"] == np.max(np.abs(res.tau_motor))
    assert comparison_metrics({"vg": res})["vg"]["peak_torque"] <= limit


def test_a_saved_manipulator_run_is_animated_to_scale(tmp_path: Path) -> None:
    import tomllib

    from nonholo.scenario import parse_scenario
    from nonholo.viz.animate import load_animation_data

    root = Path(__file__).parents[1]
    data = tomllib.loads((root / "scenarios" / "mm_circle.toml").read_text())
    data["simulation"]["t_final"] = 0.2
    res = parse_scenario(data, "mm_circle.toml").run()
    res.save(tmp_path)
    anim = load_animation_data(tmp_path / "result.npz")
    # the platform's geometry travels in result.npz: no nominal size, no d = 0
    params = data["platform"]
    assert not anim.nominal_size
    assert anim.com_offset.tolist() == [params["com_offset"]]
    assert anim.half_track.tolist() == [params["half_track"]]
    assert anim.wheel_radius.tolist() == [params["wheel_radius"]]


def test_manipulator_platform_feels_coulomb_friction_without_viscous() -> None:
    import dataclasses
    import tomllib

    from nonholo.models import Platform
    from nonholo.scenario import parse_scenario

    root = Path(__file__).parents[1]
    data = tomllib.loads((root / "scenarios" / "mm_circle.toml").read_text())
    mm = parse_scenario(data, "mm_circle.toml").plant
    dry = dataclasses.replace(mm.platform.params, friction=0.0, coulomb=0.3)
    mm_dry = dataclasses.replace(mm, platform=Platform(dry, mm.platform.model))
    mm_none = dataclasses.replace(
        mm, platform=Platform(dataclasses.replace(dry, coulomb=0.0), mm.platform.model)
    )
    q = np.array([0.1, -0.2, 0.3, -0.3, 1.5])
    nu = np.array([0.4, -0.2, 0.5, -0.1])
    # the Coulomb part of Fbar = Bbar tau_f(Bbar^T V), Eq. (8), on the platform rows only
    diff = mm_dry.reduced_bias(q, nu) - mm_none.reduced_bias(q, nu)
    expected = mm_dry.platform.reduced_friction(q[:3], nu[:2])
    np.testing.assert_allclose(diff, np.concatenate([expected, [0.0, 0.0]]), atol=1e-12)
    assert np.linalg.norm(expected) > 1.0  # 2 coulomb / rho = 4 N here: not a rounding


def test_compare_refuses_kinematic_with_velocity_noise_before_running_anything() -> None:
    import tomllib

    from nonholo.compare import compare
    from nonholo.scenario import parse_scenario

    sc = parse_scenario(tomllib.loads(NONIDEAL), "nonideal.toml")
    ran: list[str] = []
    with pytest.raises(ValueError, match=r"--controllers: kinematic: \[sensor\] V_std = \[0.01"):
        compare(sc, ["velocity_gain", "kinematic"], progress=ran.append)
    assert ran == []
