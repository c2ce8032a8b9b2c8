"""Animation of a run: the robot moving along its path with the reference cart (top view).

Inputs
    a saved ``result.npz`` (:meth:`nonholo.SimResult.save`) or a :class:`~nonholo.SimResult`.
Output
    a GIF (Pillow) or an MP4 (ffmpeg), written atomically.

What is drawn, for each robot shown: the body (a rectangle around the axle midpoint that
reaches the tracked point ``com_offset`` ahead of it), both wheels (diameter ``2 rho`` at
``+-R`` from the axle midpoint, to scale), the heading (a segment from the tracked point), the
trailing path of the tracked point, and, when the result carries them, the arm (``arm_points``:
mount, joints and end-effector in world coordinates, shape ``([N,] T, n+2, 3)``, drawn in top
view as a polyline with joint markers) and the end-effector ``ee`` against its reference
``ee_ref``. Once: the reference cart's whole path. Per frame also the reference cart, the time
and ``|e| = ||(e1, e2, e3)||`` (e1, e2 in m, e3 in rad, as in the settling-time metric; the
largest over the robots shown for a batch). A kinematic run has no wheel radius or half track:
its robot is drawn at a nominal size (``R`` = 3 % of the scene, ``rho = R / 2``).

Frames are at ``fps`` on the result's time grid (``t0 + k / fps``), each showing the recorded
sample nearest to its time: no interpolation, so every drawn pose is one the simulator
computed. Only what moves is redrawn: the static scene (axes, grid, reference path) is rendered
once and restored for every frame (Agg blitting), then the moving artists (collections over
all robots shown: bodies, wheels, headings, trails, arms) are drawn on top, and the frame's
pixels go straight to the writer. MP4 goes through ``ffmpeg`` (H.264, streamed frame by frame)
when it is on PATH; GIF through Pillow (every frame is held until the file is written, hence
:data:`GIF_MAX_FRAMES`).

Batches: every robot is drawn (the collections make that one artist per kind, whatever N);
``robot=K`` draws robot K alone.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import subprocess
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from nonholo._validation import show
from nonholo.viz.plots import draw_obstacles
from nonholo.viz.style import COLORS, RC

__all__ = [
    "ENGINES",
    "GIF_MAX_FRAMES",
    "SUFFIXES",
    "animate",
    "check_video_target",
    "load_animation_data",
    "open_video_sink",
]

log = logging.getLogger(__name__)

ENGINES = ("matplotlib", "mujoco")
SUFFIXES = (".gif", ".mp4")
#: A GIF holds every frame in memory until it is written: more frames than this need an MP4.
GIF_MAX_FRAMES = 6000

_REQUIRED = ("t", "q", "q_r", "e")
_OPTIONAL = (
    "com_offset", "half_track", "wheel_radius", "arm_points", "ee", "ee_ref", "obstacles",
)  # fmt: skip


@dataclass(frozen=True, eq=False)
class AnimationData:
    """What an animation draws, robot-major: every per-robot array has a leading axis N.

    Attributes
    ----------
    t : ndarray, shape (T,)
    q, q_r, e : ndarray, shape (N, T, 3)
        Poses of the tracked point, of the reference cart's tracked point, tracking errors.
    com_offset, half_track, wheel_radius : ndarray, shape (N,)
        Geometry (m); for a kinematic run the last two are the nominal drawing size.
    arm_points : ndarray or None, shape (N, T, n+2, 3)
    ee, ee_ref : ndarray or None, shape (N, T, >=2)
    nominal_size : bool
        True when the wheels and half track are not the plant's (kinematic run).
    obstacles : ndarray or None, shape (n, 3)
        Circular obstacles ``(x, y, radius)`` of the scenario, drawn as discs.
    """

    t: np.ndarray
    q: np.ndarray
    q_r: np.ndarray
    e: np.ndarray
    com_offset: np.ndarray
    half_track: np.ndarray
    wheel_radius: np.ndarray
    arm_points: np.ndarray | None = None
    ee: np.ndarray | None = None
    ee_ref: np.ndarray | None = None
    nominal_size: bool = False
    obstacles: np.ndarray | None = None


def _per_robot(name: str, a: Any, T: int, tail: tuple[int | None, ...], n: int) -> np.ndarray:
    """``a`` as (n, T, *tail) (or (1, T, *tail) when shared by every robot), shape-checked."""
    a = np.asarray(a, dtype=float)
    want = (T, *tail)

    def fits(shape: tuple[int, ...]) -> bool:
        return len(shape) == len(want) and all(
            w in (None, s) for w, s in zip(want, shape, strict=True)
        )

    if a.ndim == len(want) + 1 and a.shape[0] == n and fits(a.shape[1:]):
        out = a
    elif fits(a.shape):
        out = a[None]
    else:
        spell = ", ".join("k" if w is None else str(w) for w in want)
        raise ValueError(
            f"{name} has shape {a.shape}: expected ({'N, ' if n > 1 else '[N,] '}{spell}) "
            f"with T = {T} samples"
        )
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} contains non-finite values: a run that diverged cannot be drawn")
    return out


def _geometry(name: str, value: Any, n: int) -> np.ndarray | None:
    if value is None:
        return None
    a = np.asarray(value, dtype=float)
    if a.ndim > 1 or (a.ndim == 1 and a.size != n) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {show(a)}: must be one finite number or one per robot ({n})")
    return np.broadcast_to(a, (n,)).copy()


def load_animation_data(result: str | os.PathLike[str] | Any) -> AnimationData:
    """Read what :func:`animate` draws from a ``result.npz`` path or a :class:`~nonholo.SimResult`.

    Raises
    ------
    ValueError
        If the file is missing, is not a NumPy archive, lacks one of ``t, q, q_r, e``, or an
        array has the wrong shape or non-finite values (naming the file and the array).
    """
    if isinstance(result, str | os.PathLike):
        path = Path(result)
        if not path.is_file():
            raise ValueError(f"{path}: no such file")
        try:
            # our own handle: np.load leaks its own when the zip archive is broken
            with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                arrays = {k: np.asarray(z[k]) for k in z.files}
        except Exception as exc:  # zipfile, pickle or format errors all mean the same here
            # numpy reads a file that is no zip archive as a pickle, and refuses it
            bad_zip = isinstance(exc, ValueError | zipfile.BadZipFile)
            what = "not a NumPy .npz archive" if bad_zip else f"{type(exc).__name__}: {exc}"
            raise ValueError(f"{path}: not a result.npz ({what})") from None
        missing = [k for k in _REQUIRED if k not in arrays]
        if missing:
            raise ValueError(
                f"{path}: not a nonholo result.npz (missing array(s) {', '.join(missing)})"
            )
        source = str(path)
    else:
        arrays = {k: getattr(result, k, None) for k in (*_REQUIRED, *_OPTIONAL)}
        if any(arrays[k] is None for k in _REQUIRED):
            raise ValueError(f"result = {type(result).__name__}: must be a SimResult or a path")
        source = "result"
    try:
        return _build(arrays)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _build(arrays: dict[str, Any]) -> AnimationData:
    t = np.asarray(arrays["t"], dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError(f"t has shape {t.shape}: must be finite, 1-D and increasing")
    T = t.size
    q_raw = np.asarray(arrays["q"])
    n = q_raw.shape[0] if q_raw.ndim == 3 else 1
    q = _per_robot("q", q_raw, T, (3,), n)
    q_r = np.broadcast_to(_per_robot("q_r", arrays["q_r"], T, (3,), n), q.shape)
    e = _per_robot("e", arrays["e"], T, (3,), n)
    if e.shape != q.shape:
        raise ValueError(f"e has shape {e.shape}: expected {q.shape} like q")
    d = _geometry("com_offset", arrays.get("com_offset"), n)
    if d is None:
        log.warning("no com_offset in the result (saved by an older nonholo): drawing d = 0")
        d = np.zeros(n)
    half_track = _geometry("half_track", arrays.get("half_track"), n)
    rho = _geometry("wheel_radius", arrays.get("wheel_radius"), n)
    optional = {}
    for name, tail in (("arm_points", (None, 3)), ("ee", (None,)), ("ee_ref", (None,))):
        if arrays.get(name) is not None:
            a = _per_robot(name, arrays[name], T, tail, n)
            if a.shape[0] != n or (name == "arm_points" and a.shape[2] < 2) or a.shape[-1] < 2:
                raise ValueError(f"{name} has shape {a.shape}: does not match q {q.shape}")
            optional[name] = a
    if arrays.get("obstacles") is not None:
        obs = np.asarray(arrays["obstacles"], dtype=float)
        if (
            obs.ndim != 2
            or obs.shape[1] != 3
            or not np.all(np.isfinite(obs))
            or np.any(obs[:, 2] <= 0)
        ):
            raise ValueError(
                f"obstacles has shape {obs.shape}: must be (n, 3) rows (x, y, radius > 0), finite"
            )
        optional["obstacles"] = obs
    nominal = half_track is None or rho is None
    if nominal:
        pts = [q[..., :2].reshape(-1, 2), q_r[..., :2].reshape(-1, 2)]
        extent = float(np.max(np.ptp(np.concatenate(pts), axis=0)))
        size = 0.03 * max(extent, 1.0)
        half_track, rho = np.full(n, size), np.full(n, size / 2)
    return AnimationData(t, q, q_r, e, d, half_track, rho, nominal_size=nominal, **optional)


# ---------------------------------------------------------------------- geometry of a frame
def _to_world(p0: np.ndarray, th: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Body-frame points ``pts`` (N, K, 2) placed at origins ``p0`` (N, 2) with headings (N,)."""
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    x = p0[:, None, 0] + c * pts[..., 0] - s * pts[..., 1]
    y = p0[:, None, 1] + s * pts[..., 0] + c * pts[..., 1]
    return np.stack([x, y], axis=-1)


def _rect(x0: np.ndarray, x1: np.ndarray, y0: np.ndarray, y1: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            np.stack([x0, y0], -1),
            np.stack([x1, y0], -1),
            np.stack([x1, y1], -1),
            np.stack([x0, y1], -1),
        ],
        axis=-2,
    )


@dataclass(frozen=True)
class _Shapes:
    """Body-frame outlines (origin at the axle midpoint, x forward), one per robot."""

    body: np.ndarray  # (N, 4, 2)
    wheels: np.ndarray  # (N, 2, 4, 2): right, left
    heading: np.ndarray  # (N,) length of the heading segment
    cart: np.ndarray  # (4, 2) reference cart triangle around its tracked point

    @classmethod
    def of(cls, data: AnimationData) -> _Shapes:
        R, rho, d = data.half_track, data.wheel_radius, data.com_offset
        b = 0.75 * R
        body = _rect(np.minimum(-b, d), np.maximum(b, d), -b, b)
        w = 0.15 * R
        wheels = np.stack(
            [_rect(-rho, rho, R - w, R + w), _rect(-rho, rho, -R - w, -R + w)], axis=1
        )
        size = float(np.mean(R))
        cart = np.array([[1.0, 0.0], [-0.6, 0.5], [-0.6, -0.5], [1.0, 0.0]]) * size
        return cls(body, wheels, 1.5 * R, cart)

    @property
    def reach(self) -> float:
        """Largest distance from the axle midpoint to any drawn point (m), for the limits."""
        return float(
            max(
                np.max(np.linalg.norm(self.body, axis=-1)),
                np.max(np.linalg.norm(self.wheels, axis=-1)),
            )
        )


def frame_indices(t: np.ndarray, fps: float) -> np.ndarray:
    """Index of the recorded sample nearest to each frame time ``t[0] + k / fps``.

    Frames run up to the last sample (the last frame is within ``1/fps`` of it).
    """
    n = math.floor((t[-1] - t[0]) * fps * (1 + 1e-12)) + 1
    times = t[0] + np.arange(n) / fps
    hi = np.clip(np.searchsorted(t, times), 1, max(t.size - 1, 1))
    lo = hi - 1
    if t.size == 1:
        return np.zeros(n, dtype=int)
    return np.where(np.abs(times - t[lo]) <= np.abs(t[hi] - times), lo, hi)


# ---------------------------------------------------------------------- writers
class _GifSink:
    """Frames to a GIF through Pillow: a palette from the first frame, held until close."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        self.path, self.fps, self.size = path, fps, size
        self.frames: list[Any] = []
        self.palette: Any = None

    def write(self, rgba: memoryview) -> None:
        from PIL import Image

        im = Image.frombuffer("RGBA", self.size, rgba, "raw", "RGBA", 0, 1).convert("RGB")
        if self.palette is None:
            # every moving artist is in the first frame, so its palette covers every colour
            self.palette = im.quantize(colors=255, method=Image.Quantize.MEDIANCUT)
        self.frames.append(im.quantize(palette=self.palette, dither=Image.Dither.NONE))

    def close(self) -> None:
        first, *rest = self.frames
        first.save(
            self.path,
            format="GIF",
            save_all=True,
            append_images=rest,
            duration=max(round(1000 / self.fps), 1),
            loop=0,
        )

    def abort(self) -> None:
        self.frames.clear()


class _FFmpegSink:
    """Frames streamed to ``ffmpeg`` (H.264 in MP4), raw RGBA on its standard input."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int], ffmpeg: str) -> None:
        self.err = tempfile.TemporaryFile()
        cmd = [
            ffmpeg, "-y", "-loglevel", "error",
            "-f", "rawvideo", "-vcodec", "rawvideo", "-pix_fmt", "rgba",
            "-s", f"{size[0]}x{size[1]}", "-framerate", f"{fps:g}", "-i", "pipe:0",
            "-vcodec", "libx264", "-pix_fmt", "yuv420p", "-f", "mp4", str(path),
        ]  # fmt: skip
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=self.err)

    def write(self, rgba: memoryview) -> None:
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(rgba)
        except BrokenPipeError:
            self.close()  # raises with ffmpeg's own message

    def close(self) -> None:
        assert self.proc.stdin is not None
        if not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        code = self.proc.wait()
        self.err.seek(0)
        message = self.err.read().decode(errors="replace").strip()
        self.err.close()
        if code != 0:
            raise RuntimeError(
                f"ffmpeg failed (exit status {code}): {message.splitlines()[-1:] or ''}"
            )

    def abort(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self.err.close()


def check_video_target(out: Path, n_frames: int) -> str | None:
    """Check that ``out`` can take ``n_frames`` frames, before any is drawn.

    Parameters
    ----------
    out : Path
        The video file: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).
    n_frames : int
        Frames it will hold (a GIF holds at most :data:`GIF_MAX_FRAMES`).

    Returns
    -------
    str or None
        The ffmpeg executable for an MP4, None for a GIF.

    Raises
    ------
    ValueError
        For another suffix, an MP4 without ffmpeg on ``PATH``, or too many GIF frames.
    """
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(
            f"out = {show(str(out))}: unknown animation format {show(out.suffix or '(no suffix)')}: "
            "use .gif (Pillow) or .mp4 (ffmpeg)"
        )
    if suffix == ".mp4":
        ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            raise ValueError(
                f"out = {show(str(out))}: writing .mp4 needs ffmpeg on PATH, which was not found: "
                "install ffmpeg (e.g. apt-get install ffmpeg) or write a .gif"
            )
        return ffmpeg
    if n_frames > GIF_MAX_FRAMES:
        raise ValueError(
            f"{n_frames} frames: a GIF holds every frame in memory, at most {GIF_MAX_FRAMES}; "
            "lower fps or write an .mp4 (ffmpeg)"
        )
    return None


def open_video_sink(
    path: Path, fps: float, size: tuple[int, int], ffmpeg: str | None
) -> _GifSink | _FFmpegSink:
    """A writer of RGBA frames to ``path``: streamed to ffmpeg, or collected for a GIF.

    Parameters
    ----------
    path : Path
        The file to write (usually a temporary name, replaced into place after ``close``).
    fps : float
        Frames per second.
    size : (int, int)
        Frame width and height in pixels.
    ffmpeg : str or None
        From :func:`check_video_target`: the ffmpeg executable (MP4), or None (GIF).

    Returns
    -------
    sink
        ``write(rgba)`` takes one frame's ``height x width x 4`` bytes; ``close()`` finishes
        the file (raising ``RuntimeError`` if ffmpeg failed); ``abort()`` gives up.
    """
    return _FFmpegSink(path, fps, size, ffmpeg) if ffmpeg else _GifSink(path, fps, size)


# ---------------------------------------------------------------------- the animation
def _number(name: str, value: Any, lo: float, hi: float, rule: str) -> float:
    """``value`` as a float in (lo, hi], or one ValueError naming it."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and lo < x <= hi):
        raise ValueError(f"{name} = {show(value)}: must be {rule}")
    return x


def animate(
    result: str | os.PathLike[str] | Any,
    out: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    trail: float | None = None,
    dpi: float = 100.0,
    engine: str = "matplotlib",
    robot: int | None = None,
    size: tuple[float, float] = (5.0, 5.0),
) -> Path:
    """Render a run as an animation (top view) and write it atomically to ``out``.

    Parameters
    ----------
    result : path or SimResult
        A ``result.npz`` written by :meth:`nonholo.SimResult.save`, or the result itself.
    out : path
        ``.gif`` (Pillow) or ``.mp4`` (needs ``ffmpeg`` on PATH).
    fps : float
        Frames per second, in (0, 240]; frames sample the run's time grid at ``1 / fps``, so
        the animation plays in real time (a GIF stores frame delays in 1/100 s, so at 30 fps
        it plays 10 % fast: 30 ms a frame).
    trail : float, optional
        Length (s) of the trailing path; None (default) trails the whole path so far.
    dpi : float
        Pixels per inch of the ``size`` figure.
    engine : {"matplotlib", "mujoco"}
        ``"mujoco"`` renders the 3-D robot offscreen through
        ``nonholo.engines.mujoco_render.render_result`` (needs MuJoCo).
    robot : int, optional
        For a batch: draw robot ``robot`` alone; default every robot (the cost of a frame
        grows with the number of robots drawn).
    size : (float, float)
        Figure size (inches).

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ValueError
        For a missing or malformed result, a bad ``fps``, ``trail``, ``dpi`` or ``robot``, an
        unknown suffix, or ``.mp4`` without ffmpeg; nothing is written.
    ImportError
        For ``engine="mujoco"`` when its renderer (or MuJoCo) is not available.

    Examples
    --------
    >>> import nonholo as nh, tempfile, pathlib
    >>> res = nh.simulate(nh.KinematicPlatform(), nh.controllers.VelocityGain(),
    ...                   nh.references.Circle(), q0=(-1.0, -1.0, 0.0), t_final=1.0, dt=0.01)
    >>> out = animate(res, pathlib.Path(tempfile.mkdtemp()) / "run.gif", fps=10)
    >>> out.stat().st_size > 0
    True
    """
    out = Path(out)
    fps = _number("fps", fps, 0.0, 240.0, "finite, > 0 and <= 240")
    if engine not in ENGINES:
        raise ValueError(f"engine = {show(engine)}: must be one of {', '.join(ENGINES)}")
    if trail is not None:
        trail = _number("trail", trail, 0.0, math.inf, "finite and > 0 (s), or None")
    dpi = _number("dpi", dpi, 9.999, 600.0, "in [10, 600]")
    if engine == "mujoco":
        if robot is not None or trail is not None:
            raise ValueError(
                "robot and trail apply to engine = 'matplotlib' only; the mujoco engine takes fps"
            )
        return _animate_mujoco(result, out, fps)
    data = load_animation_data(result)
    idx = frame_indices(data.t, fps)
    ffmpeg = check_video_target(out, idx.size)
    n = data.q.shape[0]
    if robot is not None:
        if isinstance(robot, bool) or not isinstance(robot, int | np.integer) or not 0 <= robot < n:
            raise ValueError(f"robot = {show(robot)}: must be an integer in [0, {n - 1}]")
        data = _select(data, int(robot))
    from nonholo.rundir import replacing

    with replacing(out) as tmp:  # a temporary name beside out, os.replace'd into place
        _render(data, idx, fps, trail, dpi, size, tmp, ffmpeg)
    return out


def _select(data: AnimationData, k: int) -> AnimationData:
    def pick(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None else a[k : k + 1]

    return AnimationData(
        data.t, pick(data.q), pick(data.q_r), pick(data.e), pick(data.com_offset),
        pick(data.half_track), pick(data.wheel_radius), pick(data.arm_points), pick(data.ee),
        pick(data.ee_ref), data.nominal_size,
    )  # fmt: skip


def _animate_mujoco(result: Any, out: Path, fps: float) -> Path:
    try:
        from nonholo.engines.mujoco_render import render_result
    except ImportError as exc:
        raise ImportError(
            f"the mujoco engine renderer is not available: {exc} "
            "(it needs MuJoCo: pip install 'nonholo[mujoco]'; or use engine='matplotlib')"
        ) from None
    if isinstance(result, str | os.PathLike):
        return Path(render_result(result, out, fps=fps))
    with tempfile.TemporaryDirectory() as tmpdir:
        path = result.save(tmpdir)["npz"]
        return Path(render_result(path, out, fps=fps))


def _limits(data: AnimationData, reach: float) -> tuple[float, float, float, float]:
    pts = [data.q[..., :2].reshape(-1, 2), data.q_r[..., :2].reshape(-1, 2)]
    for a in (data.arm_points, data.ee, data.ee_ref):
        if a is not None:
            pts.append(a[..., :2].reshape(-1, 2))
    if data.obstacles is not None:  # each disc's bounding box
        o = data.obstacles
        pts += [o[:, :2] - o[:, 2:], o[:, :2] + o[:, 2:]]
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0) - 1.1 * reach, allp.max(axis=0) + 1.1 * reach
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2  # square: equal aspect fills it
    return centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half


def _render(
    data: AnimationData,
    idx: np.ndarray,
    fps: float,
    trail: float | None,
    dpi: float,
    size: tuple[float, float],
    path: Path,
    ffmpeg: str | None,
) -> None:
    shapes = _Shapes.of(data)
    n = data.q.shape[0]
    t, q, q_r = data.t, data.q, data.q_r
    d = data.com_offset
    # trails through the samples nearest to a grid 4x finer than the frames
    fine = np.unique(frame_indices(t, 4 * fps))
    with mpl.rc_context(RC):
        # H.264 needs even pixel sizes: round the figure to them
        w_px, h_px = (2 * max(round(s * dpi / 2), 8) for s in size)
        fig = Figure(figsize=(w_px / dpi, h_px / dpi), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.11, 0.09, 0.85, 0.84))
        x0, x1, y0, y1 = _limits(data, shapes.reach)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        title = "nonholo run" + (f", {n} robots" if n > 1 else "")
        if data.nominal_size:
            title += " (kinematic: robot at nominal size)"
        ax.set_title(title)
        # static: the reference path, once
        ax.plot(q_r[0, :, 0], q_r[0, :, 1], "--", color=COLORS["reference"], lw=0.9, alpha=0.7)
        if data.ee_ref is not None:
            ax.plot(data.ee_ref[0, :, 0], data.ee_ref[0, :, 1], ":", color="#2ca02c", lw=0.9)
        draw_obstacles(ax, data.obstacles)
        robot_c = COLORS["robot"]
        lw = 0.6 if n > 1 else 1.2
        moving: list[Any] = [
            LineCollection([], colors=robot_c, linewidths=lw, alpha=0.8),  # trails
            PolyCollection([], facecolors="0.15", edgecolors="none", alpha=0.75),  # wheels
            PolyCollection([], facecolors=robot_c, edgecolors="k", linewidths=0.5, alpha=0.85),
            LineCollection([], colors="#d62728", linewidths=1.4),  # headings
            # the reference cart on top: once tracked, the robot covers it
            PolyCollection([], facecolors="none", edgecolors="k", linewidths=1.0),
        ]
        for a in moving:
            ax.add_collection(a)
        trails, wheels, bodies, headings, cart = moving
        arm = joints = ee_mark = ee_ref_mark = None
        if data.arm_points is not None:
            arm = LineCollection([], colors="#ff7f0e", linewidths=2.0)
            ax.add_collection(arm)
            (joints,) = ax.plot([], [], "o", color="k", ms=3.5, ls="none")
            moving += [arm, joints]
        if data.ee is not None:
            (ee_mark,) = ax.plot([], [], "o", color="#2ca02c", ms=5, ls="none")
            moving.append(ee_mark)
        if data.ee_ref is not None:
            (ee_ref_mark,) = ax.plot([], [], "x", color="#2ca02c", ms=6, ls="none")
            moving.append(ee_ref_mark)
        label = ax.text(
            0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left", fontsize=9,
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"},
        )  # fmt: skip
        moving.append(label)
        for a in moving:
            a.set_animated(True)
        canvas.draw()  # the static scene, once
        background = canvas.copy_from_bbox(fig.bbox)
        w, h = canvas.get_width_height()
        sink = open_video_sink(path, fps, (w, h), ffmpeg)
        e_norm = np.linalg.norm(data.e, axis=-1).max(axis=0)  # (T,)
        try:
            for i in idx:
                th = q[:, i, 2]
                p0 = q[:, i, :2] - d[:, None] * np.stack([np.cos(th), np.sin(th)], -1)
                bodies.set_verts(_to_world(p0, th, shapes.body))
                wh = _to_world(p0, th, shapes.wheels.reshape(n, 8, 2)).reshape(n * 2, 4, 2)
                wheels.set_verts(wh)
                tip = q[:, i, :2] + shapes.heading[:, None] * np.stack([np.cos(th), np.sin(th)], -1)
                headings.set_segments(np.stack([q[:, i, :2], tip], axis=1))
                cart.set_verts(_to_world(q_r[:1, i, :2], q_r[:1, i, 2], shapes.cart[None]))
                keep = fine[(fine < i) & ((t[fine] >= t[i] - trail) if trail else True)]
                sel = np.append(keep, i)
                trails.set_segments(list(q[:, sel, :2]))
                if arm is not None and joints is not None:
                    pts = data.arm_points[:, i, :, :2]
                    arm.set_segments(list(pts))
                    joints.set_data(pts[..., 0].ravel(), pts[..., 1].ravel())
                if ee_mark is not None:
                    ee_mark.set_data(data.ee[:, i, 0], data.ee[:, i, 1])
                if ee_ref_mark is not None:
                    ee_ref_mark.set_data(data.ee_ref[:, i, 0], data.ee_ref[:, i, 1])
                label.set_text(f"t = {t[i]:6.2f} s\n{'max ' if n > 1 else ''}|e| = {e_norm[i]:.3g}")
                canvas.restore_region(background)
                for a in moving:
                    ax.draw_artist(a)
                sink.write(canvas.buffer_rgba())
            sink.close()
        except BaseException:
            sink.abort()
            raise
