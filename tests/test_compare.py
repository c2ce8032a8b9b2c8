"""`nonholo compare`: one scenario, several controllers, one table."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pytest

from nonholo.cli import main
from nonholo.compare import compare, comparison_csv, comparison_metrics
from nonholo.scenario import parse_scenario
from testdeps import require

SCENARIO = {
    "platform": {"mass": 10.0, "inertia": 5.0, "wheel_radius": 0.2, "friction": 0.05},
    "reference": {"type": "circle", "v": 1.0, "omega": 0.5},
    "controller": {"k1": 2.0, "k2": 2.0, "k4": 10.0, "model": {"mass": 13.0}},
    "initial": {"q": [-0.5, -0.5, 0.0]},
    "simulation": {"t_final": 4.0, "dt": 0.01},
}

TOML = """
[platform]
mass = 10.0
inertia = 5.0
wheel_radius = 0.2
[reference]
type = "circle"
v = 1.0
omega = 0.5
[controller]
k4 = 10.0
[simulation]
t_final = 3.0
dt = 0.01
"""


def test_same_scenario_under_each_controller() -> None:
    sc = parse_scenario(SCENARIO)
    results = compare(sc, ["backstepping", "kinematic"])
    bs, kin = results["backstepping"], results["kinematic"]
    np.testing.assert_array_equal(bs.t, kin.t)
    np.testing.assert_array_equal(bs.q[0], kin.q[0])  # the same start
    assert kin.tau is None and bs.tau is not None
    # the ideal velocity loop follows its own law exactly: V = V_c at every sample
    np.testing.assert_array_equal(kin.V, kin.V_c)
    # the torque loop with a 30 % heavier model does not: its V lags V_c
    assert np.max(np.abs(bs.V - bs.V_c)) > 1e-3
    m = comparison_metrics(results)
    assert np.isnan(m["kinematic"]["actuator_energy"])
    assert m["backstepping"]["actuator_energy"] > 0


def test_actuator_energy_is_the_work_done_from_rest_with_per_robot_masses() -> None:
    # Frictionless, d = 0, tau = (1, 1) from rest: the wheel power is never negative, so the
    # actuator energy is the kinetic energy at the end, m v(T)^2 / 2 with v = 2 tau T / (rho m).
    # As many robots as samples (21), so a robot axis mistaken for time cannot go unnoticed.
    import nonholo as nh
    from nonholo.controllers import ConstantTorque

    masses = np.linspace(5.0, 15.0, 21)
    plant = nh.Platform(nh.PlatformParams(mass=masses, inertia=5.0, wheel_radius=0.5))
    res = nh.simulate(
        plant, ConstantTorque((1.0, 1.0)), nh.references.Circle(), np.zeros(3), t_final=0.2, dt=0.01
    )
    assert res.t.size == masses.size
    v_end = 2.0 * 1.0 * 0.2 / (0.5 * masses)
    expected = np.mean(0.5 * masses * v_end**2)
    got = comparison_metrics({"b": res})["b"]["actuator_energy"]
    assert got == pytest.approx(expected, rel=1e-12)


def test_csv_has_a_row_per_controller_and_blank_for_missing_metrics() -> None:
    results = compare(parse_scenario(SCENARIO), ["velocity_gain", "kinematic"])
    rows = list(csv.DictReader(io.StringIO(comparison_csv(comparison_metrics(results)))))
    assert [r["controller"] for r in rows] == ["velocity_gain", "kinematic"]
    assert rows[1]["peak_torque"] == ""
    assert float(rows[0]["peak_torque"]) > 0


@pytest.mark.slow
def test_cli_writes_table_plots_report(tmp_path: Path) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(TOML)
    out = tmp_path / "cmp"
    assert (
        main(["compare", str(sc), "--controllers", "backstepping,kinematic", "--out", str(out)])
        == 0
    )
    for name in (
        "REPORT.md",
        "metrics.csv",
        "metrics.md",
        "compare_paths.png",
        "compare_errors.png",
        "compare_torques.png",
        "backstepping/result.npz",
        "kinematic/result.npz",
    ):
        assert (out / name).stat().st_size > 0, name
    assert "| backstepping |" in (out / "metrics.md").read_text()


@pytest.mark.parametrize(
    ("controllers", "pattern"),
    [("nope", "unknown controller 'nope'"), (",", "--controllers is empty")],
)
def test_cli_bad_controller_list_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], controllers: str, pattern: str
) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(TOML)
    out = tmp_path / "cmp"
    assert main(["compare", str(sc), "--controllers", controllers, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert pattern in err and err.count("\n") == 1
    assert not out.exists()


def test_backstepping_needs_a_torque_loop(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = tmp_path / "k.toml"
    sc.write_text(TOML.replace("k4 = 10.0", 'torque = "none"'))
    assert (
        main(["compare", str(sc), "--controllers", "backstepping", "--out", str(tmp_path / "o")])
        == 2
    )
    assert "is a torque controller: the scenario has torque = 'none'" in capsys.readouterr().err


@pytest.mark.slow
def test_linear_designs_take_part_and_converge() -> None:
    require("control")
    data = {**SCENARIO, "simulation": {"t_final": 12.0, "dt": 0.01}, "controller": {"k4": 10.0}}
    results = compare(parse_scenario(data), ["lqr", "hinf"])
    for name, res in results.items():
        assert np.linalg.norm(res.e[-1]) < 1e-2, name


def test_hinf_needs_a_torque_loop() -> None:
    require("control")
    data = {**SCENARIO, "controller": {"torque": "none"}}
    with pytest.raises(ValueError, match="'hinf' is a torque controller"):
        compare(parse_scenario(data), ["hinf"])


def test_attraction_of_the_kinematic_velocity_gain_law_reaches_the_search_limit() -> None:
    # Eq. (18): H' <= 0 for every error, so the kinematic loop converges from any start
    from nonholo.compare import attraction_radii

    data = {
        **SCENARIO,
        "controller": {"torque": "none"},
        "simulation": {"t_final": 15.0, "dt": 0.01},
    }
    radii = attraction_radii(parse_scenario(data), ["velocity_gain"], r_max=3.0, n_directions=4)
    np.testing.assert_array_equal(radii["velocity_gain"], [3.0, 3.0, 3.0, 3.0])


def test_bad_attraction_value_exits_2_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(TOML)
    out = tmp_path / "o"
    assert (
        main(
            [
                "compare",
                str(sc),
                "--controllers",
                "kinematic",
                "--out",
                str(out),
                "--attraction",
                "-1",
            ]
        )
        == 2
    )
    assert "--attraction = -1.0: must be finite and > 0" in capsys.readouterr().err
    assert not out.exists()


def test_compare_table_sets_a_law_that_is_not_the_scenarios_own() -> None:
    from nonholo.compare import CONTROLLERS
    from nonholo.controllers import RobustDamping

    data = {**SCENARIO, "compare": {"robust_damping": {"disturbance_bound": 7.0, "kappa": 2.0}}}
    _, ctrl = CONTROLLERS["robust_damping"](parse_scenario(data))
    assert isinstance(ctrl, RobustDamping)
    assert float(ctrl.disturbance_bound) == 7.0 and float(ctrl.kappa) == 2.0
    # the rest from the scenario: its velocity law, its (mismatched) model and its k4
    assert float(ctrl.model.params.mass) == 13.0 and float(ctrl.k4) == 10.0
    # without the table: the registry's defaults
    _, default = CONTROLLERS["robust_damping"](parse_scenario(SCENARIO))
    assert float(default.disturbance_bound) == 1.0


def test_every_registered_law_is_in_the_comparison_registry() -> None:
    from nonholo.compare import CONTROLLERS
    from nonholo.scenario import KINEMATIC_LAWS, TORQUE_LAWS

    missing = {*TORQUE_LAWS, "velocity_gain", "io_linearisation", "pure_pursuit"} - set(CONTROLLERS)
    assert not missing
    assert {"lqr", "polar", "samson", "path_following"} <= set(KINEMATIC_LAWS)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"nonsense": {}}, r"\[compare.nonsense\]: unknown controller"),
        ({"robust_damping": {"kapa": 1.0}}, r"\[compare.robust_damping\] unknown key 'kapa'"),
        ({"robust_damping": {"kappa": -1.0}}, r"\[compare.robust_damping\] kappa"),
    ],
)
def test_bad_compare_tables_are_refused_before_running(
    table: dict[str, object], message: str
) -> None:
    from nonholo.exceptions import ScenarioError

    sc = parse_scenario({**SCENARIO, "compare": table})
    with pytest.raises(ScenarioError, match=message):
        compare(sc, ["backstepping", "robust_damping"])
