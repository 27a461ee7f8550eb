"""``choreo report``: the HTML page of a dance file already written (``choreo dance --report`` makes it at once)."""

from __future__ import annotations

from pathlib import Path

import typer

from choreo.cli.app import console, emit_json

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()


@commands.command("report")
def report_command(
    dance: Path = typer.Argument(..., help="A dance file choreo wrote (any format it exports)."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots')."),
    output: Path = typer.Option(..., "--output", "-o", help="The HTML page to write."),
    song: Path | None = typer.Option(None, "--song", "--audio",
                                     help="The song, for the beats (default: the one the file names, beside it)."),
    video: Path | None = typer.Option(None, "--video",
                                      help="An MP4 to show on the page (e.g. from 'choreo preview'): inlined up to "
                                           "16 MiB, else linked by its path relative to the page."),
    force: bool = typer.Option(False, "--force", help="Overwrite the page if it exists."),
    json_out: bool = typer.Option(False, "--json", help="Print what was written as JSON."),
) -> None:
    """Write a self-contained HTML page of DANCE: verdict, joint angles with the beats, fall margin, stills."""
    from choreo.dance.page import check_page_inputs, write_dance_page
    from choreo.inputs import check_regular_file
    from choreo.logs import quiet_libraries
    from choreo.robot import load_robot

    quiet_libraries()
    check_page_inputs(output, force, video)  # before any work
    if song is not None:
        check_regular_file(song, "an audio file")
    bot = load_robot(robot)
    write_dance_page(output, bot, dance, force=force, song=song, video=video)
    if json_out:
        emit_json({"output": str(output), "dance": str(dance), "robot": bot.name,
                   "video": None if video is None else str(video)})
        return
    console.print(f"wrote {output}")
