"""Scenario files with an [arm] table, `nonholo simulate` on them, the result files and plots."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from nonholo.cli import main
from nonholo.exceptions import ScenarioError
from nonholo.manipulator.controllers import DecentralizedTracking, WholeBodyIOL
from nonholo.results import SimResult
from nonholo.scenario import load_scenario, parse_scenario
from nonholo.viz.arm import plot_result, plot_top_view

ROOT = Path(__file__).parents[2]
SCENARIOS = ROOT / "scenarios"


def _short(name: str, t_final: float = 0.5) -> dict:
    data = tomllib.loads((SCENARIOS / name).read_text())
    data["simulation"]["t_final"] = t_final
    data["simulation"]["dt"] = 0.01
    return data


def _toml(data: dict) -> str:
    """A minimal TOML writer for the scenario dictionaries of these tests."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = []
    for table, keys in data.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {val(v)}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


def test_shipped_scenarios_build_the_right_loops():
    circle = load_scenario(SCENARIOS / "mm_circle.toml")
    reach = load_scenario(SCENARIOS / "mm_reach.toml")
    assert isinstance(circle.controller, DecentralizedTracking)
    assert circle.reference.base is not None and circle.controller.compensate
    assert isinstance(reach.controller, WholeBodyIOL)
    np.testing.assert_allclose(reach.controller.weights, [4, 4, 1, 1])
    # the reach goal lies beyond the arm: the platform has to move
    goal = np.array(reach.reference.end_effector.points[-1][:2])
    mount0 = reach.plant.arm_points(np.array(reach.q0))[0, :2]
    assert np.linalg.norm(goal - mount0) > reach.plant.arm.reach + 1.0


@pytest.mark.slow
def test_simulate_manipulator_writes_results_and_plots(tmp_path: Path, capsys):
    sc = tmp_path / "mm.toml"
    sc.write_text(_toml(_short("mm_reach.toml")))
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out)]) == 0
    for name in (
        "result.npz",
        "timeseries.csv",
        "metrics.json",
        "run.json",
        "ee_path.png",
        "ee_error.png",
        "joints.png",
        "manipulability.png",
        "top_view.png",
    ):
        assert (out / name).stat().st_size > 0, name
    with np.load(out / "result.npz") as z:
        T = 51
        assert z["q"].shape == (T, 3)
        assert z["joints"].shape == (T, 2)
        assert z["ee"].shape == (T, 3)
        assert z["ee_ref"].shape == (T, 3)
        assert z["arm_points"].shape == (T, 4, 3)
        assert z["tau"].shape == (T, 4)
        # arm_points ends at the end effector and starts at the mount
        np.testing.assert_allclose(z["arm_points"][:, -1], z["ee"], atol=1e-12)
        th = z["q"][:, 2]
        mount = z["q"][:, :2] + 0.2 * np.stack([np.cos(th), np.sin(th)], -1)
        np.testing.assert_allclose(z["arm_points"][:, 0, :2], mount, atol=1e-12)
    m = json.loads((out / "metrics.json").read_text())
    for key in ("ee_rms_error", "ee_max_error", "min_manipulability", "joint_limits_respected"):
        assert key in m
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert {"q1", "q2", "ee_x", "ee_ref_x", "manipulability"} <= set(header)
    assert not list(out.glob(".*tmp"))
    assert "end-effector RMS error" in capsys.readouterr().out


def test_decentralized_scenario_runs_and_reports_platform_metrics():
    sc = parse_scenario(_short("mm_circle.toml", t_final=0.3), "mm_circle.toml")
    res = sc.run()
    assert isinstance(res, SimResult) and res.has_arm
    assert res.e is not None and res.e.shape == (31, 3)
    assert "base_rms_position_error" in res.metrics


def test_batch_of_starts_from_a_scenario(tmp_path: Path):
    data = _short("mm_reach.toml", t_final=0.2)
    data["initial"]["q"] = [[0.0, 0.0, 0.0], [0.1, -0.1, 0.2], [-0.1, 0.0, -0.2]]
    res = parse_scenario(data, "batch.toml").run()
    assert res.batched and res.arm_points.shape == (3, 21, 4, 3)
    res.save(tmp_path)
    with np.load(tmp_path / "result.npz") as z:
        assert z["ee"].shape == (3, 21, 3)
    lines = (tmp_path / "timeseries.csv").read_text().splitlines()
    assert lines[0].startswith("robot,t,") and len(lines) == 1 + 3 * 21


def test_plots_are_figures():
    res = parse_scenario(_short("mm_reach.toml", t_final=0.3), "x.toml").run()
    figs = plot_result(res)
    assert set(figs) == {"ee_path", "ee_error", "joints", "manipulability", "top_view"}
    assert all(isinstance(f, Figure) for f in figs.values())
    fig = plot_top_view(res, times=[0.0, 0.3])
    # two platform outlines drawn
    assert len(fig.axes[0].patches) == 2


def _edit(name: str, table: str, **changes) -> dict:
    data = _short(name)
    data[table] = {**data.get(table, {}), **changes}
    return data


@pytest.mark.parametrize(
    ("data", "pattern"),
    [
        (
            _edit("mm_reach.toml", "arm", lengths=[0.5, 0.0]),
            r"\[arm\] lengths\[1\] = 0.0: a link length must be > 0",
        ),
        (
            _edit("mm_reach.toml", "arm", masses=[2.0, -1.0]),
            r"\[arm\] masses\[1\] = -1.0: a link mass must be > 0",
        ),
        (_edit("mm_reach.toml", "arm", colour="red"), r"\[arm\] unknown key 'colour'"),
        (_edit("mm_reach.toml", "arm", type="scara"), r"\[arm\] type = 'scara': must be one of"),
        (
            _edit("mm_reach.toml", "arm", initial=[0.1]),
            r"\[arm\] initial = \[0.1\]: must be 2 joint angles",
        ),
        (
            _edit("mm_reach.toml", "end_effector", type="spiral"),
            r"\[end_effector\] type = 'spiral'",
        ),
        (
            _edit("mm_reach.toml", "end_effector", radius=1.0),
            r"\[end_effector\] unknown key 'radius'",
        ),
        (_edit("mm_reach.toml", "controller", kp=-1.0), r"\[controller\] kp = -1.0: must be > 0"),
        (
            _edit("mm_reach.toml", "controller", compensate="yes"),
            r"compensate = 'yes': must be true or false",
        ),
        (
            _edit("mm_reach.toml", "reference", type="line"),
            r"\[reference\] .*applies only to .*'decentralized'",
        ),
        (
            _edit("mm_reach.toml", "simulation", method="dop853"),
            r"\[simulation\] method = 'dop853'",
        ),
        (_edit("mm_reach.toml", "platform", model="paper"), r"platform.model = 'paper'"),
        (
            _edit("mm_reach.toml", "sensor", q_std=[0.01, 0.01, 0.01]),
            r"\[sensor\] q_std = \[0.01, 0.01, 0.01\]: must be a list of 5 numbers",
        ),
        (
            _edit("mm_reach.toml", "simulation", delay=0.015),
            r"\[simulation\] delay = 0.015: must be a whole multiple of dt = 0.01",
        ),
    ],
)
def test_bad_manipulator_scenarios_get_one_line(data, pattern):
    with pytest.raises(ScenarioError, match=pattern) as info:
        parse_scenario(data, "bad.toml")
    assert str(info.value).startswith("bad.toml: ")
    assert "\n" not in str(info.value)


def test_decentralized_needs_a_platform_reference():
    data = _short("mm_circle.toml")
    del data["reference"]
    with pytest.raises(ScenarioError, match=r"needs a \[reference\] table"):
        parse_scenario(data, "bad.toml")


def test_end_effector_without_an_arm_is_refused():
    data = {"reference": {"type": "circle"}, "end_effector": {"type": "circle"}}
    with pytest.raises(ScenarioError, match=r"\[end_effector\] needs an \[arm\] table"):
        parse_scenario(data, "bad.toml")


def test_cli_bad_arm_exits_2_one_line_nothing_written(tmp_path: Path, capsys):
    sc = tmp_path / "bad.toml"
    sc.write_text(_toml(_edit("mm_reach.toml", "arm", inertias=[0.05, -0.03])))
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "inertias[1] = -0.03" in err
    assert err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_compare_runs_the_law_with_and_without_compensation(tmp_path: Path, capsys):
    sc = tmp_path / "c.toml"
    sc.write_text(_toml(_short("mm_circle.toml", t_final=0.3)))
    out = tmp_path / "out"
    names = "compensated,uncompensated"
    assert main(["compare", str(sc), "--controllers", names, "--out", str(out)]) == 0
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].split(",")[:2] == ["controller", "ee_rms_error"]
    assert [r.split(",")[0] for r in rows[1:]] == ["compensated", "uncompensated"]
    for name in ("REPORT.md", "compare_ee_paths.png", "compare_ee_errors.png"):
        assert (out / name).stat().st_size > 0, name
    # each controller's own run is saved with its arm
    with np.load(out / "uncompensated" / "result.npz") as z:
        assert z["joints"].shape == (31, 2) and z["arm_points"].shape == (31, 4, 3)
    # the same two runs through the library: the table holds their metrics
    scen = load_scenario(sc)
    for comp, row in zip((True, False), rows[1:], strict=True):
        ctrl = dataclasses.replace(scen.controller, compensate=comp)
        m = dataclasses.replace(scen, controller=ctrl).run().metrics
        assert float(row.split(",")[1]) == pytest.approx(m["ee_rms_error"], rel=1e-9)
    capsys.readouterr()
    bad = main(["compare", str(sc), "--controllers", "lqr", "--out", str(tmp_path / "o")])
    assert bad == 2
    err = capsys.readouterr().err
    assert "unknown controller 'lqr' for a mobile manipulator" in err
    assert "compensated, uncompensated" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()
    argv = ["compare", str(sc), "--controllers", names, "--attraction", "0.5", "--out"]
    assert main([*argv, str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--attraction = 0.5" in err and "mobile manipulator" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


SPATIAL_DH = (Path(__file__).parent / "data" / "spatial_dh.toml").read_text()

# the same arm as URDF-style joints: joint i+1 sits at DH frame i (Tz(d) Tx(a) Rx(alpha))
SPATIAL_JOINTS = """
[platform]
mass = 12.0
inertia = 3.5
wheel_radius = 0.15
half_track = 0.3
[arm]
type = "spatial"
tool = [0.3, 0.0, 0.0]
mount = [0.2, 0.0, 0.25, 0.0, 0.0, 0.0]
initial = [0.0, 0.6, -1.0]
[[arm.joints]]
mass = 1.5
com = [0.0, 0.0, 0.2]
inertia = [0.02, 0.025, 0.03]
[[arm.joints]]
xyz = [0.0, 0.0, 0.3]
rpy = [1.5707963267948966, 0.0, 0.0]
mass = 1.0
com = [0.2, 0.0, 0.0]
inertia = [0.01, 0.04, 0.04]
[[arm.joints]]
xyz = [0.4, 0.0, 0.0]
mass = 0.5
com = [0.15, 0.0, 0.0]
inertia = [0.005, 0.01, 0.01]
[end_effector]
type = "figure_eight"
center = [1.0, 0.0, 0.6]
amplitude = 0.3
period = 8.0
[simulation]
t_final = 0.2
dt = 0.01
"""


def test_dh_and_urdf_style_arm_tables_describe_the_same_robot(rng):
    a = parse_scenario(tomllib.loads(SPATIAL_DH), "dh.toml")
    b = parse_scenario(tomllib.loads(SPATIAL_JOINTS), "joints.toml")
    assert a.plant.task_dim == 3 and a.plant.gravity == 9.81
    q = rng.uniform(-2, 2, size=(5, 6))
    np.testing.assert_allclose(a.plant.arm_points(q), b.plant.arm_points(q), atol=1e-12)
    np.testing.assert_allclose(a.plant.mass_matrix(q), b.plant.mass_matrix(q), atol=1e-12)
    qd = rng.uniform(-1, 1, size=(5, 6))
    np.testing.assert_allclose(a.plant.bias(q, qd), b.plant.bias(q, qd), atol=1e-12)
    res = a.run()
    assert res.ee.shape == (21, 3) and np.all(np.isfinite(res.ee_error))


def test_bad_spatial_joint_table_names_the_joint():
    data = tomllib.loads(SPATIAL_JOINTS)
    data["arm"]["joints"][1]["inertia"] = [0.01, -0.04, 0.04]
    with pytest.raises(ScenarioError, match=r"\[arm\] joints\[1\]: inertia = .*positive definite"):
        parse_scenario(data, "bad.toml")
    data = tomllib.loads(SPATIAL_JOINTS)
    data["arm"]["joints"][0]["length"] = 1.0
    with pytest.raises(ScenarioError, match=r"\[arm.joints\[0\]\] unknown key 'length'"):
        parse_scenario(data, "bad.toml")


def test_payload_unknown_to_the_controller_and_joint_terms_are_parsed():
    from nonholo.manipulator import DisturbedManipulator
    from nonholo.scenario import parse_scenario

    root = Path(__file__).resolve().parents[2]
    data = tomllib.loads((root / "scenarios" / "mm_circle.toml").read_text())
    data["arm"] |= {"joint_friction": 0.2, "joint_coulomb": [0.1, 0.3], "joint_torque_limit": 4.0}
    data["payload"] = {"mass": 1.5, "com": [0.05, 0.0, 0.0], "known": False}
    sc = parse_scenario(data, "mm.toml")
    assert isinstance(sc.plant, DisturbedManipulator)
    assert sc.plant.payload.mass == 1.5 and sc.controller.model.payload is None
    np.testing.assert_array_equal(sc.plant.joint_coulomb, [0.1, 0.3])
    np.testing.assert_array_equal(sc.controller.model.joint_friction, [0.2, 0.2])
    data["payload"] = {"com": [0.0, 0.0, 0.0]}
    with pytest.raises(ScenarioError, match=r"mm.toml: \[payload\] mass is required"):
        parse_scenario(data, "mm.toml")


def test_sensor_and_delay_keys_reach_the_run():
    data = _edit("mm_reach.toml", "simulation", delay=0.02, t_final=0.1)
    data["sensor"] = {"q_std": [0.01, 0.01, 0.0, 0.02, 0.0], "V_std": [0.0, 0.1, 0.0, 0.0],
                      "seed": 4}  # fmt: skip
    sc = parse_scenario(data, "mm.toml")
    np.testing.assert_array_equal(sc.sim["sensor"].std, [0.01, 0.01, 0, 0.02, 0, 0, 0.1, 0, 0])
    res = sc.run(fast=False)
    assert res.info["delay"] == pytest.approx(0.02) and res.info["sensor"]["seed"] == 4
    assert np.all(res.tau_delivered[:2] == 0)  # two steps of dt = 0.01 before the first arrives
    np.testing.assert_array_equal(res.q_measured[:, 2] - res.q_full[:, 2], 0.0)  # theta: no noise
    assert np.all(res.q_measured[:, 3] != res.q_full[:, 3])
