"""``choreo robots``, ``choreo add-robot``, ``choreo simulate``."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from choreo.cli.app import app, console, emit_json


def robot_summary(robot) -> dict:
    return {
        "name": robot.name,
        "display_name": robot.config.display_name,
        "dof": robot.dof,
        "joints": list(robot.joint_names),
        "mass_kg": round(robot.mass_kg, 4),
        "height_m": round(robot.height_m, 4),
        "builtin": robot.builtin,
        "path": str(robot.config.root),
    }


@app.command("robots")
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
                      "built-in" if r["builtin"] else "user", r["display_name"])
    Console().print(table)


@app.command("simulate")
def simulate_command(
    dance: Path = typer.Argument(..., help="Dance file (.npz or any format choreo exports)."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots')."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    per_frame: bool = typer.Option(False, "--per-frame", help="Include F_t for every frame in the JSON."),
) -> None:
    """Play a dance in MuJoCo: fall time t_f, completion ratio t_f/T, limit violations."""
    from choreo.export import read_dance
    from choreo.robot import load_robot
    from choreo.simulation import simulate as simulate_dance

    bot = load_robot(robot)
    traj = read_dance(dance, bot)
    result = simulate_dance(bot, traj)
    out = {"dance": str(dance), "robot": bot.name, **result.to_dict(per_frame=per_frame)}
    if json_out:
        emit_json(out)
        return
    verdict = "[green]stood[/green]" if not result.fell else f"[red]fell at {result.fall_time_s:.2f} s[/red] ({result.fall_reason})"
    console.print(f"{bot.name}: {verdict}; completion {100 * result.completion_ratio:.2f} % of {result.duration_s:.2f} s")
    for v in result.violations:
        console.print(f"  [yellow]{v.kind} limit[/yellow] {v.joint}: {v.value:.3f} vs {v.limit:.3f} at {v.time_s:.2f} s ({v.count} frames)")
