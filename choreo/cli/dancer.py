"""``choreo retarget`` (a human dance onto a robot) and ``choreo prepare`` (a training set)."""

from __future__ import annotations

from pathlib import Path

import typer

from choreo.cli.app import complete_robot, console, emit_json
from choreo.errors import ChoreoError
from choreo.fileio import check_output_path

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()


@commands.command("retarget")
def retarget_command(
    dance: Path = typer.Argument(..., help="Human dance: a Tang 2018 DANCE_* folder or a .bvh file."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    out: Path = typer.Option(..., "--out", "-o", help="Output dance file (.npz)."),
    joint_map: Path | None = typer.Option(None, "--joint-map", help="TOML map of human joints to BVH joint names."),
    audio: Path | None = typer.Option(None, "--audio", help="The song that goes with the motion (BVH)."),
    blend_in: float = typer.Option(0.0, "--blend-in", min=0.0, help="Blend from the stand pose over this many seconds."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    force: bool = typer.Option(False, "--force", help="Overwrite OUT if it exists."),
) -> None:
    """Retarget a human dance onto a robot: joint angles at 100 fps (no balance: the Direct baseline)."""
    from choreo.human import load_motion
    from choreo.logs import quiet_libraries
    from choreo.retarget import Retargeter, RetargetOptions, limb_errors
    from choreo.robot import load_robot

    quiet_libraries()
    if out.suffix.lower() != ".npz":
        raise ChoreoError(f"{out}: the output of 'choreo retarget' is a choreo dance; give a .npz file name")
    check_output_path(out, force)
    bot = load_robot(robot)
    human = load_motion(dance, joint_map=joint_map, audio=audio)
    retargeter = Retargeter(bot, RetargetOptions(blend_in_s=blend_in))
    traj = retargeter.trajectory(human)
    errors = limb_errors(retargeter, human, traj.angles)
    traj = traj.with_metadata(limb_error_deg={e.segment: round(e.mean_deg, 3) for e in errors})
    traj.save(out, force=force)
    result = {
        "dance": str(dance),
        "robot": bot.name,
        "out": str(out),
        "frames": traj.frames,
        "fps": 100,
        "duration_s": round(traj.duration_s, 3),
        "start_s": human.start_s,
        "audio_path": str(human.audio_path) if human.audio_path else None,
        "human": human.metadata,
        "limb_errors": [e.to_dict() for e in errors],
    }
    if json_out:
        emit_json(result)
        return
    console.print(f"{bot.name}: {traj.frames} frames ({traj.duration_s:.2f} s) -> {out}")
    console.print("mean angle between robot and human limb directions:")
    for e in errors:
        limited = f" ({100 * e.limited_fraction:.0f} % at a limit)" if e.limited_fraction > 0 else ""
        console.print(f"  {e.segment:16s} {e.mean_deg:6.2f} deg{limited}")


@commands.command("prepare")
def prepare_command(
    dataset: Path = typer.Argument(..., help="Dataset folder (Tang 2018 DANCE_* folders) or one sequence folder."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (one .npz per sequence + index.json)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists."),
) -> None:
    """Build a training set: aligned (music features, retargeted dance) pairs at 100 fps."""
    import warnings

    from rich.progress import Progress

    from choreo.errors import OutputExistsError
    from choreo.logs import quiet_libraries
    from choreo.robot import load_robot
    from choreo.training.prepared import prepare

    quiet_libraries()
    if out.exists() and not force:
        raise OutputExistsError(f"{out} already exists; pass --force to replace it")
    bot = load_robot(robot)
    with Progress(console=console, transient=True, disable=json_out) as progress, warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        task = progress.add_task("preparing", total=None)

        def tick(name: str, i: int, n: int) -> None:
            progress.update(task, total=n, completed=i, description=f"retargeting {name}")

        report = prepare(dataset, bot, out, force=force, on_progress=tick)
    if json_out:
        emit_json(report.to_dict())
        return
    console.print(f"{len(report.samples)} sequences prepared for {bot.name} -> {out}")
    for s in report.skipped:
        console.print(f"  [yellow]skipped[/yellow] {s['name']}: {s['reason']}")
