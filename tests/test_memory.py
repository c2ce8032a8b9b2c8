"""The peak-memory check: a run that would not fit is refused before anything is allocated,
naming the estimate, the memory available and the remedy (exit status 2 at the command line)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

import nonholo._memory as memory
from nonholo.cli import main
from nonholo.scenario import load_scenario
from scenario_text import SHORT

ROOT = Path(__file__).parents[1]



def test_the_issue_horizon_is_refused_at_once_on_a_24_gib_machine(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # t_final = 1e5 s at 1 ms: 1e8 steps; its recorded arrays alone (6.7 GiB) passed the old
    # 8 GiB cap, and the run died of MemoryError or the OOM killer
    monkeypatch.setattr(memory, "available_memory", lambda: 24 * 2**30)
    sc = load_scenario(ROOT / "scenarios" / "paper_circle.toml")
    started = time.perf_counter()
    with pytest.raises(memory.MemoryLimitError) as info:
        sc.run(t_final=1e5)
    assert time.perf_counter() - started < 1.0  # refused before the 1e8-sample grids exist
    message = str(info.value)
    assert "6.71 GiB recorded state and control" in message
    assert "reference on the half-step grid" in message
    assert "24 GiB is available" in message
    assert "raise output_every" in message and "split the batch" in message
    assert "\n" not in message


def test_a_small_run_is_refused_when_little_memory_is_left(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    sc = load_scenario(ROOT / "scenarios" / "paper_circle.toml")
    est = memory.simulation_estimate(1, 2000, 2001, 5, 4, kernel_table=True)
    monkeypatch.setattr(memory, "available_memory", lambda: est.total - 1)
    with pytest.raises(
        memory.MemoryLimitError,
        match=r"^the run \(2000 steps, 2001 recorded samples of 1 robot\) needs about "
        r"[0-9.]+ [KM]iB of memory at its peak \(.*\); [0-9.]+ [KM]iB is available: raise "
        r"output_every",
    ):
        sc.run(t_final=2.0)
    monkeypatch.setattr(memory, "available_memory", lambda: est.total)
    assert sc.run(t_final=2.0).q.shape == (2001, 3)  # exactly enough runs


def test_the_estimate_counts_recorded_assembly_and_grid_and_scales_with_output_every() -> None:
    a = memory.simulation_estimate(10, 1000, 1001, 5, 4)
    parts = dict(a.parts)
    assert parts["recorded state and control"] == 10 * 1001 * 9 * 8
    assert parts["result assembly copies"] == parts["recorded state and control"]
    assert parts["reference on the half-step grid"] == 2001 * 8 * 8
    b = memory.simulation_estimate(10, 1000, 101, 5, 4)  # output_every = 10
    assert dict(b.parts)["recorded state and control"] == 10 * 101 * 9 * 8
    per_robot = memory.simulation_estimate(10, 1000, 1001, 5, 4, pose_copies=10)
    assert dict(per_robot.parts)["reference on the half-step grid"] == 2001 * (8 + 27) * 8


def test_the_estimate_bounds_what_a_run_really_allocates() -> None:
    import tracemalloc

    sc = load_scenario(ROOT / "scenarios" / "figure_eight.toml")
    steps = 100_000  # the compiled kernel: no per-step Python allocations to trace
    dt = float(sc.sim["t_final"]) / steps
    loop = type("Loop", (), {"nx": 5, "nu": 4, "nz": 0})()
    off = sc.plant.com_offset
    est = memory.check_simulation(loop, sc.reference, off, 1, steps, steps + 1, "rk4", False, None)
    sc.run(dt=0.01)  # numba's dispatch and cache loading are not the run's memory
    tracemalloc.start()
    res = sc.run(dt=dt)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert res.info["kernel"] == "compiled"
    assert est.total >= 0.9 * peak  # the arrays that scale with the run are all counted
    assert est.total < 4 * peak  # and not wildly over


def test_available_memory_reads_meminfo_and_a_cgroup_limit(tmp_path: Path) -> None:
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:  1000 kB\nMemAvailable:     2048 kB\n")
    assert memory._meminfo_available(meminfo) == 2048 * 1024
    (tmp_path / "memory.max").write_text("1000000\n")
    (tmp_path / "memory.current").write_text("400000\n")
    assert memory._cgroup_available(tmp_path) == 600000
    (tmp_path / "memory.max").write_text("max\n")
    assert memory._cgroup_available(tmp_path) is None
    assert memory.available_memory() is None or memory.available_memory() > 0


def test_cli_refuses_with_exit_2_and_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(memory, "available_memory", lambda: 2**10)  # 1 KiB left
    sc = tmp_path / "s.toml"
    sc.write_text(SHORT)
    out = tmp_path / "out"
    assert main(["simulate", str(sc), "--out", str(out), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"nonholo simulate: error: {sc}: the run (200 steps, 201 recorded")
    assert "1 KiB is available: raise output_every" in err
    assert not out.exists()


def test_the_manipulator_checks_its_own_allocation(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario(ROOT / "scenarios" / "mm_circle.toml")
    monkeypatch.setattr(memory, "available_memory", lambda: 2**20)
    with pytest.raises(memory.MemoryLimitError, match=r"1 MiB is available: raise output_every"):
        sc.run()
    assert np.isfinite(memory.simulation_estimate(1, 10, 11, 3, 2).total)
