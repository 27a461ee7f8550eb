"""The typer application and the shared error handling of every command.

Shell completion is typer's: ``choreo --install-completion`` (the shell it runs in: bash, zsh, fish,
PowerShell) and ``choreo --show-completion`` (the script, to install by hand). The script calls
``choreo`` again with ``_CHOREO_COMPLETE`` set; :func:`complete_robot` answers ``--robot`` from the
robot folders alone (no robot is loaded, nothing is compiled, nothing is fetched).
"""

from __future__ import annotations

import json
import sys
from typing import Any

import typer
from rich.console import Console

app = typer.Typer(
    name="choreo",
    help="Turn a song into a dance your humanoid robot performs without falling.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
)

console = Console(stderr=True)
state = {"debug": False}


def emit_json(obj: Any) -> None:
    """Print one JSON document on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()


def complete_robot(incomplete: str) -> list[str]:
    """The robots whose name starts with ``incomplete`` (shell completion of ``--robot``): the names of
    :func:`choreo.robot.registry.robot_names`, read from the folders, no model loaded."""
    from choreo.robot.registry import robot_names

    try:
        return [name for name in robot_names() if name.startswith(incomplete)]
    except OSError:  # an unreadable robots folder: no completion rather than a traceback in the shell
        return []


def complete_user_robot(incomplete: str) -> list[str]:
    """The imported robots whose name starts with ``incomplete`` (``choreo remove-robot NAME``)."""
    from choreo.robot.registry import robot_dirs

    try:
        return [path.name for path, builtin in robot_dirs() if not builtin and path.name.startswith(incomplete)]
    except OSError:
        return []


def version() -> str:
    """choreo's version: the installed distribution's, else the package's own ``__version__``."""
    from importlib import metadata

    try:
        return metadata.version("choreo")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        from choreo import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        sys.stdout.write(f"choreo {version()}\n")
        raise typer.Exit(0)


@app.callback()
def _root(debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
          _version: bool = typer.Option(False, "--version", is_eager=True, callback=_print_version,
                                        help="Print choreo's version and exit.")) -> None:
    from choreo.logs import quiet_libraries

    state["debug"] = debug
    quiet_libraries()  # a command with --verbose calls it again with its own setting
