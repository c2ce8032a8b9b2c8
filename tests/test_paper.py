"""`nonholo paper`: Section 5 reproduced, files written, bad options refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from nonholo.cli import main
from nonholo.paper import PaperSetup, paper_figures, paper_metrics, run_paper
from nonholo.viz.style import RC

FIGURES = ("fig3_reference", "fig4_tracking", "fig5_velocity", "fig_lyapunov", "fig_torques")


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    assert main(["paper", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def run():  # the default reproduction as objects
    return run_paper(PaperSetup())


@pytest.mark.slow
def test_reference_circle_from_the_data(paper_out: Path) -> None:
    ref = json.loads((paper_out / "metrics.json").read_text())["reference"]
    assert ref["radius"] == pytest.approx(2.5, abs=1e-9)
    assert ref["center"] == pytest.approx([0.0, 2.5], abs=1e-9)
    # period from the sampled heading: linear interpolation on a 1 ms grid of a linear function
    assert ref["period"] == pytest.approx(2 * np.pi, abs=1e-9)


def test_both_loops_converge(run) -> None:
    for res in (run.kinematic, run.torque):
        assert np.linalg.norm(res.e[-1]) < 1e-6
        assert res.V[-1, 0] == pytest.approx(2.5, abs=1e-6)
        assert res.V[-1, 1] == pytest.approx(1.0, abs=1e-6)


def test_lyapunov_function(run) -> None:
    """H is non-increasing along the kinematic loop (Eq. (18)); along the torque loop it rises
    only while V catches up with V_c, and H' - (18) = e1 (v_c - v) + sin(e3) (w_c - w)."""
    kin, tor = run.kinematic, run.torque
    assert np.all(np.diff(kin.H) <= 1e-12 * kin.H[0])
    law = tor.controller.kinematic
    V_err = tor.V_c - tor.V
    expected = (
        law.lyapunov_rate_closed_loop(tor.e, tor.V_r)
        + tor.e[:, 0] * V_err[:, 0]
        + np.sin(tor.e[:, 2]) * V_err[:, 1]
    )
    np.testing.assert_allclose(tor.H_dot, expected, atol=1e-9)
    caught_up = np.linalg.norm(V_err, axis=1) < 0.02 * np.linalg.norm(V_err[0])
    start = np.argmax(caught_up)
    assert tor.t[start] < 1.0
    assert np.all(np.diff(tor.H[start:]) <= 1e-12 * tor.H[0])


def test_steady_torques_vanish_at_zero_offset(run) -> None:
    # at d = 0, without friction, constant V_r needs no torque once e = 0 and V = V_r
    assert np.max(np.abs(run.torque.tau[-1])) < 1e-6


@pytest.mark.slow
def test_every_file_is_written(paper_out: Path, run) -> None:
    figures = paper_figures(run, paper_metrics(run))
    assert set(figures) == set(FIGURES)
    for stem in FIGURES:
        img = imread(paper_out / f"{stem}.png")
        w, h = figures[stem].get_size_inches() * RC["savefig.dpi"]
        assert img.ndim == 3
        assert img.shape[:2] == (round(h), round(w)), stem
        assert min(img.shape[:2]) >= 500, stem  # readable at the size it is saved
    for name in (
        "REPORT.md",
        "metrics.json",
        "kinematic_loop/result.npz",
        "torque_loop/result.npz",
        "torque_loop/metrics.json",
        "kinematic_loop/timeseries.csv",
    ):
        assert (paper_out / name).stat().st_size > 0, name
    report = (paper_out / "REPORT.md").read_text()
    for needle in ("Choices the paper leaves out", "k4", "fig4_tracking.png", "typos"):
        assert needle in report


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (["--k1", "-1"], "--k1 = -1.0: must be > 0"),
        (["--k4", "0"], "--k4 = 0.0: must be > 0"),
        (["--t-final", "-5"], "--t-final = -5.0: must be finite and > 0"),
        (["--model", "exact"], "invalid choice"),
        (["--start", "1", "2"], "--start"),
    ],
)
def test_bad_option_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], pattern: str
) -> None:
    out = tmp_path / "p"
    assert main(["paper", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert pattern in err
    assert err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_com_offset_report_names_error_definition(tmp_path: Path) -> None:
    out = tmp_path / "d"
    assert (
        main(["paper", "--out", str(out), "--com-offset", "0.3", "--t-final", "2", "--dt", "0.01"])
        == 0
    )
    report = (out / "REPORT.md").read_text()
    assert "axle midpoints" in report
    assert "proof covers only the axle-midpoint form" in report


@pytest.mark.slow
def test_vector_format_writes_svg_figures(tmp_path: Path) -> None:
    out = tmp_path / "svg"
    assert (
        main(["paper", "--out", str(out), "--format", "svg", "--t-final", "1", "--dt", "0.01"]) == 0
    )
    for stem in FIGURES:
        text = (out / f"{stem}.svg").read_text()
        assert text.lstrip().startswith("<?xml") and "<svg" in text, stem
    assert "fig4_tracking.svg" in (out / "REPORT.md").read_text()
