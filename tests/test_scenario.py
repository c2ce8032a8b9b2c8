"""Scenario files: every shipped scenario loads; each kind of mistake gets one clear message."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

import nonholo as nh
from nonholo.exceptions import ScenarioError
from nonholo.scenario import load_scenario, parse_scenario

SCENARIOS = sorted((Path(__file__).parents[1] / "scenarios").rglob("*.toml"))


def base() -> dict:
    return {
        "platform": {"mass": 10.0, "inertia": 5.0},
        "reference": {"type": "circle", "v": 2.5, "omega": 1.0},
        "controller": {"k1": 2.0, "k2": 2.0, "k4": 10.0},
        "initial": {"q": [-1.0, -1.0, 0.0]},
        "simulation": {"t_final": 1.0, "dt": 0.01},
    }


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_shipped_scenarios_load(path: Path) -> None:
    if "arm" in (raw := tomllib.loads(path.read_text())) and "montecarlo" in raw:
        from nonholo.montecarlo import load_plan  # a manipulator Monte Carlo plan

        sc = load_plan(path, n=1, seed=0).nominal
    else:
        sc = load_scenario(path)
    assert isinstance(sc.plant, nh.Platform | nh.KinematicPlatform | nh.MobileManipulator)
    assert sc.sim["t_final"] > 0


def test_shipped_paper_scenario_is_section_5() -> None:
    sc = load_scenario(Path(__file__).parents[1] / "scenarios" / "paper_circle.toml")
    p = sc.plant.params
    assert (p.mass, p.inertia, p.wheel_radius, p.com_offset) == (10.0, 5.0, 2.0, 0.0)
    assert (sc.reference.v, sc.reference.omega, sc.reference.start) == (2.5, 1.0, (0.0, 0.0, 0.0))


def test_scenario_builds_what_it_says() -> None:
    data = base()
    data["controller"]["model"] = {"mass": 13.0}
    sc = parse_scenario(data)
    assert isinstance(sc.controller, nh.controllers.Backstepping)
    assert sc.controller.model.params.mass == 13.0
    assert sc.controller.model.params.inertia == 5.0  # missing keys take the plant's value
    assert sc.plant.params.mass == 10.0


def test_torque_none_runs_the_kinematic_loop() -> None:
    data = base()
    data["controller"] = {"torque": "none", "k1": 2.0}
    sc = parse_scenario(data)
    assert isinstance(sc.plant, nh.KinematicPlatform)
    res = sc.run()
    assert res.tau is None
    np.testing.assert_array_equal(res.V, res.V_c)


@pytest.mark.parametrize(
    ("table", "key", "value", "pattern"),
    [
        ("platform", "mass", -1.0, r"\[platform\] mass = -1.0: must be > 0"),
        ("platform", "mass", "ten", r"\[platform\] mass = 'ten': must be a number"),
        ("platform", "massa", 1.0, r"\[platform\] unknown key 'massa'"),
        ("platform", "model", "exact", r"\[platform\] model = 'exact': must be one of"),
        ("platform", "friction", -0.1, r"friction = -0.1: must be >= 0"),
        ("controller", "k1", 0.0, r"\[controller\] k1 = 0.0: must be > 0"),
        ("controller", "torque", "pid", r"torque = 'pid': must be one of"),
        ("controller", "k4", -2.0, r"k4 = -2.0: must be > 0"),
        ("initial", "q", [0.0, 1.0], r"\[initial\] q = \[0.0, 1.0\]: must be a list of 3 numbers"),
        ("simulation", "dt", 0.0, r"\[simulation\] dt = 0.0: must be finite and > 0"),
        ("simulation", "t_final", 1.005, r"t_final = 1.005: must be a whole multiple of dt"),
        ("simulation", "method", "euler", r"method = 'euler': must be one of"),
        ("reference", "v", -2.5, r"\[reference\] v = -2.5: must be > 0"),
        ("reference", "radius", 2.0, r"\[reference\] unknown key 'radius'"),
        ("reference", "type", "spiral", r"\[reference\] type = 'spiral': must be one of"),
    ],
)
def test_bad_values_name_table_key_and_rule(
    table: str, key: str, value: object, pattern: str
) -> None:
    data = base()
    data[table][key] = value
    with pytest.raises(ScenarioError, match=pattern) as info:
        parse_scenario(data, "s.toml")
    msg = str(info.value)
    assert msg.startswith("s.toml: ")
    assert "\n" not in msg


def test_torque_none_refuses_torque_loop_keys() -> None:
    data = base()
    data["controller"]["torque"] = "none"
    with pytest.raises(ScenarioError, match="k4 does not apply to torque = 'none'"):
        parse_scenario(data)


def test_paper_model_inertia_rule_is_reported() -> None:
    data = base()
    data["platform"].update(model="paper", com_offset=1.0)  # m d^2 = 10 > I = 5
    with pytest.raises(ScenarioError, match=r"inertia = 5.0: the paper model needs inertia > mass"):
        parse_scenario(data)


def test_malformed_toml_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[platform\nmass = 1\n")
    with pytest.raises(ScenarioError, match=r"bad.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"missing.toml: cannot read"):
        load_scenario(tmp_path / "missing.toml")


def test_waypoints_scenario() -> None:
    data = base()
    data["reference"] = {"type": "waypoints", "points": [[0, 0], [2, 1], [4, 0]], "speed": 1.0}
    data["simulation"]["t_final"] = 2.0
    sc = parse_scenario(data)
    assert isinstance(sc.reference, nh.references.Waypoints)
    data["simulation"]["t_final"] = 100.0
    with pytest.raises(ScenarioError, match=r"t_final = 100.0: exceeds the reference's duration"):
        parse_scenario(data)


def test_a_list_of_starts_runs_a_batch() -> None:
    data = base()
    data["initial"]["q"] = [[-1.0, -1.0, 0.0], [1.0, 0.5, 3.0], [0.0, -2.0, -1.0]]
    sc = parse_scenario(data)
    res = sc.run()
    assert res.q.shape == (3, 101, 3)
    np.testing.assert_array_equal(res.q[:, 0], np.array(data["initial"]["q"]))


def test_a_bad_start_in_a_list_names_its_index() -> None:
    data = base()
    data["initial"]["q"] = [[-1.0, -1.0, 0.0], [1.0, 0.5]]
    with pytest.raises(
        ScenarioError, match=r"\[initial\] q\[1\] = \[1.0, 0.5\]: must be a list of 3"
    ):
        parse_scenario(data)


def test_pose_reference() -> None:
    data = base()
    data["reference"] = {"type": "pose", "pose": [1.0, 2.0, 0.5]}
    data["controller"] = {"kinematic": "polar", "k4": 10.0}
    sc = parse_scenario(data)
    sample = sc.reference.sample(np.array([0.0, 3.0]))
    np.testing.assert_array_equal(sample.q_r, [[1.0, 2.0, 0.5]] * 2)
    np.testing.assert_array_equal(sample.V_r, np.zeros((2, 2)))


@pytest.mark.parametrize(
    ("reference", "check"),
    [
        ({"type": "path", "shape": "line", "start": [1.0, 0.0]}, lambda p: p.start == (1.0, 0.0)),
        (
            {"type": "path", "shape": "circle", "center": [0.0, 2.0], "radius": 2.0},
            lambda p: p.center == (0.0, 2.0),
        ),
    ],
)
def test_path_shape_keys_are_read(reference: dict, check) -> None:
    data = base()
    data["reference"] = reference
    data["controller"] = {"kinematic": "path_following", "k4": 10.0}
    sc = parse_scenario(data)
    assert check(sc.reference.path)


def test_a_key_of_another_path_shape_is_refused_even_at_its_default() -> None:
    data = base()
    data["reference"] = {"type": "path", "shape": "line", "radius": 1.0}
    with pytest.raises(ScenarioError, match=r"radius = 1.0: applies only to shape 'circle'"):
        parse_scenario(data)


@pytest.mark.parametrize(
    ("table", "key", "value", "pattern"),
    [
        ("reference", "type", ["circle"], r"type = \['circle'\]: must be one of"),
        ("controller", "kinematic", {"a": 1}, r"kinematic = \{'a': 1\}: must be one of"),
        (
            "simulation",
            "t_final",
            1e300,
            r"t_final = 1e\+300: with dt = 0.01 that is 1e\+302 steps",
        ),
    ],
)
def test_odd_values_get_one_line_not_a_traceback(
    table: str, key: str, value: object, pattern: str
) -> None:
    data = base()
    data[table][key] = value
    with pytest.raises(ScenarioError, match=pattern):
        parse_scenario(data)


@pytest.mark.parametrize(
    ("kinematic", "reference", "pattern"),
    [
        ("polar", {"type": "circle"}, "stabilises a goal pose: use \\[reference\\] type = 'pose'"),
        ("samson", {"type": "line"}, "stabilises a goal pose"),
        ("velocity_gain", {"type": "pose"}, "tracks a moving reference \\(v_r > 0\\)"),
    ],
)
def test_law_and_reference_must_fit(kinematic: str, reference: dict, pattern: str) -> None:
    data = base()
    data["reference"] = reference
    data["controller"] = {"kinematic": kinematic}
    with pytest.raises(ScenarioError, match=pattern):
        parse_scenario(data)
