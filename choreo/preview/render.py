"""``choreo preview``: a video (or one still) of a robot dancing, rendered headless.

By default the video shows what the physics does: the dance is played in MuJoCo exactly as
:class:`choreo.motion.simulation.Simulator` plays it (so a fall shows as a fall, marked at t_f), and the
recorded poses are rendered off-screen. ``kinematic=True`` poses the model frame by frame instead.
Without a dance, the robot turns in its stand pose.
"""

from __future__ import annotations

import io
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from PIL import Image

from choreo.errors import ChoreoError
from choreo.export.base import find_song
from choreo.fileio import check_output_path, write_bytes_atomic
from choreo.motion.trajectory import Trajectory
from choreo.preview import camera as cameras
from choreo.preview import gl
from choreo.preview.human import SkeletonPanel, load_human
from choreo.preview.look import DEFAULT_QUALITY, apply_flags, quality, render_model, visual_faces
from choreo.preview.motion import kinematic_poses, physics_poses, pose_sequence
from choreo.preview.overlay import Overlay
from choreo.preview.video import BackgroundWriter, VideoEncoder, check_audio
from choreo.robot.model import Robot

TURNTABLE_S = 6.0
"""Length (s) of the stand-pose turntable shown when no dance is given (one full turn)."""
MAX_SIZE = (3840, 2160)
HEAVY_MESH_FACES = 150_000
"""Visual triangles above which Mesa's software renderer falls well below real time (docs/performance.md)."""
START_KEYS = ("audio_start_s", "song_start_s", "start_s")
"""Dance metadata keys that may give the song time (s) of the dance's first frame."""
MEMORY_CAP_BYTES = 2 << 30
"""Most memory a video preview may plan to hold (2 GiB). Frames are streamed, not kept: what grows
with the video is a few numbers per frame (poses, camera path), about 1 kB for NAO, beside a fixed set
of frame buffers. The longest dance choreo plays (61 min) at 120 fps in 4K needs about 0.65 GiB, so only
a request past the dance caps comes near the cap."""
MEMORY_AVAILABLE_FRACTION = 0.5
"""A preview also plans to hold at most this fraction of the memory the system has available."""
FRAME_BUFFERS = 8
"""Frame-sized buffers (4 bytes a pixel) a video holds at once: the writer thread's 3, the human panel's
view, the GL read-back, the YUV conversion and the overlay layers (rounded up)."""

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class PreviewOptions:
    """What to render. ``size`` in pixels (even numbers), ``fps`` frames per second."""

    width: int = 1280
    height: int = 720
    fps: float = 30.0
    camera: str = "track"
    kinematic: bool = False
    quality: str = DEFAULT_QUALITY
    audio: Path | None = None
    human: Path | None = None

    def check(self) -> None:
        if not (64 <= self.width <= MAX_SIZE[0] and 64 <= self.height <= MAX_SIZE[1]):
            raise ChoreoError(f"size {self.width}x{self.height} is out of range; "
                              f"use 64x64 to {MAX_SIZE[0]}x{MAX_SIZE[1]}")
        if self.width % 2 or self.height % 2:
            raise ChoreoError(f"size {self.width}x{self.height}: width and height must be even (H.264 needs it)")
        if not 1.0 <= self.fps <= 120.0:
            raise ChoreoError(f"fps {self.fps:g} is out of range; use 1 to 120")
        if self.camera not in cameras.CAMERAS:
            raise ChoreoError(f"unknown camera {self.camera!r}; use one of {', '.join(cameras.CAMERAS)}")
        quality(self.quality)


@dataclass
class PreviewResult:
    """What was written: ``output`` path, ``frames`` at ``fps`` covering ``duration_s``; ``render_s`` wall time."""

    output: str
    kind: str  # "video" or "png"
    frames: int
    fps: float
    duration_s: float
    render_s: float
    total_s: float
    width: int
    height: int
    robot: str
    mode: str  # "physics", "kinematic" or "stand"
    camera: str
    quality: str
    gl_backend: str
    audio: str | None = None
    beats: int = 0
    fall_time_s: float | None = None
    fall_reason: str | None = None
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        for key in ("duration_s", "render_s", "total_s"):
            out[key] = round(out[key], 3)
        out["speed_x_realtime"] = round(self.duration_s / self.render_s, 2) if self.render_s > 0 else None
        return out


@dataclass
class _Plan:
    """Everything decided before the first frame."""

    times: np.ndarray  # (N,) s
    qpos: np.ndarray  # (N, nq)
    mode: str
    camera: str
    duration_s: float
    audio: Path | None = None  # the song muxed into the video
    song: Path | None = None  # the dance's song (named in the overlay)
    audio_start_s: float = 0.0
    beat_times: np.ndarray | None = None
    fall_time_s: float | None = None
    fall_reason: str | None = None
    human: SkeletonPanel | None = None
    warnings: list[str] = field(default_factory=list)


def render_video(robot: Robot, trajectory: Trajectory | None, output: Path, options: PreviewOptions = PreviewOptions(),
                 force: bool = False, progress: Progress | None = None) -> PreviewResult:
    """Render ``trajectory`` on ``robot`` (None: the stand-pose turntable) to an MP4 at ``output``."""
    started = time.perf_counter()
    options.check()
    output = check_output_path(Path(output), force)
    if output.suffix.lower() != ".mp4":
        raise ChoreoError(f"{output}: the video is written as MP4; give an output name ending in .mp4")
    backend = gl.select_backend()  # no headless GL: fail before simulating
    n = _frame_count(trajectory, options.fps)
    check_memory(robot, n, options)  # before anything proportional to the frames is allocated
    plan = _plan(robot, trajectory, np.arange(n) / options.fps, options)
    loop_start = time.perf_counter()
    with _FrameMaker(robot, plan, options) as maker, VideoEncoder(
        output, options.width, options.height, options.fps, n, audio=plan.audio, audio_start_s=plan.audio_start_s,
        bottom_up=not maker.top_down, channels=maker.channels, force=force,
    ) as encoder:
        _render_frames(maker, encoder, n, progress)
    finished = time.perf_counter()
    return _result(robot, plan, options, output, "video", n, finished - loop_start, finished - started, backend)


def _render_frames(maker: _FrameMaker, encoder: VideoEncoder, n: int, progress: Progress | None) -> None:
    """Render the frames while a writer thread finishes the previous ones (overlays, human panel)
    and pipes them to ffmpeg.

    The overlap matters on 2 cores: the render loop is the longest chain, and piping a 1280x720
    frame waits for ffmpeg (docs/performance.md, Preview).
    """
    with BackgroundWriter(encoder, maker.buffer_shape, finish=maker.finish) as writer:
        for i in range(n):
            writer.submit(maker.render(i, writer.buffer()), i)
            if progress is not None:
                progress(i + 1, n)


def render_still(robot: Robot, trajectory: Trajectory | None, output: Path, at_s: float | None = None,
                 options: PreviewOptions = PreviewOptions(), force: bool = False) -> PreviewResult:
    """Render one frame at ``at_s`` seconds (default: the middle of the dance) to a PNG at ``output``."""
    started = time.perf_counter()
    options.check()
    output = check_output_path(Path(output), force)
    if output.suffix.lower() != ".png":
        raise ChoreoError(f"{output}: the still is written as PNG; give an output name ending in .png")
    duration = _duration(trajectory)
    if at_s is None:
        at_s = 0.5 * duration
    if not 0.0 <= at_s <= duration + 1e-9:
        raise ChoreoError(f"--at {at_s:g} s is outside the dance (0 to {duration:.2f} s)")
    backend = gl.select_backend()
    plan = _plan(robot, trajectory, np.array([float(at_s)]), options, video=False)
    loop_start = time.perf_counter()
    write_bytes_atomic(output, _pngs(robot, plan, options)[0], force=force)
    finished = time.perf_counter()
    return _result(robot, plan, options, output, "png", 1, finished - loop_start, finished - started, backend)


def render_stills(robot: Robot, trajectory: Trajectory, times_s: np.ndarray,
                  options: PreviewOptions = PreviewOptions()) -> list[bytes]:
    """PNG bytes of the frames at ``times_s`` (N,) s of one playback (as the video shows them: the
    physics unless ``options.kinematic``, with the overlays); nothing is written."""
    options.check()
    times = np.clip(np.asarray(times_s, dtype=np.float64), 0.0, trajectory.duration_s)
    gl.select_backend()
    return _pngs(robot, _plan(robot, trajectory, times, options, video=False), options)


def _pngs(robot: Robot, plan: _Plan, options: PreviewOptions) -> list[bytes]:
    """Every frame of ``plan`` as PNG bytes."""
    out = []
    with _FrameMaker(robot, plan, options, channels="rgb") as maker:
        for i in range(plan.times.size):
            frame = maker.frame(i) if maker.top_down else np.flipud(maker.frame(i))
            buffer = io.BytesIO()
            Image.fromarray(frame).save(buffer, format="PNG")
            out.append(buffer.getvalue())
    return out


# --- planning ------------------------------------------------------------------------------------
def _duration(trajectory: Trajectory | None) -> float:
    return TURNTABLE_S if trajectory is None else trajectory.duration_s


def _frame_count(trajectory: Trajectory | None, fps: float) -> int:
    return max(1, int(round(_duration(trajectory) * fps)))


def memory_bytes(robot: Robot, frames: int, options: PreviewOptions) -> int:
    """Upper estimate (bytes) of what a video of ``frames`` frames holds: per frame, float64 times,
    physics steps, poses (nq) and their temporaries (J angles, J controls, nq copies), camera path (16);
    and :data:`FRAME_BUFFERS` RGBA frames."""
    per_frame = 8 * (2 + 2 * robot.mj_model.nq + 2 * robot.dof + 16)
    return int(frames) * per_frame + FRAME_BUFFERS * 4 * options.width * options.height


def memory_budget() -> int:
    """Bytes a preview may plan to hold: :data:`MEMORY_CAP_BYTES`, or less where the system has little available."""
    available = _available_memory()
    if available is None:
        return MEMORY_CAP_BYTES
    return int(min(MEMORY_CAP_BYTES, MEMORY_AVAILABLE_FRACTION * available))


def check_memory(robot: Robot, frames: int, options: PreviewOptions) -> None:
    """Raise :class:`ChoreoError` if a video of ``frames`` frames would hold more than :func:`memory_budget`."""
    need, budget = memory_bytes(robot, frames, options), memory_budget()
    if need > budget:
        raise ChoreoError(
            f"the preview would hold about {need / 2**30:.2f} GiB ({frames:,} frames at {options.fps:g} fps, "
            f"{options.width}x{options.height}), more than the {budget / 2**30:.2f} GiB it may use; "
            "preview a shorter dance, or lower --fps or --size")


def _available_memory() -> int | None:
    """Memory the system has available (bytes): MemAvailable on Linux, free pages elsewhere; None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def _plan(robot: Robot, trajectory: Trajectory | None, times: np.ndarray, options: PreviewOptions,
          video: bool = True) -> _Plan:
    """Check the inputs (cheap checks first), then compute the poses at ``times`` (N,) s."""
    warnings: list[str] = []
    if trajectory is not None:
        robot.check_joint_names(trajectory.joint_names)
    start_s = 0.0 if trajectory is None else _metadata_float(trajectory.metadata, START_KEYS)
    song = Path(options.audio) if options.audio is not None else None
    if song is None and trajectory is not None:
        song = _metadata_song(trajectory, warnings)
    if song is not None and video:
        check_audio(song)
    motion = load_human(options.human) if options.human is not None else None

    if trajectory is None:
        qpos = np.repeat(pose_sequence(robot, robot.stand_pose[None, :]), times.size, axis=0)
        plan = _Plan(times, qpos, "stand", "orbit", TURNTABLE_S)
    elif options.kinematic:
        plan = _Plan(times, kinematic_poses(robot, trajectory, times), "kinematic", options.camera,
                     trajectory.duration_s)
    else:
        qpos, result = physics_poses(robot, trajectory, times)
        plan = _Plan(times, qpos, "physics", options.camera, trajectory.duration_s,
                     fall_time_s=result.fall_time_s, fall_reason=result.fall_reason)
    plan.warnings, plan.song, plan.audio_start_s = warnings, song, start_s
    if song is not None and video:
        plan.audio = song
        if trajectory is not None:
            plan.beat_times = _beat_times(song, start_s, plan.duration_s, warnings)
    if motion is not None:
        name = motion.metadata.get("name") or Path(options.human).name
        plan.human = SkeletonPanel(motion, options.width // 2, options.height, offset_s=start_s - motion.start_s,
                                   label=f"human: {name}")
    return plan


def _metadata_song(trajectory: Trajectory, warnings: list[str]) -> Path | None:
    """The song the dance's metadata names, beside the dance file (:func:`choreo.export.base.find_song`)."""
    song, problem = find_song(trajectory.metadata)
    if problem:
        warnings.append(f"{problem}; the video is silent (put the song beside the dance or give --audio SONG)")
    return song


def _metadata_float(metadata: dict[str, Any], keys: tuple[str, ...]) -> float:
    for key in keys:
        value = metadata.get(key)
        if isinstance(value, (int, float)) and np.isfinite(value):
            return float(value)
    return 0.0


def _beat_times(song: Path, start_s: float, duration_s: float, warnings: list[str]) -> np.ndarray | None:
    """Beat times (B,) in video time from :func:`choreo.music.features.features_for_file`, or None if unavailable."""
    try:
        from choreo.music.features import features_for_file
    except ImportError:
        warnings.append("choreo.music.features is not available; no beat indicator")
        return None
    try:
        beats = np.asarray(features_for_file(song).beat_times, dtype=np.float64) - start_s
    except ChoreoError as exc:
        warnings.append(f"no beat indicator: {exc}")
        return None
    return beats[(beats >= 0) & (beats <= duration_s + 1e-9)]


def _result(robot: Robot, plan: _Plan, options: PreviewOptions, output: Path, kind: str, frames: int,
            render_s: float, total_s: float, backend: str) -> PreviewResult:
    return PreviewResult(
        output=str(output), kind=kind, frames=frames, fps=options.fps,
        duration_s=frames / options.fps if kind == "video" else 0.0, render_s=render_s, total_s=total_s,
        width=options.width, height=options.height, robot=robot.name, mode=plan.mode, camera=plan.camera,
        quality=options.quality, gl_backend=backend, audio=str(plan.audio) if plan.audio else None,
        beats=0 if plan.beat_times is None else int(plan.beat_times.size),
        fall_time_s=plan.fall_time_s, fall_reason=plan.fall_reason, warnings=list(plan.warnings),
    )


# --- frames ---------------------------------------------------------------------------------------
class _FrameMaker:
    """Renders frame ``i`` of a :class:`_Plan`: robot view, optional human panel, overlays.

    Frames come top row first where the renderer can read them so (:attr:`top_down`), else
    bottom row first (OpenGL's order, see :class:`gl.OffscreenRenderer`), with the colour
    channels in ``channels`` order: RGBA for video (the cheapest read; the encoder drops alpha),
    RGB for stills. Overlays are drawn through an upright RGB view; the encoder flips bottom-up
    video.
    """

    def __init__(self, robot: Robot, plan: _Plan, options: PreviewOptions, channels: str = "rgba") -> None:
        self.plan = plan
        self.channels = channels
        look = quality(options.quality)
        self.width, self.height = options.width, options.height
        depth = gl.OffscreenRenderer.CHANNELS[channels]
        self.buffer_shape = (self.height, self.width, depth)
        self.view_width = self.width - (plan.human.width if plan.human is not None else 0)
        self.model = render_model(robot, self.view_width, self.height, look)
        faces = visual_faces(self.model)
        if faces > HEAVY_MESH_FACES:
            plan.warnings.append(f"robot {robot.name} has {faces} visual mesh triangles; software rendering slows "
                                 "down (decimate its meshes for faster previews)")
        self.data = mujoco.MjData(self.model)
        aspect = self.view_width / self.height
        orbit_period = plan.duration_s if plan.mode == "stand" else cameras.ORBIT_PERIOD_S
        self.path = cameras.camera_path(plan.camera, plan.times, plan.qpos[:, :2], robot.height_m,
                                        float(self.model.vis.global_.fovy), aspect, orbit_period_s=orbit_period)
        self.camera = mujoco.MjvCamera()
        self.view_buffer = (None if plan.human is None
                            else np.zeros((self.height, self.view_width, depth), dtype=np.uint8))
        song = plan.song.stem if plan.song is not None else None
        mode = {"physics": "simulated (MuJoCo)", "kinematic": "kinematic poses", "stand": "stand pose"}[plan.mode]
        self.overlay = Overlay(self.width, self.height, plan.duration_s, robot.config.display_name or robot.name,
                               " | ".join(p for p in (song, mode) if p), beat_times=plan.beat_times,
                               fall_time_s=plan.fall_time_s, fall_reason=plan.fall_reason)
        # fast renders are cheap next to encoding: on 2 cores one rasterizer thread is 7-9 % faster
        # end to end; high renders are the bottleneck and take every core (docs/performance.md)
        gl.set_rasterizer_threads(gl.rasterizer_threads(look.core_share))
        self.renderer = gl.OffscreenRenderer(self.model, self.view_width, self.height)
        self.top_down = self.renderer.top_down
        apply_flags(self.renderer.scene, look)

    def new_buffer(self) -> np.ndarray:
        return np.zeros(self.buffer_shape, dtype=np.uint8)

    def frame(self, i: int, out: np.ndarray | None = None) -> np.ndarray:
        """Frame ``i`` into ``out`` of :attr:`buffer_shape` uint8 (default: a new buffer), top row first
        if :attr:`top_down` (else bottom row first), channels in :attr:`channels` order."""
        return self.finish(i, self.render(i, self.new_buffer() if out is None else out))

    def render(self, i: int, out: np.ndarray) -> np.ndarray:
        """The robot's view of frame ``i`` into ``out`` (the GL part; call from one thread)."""
        self.data.qpos[:] = self.plan.qpos[i]
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.path.apply(self.camera, i)
        if self.plan.human is None:
            self.renderer.render(self.data, self.camera, out, self.channels)
        else:
            self.renderer.render(self.data, self.camera, self.view_buffer, self.channels)
            out[:, :self.view_width] = self.view_buffer
        return out

    def finish(self, i: int, out: np.ndarray) -> np.ndarray:
        """Add frame ``i``'s human panel and overlays to ``out`` from :meth:`render` (no GL: may run
        in another thread, one frame at a time)."""
        upright = (out if self.top_down else out[::-1])[..., :3]  # the same pixels, top row first, RGB
        t = float(self.plan.times[i])
        if self.plan.human is not None:
            upright[:, self.view_width:] = self.plan.human.render(t)
        self.overlay.draw(upright, t)
        return out

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> _FrameMaker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
