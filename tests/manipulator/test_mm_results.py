"""One result type and one scenario type for platform and manipulator runs; a saved arm loads back."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import nonholo as nh
from nonholo.cli import main
from nonholo.scenario import load_scenario, parse_scenario
from nonholo.viz.animate import load_animation_data

SCENARIOS = Path(__file__).parents[2] / "scenarios"


def _short(name: str, t_final: float = 0.2) -> dict:
    data = tomllib.loads((SCENARIOS / name).read_text())
    data["simulation"].update(t_final=t_final, dt=0.01)
    return data


@pytest.fixture(scope="module")
def arm_run() -> nh.SimResult:
    # the numpy path: these checks are of the result, not of the compiled loop
    return parse_scenario(_short("mm_circle.toml"), "mm_circle.toml").run(fast=False)


def test_platform_and_manipulator_runs_are_one_result_type(arm_run: nh.SimResult) -> None:
    platform = load_scenario(SCENARIOS / "circle_nonideal.toml").run(t_final=0.1, fast=False)
    assert type(platform) is type(arm_run) is nh.SimResult
    assert not platform.has_arm and arm_run.has_arm
    for name in ("joints", "joint_rates", "ee", "ee_ref", "ee_error", "manipulability",
                 "arm_points", "arm", "joint_limit_violation"):  # fmt: skip
        assert getattr(platform, name) is None, name
        assert getattr(arm_run, name) is not None, name
    assert "ee_rms_error" not in platform.metrics and "rms_position_error" in platform.metrics
    assert "ee_rms_error" in arm_run.metrics and "base_rms_position_error" in arm_run.metrics
    # the platform's pose and velocity, then the joints: the generalised coordinates
    n = arm_run.plant.n_joints
    assert arm_run.q.shape == (21, 3) and arm_run.joints.shape == (21, n)
    np.testing.assert_array_equal(arm_run.q_full, np.concatenate([arm_run.q, arm_run.joints], -1))
    np.testing.assert_array_equal(arm_run.nu[:, :2], arm_run.V)
    # the end effector is the last of the arm's points, and its error its distance to p_d
    np.testing.assert_allclose(arm_run.arm_points[:, -1], arm_run.ee, atol=1e-12)
    k = arm_run.plant.task_dim
    np.testing.assert_allclose(
        arm_run.ee_error, np.linalg.norm((arm_run.ee_ref - arm_run.ee)[:, :k], axis=-1)
    )


def test_a_manipulator_result_from_its_parts_equals_the_packed_one(arm_run: nh.SimResult) -> None:
    r = arm_run
    parts = nh.SimResult(
        r.t, r.q, r.V, r.V_c, r.tau, r.z, r.plant, r.controller, r.reference,
        joints=r.joints, joint_rates=r.joint_rates,
    )  # fmt: skip
    np.testing.assert_array_equal(parts.q_full, r.q_full)
    np.testing.assert_array_equal(parts.nu, r.nu)
    assert parts.metrics["ee_rms_error"] == r.metrics["ee_rms_error"]
    assert parts.timeseries_csv() == r.timeseries_csv()
    with pytest.raises(TypeError, match="q_full and nu go together"):
        nh.SimResult(r.t, q_full=r.q_full, plant=r.plant)
    with pytest.raises(TypeError, match="missing q, V, V_c, z, plant, reference"):
        nh.SimResult(r.t)


def test_a_saved_manipulator_run_loads_back_with_its_arm(
    arm_run: nh.SimResult, tmp_path: Path
) -> None:
    from nonholo.engines.mujoco_arm import manipulator_from_definition

    arm_run.save(tmp_path)
    with np.load(tmp_path / "result.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for name in ("joints", "joint_rates", "ee", "ee_ref", "ee_error", "arm_points", "q_r", "e"):
        np.testing.assert_array_equal(arrays[name], getattr(arm_run, name), err_msg=name)
    # the robot is rebuilt from the file alone: it puts the saved joints where the run had them
    plant = manipulator_from_definition(json.loads(str(arrays["platform"])), str(arrays["arm"]))
    q_full = np.concatenate([arrays["q"], arrays["joints"]], axis=-1)
    np.testing.assert_allclose(plant.arm_points(q_full), arrays["arm_points"], atol=1e-12)
    assert plant.n_joints == arm_run.plant.n_joints
    # and what nonholo animate draws of it is the arm
    data = load_animation_data(tmp_path / "result.npz")
    np.testing.assert_array_equal(data.arm_points[0], arrays["arm_points"])
    np.testing.assert_array_equal(data.ee[0], arrays["ee"])


def test_one_parser_names_the_arm_tables_errors() -> None:
    data = _short("mm_reach.toml")
    data["payload"] = {"mass": 1.0, "known": "no"}
    with pytest.raises(nh.ScenarioError, match=r"x\.toml: \[payload\] known = 'no': must be true"):
        parse_scenario(data, "x.toml")
    data = _short("mm_reach.toml")
    data["arm"]["lengths"] = [0.5, "long"]
    with pytest.raises(nh.ScenarioError, match=r"\[arm\] lengths = \[0.5, 'long'\]: must be finite"):
        parse_scenario(data, "x.toml")
    data = _short("mm_reach.toml")
    data["end_effector"]["radius"] = 0.3  # a waypoints reference has no radius
    with pytest.raises(nh.ScenarioError, match=r"\[end_effector\] unknown key 'radius'"):
        parse_scenario(data, "x.toml")


@pytest.mark.slow
def test_animate_draws_a_saved_manipulator_run(arm_run: nh.SimResult, tmp_path: Path) -> None:
    arm_run.save(tmp_path / "run")
    gif = tmp_path / "mm.gif"
    assert main(["animate", str(tmp_path / "run"), "--out", str(gif), "--fps", "10"]) == 0
    with Image.open(gif) as im:
        assert im.n_frames == 3  # t = 0, 0.1, 0.2 s
        im.seek(im.n_frames - 1)
        frame = np.asarray(im.convert("RGB"), dtype=float)
    # the arm's colour (viz.animate draws arms in #ff7f0e) is on the last frame
    arm_rgb = np.array([0xFF, 0x7F, 0x0E])
    assert (np.linalg.norm(frame - arm_rgb, axis=-1) < 40).sum() > 20
