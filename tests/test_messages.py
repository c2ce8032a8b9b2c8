"""Messages in the user's language: TOML spellings and plain numbers, never Python's reprs; the
batch-size message names each argument with its length; a controller's name where an object
belongs says so and where names work."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import nonholo as nh
from nonholo._validation import (
    batch_size,
    controller_expected,
    per_robot_lengths,
    positive_number,
    show,
)
from nonholo.exceptions import ScenarioError
from nonholo.scenario import parse_scenario


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (True, "true"),
        (np.bool_(False), "false"),
        (np.float64("nan"), "nan"),
        (np.float32(1.5), "1.5"),
        (np.int64(3), "3"),
        (-0.25, "-0.25"),
        (float("inf"), "inf"),
        ("circle", "'circle'"),
        ([True, np.float64(2.0)], "[true, 2.0]"),
        ((np.float64(1.0), 2), "(1.0, 2)"),
        (np.array(np.nan), "nan"),
        (np.array([1.0, np.nan]), "[ 1., nan]"),
        (None, "None"),
    ],
)
def test_show_spells_values_as_a_scenario_file_does(value: object, shown: str) -> None:
    assert show(value) == shown


def test_no_numpy_scalar_repr_in_a_number_check() -> None:
    with pytest.raises(ValueError, match=r"^rtol = nan: must be finite and > 0$"):
        positive_number("rtol", np.float64("nan"))
    with pytest.raises(ValueError, match=r"^mass = nan: must be finite$"):
        nh.PlatformParams(mass=np.float64("nan"))
    law = nh.controllers.VelocityGain(k1=2.0, k2=2.0)
    ref = nh.references.Circle(v=2.5, omega=1.0)
    with pytest.raises(ValueError, match=r"^rtol = nan: must be finite and > 0$"):
        nh.simulate(
            nh.KinematicPlatform(), law, ref, (-1.0, -1.0, 0.0), t_final=1.0, method="rk45",
            rtol=np.float64("nan"),
        )  # fmt: skip


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("[platform]\nmass = true", "[platform] mass = true: must be a number"),
        ("[simulation]\ndt = false", "[simulation] dt = false: must be a number"),
        ("[controller]\nk1 = [true, 2]", "[controller] k1 = [true, 2]: must be a number"),
        ("[initial]\nq = [true, 0.0, 0.0]", "[initial] q = [true, 0.0, 0.0]: must be a list"),
        ("[controller]\nkinematic = true", "[controller] kinematic = true: must be one of"),
    ],
)
def test_toml_booleans_are_spelled_as_toml(toml: str, message: str) -> None:
    data = tomllib.loads('[reference]\ntype = "circle"\n' + toml)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, "s.toml")
    assert f"s.toml: {message}" in str(err.value) and "True" not in str(err.value)


def test_a_python_bool_is_refused_in_toml_words_too() -> None:
    with pytest.raises(ValueError, match=r"^mass = true: must be a real number, not a bool$"):
        nh.PlatformParams(mass=True)


# ---------------------------------------------------------------------- batch size
def test_batch_message_names_every_argument_with_its_length() -> None:
    plant = nh.Platform(nh.PlatformParams(mass=[9.0, 10.0, 11.0]))
    law = nh.controllers.VelocityGain(k1=[1.0, 2.0, 3.0], k2=2.0)
    lengths = {"q0": 4} | per_robot_lengths(plant, "plant") | per_robot_lengths(law, "controller")
    assert lengths == {"q0": 4, "plant.params.mass": 3, "controller.k1": 3}
    with pytest.raises(ValueError) as err:
        batch_size(lengths)
    assert str(err.value) == (
        "batch sizes disagree: q0 has 4 robots; plant.params.mass and controller.k1 have 3: "
        "every per-robot argument must have the same length N"
    )
    with pytest.raises(ValueError, match=r"q0 has 1 robot; controller.k1 has 3"):
        batch_size({"q0": 1, "controller.k1": 3})
    with pytest.raises(ValueError, match=r"^V0 holds no robot \(length 0\)"):
        batch_size({"q0": 2, "V0": 0})


def test_batch_size_agrees_or_is_none() -> None:
    assert batch_size({"q0": 5, "plant.params.mass": 5}) == 5
    assert batch_size({}) is None
    plant = nh.Platform(nh.PlatformParams())
    assert per_robot_lengths(plant, "plant") == {}


def test_an_object_met_twice_counts_once() -> None:
    plant = nh.Platform(nh.PlatformParams(inertia=np.array([4.0, 5.0])))
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=plant, k4=10.0)
    seen: set[int] = set()
    first = per_robot_lengths(plant, "plant", seen)
    assert first == {"plant.params.inertia": 2}
    assert "controller.model.params.inertia" not in per_robot_lengths(ctrl, "controller", seen)


# ---------------------------------------------------------------------- controllers
@pytest.mark.parametrize("takes", ["torque", "velocity"])
def test_a_controller_name_is_told_an_object_is_expected_and_where_names_work(takes: str) -> None:
    msg = controller_expected("velocity_gain", takes)
    assert msg.startswith("controller = 'velocity_gain': a controller object is expected")
    assert "VelocityGain(k1=2.0, k2=2.0)" in msg
    assert "[controller] kinematic = 'velocity_gain'" in msg and "--controllers" in msg
    assert ("Backstepping(" in msg) == (takes == "torque")
    assert "wrap a velocity law" not in msg


def test_a_torque_law_name_and_an_unknown_name() -> None:
    msg = controller_expected("sliding_mode", "torque")
    assert "SlidingMode(VelocityGain(k1=2.0, k2=2.0), model=plant, ...)" in msg
    assert "[controller] torque = 'sliding_mode'" in msg
    msg = controller_expected("sliding_mode", "velocity")
    assert "'sliding_mode' is a torque law, for a dynamic Platform" in msg
    msg = controller_expected("vg", "torque")
    assert msg.startswith("controller = 'vg': a controller object is expected, not a string")
    assert "'velocity_gain'" in msg and "'backstepping'" in msg


def test_an_object_of_the_wrong_kind_is_told_how_to_build_the_right_one() -> None:
    law = nh.controllers.VelocityGain()
    assert controller_expected(law, "torque").startswith(
        "controller = VelocityGain: a dynamic Platform takes wheel torques; wrap a velocity law"
    )
    assert "pass a KinematicController" in controller_expected(object(), "velocity")


def test_backstepping_given_a_law_name() -> None:
    plant = nh.Platform(nh.PlatformParams())
    with pytest.raises(ValueError) as err:
        nh.controllers.Backstepping("velocity_gain", model=plant, k4=10.0)  # type: ignore[arg-type]
    assert str(err.value).startswith(
        "kinematic = 'velocity_gain': a controller object is expected, not a name"
    )
