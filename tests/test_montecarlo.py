"""Monte Carlo runs: reproducible samples, replay, resume after a kill, pool and Dask equal to
the local run, batched equal to single runs bit for bit, summaries and CLI errors."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nonholo.cli import main
from nonholo.exceptions import ScenarioError
from nonholo.montecarlo import (
    MonteCarloError,
    build_samples,
    plan_from_text,
    read_samples,
    replay,
    run_montecarlo,
    stack_scenarios,
)
from nonholo.rundir import RunDirError

ROOT = Path(__file__).parents[1]

BASE = """
[platform]
mass = 10.0
inertia = 5.0
[reference]
type = "circle"
[controller]
k1 = 2.0
k2 = 2.0
k4 = 10.0
[controller.model]
mass = 10.0
[initial]
q = [-1.0, -1.0, 0.0]
[simulation]
t_final = 2.0
dt = 0.05
[montecarlo]
tolerance = 0.5
settle_by = 1.5
block = 4
"""
UNC = """
[uncertainty]
"platform.mass" = { dist = "uniform", low = -0.3, high = 0.3, scale = "relative" }
"controller.model.mass" = { dist = "truncnorm", mean = 10.0, std = 2.0, low = 7.0, high = 13.0 }
"controller.k1" = { dist = "uniform", low = 1.0, high = 3.0 }
"initial.q[2]" = { dist = "normal", mean = 0.0, std = 0.3 }
"""
TEXT = (BASE + UNC).encode()


def plan(n: int, seed: int = 0, text: bytes = TEXT, block: int | None = None):
    return plan_from_text(text, "mc.toml", n, seed, block)


def lines(d: Path) -> list[str]:
    return (d / "samples.jsonl").read_text().splitlines()


@pytest.fixture(scope="module")
def run10(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mc") / "run"
    run_montecarlo(plan(10), out, workers=1, figures=False)
    return out


def test_same_seed_gives_identical_samples_and_another_seed_does_not(
    run10: Path, tmp_path: Path
) -> None:
    run_montecarlo(plan(10), tmp_path / "a", workers=1, figures=False)
    assert (tmp_path / "a" / "samples.jsonl").read_bytes() == (run10 / "samples.jsonl").read_bytes()
    run_montecarlo(plan(10, seed=1), tmp_path / "b", workers=1, figures=False)
    other = [json.loads(x)["values"] for x in lines(tmp_path / "b")]
    mine = [json.loads(x)["values"] for x in lines(run10)]
    assert all(a != b for a, b in zip(other, mine, strict=True))


def test_records_hold_seed_values_status_and_metrics(run10: Path) -> None:
    recs = [json.loads(x) for x in lines(run10)]
    assert [r["index"] for r in recs] == list(range(10))
    for r in recs:
        assert r["seed"] == {"entropy": 0, "spawn_key": [r["index"]]}
        assert set(r["values"]) == {
            "platform.mass",
            "controller.model.mass",
            "controller.k1",
            "initial.q[2]",
        }
        assert 7.0 <= r["values"]["platform.mass"] <= 13.0
        assert r["status"] == "ok" and r["message"] is None and r["mode"] == "batch"
        assert r["metrics"]["late_position_error"] <= 0.5
    assert len({r["values"]["controller.k1"] for r in recs}) == 10


def test_sample_k_does_not_depend_on_n_or_the_block_size(run10: Path, tmp_path: Path) -> None:
    run_montecarlo(plan(5, block=3), tmp_path / "five", workers=1, figures=False)
    assert lines(tmp_path / "five") == lines(run10)[:5]


def test_a_batch_equals_its_single_runs_bit_for_bit() -> None:
    samples = build_samples(plan(6), range(6))
    stacked = stack_scenarios([s.scenario for s in samples])
    assert stacked is not None
    assert np.array_equal(stacked.plant.params.mass, [s.values["platform.mass"] for s in samples])
    assert stacked.q0.shape == (6, 3)
    for fast in (None, False):  # the numba kernel (when installed) and the numpy path
        batch = stacked.run(fast=fast)
        for i, s in enumerate(samples):
            single = s.scenario.run(fast=fast)
            for name in ("q", "V", "tau"):
                assert np.array_equal(getattr(single, name), getattr(batch, name)[i]), name
            assert all(single.metrics[k] == batch.metrics[k][i] for k in single.metrics)


def test_replay_equals_the_stored_sample_and_saves_its_run(run10: Path, tmp_path: Path) -> None:
    stored = {json.loads(x)["index"]: json.loads(x) for x in lines(run10)}
    for k in (0, 7):
        rep = replay(run10, k)
        assert rep.matches
        assert rep.replayed["metrics"] == stored[k]["metrics"]  # ==, every float to the last bit
    out = tmp_path / "rep"
    assert main(["replay", str(run10), "--sample", "7", "--out", str(out)]) == 0
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["rms_position_error"] == stored[7]["metrics"]["rms_position_error"]
    with np.load(out / "result.npz") as z:
        assert z["q"].shape == (41, 3)
        assert z["q"][0, 2] == stored[7]["values"]["initial.q[2]"]


def test_resume_after_a_partial_write_completes_without_duplicates(
    run10: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    run_montecarlo(plan(10), out, workers=1, figures=False)
    data = (out / "samples.jsonl").read_bytes()
    cut = data.index(b"\n", len(data) // 2) + 20  # 6 whole lines and part of the 7th
    (out / "samples.jsonl").write_bytes(data[:cut])
    assert len(read_samples(out / "samples.jsonl")[0]) == 6
    run_montecarlo(plan(10), out, resume=True, workers=1, figures=False)
    assert (out / "samples.jsonl").read_bytes() == (run10 / "samples.jsonl").read_bytes()


@pytest.mark.slow
def test_resume_after_killing_the_process_gives_exactly_n_unique_samples(tmp_path: Path) -> None:
    n = 200
    sc = tmp_path / "mc.toml"
    sc.write_text(
        (BASE + UNC).replace("block = 4", "block = 2").replace("t_final = 2.0", "t_final = 4.0")
    )
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    cmd = [
        sys.executable,
        "-m",
        "nonholo.cli",
        "montecarlo",
        str(sc),
        "--n",
        str(n),
        "--out",
        str(out),
        "--workers",
        "1",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    jsonl = out / "samples.jsonl"
    deadline = time.monotonic() + 300  # a cold numba cache compiles first
    while time.monotonic() < deadline and not (
        jsonl.exists() and jsonl.read_bytes().count(b"\n") >= 6
    ):
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = jsonl.read_bytes().count(b"\n")
    assert 6 <= before < n  # killed mid-run
    assert not (out / "summary.json").exists()
    assert (
        main(
            ["montecarlo", str(sc), "--n", str(n), "--out", str(out), "--resume", "--workers", "1"]
        )
        == 0
    )
    recs = [json.loads(x) for x in lines(out)]
    assert sorted(r["index"] for r in recs) == list(range(n))
    full = tmp_path / "full"
    run_montecarlo(plan_from_text(sc.read_bytes(), str(sc), n, 0), full, workers=1, figures=False)
    assert lines(out) == lines(full)
    assert json.loads((out / "summary.json").read_text())["n"] == n


def test_resume_refuses_a_different_run_and_a_new_run_refuses_a_used_directory(
    run10: Path, tmp_path: Path
) -> None:
    with pytest.raises(
        MonteCarloError, match=r"--n differs from the stored run .* \(n = 10 there, 11 now\)"
    ):
        run_montecarlo(plan(11), run10, resume=True)
    with pytest.raises(MonteCarloError, match=r"--seed differs .* \(seed = 0 there, 3 now\)"):
        run_montecarlo(plan(10, seed=3), run10, resume=True)
    with pytest.raises(MonteCarloError, match=r"the scenario \(mc.toml\) differs"):
        run_montecarlo(plan(10, text=TEXT + b"\n"), run10, resume=True)
    with pytest.raises(
        RunDirError,
        match=r"holds a nonholo montecarlo run \(scenario mc.toml, written .*\); give "
        r"--overwrite to replace it \(or --resume to complete it\)",
    ):
        run_montecarlo(plan(10), run10)
    with pytest.raises(MonteCarloError, match=r"run\.json is missing"):
        run_montecarlo(plan(10), tmp_path, resume=True)


@pytest.mark.parametrize("run_json", ["[1, 2]", "{}", '{"n": 10, "seed": 0}', "not json"])
def test_a_damaged_run_json_is_one_error_for_replay_and_resume(
    run10: Path, tmp_path: Path, run_json: str
) -> None:
    damaged = tmp_path / "run"
    shutil.copytree(run10, damaged)
    (damaged / "run.json").write_text(run_json)

    def files() -> dict[str, bytes]:  # the run's files (the lock file, kept in place, aside)
        return {p.name: p.read_bytes() for p in damaged.iterdir() if p.name != ".nonholo.lock"}

    before = files()
    with pytest.raises(MonteCarloError, match=r"run\.json is missing, unreadable or incomplete"):
        run_montecarlo(plan(10), damaged, resume=True)
    with pytest.raises(MonteCarloError, match=r"not a Monte Carlo run directory"):
        replay(damaged, 0)
    assert files() == before


SINGLES = (
    BASE
    + """
[disturbance]
kind = "constant"
amplitude = [1.0, 0.0]
[uncertainty]
"disturbance.amplitude[0]" = { dist = "uniform", low = -5.0, high = 5.0 }
"controller.k4" = { dist = "uniform", low = 5.0, high = 2000.0 }
"""
)


@pytest.mark.slow
def test_unstackable_and_diverging_samples_run_alone_and_pool_equals_serial(tmp_path: Path) -> None:
    text = SINGLES.encode()
    samples = build_samples(plan(3, text=text), range(3))
    # the disturbance's two amplitudes are one vector, not a per-robot value
    assert stack_scenarios([s.scenario for s in samples]) is None
    run_montecarlo(plan(8, text=text), tmp_path / "serial", workers=1, figures=False)
    run_montecarlo(plan(8, text=text), tmp_path / "pool", workers=2, figures=False)
    assert lines(tmp_path / "serial") == lines(tmp_path / "pool")
    recs = [json.loads(x) for x in lines(tmp_path / "serial")]
    assert {r["mode"] for r in recs} == {"single"}
    # RK4 at dt = 0.05 is unstable for k4 dt > 2.79: those samples leave the finite numbers
    k4 = np.array([r["values"]["controller.k4"] for r in recs])
    diverged = np.array([r["status"] == "diverged" for r in recs])
    assert diverged.any() and not diverged.all()
    assert np.all(k4[diverged] * 0.05 > 2.0) and np.all(k4[~diverged] * 0.05 < 2.79)
    assert all("non-finite" in r["message"] for r in recs if r["metrics"] is None)


def test_a_failing_batch_falls_back_to_single_runs_with_the_same_records(tmp_path: Path) -> None:
    text = (
        BASE + '[uncertainty]\n"controller.k4" = { dist = "uniform", low = 5.0, high = 2000.0 }\n'
    ).encode()
    run_montecarlo(plan(8, text=text), tmp_path / "a", workers=1, figures=False)
    recs = [json.loads(x) for x in lines(tmp_path / "a")]
    assert any(r["status"] == "diverged" for r in recs)
    # a block with a diverging sample ran alone; a block without one ran as a batch
    blocks = [recs[i : i + 4] for i in (0, 4)]
    for blk in blocks:
        bad = any(r["status"] == "diverged" and r["metrics"] is None for r in blk)
        assert {r["mode"] for r in blk} == ({"single"} if bad else {"batch"})
    for r in recs:
        assert replay(tmp_path / "a", r["index"]).matches


def test_a_dask_localcluster_run_equals_the_local_run(run10: Path, tmp_path: Path) -> None:
    import distributed  # in the test extra: a missing install must fail, not skip

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        run_montecarlo(plan(10), tmp_path / "dask", dask=cluster.scheduler_address, figures=False)
        # a scheduler file, as `dask scheduler --scheduler-file` writes it
        sched = tmp_path / "scheduler.json"
        sched.write_text(json.dumps({"address": cluster.scheduler_address}))
        run_montecarlo(plan(5, block=2), tmp_path / "file", dask=str(sched), figures=False)
    assert lines(tmp_path / "dask") == lines(run10)
    assert lines(tmp_path / "file") == lines(run10)[:5]


def test_a_failing_task_stops_the_run_keeping_what_was_written(
    run10: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import nonholo.montecarlo as mc

    real = mc.run_task

    def flaky(task):  # the second block's worker dies
        if task[1][0] >= 4:
            raise RuntimeError("worker lost")
        return real(task)

    monkeypatch.setattr(mc, "run_task", flaky)
    with pytest.raises(
        mc.MonteCarloRunError,
        match=r"^the task for samples 4\.\.7 failed \(RuntimeError: worker lost\); 4 samples",
    ):
        run_montecarlo(plan(10), tmp_path / "r", workers=1, figures=False)
    assert lines(tmp_path / "r") == lines(run10)[:4]
    monkeypatch.setattr(mc, "run_task", real)
    run_montecarlo(plan(10), tmp_path / "r", resume=True, workers=1, figures=False)
    assert lines(tmp_path / "r") == lines(run10)


def test_tasks_finished_behind_a_running_one_are_on_disk_when_it_dies(
    run10: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Three tasks in flight (samples 0..3, 4..7, 8..9); the newer two finish first, then the
    # oldest one's worker dies. Only the samples in flight may be lost: 4..9 are written.
    import nonholo.montecarlo as mc

    real = mc.run_task

    def flaky(task: Any) -> Any:
        if task[1][0] == 0:
            raise RuntimeError("worker lost")
        return real(task)

    class NewestFirst(mc._Serial):
        slots = 3

        def __init__(self) -> None:
            self.submitted: list[Any] = []

        def submit(self, fn, arg):
            self.submitted.append(super().submit(fn, arg))
            return self.submitted[-1]

        def wait_first(self, futures):
            return {max(futures, key=self.submitted.index)}

    monkeypatch.setattr(mc, "run_task", flaky)
    monkeypatch.setattr(mc, "_Serial", NewestFirst)
    with pytest.raises(
        mc.MonteCarloRunError, match=r"^the task for samples 0\.\.3 failed .*; 6 samples were"
    ):
        run_montecarlo(plan(10), tmp_path / "r", workers=1, figures=False)
    on_disk = lines(tmp_path / "r")
    assert sorted(on_disk) == sorted(lines(run10)[4:])  # in the order they finished
    monkeypatch.undo()
    run_montecarlo(plan(10), tmp_path / "r", resume=True, workers=1, figures=False)
    assert (tmp_path / "r" / "samples.jsonl").read_bytes() == (run10 / "samples.jsonl").read_bytes()


def test_replay_reports_a_sample_that_differs(
    run10: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    run = tmp_path / "run"
    shutil.copytree(run10, run)
    recs = [json.loads(x) for x in lines(run)]
    m = recs[3]["metrics"]
    m["rms_position_error"] = float(np.nextafter(m["rms_position_error"], 1.0))  # one ulp off
    (run / "samples.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert not replay(run, 3).matches
    assert main(["replay", str(run), "--sample", "3"]) == 1
    assert "sample 3: differs from the stored sample in metrics" in capsys.readouterr().out
    assert replay(run, 2).matches


@pytest.mark.slow
def test_summary_percentiles_failures_worst_and_figures(tmp_path: Path) -> None:
    text = TEXT.replace(b"tolerance = 0.5", b"tolerance = 0.2")
    s = run_montecarlo(plan(12, text=text), tmp_path / "r", workers=1)
    recs = [json.loads(x) for x in lines(tmp_path / "r")]
    late = np.array([r["metrics"]["late_position_error"] for r in recs])
    n_bad = int(np.sum(late > 0.2))
    assert 0 < n_bad < 12
    assert s["counts"] == {"ok": 12 - n_bad, "not_settled": n_bad, "diverged": 0, "failed": 0}
    assert s["failure_rate"] == n_bad / 12
    rms = np.array([r["metrics"]["rms_position_error"] for r in recs])
    assert s["percentiles"]["rms_position_error"]["p25"] == np.percentile(rms, 25)
    assert s["percentiles"]["rms_position_error"]["max"] == rms.max()
    worst = s["worst"]["rms_position_error"]
    assert [w["index"] for w in worst] == list(np.argsort(-rms)[:5])
    assert worst[0]["replay"] == f"nonholo replay {tmp_path / 'r'} --sample {worst[0]['index']}"
    on_disk = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert on_disk["counts"] == s["counts"]
    md = (tmp_path / "r" / "SUMMARY.md").read_text()
    assert "t >= 1.5 s" in md and "0.2 m" in md
    for f in ("histograms.png", "boxplots.png"):
        assert (tmp_path / "r" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sampled_value_that_breaks_a_rule_names_the_sample_and_key(tmp_path: Path) -> None:
    text = (
        BASE + '[uncertainty]\n"platform.mass" = { dist = "normal", mean = 10.0, std = 8.0 }\n'
    ).encode()
    with pytest.raises(
        MonteCarloError,
        match=r"sample \d+ \(platform.mass = -[0-9.]+\): mc.toml: \[platform\] mass = -.*"
        r"\(bound a normal key with dist = 'truncnorm'\)$",
    ):
        run_montecarlo(plan(20, text=text), tmp_path / "r", workers=1, figures=False)
    uniform = text.replace(
        b'dist = "normal", mean = 10.0, std = 8.0', b'dist = "uniform", low = -2.0, high = -1.0'
    )
    with pytest.raises(MonteCarloError, match=r"must be > 0 \(narrow the range drawn\)$"):
        run_montecarlo(plan(2, text=uniform), tmp_path / "u", workers=1, figures=False)
    assert not (tmp_path / "r").exists()  # nothing written


@pytest.mark.parametrize(
    ("text", "n", "seed", "message"),
    [
        (BASE.encode(), 5, 0, "[uncertainty] table is required"),
        (
            TEXT.replace(b"tolerance = 0.5", b"tolerance = -1.0"),
            5,
            0,
            "tolerance = -1.0: must be > 0",
        ),
        (
            TEXT.replace(b"settle_by = 1.5", b"settle_by = 3.0"),
            5,
            0,
            "settle_by = 3.0: must be in [0, t_final = 2.0]",
        ),
        (TEXT.replace(b"block = 4", b"block = 0"), 5, 0, "block = 0: must be a whole number >= 1"),
        (TEXT.replace(b"block = 4", b"blocks = 4"), 5, 0, "unknown key 'blocks'"),
        (
            TEXT.replace(b"q = [-1.0, -1.0, 0.0]", b"q = [[-1.0, -1.0, 0.0], [0.0, 0.0, 0.0]]"),
            5,
            0,
            "a Monte Carlo sample is one robot",
        ),
        (TEXT, 0, 0, "n = 0: must be a whole number >= 1"),
        (TEXT, 5, -1, "seed = -1: must be a whole number >= 0"),
    ],
)
def test_bad_plans_get_one_line_errors(text: bytes, n: int, seed: int, message: str) -> None:
    with pytest.raises((ScenarioError, MonteCarloError)) as info:
        plan_from_text(text, "mc.toml", n, seed)
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.slow
def test_cli_exit_codes_and_one_line_errors(
    run10: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = tmp_path / "mc.toml"
    sc.write_text(
        BASE + '[uncertainty]\n"platform.mass" = { dist = "uniform", low = 13.0, high = 7.0 }\n'
    )
    out = tmp_path / "out"
    assert main(["montecarlo", str(sc), "--n", "4", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"nonholo montecarlo: error: {sc}: [uncertainty] 'platform.mass': low = 13.0 >= "
        "high = 7.0: must be low < high"
    )
    assert not out.exists()
    sc.write_text(BASE + UNC)
    assert main(["montecarlo", str(sc), "--n", "0", "--out", str(out)]) == 2
    assert main(["montecarlo", str(sc), "--n", "3", "--out", str(out), "--workers", "0"]) == 2
    assert (
        main(
            [
                "montecarlo",
                str(sc),
                "--n",
                "3",
                "--out",
                str(out),
                "--dask",
                str(tmp_path / "nofile"),
            ]
        )
        == 2
    )
    assert "neither a scheduler address" in capsys.readouterr().err
    assert not out.exists()
    assert main(["montecarlo", str(sc), "--n", "3", "--out", str(out), "--workers", "1"]) == 0
    assert "3 samples, failure rate 0" in capsys.readouterr().out
    assert main(["replay", str(out), "--sample", "3"]) == 2
    assert "--sample 3: not in" in capsys.readouterr().err
    assert main(["replay", str(tmp_path), "--sample", "0"]) == 2
    assert "not a Monte Carlo run directory" in capsys.readouterr().err
    assert main(["replay", str(out), "--sample", "2"]) == 0
    assert "matches the stored sample bit for bit" in capsys.readouterr().out
    assert (out / "replay" / "sample_2" / "result.npz").exists()


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("tcp://", r"--dask tcp://: not a scheduler address \(missing port number"),
        ("tcp://host:abc", r"not a scheduler address .*; give tcp://host:port$"),
        ("foo://host:1", r"not a scheduler address \(unknown address scheme 'foo'"),
        ("garbage.json", r"garbage\.json: not a Dask scheduler file \(JSON with"),
        ("list.json", r"list\.json: not a Dask scheduler file"),
    ],
)
def test_a_bad_dask_address_or_scheduler_file_is_refused_at_once(
    tmp_path: Path, address: str, message: str
) -> None:
    # distributed.Client would poll a bad scheduler file for its whole timeout and end in a
    # bare AssertionError; a malformed address hangs in its finaliser
    (tmp_path / "garbage.json").write_text("not json")
    (tmp_path / "list.json").write_text('["tcp://127.0.0.1:8786"]')
    if address.endswith(".json"):
        address = str(tmp_path / address)
    with pytest.raises(MonteCarloError, match=message):
        run_montecarlo(plan(2), tmp_path / "out", dask=address, figures=False)
    assert not (tmp_path / "out").exists()


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_run_counts_its_samples_on_a_terminal_and_logs_them_elsewhere(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from nonholo._progress import Progress

    term = _Terminal()
    run_montecarlo(
        plan(6),
        tmp_path / "tty",
        workers=1,
        figures=False,
        make_progress=lambda n: Progress(n, "nonholo montecarlo", "samples", stream=term),
    )
    drawn = term.getvalue()
    assert "nonholo montecarlo" in drawn and "6/6" in drawn and "samples/s" in drawn
    assert drawn.endswith("\n")  # the bar closed itself at the last sample
    plain = io.StringIO()  # not a terminal: nothing drawn, one log line at the end
    with caplog.at_level("INFO", logger="nonholo"):
        run_montecarlo(
            plan(6),
            tmp_path / "log",
            workers=1,
            figures=False,
            make_progress=lambda n: Progress(
                n, "nonholo montecarlo", "samples", stream=plain, every=3600.0
            ),
        )
    assert plain.getvalue() == ""
    logged = [r.getMessage() for r in caplog.records if "nonholo montecarlo" in r.getMessage()]
    assert logged[-1].startswith("nonholo montecarlo: 6/6 samples, ") and "ETA 0m00s" in logged[-1]
    assert len(logged) <= 2  # the first count and the last, with `every` an hour


def test_shipped_example_parses() -> None:
    p = plan_from_text((ROOT / "scenarios" / "mc_circle.toml").read_bytes(), "mc_circle.toml", 4, 0)
    assert {u.path for u in p.uncertain} >= {"platform.mass", "platform.inertia", "initial.q[0]"}
    assert stack_scenarios([s.scenario for s in build_samples(p, range(4))]) is not None


def test_stacking_is_generic_over_annotated_dataclass_fields() -> None:
    from dataclasses import dataclass

    from nonholo.scenario import Scenario

    @dataclass(frozen=True)
    class Noise:  # a later plant term: a per-robot amplitude and seed, a vector that is not
        amplitude: float | np.ndarray
        seed: int | np.ndarray
        bias: tuple[float, float] = (0.0, 0.0)
        kind: str = "random"

    def sc(noise: Noise, q: float = 0.0) -> Scenario:
        return Scenario(noise, None, None, (q, 0.0, 0.0), None, {"dt": 0.1})  # type: ignore[arg-type]

    stacked = stack_scenarios([sc(Noise(1.0, 7)), sc(Noise(2.0, 9), 1.0), sc(Noise(3.0, 7))])
    assert stacked is not None
    assert stacked.plant.amplitude.dtype == float and list(stacked.plant.amplitude) == [1, 2, 3]
    assert stacked.plant.seed.dtype == np.int64 and list(stacked.plant.seed) == [7, 9, 7]
    assert stacked.plant.bias == (0.0, 0.0) and stacked.plant.kind == "random"
    assert np.array_equal(stacked.q0, [[0, 0, 0], [1, 0, 0], [0, 0, 0]])
    # equal values stay scalars; the batch axis comes from the starts
    same = stack_scenarios([sc(Noise(1.0, 7)), sc(Noise(1.0, 7))])
    assert same is not None and same.plant.amplitude == 1.0 and same.q0.shape == (2, 3)
    # a differing vector, a differing kind, 0.0 against -0.0: not stackable
    assert stack_scenarios([sc(Noise(1.0, 7)), sc(Noise(1.0, 7, (1.0, 0.0)))]) is None
    assert stack_scenarios([sc(Noise(1.0, 7)), sc(Noise(1.0, 7, kind="white"))]) is None
    assert stack_scenarios([sc(Noise(1.0, 7, (0.0, 0.0))), sc(Noise(1.0, 7, (-0.0, 0.0)))]) is None
    assert (
        stack_scenarios(
            [sc(Noise(1.0, 7)), Scenario(Noise(1.0, 7), None, None, (0, 0, 0), None, {"dt": 0.2})]
        )
        is None
    )  # type: ignore[arg-type]


GATED = """
import sys, time
from pathlib import Path
from nonholo.montecarlo import load_plan, run_montecarlo

scenario, out, go = sys.argv[1], sys.argv[2], Path(sys.argv[3])

def wait(done):  # after the first task is on disk, hold the run until the test says go
    while not go.exists():
        time.sleep(0.01)

plan = load_plan(scenario, 6, 0)
run_montecarlo(plan, out, workers=1, figures=False, progress=wait, command="gated run")
"""


@pytest.mark.slow
def test_a_second_run_on_the_same_new_out_is_refused_naming_the_holder(tmp_path: Path) -> None:
    sc = tmp_path / "mc.toml"
    sc.write_text(BASE + UNC)
    out, go = tmp_path / "run", tmp_path / "go"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    log = tmp_path / "first.err"
    with open(log, "wb") as fh:
        first = subprocess.Popen(
            [sys.executable, "-c", GATED, str(sc), str(out), str(go)], env=env, stderr=fh
        )
    try:
        deadline = time.monotonic() + 120
        while not (out / "samples.jsonl").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert (out / ".nonholo.holder.json").exists()  # the first run holds the lock
        second = subprocess.run(
            [
                *(sys.executable, "-m", "nonholo.cli", "montecarlo", str(sc), "--n", "6"),
                *("--out", str(out), "--workers", "1"),
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert second.returncode == 2
        err = second.stderr
        assert err.count("\n") == 1 and "Traceback" not in err
        assert err.startswith(f"nonholo montecarlo: error: --out {out}: in use by another ")
        assert f"(pid {first.pid} on " in err and ": gated run)" in err
    finally:
        go.touch()
        assert first.wait(timeout=120) == 0, log.read_text()
    recs = [json.loads(x) for x in lines(out)]
    assert [r["index"] for r in recs] == list(range(6))  # exactly n, each once
    assert not (out / ".nonholo.holder.json").exists()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["kind"] == "montecarlo"
    assert "summary.json" in manifest["files"]


def test_a_run_directory_held_by_a_lock_is_refused_at_once(tmp_path: Path) -> None:
    from nonholo import rundir

    out = tmp_path / "run"
    with rundir.locked(out, command="nonholo montecarlo other.toml"):
        started = time.monotonic()
        with pytest.raises(
            RunDirError, match=rf"in use by another nonholo run \(pid {os.getpid()} "
        ):
            run_montecarlo(plan(2), out, workers=1, figures=False)
        assert time.monotonic() - started < 2  # refused, not waited for
        assert sorted(p.name for p in out.iterdir()) == [".nonholo.holder.json", ".nonholo.lock"]
    run_montecarlo(plan(2), out, workers=1, figures=False)  # free again
    assert len(lines(out)) == 2


def test_resume_keeps_an_identical_duplicate_once_and_refuses_a_differing_one(
    run10: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    shutil.copytree(run10, out)
    data = (out / "samples.jsonl").read_bytes().splitlines(keepends=True)
    (out / "samples.jsonl").write_bytes(b"".join([*data[:6], data[2]]))  # sample 2 twice
    records, _ = read_samples(out / "samples.jsonl")
    assert [r["index"] for r in records] == list(range(6))
    run_montecarlo(plan(10), out, resume=True, workers=1, figures=False)
    assert (out / "samples.jsonl").read_bytes() == (run10 / "samples.jsonl").read_bytes()

    other = json.loads(data[4])
    other["metrics"]["rms_position_error"] += 1e-9
    (out / "samples.jsonl").write_bytes(b"".join(data[:6]) + json.dumps(other).encode() + b"\n")
    with pytest.raises(
        MonteCarloError, match=r"sample 4 appears twice with different records \(lines 5 and 7\)"
    ):
        run_montecarlo(plan(10), out, resume=True, workers=1, figures=False)


def test_overwrite_replaces_a_run_and_refuses_a_directory_with_other_files(
    run10: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    shutil.copytree(run10, out)
    (out / "replay").mkdir()  # a replay inside the run is the run's (own manifest)
    assert main(["replay", str(out), "--sample", "1", "--out", str(out / "replay" / "s1")]) == 0
    run_montecarlo(plan(3, seed=5), out, overwrite=True, workers=1, figures=False)
    assert len(lines(out)) == 3 and not (out / "replay").exists()
    assert json.loads((out / "run.json").read_text())["seed"] == 5
    (out / "mine.txt").write_text("keep")
    with pytest.raises(RunDirError, match=r"mine\.txt, which is not part of a nonholo run"):
        run_montecarlo(plan(3), out, overwrite=True, workers=1, figures=False)
    assert (out / "mine.txt").read_text() == "keep" and len(lines(out)) == 3
