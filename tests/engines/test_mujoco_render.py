"""3-D replay of saved runs: the video written, and the message when no GL library exists."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from testdeps import require

require("mujoco")  # before the engine's modules: they need it

import nonholo as nh  # noqa: E402
from nonholo.engines import mujoco_render  # noqa: E402
from nonholo.engines.mujoco_render import (  # noqa: E402
    BACKENDS,
    RenderUnavailableError,
    render_result,
)

PARAMS = nh.PlatformParams(
    mass=10.0, inertia=5.0, com_offset=0.1, wheel_radius=0.2, half_track=0.25
)
GL_ABSENT = all(mujoco_render._find_library(lib) is None for _, lib, _ in BACKENDS)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory) -> Path:
    plant = nh.Platform(PARAMS)
    ctrl = nh.controllers.Backstepping(nh.controllers.VelocityGain(), model=plant, k4=5.0)
    ref = nh.references.Circle(v=0.5, omega=0.5)
    res = nh.simulate(
        plant, ctrl, ref, (-0.1, -0.1, 0.0), (0.5, 0.5), t_final=1.0, dt=1e-2, fast=False
    )
    out = tmp_path_factory.mktemp("run")
    res.save(out)
    return out / "result.npz"


@pytest.mark.slow
@pytest.mark.skipif(GL_ABSENT, reason="neither libEGL nor libOSMesa is installed")
def test_render_writes_a_gif_without_ffmpeg(saved_run, tmp_path, monkeypatch):
    from PIL import Image

    monkeypatch.setattr(mujoco_render.shutil, "which", lambda name: None)
    out = render_result(saved_run, tmp_path / "replay", fps=5, width=96, height=64)
    assert out == tmp_path / "replay.gif"
    assert [p.name for p in tmp_path.iterdir()] == ["replay.gif"]  # no temporary files
    with Image.open(out) as gif:
        assert gif.n_frames == 6  # t = 0, 0.2, ..., 1.0 s
        assert gif.size == (96, 64)
        first = np.asarray(gif.convert("RGB"), dtype=float)
    assert first.std() > 5.0  # a drawn scene, not a blank frame


@pytest.mark.skipif(GL_ABSENT, reason="neither libEGL nor libOSMesa is installed")
def test_render_writes_an_mp4_with_ffmpeg(saved_run, tmp_path):
    if mujoco_render.shutil.which("ffmpeg") is None:
        pytest.skip("ffmpeg is not on PATH")
    out = render_result(saved_run, tmp_path / "replay.mp4", fps=5, width=96, height=64)
    assert out == tmp_path / "replay.mp4"
    assert out.read_bytes()[4:8] == b"ftyp"  # an ISO media file


def test_mp4_without_ffmpeg_is_refused_before_rendering(saved_run, tmp_path, monkeypatch):
    monkeypatch.setattr(mujoco_render.shutil, "which", lambda name: None)
    monkeypatch.setattr(mujoco_render, "gl_backend", lambda: pytest.fail("rendered"))
    with pytest.raises(ValueError, match=r"writing \.mp4 needs ffmpeg on PATH"):
        render_result(saved_run, tmp_path / "x.mp4")
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.skipif(GL_ABSENT, reason="neither libEGL nor libOSMesa is installed")
def test_cli_animate_mujoco_writes_the_gif_asked_for(saved_run, tmp_path, capsys):
    # The CLI passes --fps as a float and may ask for a GIF while ffmpeg is on PATH.
    from PIL import Image

    from nonholo.cli import main

    out = tmp_path / "replay.gif"
    argv = ["animate", str(saved_run), "--out", str(out), "--engine", "mujoco", "--fps", "2.5"]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert [p.name for p in tmp_path.iterdir()] == ["replay.gif"]
    with Image.open(out) as gif:
        assert gif.n_frames == 3  # t = 0, 0.4, 0.8 s of a 1 s run


def test_missing_gl_libraries_name_what_to_install(saved_run, tmp_path, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(mujoco_render, "_find_library", lambda name: None)
    with pytest.raises(RenderUnavailableError) as exc:
        render_result(saved_run, tmp_path / "replay")
    message = str(exc.value)
    for text in (
        "libEGL",
        "MUJOCO_GL=egl",
        "libegl1",
        "libOSMesa",
        "MUJOCO_GL=osmesa",
        "libosmesa6",
    ):
        assert text in message
    assert not list(tmp_path.iterdir())


def test_render_refuses_bad_input(saved_run, tmp_path):
    with pytest.raises(ValueError, match="width x height = 95 x 64: both must be even"):
        render_result(saved_run, tmp_path / "x", width=95, height=64)
    for fps in (0, -1.0, float("nan"), 241):
        with pytest.raises(ValueError, match=r"fps = .*: must be a number in \(0, 240\]"):
            render_result(saved_run, tmp_path / "x", fps=fps)
    with pytest.raises(ValueError, match=r"unknown animation format '\.avi'"):
        render_result(saved_run, tmp_path / "x.avi")
    kin = nh.simulate(
        nh.KinematicPlatform(0.0), nh.controllers.VelocityGain(), nh.references.Circle(),
        (0.0, 0.0, 0.0), t_final=0.1, dt=1e-2, fast=False,
    )  # fmt: skip
    kin.save(tmp_path / "kin")
    with pytest.raises(ValueError, match="no platform parameters saved"):
        render_result(tmp_path / "kin" / "result.npz", tmp_path / "x")
    (tmp_path / "t.npz").write_text("not numpy")  # numpy takes it for a pickle
    (tmp_path / "z.npz").write_bytes(b"PK\x03\x04junk")  # a broken zip archive
    for name in ("t.npz", "z.npz"):
        with pytest.raises(ValueError, match=r"not a result\.npz \(not a NumPy \.npz archive\)"):
            render_result(tmp_path / name, tmp_path / "x")
    assert not (tmp_path / "x.gif").exists() and not (tmp_path / "x.mp4").exists()
