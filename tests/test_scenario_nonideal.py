"""Scenario tables for the non-idealities: [platform] coulomb, [disturbance] kind "random",
[actuator], [sensor], [simulation] delay; one-line errors; the shipped example runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.cli import main
from nonholo.models import Actuator, DisturbedPlatform, RandomDisturbance
from nonholo.scenario import load_scenario, parse_scenario
from nonholo.sensing import Sensor

ROOT = Path(__file__).parents[1]


def scenario(**tables) -> dict:
    return {"reference": {"type": "circle"}, "simulation": {"t_final": 1.0, "dt": 0.01}, **tables}


def test_coulomb_keys_in_platform_and_controller_model() -> None:
    sc = parse_scenario(
        scenario(
            platform={"coulomb": 0.4, "coulomb_width": 0.05},
            controller={"model": {"coulomb": 0.1}},
        )
    )
    assert sc.plant.params.coulomb == 0.4 and sc.plant.params.coulomb_width == 0.05
    model = sc.controller.model.params
    assert model.coulomb == 0.1  # mismatch
    assert model.coulomb_width == 0.05  # a missing key takes the plant's value
    assert sc.run().info["kernel"] == "compiled"  # Coulomb friction has a compiled form


def test_random_disturbance_actuator_sensor_and_delay_tables() -> None:
    sc = parse_scenario(
        scenario(
            disturbance={"kind": "random", "bound": [0.5, 0.2], "bandwidth": 2.0, "seed": [3, 4]},
            actuator={"torque_limit": 50.0, "speed_limit": 30.0},
            sensor={"q_std": [0.01, 0.01, 0.0], "V_std": [0.02, 0.0], "seed": [5, 6]},
            simulation={"t_final": 1.0, "dt": 0.01, "delay": 0.03},
            initial={"q": [[-1.0, -1.0, 0.0], [0.0, -1.0, 0.0]]},
        )
    )
    assert isinstance(sc.plant, DisturbedPlatform)
    d = sc.plant.disturbance
    assert isinstance(d, RandomDisturbance)
    np.testing.assert_array_equal(d.bound, [0.5, 0.2])
    assert d.bandwidth == 2.0 and d.n_components == 16 and d.batch_size == 2
    assert isinstance(sc.plant.actuator, Actuator) and sc.plant.actuator.speed_limit == 30.0
    sensor = sc.sim["sensor"]
    assert isinstance(sensor, Sensor) and sensor.seed.tolist() == [5, 6]
    assert sc.sim["delay"] == 0.03
    res = sc.run()
    assert res.q.shape == (2, 101, 3)
    assert res.info["delay"] == pytest.approx(0.03) and res.info["sensor"]["seed"] == [5, 6]
    np.testing.assert_array_equal(res.tau_delivered[:, :3], 0.0)


def test_actuator_alone_and_bound_as_one_number() -> None:
    sc = parse_scenario(scenario(actuator={"torque_limit": 2.0}))
    assert sc.plant.disturbance is None and sc.plant.actuator.torque_limit == 2.0
    assert np.max(np.abs(sc.run().tau_applied)) <= 2.0
    sc = parse_scenario(scenario(disturbance={"kind": "random", "bound": 0.7}))
    np.testing.assert_array_equal(sc.plant.disturbance.bound, [0.7, 0.7])


@pytest.mark.parametrize(
    ("tables", "pattern"),
    [
        ({"platform": {"coulomb": -1.0}}, r"\[platform\] coulomb = -1.0: must be >= 0"),
        ({"platform": {"coulomb_width": 0.0}}, r"\[platform\] coulomb_width = 0.0: must be > 0"),
        (
            {"controller": {"model": {"coulomb": -0.5}}},
            r"\[controller.model\] coulomb = -0.5: must be >= 0",
        ),
        (
            {"disturbance": {"kind": "random", "amplitude": [1.0, 1.0]}},
            r"\[disturbance\] amplitude does not apply to kind = 'random' \(its keys: bound,",
        ),
        (
            {"disturbance": {"kind": "sinusoid", "bound": 1.0}},
            r"\[disturbance\] bound does not apply to kind = 'sinusoid'",
        ),
        (
            {"disturbance": {"bandwidth": 1.0}},
            r"\[disturbance\] bandwidth does not apply to kind = 'constant'",
        ),
        (
            {"disturbance": {"kind": "random", "bound": -1.0}},
            r"\[disturbance\] bound = -1.0: must be >= 0",
        ),
        (
            {"disturbance": {"kind": "random", "bandwidth": 0.0}},
            r"\[disturbance\] bandwidth = 0.0: must be > 0",
        ),
        (
            {"disturbance": {"kind": "random", "n_components": 1.5}},
            r"\[disturbance\] n_components = 1.5: must be a whole number",
        ),
        (
            {"disturbance": {"kind": "random", "n_components": 0}},
            r"\[disturbance\] n_components = 0: must be a whole number >= 1",
        ),
        (
            {"disturbance": {"kind": "random", "seed": -1}},
            r"\[disturbance\] seed = -1: must be a whole number >= 0, or a non-empty list",
        ),
        (
            {"disturbance": {"kind": "random", "seed": [1, 2.5]}},
            r"\[disturbance\] seed = \[1, 2.5\]: must be a whole number >= 0",
        ),
        ({"disturbance": {"kind": "gust"}}, r"\[disturbance\] kind = 'gust': must be one of"),
        ({"actuator": {"torque_limit": 0.0}}, r"\[actuator\] torque_limit = 0.0: must be > 0"),
        (
            {"actuator": {"speed_limit": 10.0}},
            r"\[actuator\] speed_limit = 10.0: the DC-motor envelope needs a finite torque_limit",
        ),
        ({"actuator": {"limit": 1.0}}, r"\[actuator\] unknown key 'limit'"),
        (
            {"sensor": {"q_std": [0.1, -0.1, 0.0]}},
            r"\[sensor\] q_std\[1\] = -0.1: a standard deviation must be >= 0",
        ),
        ({"sensor": {"V_std": [0.1]}}, r"\[sensor\] V_std = \[0.1\]: must be a list of 2"),
        ({"sensor": {"seed": "one"}}, r"\[sensor\] seed = 'one': must be a whole number"),
        ({"sensor": {"noise": 1.0}}, r"\[sensor\] unknown key 'noise'"),
        (
            {"simulation": {"t_final": 1.0, "dt": 0.01, "delay": 0.015}},
            r"\[simulation\] delay = 0.015: must be a whole multiple of dt = 0.01",
        ),
        (
            {"simulation": {"t_final": 1.0, "dt": 0.01, "delay": -0.01}},
            r"\[simulation\] delay = -0.01: must be finite and >= 0",
        ),
        (
            {"simulation": {"t_final": 1.0, "dt": 0.01, "delay": 0.02, "method": "dop853"}},
            r"\[simulation\] method = 'dop853': delay needs method 'rk4'",
        ),
        (
            {"sensor": {}, "simulation": {"t_final": 1.0, "dt": 0.01, "method": "rk45"}},
            r"\[simulation\] method = 'rk45': \[sensor\] needs method 'rk4'",
        ),
        (
            {"controller": {"torque": "none"}, "actuator": {"torque_limit": 1.0}},
            r"\[actuator\] limits wheel torques: it needs a torque loop",
        ),
        (
            {"controller": {"torque": "none"}, "sensor": {"V_std": [0.1, 0.0]}},
            r"\[sensor\] V_std applies only with a torque loop",
        ),
    ],
)
def test_bad_nonideal_tables_give_one_line_errors(tables, pattern) -> None:
    with pytest.raises(nh.ScenarioError, match=pattern) as info:
        parse_scenario(scenario(**tables))
    assert "\n" not in str(info.value)


def test_kinematic_loop_takes_pose_noise_and_delay() -> None:
    sc = parse_scenario(
        scenario(
            controller={"torque": "none"},
            sensor={"q_std": [0.01, 0.01, 0.01], "seed": 2},
            simulation={"t_final": 1.0, "dt": 0.01, "delay": 0.05},
        )
    )
    res = sc.run()
    np.testing.assert_array_equal(res.V[:5], 0.0)  # nothing arrived yet
    assert np.max(np.abs(res.q_measured - res.q)) > 0.005


@pytest.mark.slow
def test_shipped_nonideal_scenario_runs_through_the_cli(tmp_path: Path) -> None:
    path = ROOT / "scenarios" / "circle_nonideal.toml"
    sc = load_scenario(path)
    p = sc.plant
    assert isinstance(p, DisturbedPlatform) and isinstance(p.disturbance, RandomDisturbance)
    assert p.params.coulomb > 0 and p.actuator is not None
    assert sc.sim["delay"] > 0 and isinstance(sc.sim["sensor"], Sensor)
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out), "--no-plots"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["delay"] == pytest.approx(0.02) and run["sensor"]["seed"] == 1
    with np.load(out / "result.npz") as npz:
        assert np.all(np.isfinite(npz["q"]))
        final_error = np.hypot(*npz["e"][-1, :2])
    assert final_error < 0.1  # it still tracks, within the noise and the disturbance
    res = sc.run(t_final=5.0)
    # the controller asks for more than the motors give (the start-up transient) ...
    assert np.max(np.abs(res.tau)) > 6.0 + 0.5
    # ... and the wheels never get more than the motor limit plus the disturbance bound
    assert np.max(np.abs(res.tau_applied)) <= 6.0 + 0.5
