"""``choreo preview``: watch a dance (MP4 with the song, or one PNG), rendered headless."""

from __future__ import annotations

import re
from pathlib import Path

import typer

from choreo.cli.app import complete_robot, console, emit_json
from choreo.cli.progress import StageBar
from choreo.errors import ChoreoError
from choreo.fileio import check_output_path
from choreo.preview.camera import CAMERAS
from choreo.preview.look import QUALITIES

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()


def parse_size(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> (1280, 720)."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match:
        raise ChoreoError(f"--size {text!r} is not WIDTHxHEIGHT (e.g. 1280x720)")
    return int(match.group(1)), int(match.group(2))


#: What the user reads during each stage of a video preview.
STAGE_LABELS = {"prepare": "simulating the dance", "render": "rendering frames", "encode": "encoding the video"}


class VideoStages:
    """The frame callback of :func:`choreo.preview.render_video` as three stages of a :class:`StageBar`:
    ``prepare`` until the first frame (simulation, beats), ``render`` (frames), ``encode`` after the
    last frame until the MP4 is complete (call :meth:`done`)."""

    def __init__(self, bar: StageBar) -> None:
        self._bar = bar
        self._bar("prepare", 0, 1)

    def __call__(self, done: int, total: int) -> None:
        if done == 1:
            self._bar("prepare", 1, 1)
        self._bar("render", done, total)
        if done >= total:
            self._bar("encode", 0, 1)

    def done(self) -> None:
        self._bar("encode", 1, 1)


@commands.command("preview")
def preview_command(
    dance: Path | None = typer.Argument(
        None, help="Dance file (.npz or any format choreo exports); omit it to see the robot turn in its stand pose."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    output: Path | None = typer.Option(None, "--output", "-o", help="MP4 to write."),
    audio: Path | None = typer.Option(
        None, "--audio", "--song",
        help="Song to mux in (default: the one the dance file names, looked for beside the dance file)."),
    size: str = typer.Option("1280x720", "--size", help="Frame size WIDTHxHEIGHT (even numbers)."),
    fps: float = typer.Option(30.0, "--fps", help="Video frames per second."),
    camera: str = typer.Option("track", "--camera", help=f"Camera: {', '.join(CAMERAS)}."),
    kinematic: bool = typer.Option(False, "--kinematic", help="Pose the model frame by frame instead of simulating."),
    human: Path | None = typer.Option(
        None, "--human", help="Human dance (Tang 2018 DANCE_* folder or .bvh) drawn beside the robot."),
    png: Path | None = typer.Option(None, "--png", help="Write one frame as PNG instead of a video."),
    at: float | None = typer.Option(None, "--at", help="Time (s) of the --png frame (default: mid-dance)."),
    quality: str = typer.Option(
        "fast", "--quality", help=f"Render quality: {', '.join(QUALITIES)} (high: shadow, sky, antialiasing; slow)."),
    force: bool = typer.Option(False, "--force", help="Overwrite the output if it exists."),
    json_out: bool = typer.Option(False, "--json", help="Print what was written as JSON."),
) -> None:
    """Render a dance off-screen: by default the simulated robot (a fall shows as a fall), with the song."""
    from choreo.export.for_robot import read_dance_for
    from choreo.logs import quiet_libraries
    from choreo.preview import PreviewOptions, render_still, render_video
    from choreo.robot import load_robot

    quiet_libraries()

    if (output is None) == (png is None):
        raise ChoreoError("give either -o OUT.mp4 (a video) or --png FILE (one frame)")
    if at is not None and png is None:
        raise ChoreoError("--at applies to --png only")
    width, height = parse_size(size)
    options = PreviewOptions(width=width, height=height, fps=fps, camera=camera, kinematic=kinematic,
                             quality=quality, audio=audio, human=human)
    options.check()
    check_output_path(png if png is not None else output, force)  # fail before any work is done
    bot = load_robot(robot)
    traj, notes = read_dance_for(bot, dance) if dance is not None else (None, [])
    if png is not None:
        result = render_still(bot, traj, png, at_s=at, options=options, force=force)
    else:
        with StageBar(console, STAGE_LABELS, quiet=json_out) as bar:
            stages = VideoStages(bar)
            result = render_video(bot, traj, output, options=options, force=force, progress=stages)
            stages.done()
    for warning in [*notes, *result.warnings]:
        console.print(f"[yellow]warning:[/yellow] {warning}", soft_wrap=True)
    if json_out:
        emit_json(result.to_dict())
        return
    what = f"{result.frames} frames, {result.duration_s:.1f} s" if result.kind == "video" else "1 frame"
    fall = "" if result.fall_time_s is None else f"; [red]falls at {result.fall_time_s:.2f} s[/red]"
    speed = ""
    if result.kind == "video" and result.render_s > 0:
        speed = f", {result.duration_s / result.render_s:.1f}x real time"
    console.print(f"wrote {result.output} ({what}, {result.width}x{result.height}, {result.mode}{fall}) "
                  f"in {result.total_s:.1f} s{speed}")
