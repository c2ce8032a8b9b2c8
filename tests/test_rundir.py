"""Run directories: all one run or refused. Reuse is refused without --overwrite, --overwrite
leaves nothing of the old run, foreign files are never removed, and a kill at any moment
leaves the old run complete, the new one complete, or a named temporary sibling."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from nonholo import rundir
from nonholo.cli import main

ROOT = Path(__file__).parents[1]

CIRCLE = """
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
dt = 0.01
"""
EIGHT = CIRCLE.replace('type = "circle"', 'type = "figure_eight"')


def snapshot(d: Path) -> dict[str, bytes]:
    """Every file under ``d`` (relative path: bytes), the lock and its holder aside."""
    return {
        p.relative_to(d).as_posix(): p.read_bytes()
        for p in sorted(d.rglob("*"))
        if p.is_file() and p.name not in (rundir.LOCK, rundir.HOLDER)
    }


def assert_one_complete_run(d: Path) -> dict:
    """``d`` holds exactly the files its manifest lists (no stale plot, nothing missing)."""
    manifest = rundir.read_manifest(d)
    assert manifest is not None and manifest["complete"]
    present = sorted(k for k in snapshot(d) if k != rundir.MANIFEST)
    assert present == manifest["files"]
    return manifest


@pytest.fixture
def scenarios(tmp_path: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "paper_circle.toml", tmp_path / "figure_eight.toml"
    a.write_text(CIRCLE)
    b.write_text(EIGHT)
    return a, b


@pytest.mark.slow  # several simulate runs with plots: 3 s on a loaded machine
def test_reusing_a_run_directory_is_refused_and_overwrite_replaces_it_whole(
    tmp_path: Path, scenarios: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = scenarios
    out = tmp_path / "D"
    assert main(["simulate", str(a), "--out", str(out), "--format", "svg"]) == 0
    first = snapshot(out)
    assert "path.svg" in first
    capsys.readouterr()
    # the reproduction: another scenario into the same directory
    assert main(["simulate", str(b), "--out", str(out), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"nonholo simulate: error: --out {out}: holds a nonholo simulate run ")
    assert f"scenario {a}" in err and "give --overwrite to replace it" in err
    assert snapshot(out) == first  # untouched
    assert main(["simulate", str(b), "--out", str(out), "--no-plots", "--overwrite"]) == 0
    manifest = assert_one_complete_run(out)
    assert not list(out.glob("*.svg"))  # none of the first run's plots is left
    assert manifest["scenario"] == str(b) and manifest["kind"] == "simulate"
    assert "--overwrite" in manifest["command"] and manifest["nonholo"]
    assert json.loads((out / "run.json").read_text())["scenario"] == str(b)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_directory_with_foreign_files_is_refused_even_with_overwrite(
    tmp_path: Path, scenarios: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "D"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    for extra in ([], ["--overwrite"]):
        assert main(["simulate", str(scenarios[0]), "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1
        assert f"holds {out / 'notes.txt'}, which is not part of a nonholo run" in err
        assert "not replaced, even with --overwrite" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # a file added to a run is foreign too: the run is not removed with it
    run = tmp_path / "R"
    assert main(["simulate", str(scenarios[0]), "--out", str(run), "--no-plots"]) == 0
    (run / "extra.csv").write_text("1")
    with pytest.raises(rundir.RunDirError, match=r"extra\.csv, which is not part .*not listed in"):
        rundir.check_target(run, overwrite=True)


@pytest.mark.slow  # several simulate runs with plots: 3 s on a loaded machine
def test_an_empty_directory_is_written_and_commands_share_the_rule(
    tmp_path: Path, scenarios: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "E"
    out.mkdir()
    assert main(["simulate", str(scenarios[0]), "--out", str(out), "--no-plots"]) == 0
    assert_one_complete_run(out)
    cmp = tmp_path / "C"
    argv = ["compare", str(scenarios[0]), "--controllers", "velocity_gain", "--out", str(cmp)]
    assert main(argv) == 0
    manifest = assert_one_complete_run(cmp)
    assert "velocity_gain/result.npz" in manifest["files"]
    assert main(argv) == 2
    assert "holds a nonholo compare run" in capsys.readouterr().err
    assert main([*argv, "--overwrite"]) == 0
    assert_one_complete_run(cmp)


@pytest.mark.slow  # two simulate runs: 3 s on a loaded machine
def test_a_failure_between_files_leaves_the_old_run_and_no_temporary(
    tmp_path: Path, scenarios: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "D"
    assert main(["simulate", str(scenarios[0]), "--out", str(out), "--no-plots"]) == 0
    before = snapshot(out)
    import nonholo.results as results

    real = results.atomic_write_text

    def failing(path: Path, text: str) -> None:
        if Path(path).name == "metrics.json":  # after result.npz and timeseries.csv
            raise OSError(28, "No space left on device")
        real(path, text)

    monkeypatch.setattr(results, "atomic_write_text", failing)
    assert main(["simulate", str(scenarios[1]), "--out", str(out), "--overwrite"]) == 1
    assert snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["D", "paper_circle.toml", "figure_eight.toml"]
    )


KILLER = """
import os, signal, sys
from pathlib import Path
import nonholo.results as results
import nonholo.rundir as rundir
from nonholo.cli import main

where = sys.argv[1]
if where == "between-files":
    real = results.atomic_write_text
    def write(path, text):
        if Path(path).name == "metrics.json":  # result.npz is written: die mid-run
            os.kill(os.getpid(), signal.SIGKILL)
        real(path, text)
    results.atomic_write_text = write
else:  # "after-swap": the new run is in place, the old one not yet removed
    real = rundir._exchange
    def exchange(a, b):
        done = real(a, b)
        if not done:
            os.rename(b, a.parent / f".{b.name}.old-{os.getpid()}")
            os.rename(a, b)
        os.kill(os.getpid(), signal.SIGKILL)
    rundir._exchange = exchange
sys.exit(main(sys.argv[2:]))
"""


def _killed(where: str, *argv: str) -> subprocess.CompletedProcess[bytes]:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(KILLER), where, *argv],
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert proc.returncode == -9, proc.stderr.decode()  # SIGKILLed where intended
    return proc


@pytest.mark.slow
def test_a_kill_mid_write_leaves_the_old_run_or_a_named_partial_never_a_mix(
    tmp_path: Path, scenarios: tuple[Path, Path]
) -> None:
    a, b = scenarios
    new = tmp_path / "new"
    _killed("between-files", "simulate", str(a), "--out", str(new), "--no-plots")
    assert not new.exists()  # nothing at the target: no result.npz without its run
    (partial,) = tmp_path.glob(".new.partial-*")
    assert (partial / "result.npz").exists() and not (partial / rundir.MANIFEST).exists()

    out = tmp_path / "D"
    assert main(["simulate", str(a), "--out", str(out), "--format", "svg"]) == 0
    old = snapshot(out)
    _killed("between-files", "simulate", str(b), "--out", str(out), "--no-plots", "--overwrite")
    assert snapshot(out) == old  # the old run, complete
    assert len(list(tmp_path.glob(".D.partial-*"))) == 1
    # the next run is not confused by the partial sibling
    assert main(["simulate", str(b), "--out", str(out), "--no-plots", "--overwrite"]) == 0
    assert_one_complete_run(out)
    assert not list(out.glob("*.svg"))


@pytest.mark.slow
def test_a_kill_after_the_swap_leaves_the_new_run_complete(
    tmp_path: Path, scenarios: tuple[Path, Path]
) -> None:
    a, b = scenarios
    out = tmp_path / "D"
    assert main(["simulate", str(a), "--out", str(out), "--format", "svg"]) == 0
    old = snapshot(out)
    _killed("after-swap", "simulate", str(b), "--out", str(out), "--no-plots", "--overwrite")
    manifest = assert_one_complete_run(out)
    assert manifest["scenario"] == str(b) and not list(out.glob("*.svg"))
    (aside,) = [p for p in tmp_path.iterdir() if p.name.startswith(".D.")]
    assert snapshot(aside) == old  # the old run, complete, in a named sibling


def test_replacing_writes_one_file_through_a_temporary_name(tmp_path: Path) -> None:
    target = tmp_path / "a.gif"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), rundir.replacing(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".a.gif.partial-")
        tmp.write_bytes(b"half")
        raise RuntimeError("encoder failed")
    assert target.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [target]
    with rundir.replacing(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and sorted(tmp_path.iterdir()) == [target]
