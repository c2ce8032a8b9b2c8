"""Progress of the long commands: on stderr only when it is a terminal, off with --quiet, the
compile notice once per process, and standard output the same either way."""

from __future__ import annotations

import io
import logging
import sys
from pathlib import Path

import pytest

from nonholo import _progress
from nonholo._progress import Progress, compiling, note, quiet, track
from nonholo.cli import main

SHORT = """
[platform]
mass = 10.0
inertia = 5.0
[reference]
type = "circle"
[controller]
k1 = 2.0
k2 = 2.0
k4 = 10.0
[simulation]
t_final = 1.0
dt = 0.02
"""


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _not_quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    # whatever the environment running the tests says, these tests set quiet themselves
    monkeypatch.delenv(_progress.QUIET_ENV, raising=False)


def tty(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make the captured stderr a terminal (called in the test: capsys's stream is then set)."""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)


# ---------------------------------------------------------------------- the module
def test_a_bar_is_drawn_on_a_terminal_only() -> None:
    term, plain = Terminal(), io.StringIO()
    for stream in (term, plain):
        with Progress(3, "demo", unit="runs", stream=stream) as bar:
            for name in ("alpha", "beta", "gamma"):
                bar.step(name)
        assert bar.n == 3
    assert plain.getvalue() == ""
    text = term.getvalue()
    assert "demo" in text and "3/3" in text and "gamma" in text and text.endswith("\n")


def test_an_error_leaves_the_step_under_way_uncounted() -> None:
    term = Terminal()
    with pytest.raises(RuntimeError), Progress(3, "demo", stream=term) as bar:
        bar.step("alpha")
        bar.step("beta")
        raise RuntimeError("boom")
    assert bar.n == 1 and "1/3" in term.getvalue() and "3/3" not in term.getvalue()


def test_quiet_turns_the_bar_off_and_is_restored_after_the_block() -> None:
    term = Terminal()
    with quiet():
        assert _progress.is_quiet()
        with Progress(2, "demo", stream=term) as bar:
            bar.step("a")
    assert term.getvalue() == "" and not _progress.is_quiet()
    with quiet(False):  # False leaves the setting alone
        assert not _progress.is_quiet()


def test_counts_off_a_terminal_go_to_the_log(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="nonholo"):
        bar = Progress(10, "demo", unit="samples", stream=io.StringIO(), every=3600.0)
        for k in range(1, 11):
            bar(k)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2  # the first count, then none for an hour, then the last one
    assert lines[0].startswith("demo: 1/10 samples, ")
    assert lines[1].startswith("demo: 10/10 samples, ") and lines[1].endswith("ETA 0m00s")


def test_track_yields_every_item_in_order(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tty(monkeypatch)
    assert list(track(["x", "y"], "demo")) == ["x", "y"]
    assert "2/2" in capsys.readouterr().err


def test_compiling_says_so_once_per_process(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tty(monkeypatch)
    monkeypatch.setattr(_progress, "_ANNOUNCED", set())
    compiling("the simulation kernel")
    compiling("the simulation kernel")
    compiling("the arm kernel")
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "compiling the simulation kernel (first run only; cached afterwards)",
        "compiling the arm kernel (first run only; cached afterwards)",
    ]


def test_compiling_is_silent_off_a_terminal_and_when_quiet(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(_progress, "_ANNOUNCED", set())
    compiling("a")  # stderr is captured: not a terminal
    tty(monkeypatch)
    with quiet():
        compiling("b")
        note("a notice")
    assert capsys.readouterr().err == ""
    compiling("b")  # announced once already (silently): the process has compiled it
    assert capsys.readouterr().err == ""


def test_a_notice_clears_the_bar_and_prints_on_its_own_line() -> None:
    term = Terminal()
    with Progress(2, "demo", stream=term) as bar:
        bar.step("a")
        note("compiling x (first run only; cached afterwards)", stream=term)
        bar.step("b")
    lines = term.getvalue().replace("\r", "\n").splitlines()
    assert "compiling x (first run only; cached afterwards)" in lines


# ---------------------------------------------------------------------- the commands
def _simulate(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    before: tuple[str, ...] = (),
    after: tuple[str, ...] = (),
) -> tuple[str, str]:
    """Run nonholo [before] simulate ... [after]; its stdout (--out spelled OUT) and stderr."""
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
    assert main([*before, "simulate", str(sc), "--out", str(out), "--no-plots", *after]) == 0
    cap = capsys.readouterr()
    return cap.out.replace(str(out), "OUT"), cap.err


def test_simulate_shows_its_steps_on_a_terminal_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    plain_out, plain_err = _simulate(tmp_path, capsys)
    assert plain_err == ""
    tty(monkeypatch)
    tty_out, tty_err = _simulate(tmp_path, capsys)
    assert "nonholo simulate" in tty_err and "2/2" in tty_err and "writing files" in tty_err
    assert tty_out == plain_out  # standard output is the same with and without progress
    for flag in ("--quiet", "-q"):  # before or after the subcommand
        for where in ("before", "after"):
            quiet_out, quiet_err = _simulate(tmp_path, capsys, **{where: (flag,)})
            assert quiet_err == "" and quiet_out == plain_out, (flag, where)
    assert not _progress.is_quiet()  # --quiet ended with the command


@pytest.mark.slow
def test_compare_counts_its_controllers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tty(monkeypatch)
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    args = ["compare", str(sc), "--controllers", "backstepping,kinematic", "--out"]
    assert main([*args, str(tmp_path / "a"), "--attraction", "0.4"]) == 0
    err = capsys.readouterr().err
    assert "nonholo compare" in err and "2/2" in err and "kinematic" in err
    assert "nonholo compare --attraction" in err
    assert main(["--quiet", *args, str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.slow
def test_paper_shows_its_stages(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tty(monkeypatch)
    out = tmp_path / "paper"
    assert main(["paper", "--out", str(out), "--t-final", "1", "--dt", "0.01"]) == 0
    err = capsys.readouterr().err
    for stage in ("kinematic loop", "torque loop", "metrics and figures", "writing files"):
        assert stage in err, stage
    assert "4/4" in err


@pytest.mark.slow
def test_montecarlo_bar_and_quiet(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tty(monkeypatch)
    sc = tmp_path / "mc.toml"
    sc.write_text(
        SHORT + '[uncertainty]\n"platform.mass" = { dist = "uniform", low = 9.0, high = 11.0 }\n'
    )
    args = ["montecarlo", str(sc), "--n", "3", "--workers", "1", "--out"]
    assert main([*args, str(tmp_path / "a")]) == 0
    cap = capsys.readouterr()
    assert "nonholo montecarlo" in cap.err and "3/3" in cap.err
    assert main([*args, str(tmp_path / "b"), "--quiet"]) == 0
    quiet_cap = capsys.readouterr()
    assert quiet_cap.err == ""
    assert quiet_cap.out.replace(str(tmp_path / "b"), "X") == cap.out.replace(
        str(tmp_path / "a"), "X"
    )


def test_a_failed_run_reports_its_error_on_a_line_of_its_own(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    tty(monkeypatch)
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT.replace("dt = 0.02", 'dt = 0.02\nfast = true\nmethod = "RK45"'))
    assert main(["simulate", str(sc), "--out", str(tmp_path / "o")]) in (1, 2)
    err = capsys.readouterr().err
    last = err.replace("\r", "\n").splitlines()[-1]
    assert last.startswith("nonholo simulate: ")
    assert _progress._OPEN == []  # the bar was closed
