"""``choreo robots``, ``choreo remove-robot``, ``choreo simulate`` (``add-robot`` is in :mod:`choreo.cli.add_robot`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from choreo.cli.app import complete_robot, complete_user_robot, console, emit_json
from choreo.paths import builtin_robots_dir

if TYPE_CHECKING:
    from choreo.motion.simulation import SimulationResult

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()


def robot_summary(robot) -> dict:
    return {
        "name": robot.name,
        "display_name": robot.config.display_name,
        "dof": robot.dof,
        "joints": list(robot.joint_names),
        "mass_kg": round(robot.mass_kg, 4),
        "height_m": round(robot.height_m, 4),
        "builtin": robot.builtin,
        "hides_builtin": not robot.builtin and (builtin_robots_dir() / robot.name / "robot.toml").is_file(),
        "path": str(robot.config.root),
    }


def _kind(row: dict) -> str:
    if row["builtin"]:
        return "built-in"
    return "user (hides built-in)" if row["hides_builtin"] else "user"


@commands.command("robots")
def robots_command(json_out: bool = typer.Option(False, "--json", help="Print a JSON list.")) -> None:
    """List the robots choreo knows (user-imported first, then built-in)."""
    from choreo.robot import list_robots

    rows = [robot_summary(r) for r in list_robots()]
    if json_out:
        emit_json(rows)
        return
    table = Table("name", "DOF", "mass kg", "height m", "kind", "description")
    for r in rows:
        table.add_row(r["name"], str(r["dof"]), f"{r['mass_kg']:.2f}", f"{r['height_m']:.3f}",
                      _kind(r), r["display_name"])
    Console().print(table)


@commands.command("remove-robot")
def remove_robot_command(
    name: str = typer.Argument(..., help="The imported robot to delete (see 'choreo robots').",
                               autocompletion=complete_user_robot),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Delete a robot imported with 'choreo add-robot' (built-in robots cannot be removed). Asks nothing."""
    from choreo.robot.registry import remove_user_robot

    folder, builtin_again = remove_user_robot(name)
    if json_out:
        emit_json({"removed": name, "path": str(folder), "builtin_used_again": builtin_again})
        return
    again = f"; the built-in {name} is used again" if builtin_again else ""
    Console().print(f"removed {name} ({folder}){again}", soft_wrap=True)


#: ``choreo simulate``'s exit code when the simulation diverged (3 is a fall, 2 bad input).
UNSTABLE_EXIT_CODE = 4
#: ``choreo simulate --servos``: the robot's own servo model, or the seeded ensemble of choreo.motion.servos.
SERVO_MODELS = ("nominal", "ensemble")


@commands.command("simulate")
def simulate_command(
    dance: Path = typer.Argument(..., help="Dance file (.npz or any format choreo exports)."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    per_frame: bool = typer.Option(False, "--per-frame", help="Include F_t for every frame in the JSON."),
    servos: str = typer.Option("nominal", "--servos",
                               help="nominal: the robot's own servo model; ensemble: also every member of the "
                                    "seeded servo ensemble (choreo.motion.servos), one table row each."),
) -> None:
    """Play a dance in MuJoCo: fall time t_f, completion ratio t_f/T, limit violations (exit code 3 if it falls,
    4 if the simulation diverged: then nothing is scored). With --servos ensemble: on every ensemble member
    (exit code 4 if any member diverged, else 3 if any fell)."""
    from choreo.export.for_robot import read_dance_for
    from choreo.logs import quiet_libraries
    from choreo.motion.simulation import simulate as simulate_dance
    from choreo.robot import load_robot

    if servos not in SERVO_MODELS:
        raise typer.BadParameter(f"{servos!r} is not one of {', '.join(SERVO_MODELS)}", param_hint="--servos")
    quiet_libraries()
    bot = load_robot(robot)
    traj, notes = read_dance_for(bot, dance)
    if servos == "ensemble":
        _simulate_ensemble(bot, dance, traj, notes, json_out)
        return
    result = simulate_dance(bot, traj)
    out = {"dance": str(dance), "robot": bot.name, **result.to_dict(per_frame=per_frame), "notes": notes}
    if json_out:
        emit_json(out)
    else:
        for note in notes:
            console.print(f"[yellow]warning:[/yellow] {escape(note)}", soft_wrap=True)
        _print_verdict(bot.name, result)
    if result.unstable:
        console.print(f"error: {bot.name}: {escape(result.instability)}; the dance was not scored", soft_wrap=True,
                      markup=True, highlight=False)
        raise typer.Exit(UNSTABLE_EXIT_CODE)
    if result.fell:
        raise typer.Exit(3)


def _print_verdict(name: str, result: SimulationResult) -> None:
    """``name: stood`` or ``fell at t_f (why)`` and the completion ratio (not for a diverged simulation, which
    scores nothing), then each limit violation of the commanded angles, on stderr."""
    if not result.unstable:
        verdict = "[green]stood[/green]" if not result.fell else \
            f"[red]fell at {result.fall_time_s:.2f} s[/red] ({escape(result.fall_reason or '')})"
        console.print(f"{name}: {verdict}; completion {100 * result.completion_ratio:.2f} % of {result.duration_s:.2f} s")
    for v in result.violations:
        console.print(f"  [yellow]{v.kind} limit[/yellow] {v.joint}: {v.value:.3f} vs {v.limit:.3f} at {v.time_s:.2f} s "
                      f"({v.count} frames)")


def _simulate_ensemble(bot, dance: Path, traj, notes: list[str], json_out: bool) -> None:
    """``choreo simulate --servos ensemble``: a table member x completion (or JSON); exit code 4 if any
    member's simulation diverged, else 3 if any member fell."""
    from choreo.motion.servos import play_on_ensemble, servo_ensemble, servo_ranges

    members = play_on_ensemble(bot, traj, servo_ensemble(bot))
    rows = [m.to_dict() for m in members]
    if json_out:
        emit_json({"dance": str(dance), "robot": bot.name, "servos": "ensemble",
                   "ranges": servo_ranges(bot).source, "members": rows, "notes": notes})
    else:
        for note in notes:
            console.print(f"[yellow]warning:[/yellow] {escape(note)}", soft_wrap=True)
        table = Table("member", "completion", "fell at", "servo figures", title=f"{bot.name}: {escape(str(dance))}")
        for m in members:
            r = m.result
            completion = "not scored" if r.unstable else f"{100 * r.completion_ratio:.1f} %"
            fell = "diverged" if r.unstable else ("-" if not r.fell else f"{r.fall_time_s:.2f} s")
            table.add_row(m.variant.name, completion, fell, escape(m.variant.describe()))
        Console().print(table)
        stood = sum(not m.result.fell for m in members)
        console.print(f"{bot.name}: stood on {stood} of {len(members)} servo models "
                      f"(ranges: {servo_ranges(bot).source})", soft_wrap=True)
    if any(m.result.unstable for m in members):
        raise typer.Exit(UNSTABLE_EXIT_CODE)
    if any(m.result.fell for m in members):
        raise typer.Exit(3)
