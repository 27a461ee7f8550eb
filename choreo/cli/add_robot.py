"""``choreo add-robot FILE``: import a URDF or MJCF humanoid (see :mod:`choreo.importer.build`)."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from choreo.cli.app import console as status_console
from choreo.cli.app import emit_json
from choreo.errors import RobotImportError
from choreo.importer import DEFAULT_CONTROL_PERIOD_S

if TYPE_CHECKING:
    from choreo.importer.build import ImportResult

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()


def _package_dirs(items: list[str]) -> dict[str, Path]:
    from choreo.importer.meshes import parse_package_dirs

    try:
        dirs = parse_package_dirs(items)
    except ValueError as exc:
        raise RobotImportError(str(exc)) from None
    for name, folder in dirs.items():
        if not folder.is_dir():
            raise RobotImportError(f"--package-dir {name}={folder}: {folder} is not a folder")
    return dirs


def print_summary(result: ImportResult, console: Console) -> None:
    """The human-readable report of an import."""
    console.print(f"[bold]{result.name}[/bold] imported from {result.source.name} into {result.path} "
                  f"({result.elapsed_s:.1f} s)")
    coupled = f" (+{len(result.coupled)} coupled)" if result.coupled else ""
    console.print(f"  DOF {result.dof}{coupled}, mass {result.mass_kg:.3f} kg, height {result.height_m:.3f} m")
    table = Table("chain", "joints", box=None, padding=(0, 2))
    for chain, joints in result.chains.items():
        table.add_row(chain, " ".join(joints))
    console.print(table)
    facing = result.facing
    if facing:
        turned = f"; root turned {facing['turned']} to face +x" if facing.get("turned") else ""
        console.print(escape(f"  facing: forward: {facing['forward']}; up: {facing['up']}{turned}"), soft_wrap=True)
    if result.stands:
        console.print(f"  stand test: [green]stood[/green] 10 s ({result.stand_kind})")
    else:
        console.print(f"  stand test: [red]fell[/red] at {result.fall_time_s:.2f} s ({escape(result.fall_reason or '')}); "
                      "installed anyway (the warning below says why and what to set)")
    for w in result.warnings:
        console.print(f"  [yellow]warning[/yellow]: {escape(w)}", soft_wrap=True)


@commands.command("add-robot")
def add_robot_command(
    file: Path = typer.Argument(..., help="The robot's URDF or MJCF file."),
    name: str = typer.Option(None, "--name", help="Robot name (default: from the file name)."),
    package_dir: list[str] = typer.Option(
        [], "--package-dir", help="PKG=DIR: the folder of ROS package PKG, for package:// mesh paths (repeatable)."),
    mapping: Path = typer.Option(
        None, "--mapping",
        help="TOML file whose \\[chains], \\[mapping], \\[stand], \\[feet] override the detected ones."),
    control_period: float = typer.Option(
        DEFAULT_CONTROL_PERIOD_S, "--control-period", help="The robot's command cycle in seconds."),
    force: bool = typer.Option(False, "--force", help="Replace an existing robot of that name."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Import a humanoid (URDF or MJCF): limits, chains, mapping, stand pose and a 10 s stand test."""
    from choreo.importer.build import import_robot  # lazy: the importer is heavy, other commands need none of it
    from choreo.motion.simulation import hold_pose

    working = nullcontext() if json_out else status_console.status(
        f"importing {escape(file.name)}: description, facing, chains, stand pose, stand test")
    with working:  # a spinner on a terminal, nothing elsewhere
        result = import_robot(file, name=name, package_dirs=_package_dirs(package_dir), mapping_file=mapping,
                              force=force, control_period_s=control_period, hold_pose=hold_pose)
    if json_out:
        emit_json(result.to_dict())
        return
    print_summary(result, Console())
