"""Encoding: frames piped to ffmpeg (from imageio-ffmpeg), H.264 + AAC in an MP4.

Frames are converted to YUV 4:2:0 in this process (OpenCV's SIMD conversion: about 0.6 ms of CPU
a 1280x720 frame, where ffmpeg's own RGB-to-yuv420p path is plain C at 2-2.5 ms) and go through a
pipe (no temporary images), half the bytes of RGB. The MP4 is written to a temporary file beside the
output and renamed onto it only when ffmpeg has finished cleanly, so an interrupted render
(Ctrl-C, an error) leaves no broken video behind.
"""

from __future__ import annotations

import contextlib
import queue
import subprocess
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import imageio_ffmpeg
import numpy as np

from choreo.errors import AudioError, RenderError
from choreo.fileio import atomic_path, deferred_signals
from choreo.inputs import check_regular_file

PRESET = "ultrafast"
"""x264 speed preset. Encoding takes about a third of the CPU of a preview; 'ultrafast' costs half of
'superfast' per frame at a higher PSNR, for larger files (docs/performance.md)."""
X264_PARAMS = "deblock=0,0"
"""Turn x264's in-loop deblocking filter back on (ultrafast drops it): no visible block edges, little CPU."""
CRF = 23
"""x264 constant-rate factor (lower: better and bigger)."""
AUDIO_BITRATE = "160k"
AAC_CODER = "fast"
"""ffmpeg's AAC coder: 'fast' takes 25-40 % less CPU than the default 'twoloop' (docs/performance.md)."""
PIXEL_FORMATS = {"rgb": "rgb24", "rgba": "rgba"}
"""ffmpeg's raw input format for each channel order, when ffmpeg converts the frames itself."""


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary shipped by imageio-ffmpeg."""
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as exc:  # RuntimeError when no binary is available for this platform
        raise RenderError(f"no ffmpeg binary: {exc}; reinstall imageio-ffmpeg") from None


def check_audio(path: Path) -> None:
    """Raise :class:`AudioError` unless ffmpeg finds an audio stream in ``path``."""
    path = Path(path)
    check_regular_file(path, "an existing audio file with --audio", AudioError)  # a FIFO would block ffmpeg
    proc = subprocess.run([ffmpeg_exe(), "-hide_banner", "-nostdin", "-i", str(path)], capture_output=True,
                          text=True, errors="replace", timeout=60)
    if " Audio: " not in proc.stderr:
        raise AudioError(f"{path} has no audio stream ffmpeg can read; give an mp3, wav, flac, ogg or m4a file")


class VideoEncoder:
    """Writes ``width`` x ``height`` RGB frames at ``fps`` to an MP4, with ``audio`` muxed in.

    ``audio_start_s`` is the song time of the first frame. The audio track is cut (or padded with
    silence) to the video's length ``frames / fps``. ``bottom_up``: frames come bottom row first (as
    OpenGL reads them); ffmpeg flips them. ``channels``: "rgb", or "rgba" (alpha ignored).
    ``convert``: True converts each frame to yuv420p here, in the thread that calls :meth:`write`
    (OpenCV releases the GIL, so it runs beside the render loop); False pipes the RGB(A) bytes for
    ffmpeg to convert. ``force``: replace an existing ``path`` (else the finished MP4 is not published
    over one, :class:`~choreo.errors.OutputExistsError`). Use as a context manager; :meth:`write` each frame.
    """

    def __init__(self, path: Path, width: int, height: int, fps: float, frames: int,
                 audio: Path | None = None, audio_start_s: float = 0.0, bottom_up: bool = False,
                 channels: str = "rgb", convert: bool = True, force: bool = False) -> None:
        if width % 2 or height % 2:
            raise RenderError(f"H.264 needs an even frame size, got {width}x{height}")
        if channels not in PIXEL_FORMATS:
            raise RenderError(f"unknown channel order {channels!r}; use 'rgb' or 'rgba'")
        self.channels = channels
        self.convert = bool(convert)
        self.pixel_format = "yuv420p" if self.convert else PIXEL_FORMATS[channels]
        self.path = Path(path)
        self.width, self.height, self.fps, self.frames = int(width), int(height), float(fps), int(frames)
        self.audio = Path(audio) if audio is not None else None
        self.audio_start_s = float(audio_start_s)
        self.bottom_up = bool(bottom_up)
        self.force = bool(force)
        self.written = 0
        self._yuv: np.ndarray | None = None
        self._stack = contextlib.ExitStack()
        self._proc: subprocess.Popen | None = None
        self._log = None

    def command(self, out: Path) -> list[str]:
        duration = f"{self.frames / self.fps:.6f}"
        cmd = [ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", self.pixel_format, "-s", f"{self.width}x{self.height}",
               "-framerate", f"{self.fps:g}", "-i", "pipe:0"]
        if self.audio is not None:
            if self.audio_start_s > 0:
                cmd += ["-ss", f"{self.audio_start_s:.6f}"]
            cmd += ["-i", str(self.audio)]
        if self.bottom_up:
            cmd += ["-vf", "vflip"]
        cmd += ["-map", "0:v:0", "-c:v", "libx264", "-preset", PRESET, "-x264-params", X264_PARAMS,
                "-crf", str(CRF), "-pix_fmt", "yuv420p"]
        if self.audio is not None:
            cmd += ["-map", "1:a:0", "-c:a", "aac", "-aac_coder", AAC_CODER, "-b:a", AUDIO_BITRATE, "-ac", "2",
                    "-af", "apad"]
        cmd += ["-t", duration, "-movflags", "+faststart", "-f", "mp4", str(out)]
        return cmd

    def __enter__(self) -> VideoEncoder:
        import cv2  # imported here, before any file exists: 0.1 s of start-up that only videos need

        self._stack = contextlib.ExitStack()
        try:  # whatever stops the start (Ctrl-C too: __exit__ will not run) removes the temporary file
            # a signal (Ctrl-C, SIGTERM) while the temporary file and ffmpeg start waits until both are
            # known here: one raised inside Popen would leave an ffmpeg running that nothing kills
            with deferred_signals():
                tmp = self._stack.enter_context(atomic_path(self.path, suffix=".mp4", force=self.force))
                self._log = self._stack.enter_context(tempfile.TemporaryFile())
                if self.convert:
                    # one thread: OpenCV's pool threads spin between frames, which cost more CPU than the
                    # 0.6 ms conversion and slowed the whole preview by 10-20 % on 2 cores
                    self._stack.callback(cv2.setNumThreads, cv2.getNumThreads())
                    cv2.setNumThreads(1)
                try:
                    self._proc = subprocess.Popen(self.command(tmp), stdin=subprocess.PIPE,
                                                  stdout=subprocess.DEVNULL, stderr=self._log,
                                                  start_new_session=True)  # Ctrl-C reaches us only
                except OSError as exc:
                    raise RenderError(f"cannot start ffmpeg: {exc}") from None
        except BaseException as exc:
            self._abort(exc)
            raise
        return self

    def write(self, frame: np.ndarray) -> None:
        """Append one frame (height, width, channels) uint8."""
        shape = (self.height, self.width, len(self.channels))
        if frame.shape != shape or frame.dtype != np.uint8:
            raise RenderError(f"frame of shape {frame.shape} {frame.dtype}; expected {shape} uint8")
        assert self._proc is not None and self._proc.stdin is not None
        data = self._to_yuv(frame) if self.convert else np.ascontiguousarray(frame)
        try:
            self._proc.stdin.write(memoryview(data).cast("B"))
        except BrokenPipeError:
            self._proc.wait()
            raise RenderError(f"ffmpeg stopped while encoding: {self._error_text()}") from None
        self.written += 1

    def _to_yuv(self, frame: np.ndarray) -> np.ndarray:
        """``frame`` (height, width, channels) as planar yuv420p (BT.601, limited range, as ffmpeg's own
        conversion): (height * 3 // 2, width) uint8, Y then U then V, in a buffer reused each frame."""
        import cv2

        if self._yuv is None:
            self._yuv = np.empty((self.height * 3 // 2, self.width), dtype=np.uint8)
        code = cv2.COLOR_RGBA2YUV_I420 if self.channels == "rgba" else cv2.COLOR_RGB2YUV_I420
        return cv2.cvtColor(frame, code, dst=self._yuv)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is not None:
            self._abort(exc)
            return
        assert self._proc is not None and self._proc.stdin is not None
        try:
            self._proc.stdin.close()
        except BrokenPipeError:
            pass
        code = self._proc.wait()
        if code != 0:
            error = RenderError(f"ffmpeg failed (exit {code}): {self._error_text()}")
            self._abort(error)
            raise error
        self._stack.close()  # renames the finished MP4 onto the output path

    def _error_text(self) -> str:
        if self._log is None:
            return "no log"
        self._log.seek(0)
        lines = [ln.strip() for ln in self._log.read().decode("utf-8", "replace").splitlines() if ln.strip()]
        return lines[-1] if lines else "no message"

    def _abort(self, exc: BaseException) -> None:
        """Stop ffmpeg and delete the temporary file (nothing is renamed onto the output)."""
        if self._proc is not None:
            if self._proc.poll() is None:
                self._proc.kill()
            self._proc.wait()
            if self._proc.stdin is not None:
                with contextlib.suppress(OSError):
                    self._proc.stdin.close()
        self._stack.__exit__(type(exc), exc, exc.__traceback__)


class BackgroundWriter:
    """Feeds a :class:`VideoEncoder` from a thread, so frame i + 1 renders while frame i is piped.

    Frames live in a small pool of ``buffers`` arrays of ``shape`` uint8: take one with
    :meth:`buffer`, fill it, hand it over with :meth:`submit`. ``finish(index, frame)``, if given,
    completes each frame in place in the writer thread before it is encoded. An error in the writer
    thread (ffmpeg stopped, ``finish`` failed) is raised in the caller at the next :meth:`buffer` or
    on exit. Use as a context manager.
    """

    def __init__(self, encoder: VideoEncoder, shape: tuple[int, ...], buffers: int = 3,
                 finish: Callable[[int, np.ndarray], object] | None = None) -> None:
        self.encoder = encoder
        self.finish = finish
        self._free: queue.Queue[np.ndarray] = queue.Queue()
        for _ in range(max(2, int(buffers))):
            self._free.put(np.zeros(shape, dtype=np.uint8))
        self._full: queue.Queue[tuple[int, np.ndarray] | None] = queue.Queue()
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="choreo-video-writer", daemon=True)

    def __enter__(self) -> BackgroundWriter:
        self._thread.start()
        return self

    def buffer(self) -> np.ndarray:
        """A free frame buffer (waits while all of them are queued)."""
        while True:
            self._raise_error()
            try:
                return self._free.get(timeout=0.5)
            except queue.Empty:
                continue

    def submit(self, frame: np.ndarray, index: int = 0) -> None:
        """Queue a buffer from :meth:`buffer`, now holding frame ``index``, for writing."""
        self._full.put((index, frame))

    def _run(self) -> None:
        while True:
            item = self._full.get()
            if item is None or self._stop.is_set():
                return
            index, frame = item
            try:
                if self.finish is not None:
                    self.finish(index, frame)
                self.encoder.write(frame)
            except BaseException as exc:  # handed to the caller
                self._error = exc
                return
            self._free.put(frame)

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._full.put(None)
        if exc is not None:
            self._stop.set()  # the frames still queued are dropped; the encoder discards the video
            self._thread.join(timeout=5.0)  # a write blocked on a stuck ffmpeg ends when the encoder kills it
            return
        self._thread.join()
        self._raise_error()


def probe(path: Path) -> dict[str, object]:
    """What ffmpeg reports about a media file: ``{"video": bool, "audio": bool, "duration_s": float | None}``."""
    proc = subprocess.run([ffmpeg_exe(), "-hide_banner", "-nostdin", "-i", str(path)], capture_output=True,
                          text=True, errors="replace", timeout=60)
    text = proc.stderr
    duration = None
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("Duration:"):
            stamp = line.split(",")[0].split()[1]
            if stamp != "N/A":
                h, m, s = stamp.split(":")
                duration = int(h) * 3600 + int(m) * 60 + float(s)
    return {"video": " Video: " in text, "audio": " Audio: " in text, "duration_s": duration}
