"""The HTML page of a dance file (``choreo dance --report``, ``choreo report``).

Everything on it comes from the file as written and one new playback of it, so the page is the same
whether it is made right after ``choreo dance`` or later:

- the song, the robot and the verdict the file records (verified, repaired, the servo models of
  ``servo_check`` and how each did); with the :class:`~choreo.dance.pipeline.DanceReport` of the run
  that wrote it, the stage timings too;
- the joint angles (rad) over time, one panel per chain, with the song's beats
  (:func:`choreo.music.features.features_for_file`, the song found as ``choreo preview`` finds it);
- the fall margin (:mod:`choreo.motion.margin`: the centre of pressure's distance to the edge of
  the feet's support, m) from one MuJoCo playback on the robot's own servo model, with the fall time
  if it fell there;
- :data:`STILLS` preview stills (:func:`choreo.preview.render_stills`), or why none could be rendered;
- an MP4 when one is given (:func:`choreo.report.html.video_block`: inlined when small, else linked).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import choreo
from choreo.errors import ChoreoError
from choreo.export.base import find_song
from choreo.export.for_robot import read_dance_for
from choreo.fileio import write_text_atomic
from choreo.motion.margin import MarginTrace, fall_margin
from choreo.motion.simulation import SimulationResult, simulate
from choreo.motion.trajectory import FPS, Trajectory
from choreo.report import figures
from choreo.report.html import (Facts, Gallery, Image, Note, Section, Table, check_page_path, check_video, render_page,
                                video_block)
from choreo.robot.model import Robot

STILLS = (0.2, 0.4, 0.6, 0.8)
"""Where the preview stills are taken, as shares of the dance's length."""
STILL_SIZE = (640, 360)
START_KEYS = ("audio_start_s", "song_start_s", "start_s", "music_offset_s")
"""Metadata keys that may give the song time (s) of the dance's first frame (as ``choreo preview`` reads them)."""


def check_page_inputs(page: Path, force: bool, video: Path | None = None) -> Path:
    """Check the page's path (:func:`~choreo.report.html.check_page_path`) and the video's before any
    work: ``error: ...`` (exit 2) if the page exists without ``force``, its folder is missing, or the
    video is no MP4 file."""
    if video is not None:
        check_video(video)
    return check_page_path(Path(page), force)


def write_dance_page(page: Path, robot: Robot, dance: Path, *, force: bool = False, song: Path | None = None,
                     video: Path | None = None, run: Any = None) -> Path:
    """Build the page of ``dance`` (a file ``choreo dance`` wrote) and write it to ``page`` atomically."""
    check_page_inputs(page, force, video)
    text = dance_page(robot, dance, song=song, video=video, page=page, run=run)
    write_text_atomic(Path(page), text, force=force)
    return Path(page)


def dance_page(robot: Robot, dance: Path, *, song: Path | None = None, video: Path | None = None,
               page: Path | None = None, run: Any = None) -> str:
    """The page's HTML for the dance file ``dance`` on ``robot``. ``song``: the song (default: the one
    the file names, beside it); ``video``: an MP4 to show; ``page``: where the page goes (for a linked
    video's relative path); ``run``: the :class:`~choreo.dance.pipeline.DanceReport` that wrote it."""
    traj, notes = read_dance_for(robot, dance)
    meta = traj.metadata
    beats, beat_note = _beats(traj, song, Path(dance))
    played = simulate(robot, traj)
    trace = fall_margin(robot, traj)
    sections = [
        Section("The dance", [_facts(robot, Path(dance), traj, played), *[Note(n) for n in notes]]),
        Section("Verdict", _verdict(meta, run)),
        Section("Joint angles and beats", _timeline(robot, traj, beats, played, beat_note)),
        Section("Fall margin", _margin(trace, beats, played)),
        Section("Preview stills", _stills(robot, traj)),
    ]
    if video is not None:
        sections.append(Section("Video", [video_block(video, Path(page or "report.html"), "the preview")]))
    song_name = meta.get("song_file") or (song.name if song else "a dance")
    title = f"{song_name} on {robot.config.display_name or robot.name}"
    return render_page(title, sections, subtitle=f"{Path(dance).name}: {traj.duration_s:.1f} s, {traj.frames} frames",
                       footer=f"choreo {choreo.__version__}; made offline, no network needed to view it")


def _start_s(meta: dict[str, Any]) -> float:
    for key in START_KEYS:
        value = meta.get(key)
        if isinstance(value, (int, float)) and np.isfinite(value):
            return float(value)
    return 0.0


def _beats(traj: Trajectory, song: Path | None, dance: Path) -> tuple[np.ndarray | None, str]:
    """Beat times (B,) s in dance time, or None and why not."""
    from choreo.music.features import features_for_file

    if song is None:
        song, problem = find_song(traj.metadata, dance)
        if song is None:
            return None, f"no beats drawn: {problem or 'the file names no song'} (give --song SONG)"
    try:
        beats = np.asarray(features_for_file(song).beat_times, dtype=np.float64) - _start_s(traj.metadata)
    except ChoreoError as exc:
        return None, f"no beats drawn: {exc}"
    return beats[(beats >= 0) & (beats <= traj.duration_s)], ""


def _fmt_s(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} s"


def _facts(robot: Robot, dance: Path, traj: Trajectory, played: SimulationResult) -> Facts:
    meta = traj.metadata
    items = [("song", str(meta.get("song_file") or "not named in the file")),
             ("robot", f"{robot.name} ({robot.config.display_name or robot.name}, {robot.dof} joints)"),
             ("file", dance.name), ("length", f"{traj.duration_s:.2f} s"),
             ("tempo", f"{meta['tempo_bpm']:.1f} BPM" if isinstance(meta.get("tempo_bpm"), (int, float)) else "-"),
             ("model", str(meta.get("checkpoint", "-"))), ("seed", str(meta.get("seed", "-"))),
             ("this playback", f"fell at {played.fall_time_s:.2f} s ({played.fall_reason})" if played.fell
              else f"stands to the end ({100 * played.completion_ratio:.1f} % completed)")]
    return Facts(tuple(items))


def _verdict_line(meta: dict[str, Any]) -> str:
    check = meta.get("servo_check") if isinstance(meta.get("servo_check"), dict) else {}
    if meta.get("verified") is None:
        return "the file records no verdict"
    if not meta.get("verified"):
        return "UNVERIFIED: the dance falls in MuJoCo (written with --force)"
    on = (f" on {len(check.get('members', []))} robot models" if check.get("servos") == "ensemble"
          else " on the robot's own servo model")
    return ("repaired, then verified" if meta.get("repaired") else "verified") + on


def _verdict(meta: dict[str, Any], run: Any) -> list:
    ratio = meta.get("completion_ratio")
    items = [("verdict", _verdict_line(meta)),
             ("completion", f"{100 * ratio:.1f} %" if isinstance(ratio, (int, float)) else "-")]
    if run is not None:
        items.append(("repair rounds", str(max(0, len(run.repair_history) - 1))))
        items += [(f"time: {stage}", f"{seconds:.2f} s") for stage, seconds in run.timings_s.items()]
    blocks: list = [Facts(tuple(items))]
    check = meta.get("servo_check") if isinstance(meta.get("servo_check"), dict) else {}
    members = check.get("members") or []
    if members:
        rows = tuple((str(m.get("member", "")), str(m.get("servos", "")),
                      "diverged" if m.get("completion_ratio") is None else f"{100 * m['completion_ratio']:.1f} %")
                     for m in members)
        blocks.append(Table(("robot model", "figures", "completion"), rows,
                            caption="the robot models the dance was verified on (servo variants, perturbed "
                                    f"copies); servo ranges: {check.get('ranges', '-')}"))
    elif check.get("servos") == "nominal":
        blocks.append(Note("verified on the robot's own servo model only (--verify nominal)"))
    return blocks


def _timeline(robot: Robot, traj: Trajectory, beats: np.ndarray | None, played: SimulationResult,
              beat_note: str) -> list:
    times = np.arange(0.0, traj.duration_s + 0.5 / FPS, 1.0 / FPS)
    png = figures.joint_timeline(times, traj.sample(times), traj.joint_names, robot.chains, beats,
                                 played.fall_time_s)
    blocks: list = [Image(png, "the commanded joint angles (rad), one panel per chain; grey: the beats",
                          alt="joint angles over time")]
    if beat_note:
        blocks.append(Note(beat_note, warning=True))
    return blocks


def _margin(trace: MarginTrace, beats: np.ndarray | None, played: SimulationResult) -> list:
    until = played.fall_time_s
    lowest, at = trace.lowest(until)
    edge = float(np.mean(trace.margin[np.isfinite(trace.margin)] <= 0.002)) if np.isfinite(trace.margin).any() else 0.0
    facts = Facts((("lowest margin", "-" if at is None else f"{1000 * lowest:.1f} mm at {at:.2f} s"),
                   ("time on an edge (≤ 2 mm)", f"{100 * edge:.1f} % of the control ticks"),
                   ("fall", _fmt_s(until) if until is not None else "none in this playback")))
    png = figures.margin_plot(trace.times, trace.margin, beats, until)
    return [facts, Image(png, "how close the centre of pressure of the feet came to the edge of their support "
                              "(mm, positive inside; 0: on an edge, tipping; gaps: no foot on the floor)",
                         alt="fall margin over time")]


def _stills(robot: Robot, traj: Trajectory) -> list:
    from choreo.preview import PreviewOptions, render_stills

    times = np.array(STILLS) * traj.duration_s
    try:
        pngs = render_stills(robot, traj, times, PreviewOptions(width=STILL_SIZE[0], height=STILL_SIZE[1]))
    except Exception as exc:  # a page without stills beats no page: GL may be missing here
        return [Note(f"no stills: rendering failed ({type(exc).__name__}: {exc}); "
                     "choreo preview needs headless OpenGL (.ci/system-packages.txt)", warning=True)]
    return [Gallery(tuple(Image(p, f"{t:.1f} s", alt=f"the robot at {t:.1f} s") for p, t in zip(pngs, times)))]
