"""The uncertainty study is a plain scenario: mm_robust.toml parses into a plant carrying exactly
the declared uncertainty and every whole-body law of [robust]; ``[controller] law`` picks the one
that runs; ``nonholo simulate`` runs it and ``nonholo compare`` writes one metrics row per law;
bad tables exit 2 naming the key."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from nonholo.cli import main
from nonholo.compare import LAW_COLUMNS
from nonholo.exceptions import ScenarioError
from nonholo.manipulator import robust as R
from nonholo.scenario import load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "mm_robust.toml"


def test_the_plant_carries_the_payload_the_scaled_links_and_the_friction():
    sc = load_scenario(SCENARIO)
    assert list(sc.laws) == list(R.ROBUST_LAWS)
    assert sc.controller is sc.laws["computed_torque"]  # the nominal law by default
    model = sc.controller.model  # what every law believes: the file's nominal robot
    assert all(law.model is model for law in sc.laws.values())
    nominal, true = R.parameters(model), R.parameters(sc.plant)
    np.testing.assert_allclose(true[:2], nominal[:2])  # the platform is known
    np.testing.assert_allclose(true[2:5], 1.3 * nominal[2:5])  # link 0: 30 % heavier
    m_L, length = 3.0, 0.4
    np.testing.assert_allclose(true[5:8], 1.3 * nominal[5:8] + (m_L, m_L * length, m_L * length**2))
    np.testing.assert_allclose(true[-2:], (0.05, 0.5))
    tau = sc.plant.applied_torque(
        0.25, np.zeros(5), np.zeros(4), np.array([100.0, -100.0, 0.0, 0.0])
    )
    np.testing.assert_allclose(tau, [30.5, -29.5, 2.0, 1.0])  # clipped, then sin(pi/2) added


def _short(tmp_path: Path, old: str = "", new: str = "") -> Path:
    text = SCENARIO.read_text().replace("t_final = 4.0", "t_final = 0.02").replace(old, new)
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def test_controller_law_names_the_law_that_runs(tmp_path):
    path = _short(tmp_path, "posture = [0.0, 1.5]", 'posture = [0.0, 1.5]\nlaw = "sliding_mode"')
    sc = load_scenario(path)
    assert sc.controller is sc.laws["sliding_mode"]
    with pytest.raises(ScenarioError, match=r"\[controller\] law = 'pid': must be one of 'comp"):
        load_scenario(_short(tmp_path, "posture = [0.0, 1.5]", 'posture = [0.0, 1.5]\nlaw = "pid"'))
    whole_body = SCENARIO.read_text().split("[reference]")[0] + "[robust]\nlam = 5.0\n"
    (tmp_path / "wb.toml").write_text(whole_body)
    with pytest.raises(ScenarioError, match=r"\[robust\]: the whole-body laws need \[controller\]"):
        load_scenario(tmp_path / "wb.toml")


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("link_scale = 1.3", "link_scales = 1.3", "[uncertainty] unknown key 'link_scales'"),
        ("kappa = 0.05", "kappa = -0.05", "[robust] kappa = -0.05: must be finite and >= 0"),
        ("torque_limits = [30.0, 30.0,", "torque_limits = [30.0, 20.0,", "the two wheels' motors"),
        ("adaptation_gain = 5.0", "adaptation_gain = 5.0\ngain = 1.0", "[robust] unknown key 'gain'"),
    ],
)
def test_a_bad_table_exits_2_naming_the_key(tmp_path, capsys, old, new, message):
    path = _short(tmp_path, old, new)
    assert main(["simulate", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_simulate_runs_the_study_file_as_a_plain_scenario(tmp_path):
    path = _short(tmp_path)
    out = tmp_path / "run"
    assert main(["simulate", str(path), "--out", str(out), "--quiet"]) == 0
    assert (out / "result.npz").is_file() and (out / "metrics.json").is_file()
    assert list(out.glob("*.png"))  # the manipulator's figures


@pytest.mark.slow
def test_compare_runs_the_laws_and_names_a_bad_law(tmp_path, capsys):
    path = _short(tmp_path)
    bad = ["compare", str(path), "--out", str(tmp_path / "bad")]
    assert main([*bad, "--controllers", "computed_torque,foo", "--quiet"]) == 2
    assert "'foo' is not a whole-body law" in capsys.readouterr().err
    assert main([*bad, "--controllers", "sliding_mode", "--quiet"]) == 2
    assert "must include computed_torque" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()  # nothing half-written
    out = tmp_path / "cmp"
    args = ["compare", str(path), "--out", str(out), "--quiet"]
    assert main([*args, "--controllers", "computed_torque,sliding_mode"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").read_text().splitlines()))
    assert [r["controller"] for r in rows] == ["computed_torque", "sliding_mode"]
    assert set(LAW_COLUMNS) <= set(rows[0])
    assert all(np.isfinite(float(r["ee_max_error"])) for r in rows)
    assert (out / "sliding_mode").is_dir() and (out / "errors.png").stat().st_size > 0
    assert "ratio to nominal" in (out / "REPORT.md").read_text()


MM_CIRCLE = SCENARIO.parent / "mm_circle.toml"


def test_uncertainty_keeps_the_plants_payload_and_joint_friction(tmp_path):
    # [uncertainty] shifts the regressor's parameters (links, wheel friction); what the
    # regressor does not hold stays the plant's: its [payload] and its joints' friction.
    text = MM_CIRCLE.read_text().replace(
        "initial = [-0.3, 1.5]",
        "initial = [-0.3, 1.5]\njoint_friction = [0.5, 0.25]\njoint_torque_limit = [20.0, 10.0]",
    )
    text += "\n[payload]\nmass = 2.0\nknown = false\n"
    (tmp_path / "known.toml").write_text(text)
    (tmp_path / "unc.toml").write_text(text + "\n[uncertainty]\nlink_scale = 1.0\n")
    plain, unc = load_scenario(tmp_path / "known.toml"), load_scenario(tmp_path / "unc.toml")
    assert unc.plant.payload is not None and unc.plant.payload.mass == plain.plant.payload.mass == 2.0
    np.testing.assert_array_equal(unc.plant.joint_friction, [0.5, 0.25])
    np.testing.assert_array_equal(unc.plant.joint_torque_limit, [20.0, 10.0])
    assert unc.controller.model.payload is None  # the payload stays unknown to the controller
    q, nu = np.array([0.0, 0.0, 0.3, -0.3, 1.5]), np.array([0.2, 0.1, 0.4, -0.3])
    tau = np.array([1.0, -1.0, 30.0, -2.0])
    np.testing.assert_allclose(  # the same plant: link_scale = 1 shifts nothing
        unc.plant.applied_torque(0.0, q, nu, tau), plain.plant.applied_torque(0.0, q, nu, tau)
    )


DH_ARM = (Path(__file__).parent / "data" / "spatial_dh.toml").read_text()  # a spatial arm


@pytest.mark.parametrize("table", ["uncertainty", "robust"])
def test_uncertainty_and_robust_need_a_planar_arm(tmp_path, table):
    (tmp_path / "dh.toml").write_text(DH_ARM + f"\n[{table}]\n")
    with pytest.raises(ScenarioError, match=rf"\[{table}\] needs \[arm\] type = 'planar'"):
        load_scenario(tmp_path / "dh.toml")
