"""The command line: files written, exit statuses, one-line errors, nothing half-written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nonholo.cli import main
from scenario_text import SHORT
from testdeps import require

ROOT = Path(__file__).parents[1]



@pytest.mark.slow
def test_simulate_writes_results_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out)]) == 0
    for name in (
        "result.npz",
        "timeseries.csv",
        "metrics.json",
        "run.json",
        "path.png",
        "errors.png",
        "velocity.png",
        "torques.png",
        "lyapunov.png",
    ):
        assert (out / name).stat().st_size > 0, name
    with np.load(out / "result.npz") as z:
        assert z["q"].shape == (201, 3)
        assert z["tau"].shape == (201, 2)
    metrics = json.loads((out / "metrics.json").read_text())
    # From |e(0)| = sqrt(2) m (q(0) = (-1, -1, 0)) this is the paper's torque loop, whose error
    # halves about every 0.5 s (0.80, 0.30, 0.13 m at 0.5, 1, 1.5 s): 0.0646 m at t = 2 s.
    # 5 % of the start error fails a loop that got there even 0.1 s later (0.075 m at 1.9 s).
    assert metrics["final_position_error"] < 0.05 * np.sqrt(2.0)
    assert not list(out.glob(".*tmp"))  # atomic writes leave no temporary files
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (SHORT.replace("mass = 10.0", "mass = -10.0"), "mass = -10.0: must be > 0"),
        (SHORT.replace("k1 = 2.0", "k1 = 2.0\nkp = 1.0"), "unknown key 'kp'"),
        (SHORT + "[extra]\n", "unknown key 'extra'"),
        ("not toml [", "not valid TOML"),
    ],
)
def test_simulate_bad_scenario_exits_2_one_line_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, pattern: str
) -> None:
    sc = tmp_path / "bad.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert pattern in err
    assert "bad.toml" in err
    assert err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_unknown_option_exits_2_on_one_line() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "nonholo.cli", "simulate", "--bogus"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr


def test_simulate_shipped_line_scenario_without_plots(tmp_path: Path) -> None:
    out = tmp_path / "line"
    assert (
        main(["simulate", str(ROOT / "scenarios" / "line.toml"), "--out", str(out), "--no-plots"])
        == 0
    )
    assert (out / "result.npz").exists()
    assert not list(out.glob("*.png"))


@pytest.mark.slow
@pytest.mark.parametrize("model", ["physical", "paper"])
def test_equations_prints_latex_with_equation_numbers(
    model: str, capsys: pytest.CaptureFixture[str]
) -> None:
    require("sympy")
    assert main(["equations", "--model", model]) == 0
    out = capsys.readouterr().out
    assert "Eq. (1)" in out and "Eq. (8)" in out
    assert "\\left[" in out
    # the paper model's inertia matrix has the printed m d sin(theta) coupling; the physical not
    assert ("d m \\sin" in out or "m d \\sin" in out) == (model == "paper")
