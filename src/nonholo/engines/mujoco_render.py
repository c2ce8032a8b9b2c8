"""3-D replay of a saved run in the MuJoCo scene, rendered offscreen.

:func:`render_result` reads a ``result.npz`` (poses over time and the platform parameters
that :meth:`nonholo.SimResult.save` stores), builds the same MJCF as
:mod:`nonholo.engines.mujoco`, poses the robot kinematically at each frame (no dynamics: the
chassis at the recorded pose, the wheels turned by the integral of their rolling speeds
``(v +- R w) / rho``), renders with a camera that follows the robot, and writes an MP4
through ``ffmpeg`` when it is on ``PATH``, else a GIF through Pillow. A mobile manipulator's
``result.npz`` (:meth:`nonholo.SimResult.save`: ``joints`` and the saved
``arm`` definition) is replayed with its arm, from
:func:`nonholo.engines.mujoco_arm.manipulator_mjcf`, at the recorded joint angles.

Offscreen OpenGL needs EGL (``MUJOCO_GL=egl``; Debian package ``libegl1``, plus a Mesa or GPU
driver) or OSMesa (``MUJOCO_GL=osmesa``; ``libosmesa6``). Without ``MUJOCO_GL`` the first one
whose library is found is used. PyOpenGL binds one platform per process, so the choice is
made before the first frame and kept. When neither works, :class:`RenderUnavailableError`
says what is missing.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from nonholo._validation import show
from nonholo.models.params import PlatformParams

__all__ = ["BACKENDS", "RenderUnavailableError", "gl_backend", "render_result"]

#: Offscreen backends in the order tried: (MUJOCO_GL name, library, Debian package).
BACKENDS = (("egl", "EGL", "libegl1"), ("osmesa", "OSMesa", "libosmesa6"))


class RenderUnavailableError(RuntimeError):
    """No offscreen OpenGL backend could be loaded (the message names what is missing)."""


def _find_library(name: str) -> str | None:
    return ctypes.util.find_library(name)


def _missing_message(tried: list[str]) -> str:
    wanted = " or ".join(
        f"lib{lib} (MUJOCO_GL={gl}; Debian: apt-get install {pkg})" for gl, lib, pkg in BACKENDS
    )
    return "3-D rendering needs an offscreen OpenGL library: " + wanted + "; " + "; ".join(tried)


def gl_backend() -> str:
    """The offscreen backend to use: ``MUJOCO_GL`` if set, else the first library found.

    Raises
    ------
    RenderUnavailableError
        If ``MUJOCO_GL`` names no offscreen backend, or no backend library is installed.
    """
    names = [b[0] for b in BACKENDS]
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen:
        if chosen not in names:
            raise RenderUnavailableError(
                f"MUJOCO_GL = {show(chosen)}: offscreen rendering needs 'egl' or 'osmesa'"
            )
        return chosen
    tried = []
    for gl, lib, _pkg in BACKENDS:
        if _find_library(lib) is not None:
            return gl
        tried.append(f"lib{lib} not found")
    raise RenderUnavailableError(_missing_message(tried))


def _gl_context(backend: str, width: int, height: int) -> Any:
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
        ctx = GLContext(width, height)
        ctx.make_current()
    except Exception as exc:  # ImportError, OSError, RuntimeError from the GL stack
        raise RenderUnavailableError(
            _missing_message([f"MUJOCO_GL={backend} failed: {type(exc).__name__}: {exc}"])
        ) from exc
    return ctx


def _npz_problem(exc: BaseException) -> str:
    """What is wrong with a file ``np.load`` refused, in words a user can act on."""
    if isinstance(exc, ValueError | zipfile.BadZipFile):
        return "not a NumPy .npz archive"
    return f"{type(exc).__name__}: {exc}"


def _load(result_path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[str, Any]]:
    try:
        # our own handle: np.load leaks its own when the zip archive is broken
        with open(result_path, "rb") as fh, np.load(fh, allow_pickle=False) as npz:
            files = set(npz.files)
            if not {"t", "q"} <= files:
                raise ValueError(f"{result_path}: not a nonholo result.npz (needs t and q)")
            t, q = np.asarray(npz["t"], float), np.asarray(npz["q"], float)
            V = np.asarray(npz["V"], float) if "V" in files else None
            platform = str(npz["platform"]) if "platform" in files else None
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith(f"{result_path}:"):
            raise
        # numpy reads a file that is no zip archive as a pickle, and refuses it
        raise ValueError(f"{result_path}: not a result.npz ({_npz_problem(exc)})") from None
    if q.ndim != 2:
        raise ValueError(
            f"{result_path}: q has shape {q.shape}; the 3-D replay draws one robot, (T, 3)"
        )
    if platform is None:
        raise ValueError(
            f"{result_path}: no platform parameters saved (a kinematic run, or a file from "
            "an older nonholo); only torque-loop runs can be replayed in 3-D"
        )
    return t, q, V, json.loads(platform)


def _load_arm(result_path: Path) -> tuple[np.ndarray, str] | None:
    """The recorded joint angles (T, n) and the arm definition, if the run has an arm."""
    with np.load(result_path, allow_pickle=False) as npz:
        if "joints" not in npz.files:
            return None
        if "arm" not in npz.files:
            raise ValueError(
                f"{result_path}: a manipulator run without its arm definition (a file from an "
                "older nonholo); re-run it to replay it in 3-D"
            )
        return np.asarray(npz["joints"], float), str(npz["arm"])


def _frames_at(t: np.ndarray, fps: float) -> np.ndarray:
    n = int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1
    return t[0] + np.arange(n) / fps


def render_result(
    result_path: Path, out: Path, *, fps: float = 30, width: int = 640, height: int = 480
) -> Path:
    """Replay a saved ``result.npz`` in the 3-D MuJoCo scene and write a video.

    Parameters
    ----------
    result_path : Path
        A ``result.npz`` written by :meth:`nonholo.SimResult.save` for one robot on a
        :class:`~nonholo.models.Platform` (analytic or MuJoCo run).
    out : Path
        Output file: ``.gif`` (Pillow) or ``.mp4`` (needs ffmpeg on ``PATH``); without a
        suffix, ``.mp4`` when ffmpeg is on ``PATH``, else ``.gif``.
    fps : float
        Frames per second of the video (and of the replay: one frame every ``1/fps`` s of
        simulated time, poses interpolated linearly).
    width, height : int
        Frame size in pixels (even numbers, at most 1920 x 1080).

    Returns
    -------
    Path
        The file written (atomically).

    Raises
    ------
    ValueError
        For a bad size or rate, an ``out`` suffix other than ``.gif``/``.mp4`` (or ``.mp4``
        without ffmpeg), or a file that is not a one-robot torque-loop result.
    RenderUnavailableError
        If no offscreen OpenGL backend can be loaded (naming the libraries and packages).
    """
    if (
        isinstance(fps, bool)
        or not isinstance(fps, int | float | np.integer | np.floating)
        or not 0 < fps <= 240
    ):
        raise ValueError(f"fps = {show(fps)}: must be a number in (0, 240]")
    fps = float(fps)
    for name, value, hi in (("width", width, 1920), ("height", height, 1080)):
        if (
            isinstance(value, bool)
            or not isinstance(value, int | np.integer)
            or not 0 < value <= hi
        ):
            raise ValueError(f"{name} = {show(value)}: must be a whole number in 1..{hi}")
    if width % 2 or height % 2:
        raise ValueError(f"width x height = {width} x {height}: both must be even (video codecs)")
    from nonholo.viz.animate import check_video_target, open_video_sink

    out = _video_target(Path(out))
    result_path = Path(result_path)
    t, q, V, platform = _load(result_path)
    model_name = platform.pop("model")
    params = PlatformParams(**platform)
    frames_t = _frames_at(t, fps)
    ffmpeg = check_video_target(out, frames_t.size)  # before any frame is rendered
    backend = gl_backend()

    import mujoco

    from nonholo.engines.mujoco import platform_mjcf

    saved_arm = _load_arm(result_path)
    arm_qpos = arm_angles = None
    if saved_arm is None:
        m = mujoco.MjModel.from_xml_string(platform_mjcf(params, model=model_name))
    else:
        from nonholo.engines.mujoco_arm import manipulator_from_definition, manipulator_mjcf

        mm = manipulator_from_definition({"model": model_name, **platform}, saved_arm[1])
        m = mujoco.MjModel.from_xml_string(manipulator_mjcf(mm))
        arm_qpos = [
            m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"arm_{i + 1}")]
            for i in range(mm.n_joints)
        ]
        joints = saved_arm[0]
        arm_angles = np.stack(
            [np.interp(frames_t, t, joints[:, i]) for i in range(mm.n_joints)], axis=-1
        )
    data = mujoco.MjData(m)
    theta = np.interp(frames_t, t, q[:, 2])
    x, y = np.interp(frames_t, t, q[:, 0]), np.interp(frames_t, t, q[:, 1])
    d, rho, R = float(params.com_offset), float(params.wheel_radius), float(params.half_track)
    wheel = np.zeros((frames_t.size, 2))
    if V is not None:
        speeds = np.stack([V[:, 0] + R * V[:, 1], V[:, 0] - R * V[:, 1]], axis=-1) / rho
        angle = np.concatenate(
            [np.zeros((1, 2)), np.cumsum(0.5 * (speeds[1:] + speeds[:-1]) * np.diff(t)[:, None], 0)]
        )
        wheel = np.stack([np.interp(frames_t, t, angle[:, i]) for i in range(2)], axis=-1)
    hinge = [
        m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
        for n in ("wheel_right", "wheel_left")
    ]

    from nonholo.rundir import replacing

    ctx = _gl_context(backend, width, height)
    sink = None
    try:
        with replacing(out) as tmp:  # a temporary name beside out, os.replace'd in
            scene = mujoco.MjvScene(m, maxgeom=1000)
            con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.distance = 6.0 * max(rho, R)
            if saved_arm is not None:  # far enough back to keep the arm in view
                cam.distance = max(cam.distance, 2.5 * (mm.arm.reach + max(rho, R)))
            cam.elevation = -25.0
            cam.azimuth = 135.0
            opt = mujoco.MjvOption()
            rect = mujoco.MjrRect(0, 0, width, height)
            rgb = np.empty((height, width, 3), dtype=np.uint8)
            rgba = np.full((height, width, 4), 255, dtype=np.uint8)
            sink = open_video_sink(tmp, fps, (width, height), ffmpeg)
            for k in range(frames_t.size):
                th = theta[k]
                data.qpos[:3] = [x[k] - d * np.cos(th), y[k] - d * np.sin(th), rho]
                data.qpos[3:7] = [np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)]
                data.qpos[hinge[0]], data.qpos[hinge[1]] = wheel[k]
                if arm_angles is not None:
                    data.qpos[arm_qpos] = arm_angles[k]
                mujoco.mj_kinematics(m, data)
                cam.lookat[:] = [data.qpos[0], data.qpos[1], 0.5 * rho]
                mujoco.mjv_updateScene(m, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
                mujoco.mjr_render(rect, scene, con)
                mujoco.mjr_readPixels(rgb, None, rect, con)
                rgba[..., :3] = rgb[::-1]  # OpenGL's rows run bottom to top
                sink.write(memoryview(rgba).cast("B"))  # streamed: no frame list is kept
            con.free()
            sink.close()
    except BaseException:
        if sink is not None:
            sink.abort()
        raise
    finally:
        ctx.free()
    return out


def _video_target(out: Path) -> Path:
    """``out`` as asked, or, without a suffix, ``.mp4`` when ffmpeg is on ``PATH``, else ``.gif``.

    The suffix is checked by :func:`nonholo.viz.animate.check_video_target`.
    """
    if out.suffix == "":
        return out.with_suffix(".mp4" if shutil.which("ffmpeg") else ".gif")
    return out
