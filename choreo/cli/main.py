"""Entry point: joins every command module's commands into one app and maps errors to exit codes."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator

import typer

from choreo.cli import add_robot, dance, dancer, features, learn, play, preview, report, robots
from choreo.cli.app import app, state
from choreo.errors import ChoreoError, Terminated
from choreo.fileio import DISK_FULL_ERRNOS

# the order of `choreo --help`
for _module in (robots, features, preview, play, dancer, add_robot, learn, dance, report):
    app.add_typer(_module.commands)

# typer >= 0.26 vendors click (typer._click) and no longer depends on it: reach click's classes through
# typer's public names only, so that choreo runs with or without click installed
_EXIT = (typer.Exit,)
_ABORT = (typer.Abort,)
_USAGE = tuple(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; ``ChoreoError`` becomes ``error: ...`` on stderr and its exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    try:
        with _terminate_on_signals():
            code = app(args=args, prog_name="choreo", standalone_mode=False)
        if code == 130:  # typer turns Ctrl-C into Exit(130) and, not standalone, returns the code
            _say("error: interrupted")
            return 130
        if isinstance(code, int) and code:  # a command's typer.Exit(n) (choreo simulate: 3 on a fall)
            return code
    except ChoreoError as exc:
        if debug or state["debug"]:
            raise
        terminating = [signum for signum in _RECEIVED if signum != signal.SIGINT]
        if terminating:  # the error came from the signal (a render whose ffmpeg was stopped, ...)
            return _stopped_by(terminating[0])
        _say(f"error: {_one_line(str(exc))}")
        return exc.exit_code
    except _EXIT as exc:
        return exc.exit_code
    except _ABORT:
        _say("error: interrupted")
        return 130
    except _USAGE as exc:
        if debug:
            raise
        ctx = getattr(exc, "ctx", None)
        command = getattr(ctx, "command_path", "") or "choreo"
        _say(f"error: {_one_line(exc.format_message()).rstrip('.')}; see '{command} --help'")
        return 2
    except KeyboardInterrupt:
        _say("error: interrupted")
        return 130
    except Terminated as exc:
        return _stopped_by(exc.signum)
    except Exception as exc:  # an unexpected failure: still one line unless --debug
        if debug or state["debug"]:
            raise
        if _RECEIVED:  # a library turned the signal's exception into its own (ctypes: ArgumentError)
            return _stopped_by(_RECEIVED[0])
        message, code = _unexpected(exc)
        _say(f"error: {message}")
        return code
    return 0


def _unexpected(exc: Exception) -> tuple[str, int]:
    """The message and exit code for an exception no command turned into a ChoreoError.

    A full disk, memory or recursion limit is the input's or the machine's doing (exit 2, with what
    to do); anything else is a defect (exit 1)."""
    detail = _one_line(str(exc))
    if isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:
        where = f" writing {exc.filename}" if exc.filename else ""
        return f"no space left on device{where} ({exc.strerror}); free some space or choose another output folder", 2
    if isinstance(exc, MemoryError):
        return (f"out of memory{f' ({detail})' if detail else ''}; try a shorter song or dance, a smaller "
                "preview size, or close other programs"), 2
    if isinstance(exc, RecursionError):
        return f"the input is nested too deeply to read ({detail}); give a file with less nesting", 2
    return f"internal error: {type(exc).__name__}: {detail}; rerun with --debug and report it", 1


#: Signals received while the current command ran (SIGINT, SIGTERM, SIGHUP), first first.
_RECEIVED: list[int] = []
_TERMINATING = ("SIGTERM", "SIGHUP")


@contextlib.contextmanager
def _terminate_on_signals() -> Iterator[None]:
    """While the command runs, SIGTERM and SIGHUP raise :class:`Terminated` in the main thread, so
    temporaries and child processes are cleaned up as on Ctrl-C; every signal is noted in
    :data:`_RECEIVED`. Ignored signals stay ignored."""
    _RECEIVED.clear()
    installed: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for name in _TERMINATING:
            signum = getattr(signal, name, None)
            if signum is not None and signal.getsignal(signum) is not signal.SIG_IGN:
                installed[signum] = signal.signal(signum, _raise_terminated)
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            installed[signal.SIGINT] = signal.signal(signal.SIGINT, _raise_interrupt)
    try:
        yield
    finally:
        for signum, previous in installed.items():
            signal.signal(signum, previous)


def _raise_terminated(signum: int, _frame: object) -> None:
    """Signal handler: the first SIGTERM/SIGHUP raises; later ones are ignored while cleaning up."""
    _RECEIVED.append(signum)
    for name in _TERMINATING:
        if hasattr(signal, name) and signal.getsignal(getattr(signal, name)) is _raise_terminated:
            signal.signal(getattr(signal, name), signal.SIG_IGN)
    raise Terminated(signum)


def _raise_interrupt(signum: int, frame: object) -> None:
    """Ctrl-C, as Python's own handler (KeyboardInterrupt every time), noted in :data:`_RECEIVED`."""
    _RECEIVED.append(signum)
    signal.default_int_handler(signum, frame)


def _stopped_by(signum: int) -> int:
    """Say that signal ``signum`` stopped the command; its exit code (130 for Ctrl-C, else 128 + signum)."""
    if signum == signal.SIGINT:
        _say("error: interrupted")
        return 130
    _say(f"error: terminated ({signal.Signals(signum).name})")
    return 128 + signum


def _say(line: str) -> None:
    """One line on stderr; a closed terminal (SIGHUP) is not an error of its own."""
    with contextlib.suppress(OSError, ValueError):
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _one_line(text: str) -> str:
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
