"""The typer application and the shared error handling of every command."""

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
    add_completion=False,
    pretty_exceptions_enable=False,
)

console = Console(stderr=True)
state = {"debug": False}


def emit_json(obj: Any) -> None:
    """Print one JSON document on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2, default=str) + "\n")
    sys.stdout.flush()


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
