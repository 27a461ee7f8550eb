"""Entry point: registers every command module and maps errors to exit codes."""

from __future__ import annotations

import sys

import click
import typer

from choreo.cli import robots as _robots  # noqa: F401  (registers commands)
from choreo.cli import features as _features  # noqa: F401
from choreo.cli import preview as _preview  # noqa: F401
from choreo.cli import play as _play  # noqa: F401
from choreo.cli import dancer as _dancer  # noqa: F401
from choreo.cli import add_robot as _add_robot  # noqa: F401
from choreo.cli import learn as _learn  # noqa: F401
from choreo.cli import dance as _dance  # noqa: F401
from choreo.cli.app import app, state
from choreo.errors import ChoreoError


# typer >= 0.26 vendors click (typer._click): catch its classes as well as click's
_EXIT = tuple({click.exceptions.Exit, typer.Exit})
_ABORT = tuple({click.exceptions.Abort, typer.Abort})
_USAGE = tuple({click.ClickException} | {c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException"})


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; ``ChoreoError`` becomes ``error: ...`` on stderr and its exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    try:
        code = app(args=args, prog_name="choreo", standalone_mode=False)
        if code == 130:  # typer turns Ctrl-C into Exit(130) and, not standalone, returns the code
            sys.stderr.write("error: interrupted\n")
            return 130
    except ChoreoError as exc:
        if debug or state["debug"]:
            raise
        sys.stderr.write(f"error: {_one_line(str(exc))}\n")
        return exc.exit_code
    except _EXIT as exc:
        return exc.exit_code
    except _ABORT:
        sys.stderr.write("error: interrupted\n")
        return 130
    except _USAGE as exc:
        if debug:
            raise
        ctx = getattr(exc, "ctx", None)
        command = getattr(ctx, "command_path", "") or "choreo"
        sys.stderr.write(f"error: {_one_line(exc.format_message()).rstrip('.')}; see '{command} --help'\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130
    except Exception as exc:  # an unexpected failure: still one line unless --debug
        if debug:
            raise
        sys.stderr.write(f"error: internal error: {type(exc).__name__}: {_one_line(str(exc))}; rerun with --debug and report it\n")
        return 1
    return 0


def _one_line(text: str) -> str:
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
