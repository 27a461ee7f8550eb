"""``choreo dance``: a verified, safe dance for a song, exported for the robot."""

from __future__ import annotations

from pathlib import Path

import typer

from choreo.cli.app import complete_robot, console, emit_json
from choreo.cli.progress import StageBar
from choreo.errors import ChoreoError

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()

#: What the user reads while each stage of :func:`choreo.dance.pipeline.make_dance` runs.
STAGE_LABELS = {
    "features": "analysing the music",
    "generation": "generating the dance",
    "safety": "applying the robot's limits",
    "export_fit": "fitting the file's keys",
    "verification": "verifying in MuJoCo",
    "repair": "the robot fell: repairing",
    "write": "writing",
}


@commands.command("dance")
def dance_command(
    song: Path = typer.Argument(..., help="The song (mp3, wav, flac, ogg, m4a)."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    export: Path = typer.Option(..., "--export", "-o",
                                help="Output file; the extension picks the format (show.pml: the Choregraphe "
                                     "project folder show/, with the song)."),
    format: str = typer.Option(None, "--format", "-f",
                               help="naoqi, choregraphe, choregraphe-project, op2, csv, ros, ros-goal, rosbag "
                                    "or choreo."),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="Model checkpoint (default: the robot's)."),
    seed: int = typer.Option(0, "--seed", help="Random seed, recorded in the file."),
    force: bool = typer.Option(False, "--force", help="Overwrite the output; export even if unverified."),
    verify: str = typer.Option("ensemble", "--verify",
                               help="ensemble: the dance must stand on the robot's servo ensemble (its own servo "
                                    "model and variants across the servos' plausible figures); nominal: on its "
                                    "own servo model only (faster)."),
    page: Path = typer.Option(None, "--report",
                              help="Also write an HTML page of the dance (verdict, joint angles with the beats, fall "
                                   "margin, preview stills), viewable offline."),
    page_video: Path = typer.Option(None, "--report-video",
                                    help="With --report: also render the preview MP4 here and show it on the page."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    verbose: bool = typer.Option(False, "--verbose", "-v",
                                 help="Print the time of each stage, and the libraries' warnings."),
) -> None:
    """Generate a dance for SONG, check it in MuJoCo (repairing it if it falls) and export it."""
    from choreo.dance.pipeline import make_dance
    from choreo.logs import quiet_libraries
    from choreo.robot import load_robot

    quiet_libraries(verbose)
    if verify not in ("ensemble", "nominal"):
        raise ChoreoError(f"--verify must be 'ensemble' or 'nominal', not {verify!r}")
    _check_page_options(page, page_video, force)  # before any work
    bot = load_robot(robot)
    labels = {**STAGE_LABELS, "write": f"writing {export}"}
    with StageBar(console, labels, quiet=json_out, lines=True) as bar:
        report = make_dance(song, bot, export, format=format, checkpoint=checkpoint, seed=seed, force=force,
                            progress=bar, verify=verify)
    if page is not None:
        _write_page(page, page_video, bot, song, report, force, quiet=json_out)
        report.extra["report"] = str(page)
    if json_out:
        emit_json(report.to_dict())
        return
    check = report.extra.get("servo_check", {})
    servos = f" on {len(check['members'])} robot models" if check.get("servos") == "ensemble" else ""
    status = f"[green]verified{servos}[/green]" if report.verified else "[red]UNVERIFIED (--force)[/red]"
    fell = report.repair_history[0].get("fall_time_s") if report.repair_history else None
    fixed = f", repaired (it fell at {fell:.2f} s before)" if report.repaired and fell is not None else ""
    console.print(f"{report.output}: {report.format}, {report.keys} keys, {report.duration_s:.1f} s, "
                  f"completion {100 * report.completion_ratio:.1f} %, {status}{fixed}", soft_wrap=True)
    if "start_page" in report.extra:
        console.print(f"OP2 motion starts on page {report.extra['start_page']}")
    if verbose:
        total = sum(report.timings_s.values())
        for stage, seconds in report.timings_s.items():
            console.print(f"  {stage:<13} {seconds:7.3f} s")
        console.print(f"  {'total':<13} {total:7.3f} s")


def _check_page_options(page: Path | None, video: Path | None, force: bool) -> None:
    """``--report`` and ``--report-video``: their paths checked before the dance is made."""
    if page is None:
        if video is not None:
            raise ChoreoError("--report-video needs --report PAGE.html (the page that shows it)")
        return
    from choreo.dance.page import check_page_inputs  # lazy: the page's figures import matplotlib
    from choreo.fileio import check_output_path

    check_page_inputs(page, force)
    if video is not None:
        if video.suffix.lower() != ".mp4":
            raise ChoreoError(f"--report-video {video}: the preview is an MP4; give a name ending in .mp4")
        check_output_path(video, force)


def _write_page(page: Path, video: Path | None, bot, song: Path, report, force: bool, quiet: bool) -> None:
    """The dance's page (:func:`choreo.dance.page.write_dance_page`), after its preview video if asked."""
    from choreo.dance.page import write_dance_page

    if video is not None:
        from choreo.export.for_robot import read_dance_for
        from choreo.preview import PreviewOptions, render_video

        if not quiet:
            console.print(f"rendering {video}")
        render_video(bot, read_dance_for(bot, report.output)[0], video, PreviewOptions(audio=song), force=force)
    if not quiet:
        console.print(f"writing {page}")
    write_dance_page(page, bot, report.output, force=force, song=song, video=video, run=report)
