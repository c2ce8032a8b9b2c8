"""The uncertainty study: the shipped scenario parses into a plant carrying exactly the declared
uncertainty; the command writes one metrics row per law; bad tables exit 2 naming the key."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from nonholo.manipulator import robust as R
from nonholo.manipulator import robust_study as S

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "mm_robust.toml"


def test_the_plant_carries_the_payload_the_scaled_links_and_the_friction():
    study = S.load(SCENARIO)
    nominal, true = R.parameters(study.scenario.plant), R.parameters(study.plant)
    np.testing.assert_allclose(true[:2], nominal[:2])  # the platform is known
    np.testing.assert_allclose(true[2:5], 1.3 * nominal[2:5])  # link 0: 30 % heavier
    m_L, length = 3.0, 0.4
    np.testing.assert_allclose(true[5:8], 1.3 * nominal[5:8] + (m_L, m_L * length, m_L * length**2))
    np.testing.assert_allclose(true[-2:], (0.05, 0.5))
    tau = study.plant.applied_torque(
        0.25, np.zeros(5), np.zeros(4), np.array([100.0, -100.0, 0.0, 0.0])
    )
    np.testing.assert_allclose(tau, [30.5, -29.5, 2.0, 1.0])  # clipped, then sin(pi/2) added
    assert list(study.laws) == list(R.ROBUST_LAWS)


def _short(tmp_path: Path, extra: str = "") -> Path:
    text = SCENARIO.read_text().replace("t_final = 4.0", "t_final = 0.02") + extra
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def test_a_bad_table_exits_2_naming_the_key(tmp_path, capsys):
    bad = _short(tmp_path).read_text().replace("link_scale = 1.3", "link_scales = 1.3")
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    assert S.main([str(path), "--out", str(tmp_path / "o")]) == 2
    assert "[uncertainty] unknown key 'link_scales'" in capsys.readouterr().err
    neg = _short(tmp_path).read_text().replace("kappa = 0.05", "kappa = -0.05")
    path.write_text(neg)
    assert S.main([str(path), "--out", str(tmp_path / "o")]) == 2
    assert "kappa = -0.05" in capsys.readouterr().err


@pytest.mark.slow
def test_compare_routes_a_study_and_names_a_bad_law(tmp_path, capsys):
    from nonholo.cli import main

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
    assert set(S.COLUMNS) <= set(rows[0])
    assert all(np.isfinite(float(r["ee_max_error"])) for r in rows)
    assert (out / "sliding_mode").is_dir() and (out / "errors.png").stat().st_size > 0
    assert "ratio to nominal" in (out / "REPORT.md").read_text()
