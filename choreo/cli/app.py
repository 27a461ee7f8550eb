"""The typer application and the shared error handling of every command.

Shell completion is typer's: ``choreo --install-completion`` (the shell it runs in: bash, zsh, fish,
PowerShell) and ``choreo --show-completion`` (the script, to install by hand). The script calls
``choreo`` again with ``_CHOREO_COMPLETE`` set; :func:`complete_robot` answers ``--robot`` from the
robot folders alone (no robot is loaded, nothing is compiled, nothing is fetched).
"""

from __future__ import annotations

import json
import math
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
    """Print one JSON document on stdout (each command's shape: docs/json.md, docs/schemas/).

    Strict JSON: a figure that is undefined (NaN, such as the motion ratio of a dance whose human
    reference does not move) or infinite is ``null``; numpy values are plain numbers and lists; anything else
    JSON has no type for (a path) is its ``str``."""
    sys.stdout.write(json.dumps(json_safe(obj), indent=2, default=str, allow_nan=False) + "\n")
    sys.stdout.flush()


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as None and numpy scalars and arrays as Python numbers and lists, in
    dicts, lists and tuples."""
    if type(obj).__module__ == "numpy" and hasattr(obj, "tolist"):  # a numpy scalar or array
        obj = obj.tolist()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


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
