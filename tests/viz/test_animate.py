"""Animation of saved runs: frames on the time grid, what is drawn where, writers, bad input."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import nonholo as nh
from nonholo.cli import main
from nonholo.viz import animate as anim
from nonholo.viz.animate import animate, frame_indices, load_animation_data

ROBOT_RGB = np.array([0x1F, 0x77, 0xB4])
ARM_RGB = np.array([0xFF, 0x7F, 0x0E])


def _frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB"), dtype=float))
    return out


def _mask(frame: np.ndarray, rgb: np.ndarray, alpha: float = 1.0, tol: float = 40.0) -> np.ndarray:
    """Pixels of colour ``rgb`` drawn with opacity ``alpha`` over white."""
    target = alpha * rgb + (1 - alpha) * 255.0
    return np.linalg.norm(frame - target, axis=-1) < tol


def _synthetic(
    path: Path,
    x: np.ndarray,
    *,
    y0: float | np.ndarray = 0.0,
    arm: bool = False,
    geometry: bool = True,
) -> Path:
    """A result.npz of a robot (or robots, one per y0) driving along +x at heading 0."""
    t = np.linspace(0.0, 1.0, x.size)
    y0 = np.atleast_1d(np.asarray(y0, dtype=float))
    q = np.stack([np.broadcast_to(x, (y0.size, x.size)), np.repeat(y0[:, None], x.size, 1)], -1)
    q = np.concatenate([q, np.zeros((y0.size, x.size, 1))], -1)
    # the reference cart drives y = 3.5 from x = -4 to 4, which sets the scene's width
    s = np.linspace(-4.0, 4.0, x.size)
    q_r = np.stack([s, np.full(x.size, 3.5), np.zeros(x.size)], axis=-1)
    arrays: dict[str, np.ndarray] = {
        "t": t,
        "q": q[0] if y0.size == 1 else q,
        "q_r": q_r,
        "e": np.zeros_like(q[0] if y0.size == 1 else q),
        "V": np.zeros((*q.shape[:-1], 2))[0 if y0.size == 1 else slice(None)],
    }
    if geometry:
        arrays.update(
            com_offset=np.array(0.0), half_track=np.array(0.3), wheel_radius=np.array(0.2)
        )
    if arm:
        # mount at the axle midpoint, one joint 0.8 m to the left, end-effector 1.6 m left
        base = q[0]
        up = np.array([[0.0, 0.8, 0.3]])
        pts = np.stack([base, base + up, base + 2 * up], axis=-2)  # (T, 3, 3)
        arrays["arm_points"] = pts
        arrays["ee"] = pts[:, -1]
        arrays["ee_ref"] = pts[:, -1] + [0.1, 0.0, 0.0]
    np.savez(path, **arrays)
    return path


def test_frames_pick_the_nearest_recorded_sample() -> None:
    t = np.arange(20001) * 1e-3  # 20 s at 1 ms
    idx = frame_indices(t, 30.0)
    assert idx.size == 601  # frames at k / 30 s up to 20 s
    frame_t = np.arange(601) / 30.0
    assert np.max(np.abs(t[idx] - frame_t)) <= 0.5e-3 + 1e-12
    coarse = np.linspace(0.0, 2.0, 5)  # samples 0.5 s apart: frames repeat the nearest one
    np.testing.assert_array_equal(frame_indices(coarse, 2.0), [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(frame_indices(coarse, 4.0), [0, 0, 1, 1, 2, 2, 3, 3, 4])


def test_robot_is_drawn_where_it_is(tmp_path: Path) -> None:
    x = np.linspace(-2.0, 2.0, 11)
    npz = _synthetic(tmp_path / "r.npz", x)
    out = animate(npz, tmp_path / "run.gif", fps=10, dpi=60, trail=0.05)  # no trail behind
    frames = _frames(out)
    assert len(frames) == 11
    cols = []
    for f in frames:
        m = _mask(f, ROBOT_RGB, alpha=0.85)
        assert m.sum() > 20
        rows, cs = np.nonzero(m)
        cols.append(cs.mean())
        if len(cols) == 1:
            row0 = rows.mean()
        assert abs(rows.mean() - row0) < 1.5  # y stays 0: the body does not move vertically
    # the body's pixel centroid moves linearly with x (equal-aspect axes: a fixed scale)
    slope, intercept = np.polyfit(x, cols, 1)
    assert slope > 0
    np.testing.assert_allclose(cols, slope * x + intercept, atol=1.0)
    assert [p.name for p in tmp_path.iterdir()] != [] and not list(tmp_path.glob(".*"))


def test_geometry_from_the_result_is_to_scale() -> None:
    data = load_animation_data(_frames_free_result())
    shapes = anim._Shapes.of(data)
    # wheel centres at +-R across the axle midpoint, diameter 2 rho along the heading
    R, rho = data.half_track[0], data.wheel_radius[0]
    centres = shapes.wheels[0].mean(axis=1)
    np.testing.assert_allclose(centres, [[0.0, R], [0.0, -R]])
    np.testing.assert_allclose(np.ptp(shapes.wheels[0, :, :, 0], axis=1), [2 * rho, 2 * rho])
    # placed in the world: the axle midpoint is com_offset behind the tracked point
    th, p0 = 0.7, np.array([[1.0, 2.0]])
    world = anim._to_world(p0, np.array([th]), shapes.wheels[0].reshape(1, 8, 2))
    right = world[0, :4].mean(axis=0)
    np.testing.assert_allclose(right, p0[0] + R * np.array([-np.sin(th), np.cos(th)]))
    body = shapes.body[0]
    d = data.com_offset[0]
    assert body[:, 0].min() <= min(d, 0) and body[:, 0].max() >= max(d, 0)  # reaches q


def _frames_free_result() -> nh.SimResult:
    p = nh.PlatformParams(com_offset=0.4, half_track=0.5, wheel_radius=0.3)
    plant = nh.Platform(p)
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=plant)
    return nh.simulate(plant, ctrl, nh.references.Circle(), q0=(-1, -1, 0), t_final=0.2, dt=0.05)


def test_saved_result_carries_the_geometry(tmp_path: Path) -> None:
    p = nh.PlatformParams(com_offset=np.array([0.1, 0.2]), half_track=0.4, wheel_radius=0.3)
    plant = nh.Platform(p)
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=plant)
    res = nh.simulate(plant, ctrl, nh.references.Circle(), q0=(-1, -1, 0), t_final=0.2, dt=0.05)
    res.save(tmp_path)
    with np.load(tmp_path / "result.npz") as z:
        np.testing.assert_array_equal(z["com_offset"], [0.1, 0.2])
        assert float(z["half_track"]) == 0.4 and float(z["wheel_radius"]) == 0.3
    data = load_animation_data(tmp_path / "result.npz")
    np.testing.assert_array_equal(data.half_track, [0.4, 0.4])
    assert not data.nominal_size


def test_arm_is_drawn_when_present(tmp_path: Path) -> None:
    x = np.linspace(-1.0, 1.0, 5)
    with_arm = _frames(
        animate(_synthetic(tmp_path / "a.npz", x, arm=True), tmp_path / "a.gif", fps=4, dpi=80)
    )
    without = _frames(animate(_synthetic(tmp_path / "b.npz", x), tmp_path / "b.gif", fps=4, dpi=80))
    assert all(_mask(f, ARM_RGB).sum() > 30 for f in with_arm)
    assert all(_mask(f, ARM_RGB).sum() == 0 for f in without)
    # the arm points left of the robot (+y): its pixels lie above the body's
    f = with_arm[2]
    assert np.nonzero(_mask(f, ARM_RGB))[0].mean() < np.nonzero(_mask(f, ROBOT_RGB, 0.85))[0].mean()


def test_batch_draws_every_robot_or_the_chosen_one(tmp_path: Path) -> None:
    x = np.linspace(-1.0, 1.0, 3)
    npz = _synthetic(tmp_path / "n.npz", x, y0=np.array([-2.0, 0.0, 2.0]))
    # no trails (a batch draws thinner ones): only the bodies count
    every = _frames(animate(npz, tmp_path / "all.gif", fps=2, dpi=60, trail=0.01))[1]
    one = _frames(animate(npz, tmp_path / "one.gif", fps=2, dpi=60, trail=0.01, robot=1))[1]
    ratio = _mask(every, ROBOT_RGB, 0.85).sum() / _mask(one, ROBOT_RGB, 0.85).sum()
    assert 2.7 < ratio < 3.3  # three bodies against one, at the same scale
    with pytest.raises(ValueError, match=r"robot = 3: must be an integer in \[0, 2\]"):
        animate(npz, tmp_path / "bad.gif", robot=3)


def test_kinematic_result_is_drawn_at_nominal_size(tmp_path: Path) -> None:
    res = nh.simulate(
        nh.KinematicPlatform(), nh.controllers.VelocityGain(), nh.references.Circle(),
        q0=(-1.0, -1.0, 0.0), t_final=1.0, dt=0.05,
    )  # fmt: skip
    data = load_animation_data(res)
    assert data.nominal_size and data.wheel_radius[0] == data.half_track[0] / 2
    assert animate(res, tmp_path / "k.gif", fps=5, dpi=40).stat().st_size > 0


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda d: d / "missing.npz", "no such file"),
        (
            lambda d: (d / "t.npz").write_text("not numpy") and d / "t.npz",
            r"t\.npz: not a result\.npz \(not a NumPy \.npz archive\)$",
        ),
        (
            lambda d: (d / "z.npz").write_bytes(b"PK\x03\x04junk") and d / "z.npz",
            r"z\.npz: not a result\.npz \(not a NumPy \.npz archive\)$",
        ),
        (
            lambda d: np.savez(d / "p.npz", t=np.arange(3.0), q=np.zeros((3, 3))) or d / "p.npz",
            r"missing array\(s\) q_r, e",
        ),
        (
            lambda d: (
                np.savez(
                    d / "s.npz",
                    t=np.arange(3.0),
                    q=np.zeros((4, 3)),
                    q_r=np.zeros((3, 3)),
                    e=np.zeros((3, 3)),
                )
                or d / "s.npz"
            ),
            r"q has shape \(4, 3\)",
        ),
    ],
)
def test_bad_result_is_one_value_error_and_nothing_written(
    tmp_path: Path, make: object, match: str
) -> None:
    src = make(tmp_path)  # type: ignore[operator]
    before = set(tmp_path.iterdir())
    with pytest.raises(ValueError, match=match):
        animate(src, tmp_path / "x.gif")
    assert set(tmp_path.iterdir()) == before


def test_bad_options(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    npz = _synthetic(tmp_path / "r.npz", np.linspace(0, 1, 3))
    for fps in (0, -1, float("nan"), 1e6):
        with pytest.raises(ValueError, match="fps = "):
            animate(npz, tmp_path / "x.gif", fps=fps)
    with pytest.raises(ValueError, match=r"unknown animation format '\.avi'"):
        animate(npz, tmp_path / "x.avi")
    with pytest.raises(ValueError, match="engine = 'blender'"):
        animate(npz, tmp_path / "x.gif", engine="blender")
    with pytest.raises(ValueError, match=r"trail = 'long': must be finite and > 0 \(s\)"):
        animate(npz, tmp_path / "x.gif", trail="long")
    with pytest.raises(ValueError, match=r"dpi = 5: must be in \[10, 600\]"):
        animate(npz, tmp_path / "x.gif", dpi=5)
    with pytest.raises(ValueError, match="robot and trail apply to engine = 'matplotlib' only"):
        animate(npz, tmp_path / "x.mp4", engine="mujoco", robot=0)
    monkeypatch.setattr(anim.shutil, "which", lambda name: None)
    with pytest.raises(ValueError, match=r"\.mp4 needs ffmpeg on PATH.*or write a \.gif"):
        animate(npz, tmp_path / "x.mp4")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]


def test_mujoco_engine_without_its_renderer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    npz = _synthetic(tmp_path / "r.npz", np.linspace(0, 1, 3))
    monkeypatch.setitem(sys.modules, "nonholo.engines.mujoco_render", None)  # import fails
    with pytest.raises(ImportError, match="the mujoco engine renderer is not available"):
        animate(npz, tmp_path / "x.mp4", engine="mujoco")
    assert main(["animate", str(npz), "--out", str(tmp_path / "x.mp4"), "--engine", "mujoco"]) == 2


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not on PATH")
def test_mp4_through_ffmpeg(tmp_path: Path) -> None:
    npz = _synthetic(tmp_path / "r.npz", np.linspace(-1, 1, 21))
    out = animate(npz, tmp_path / "run.mp4", fps=10, dpi=50)
    assert out.read_bytes()[4:8] == b"ftyp"  # an MP4 container
    if shutil.which("ffprobe"):
        probe = subprocess.run(
            ["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
             "-show_entries", "stream=nb_read_frames", "-of", "csv=p=0", str(out)],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        assert int(probe.stdout.strip()) == 11  # 1 s at 10 fps, both ends


@pytest.mark.slow
def test_cli_animate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    npz = _synthetic(tmp_path / "r.npz", np.linspace(0, 1, 6))
    out = tmp_path / "sub" / "run.gif"
    assert main(["animate", str(npz), "--out", str(out), "--fps", "5", "--dpi", "40"]) == 0
    assert out.stat().st_size > 0 and "wrote" in capsys.readouterr().out
    # the folder a run was saved to stands for its result.npz
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "result.npz").write_bytes(npz.read_bytes())
    assert main(["animate", str(folder), "--out", str(tmp_path / "f.gif"), "--fps", "5"]) == 0
    assert (tmp_path / "f.gif").stat().st_size > 0
    capsys.readouterr()
    for argv, message in (
        (["--fps", "0"], "--fps = 0.0: must be finite, > 0"),
        (["--robot", "2"], "--robot = 2: must be an integer in [0, 0]"),
        ([], "no such file"),
    ):
        src = str(npz) if argv else str(tmp_path / "nope.npz")
        target = tmp_path / "bad.gif"
        assert main(["animate", src, "--out", str(target), *argv]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
        assert not target.exists()
    assert main(["animate", str(npz), "--out", str(tmp_path)]) == 2  # a directory
    assert "is a directory" in capsys.readouterr().err
    under_a_file = npz / "x.gif"  # its folder is a file: the message names both
    assert main(["animate", str(npz), "--out", str(under_a_file)]) == 2
    err = capsys.readouterr().err
    assert err == f"nonholo animate: error: --out {under_a_file}: {npz} is not a directory\n"


@pytest.mark.slow
def test_paper_animate_lists_the_animation(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    argv = ["paper", "--out", str(out), "--t-final", "1", "--dt", "0.01", "--animate"]
    assert main(argv) == 0
    with Image.open(out / "animation.gif") as im:
        assert im.n_frames == 31  # 1 s at 30 fps, both ends
    assert "[animation.gif](animation.gif)" in (out / "REPORT.md").read_text()
