"""Reading what a user gives choreo: regular files only, bounded sizes, JSON and TOML of bounded nesting.

Every song, dance or other file choreo opens on a user's behalf is checked by :func:`check_regular_file`
first, before it is opened: a named pipe (FIFO) would block the read until some other program writes to
it, ``/dev/urandom`` never ends, and a folder or a socket cannot be read at all. Text formats are read
whole, so :func:`read_text` refuses files larger than the caller's cap before reading a byte; JSON and TOML
nested deeper than :data:`MAX_NESTING` levels (a few hundred thousand ``[`` make Python's parsers
recurse past the interpreter's stack) are a clean error instead of a ``RecursionError``.

The caps on durations live here too, so that the audio and the dance side share them.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any, Callable

from choreo.errors import ChoreoError

MAX_DURATION_S = 3600.0
"""Longest song choreo accepts, seconds (60 min)."""

MAX_NESTING = 64
"""Deepest nesting of JSON or TOML arrays and objects choreo reads (its own files nest at most 5 deep)."""

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def file_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words: ``"a FIFO"`` (a named pipe), ``"a folder"``, ... (``"a regular file"``)."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return "a regular file" if stat.S_ISREG(mode) else "not a file"


def check_regular_file(path: str | os.PathLike, what: str, error: type[ChoreoError] = ChoreoError) -> os.stat_result:
    """The ``os.stat`` of ``path`` (links followed), after checking that it is a regular file.

    Never opens the file, so a FIFO cannot block. ``what`` names what was expected (``"an audio file"``);
    raises ``error`` with a message that says what the path is instead.
    """
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path} does not exist; give {what}") from None
    except OSError as exc:
        raise error(f"cannot read {path} ({exc.strerror or exc}); give {what}") from None
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path} is not a regular file ({file_kind(info.st_mode)}); give {what}")
    return info


def read_bytes(path: str | os.PathLike, what: str, error: type[ChoreoError], max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, refused (``error``) above ``max_bytes`` before any is read."""
    path = Path(path)
    size = check_regular_file(path, what, error).st_size
    if size > max_bytes:
        raise error(f"{path} is {_mib(size)}, more than {what} can be ({_mib(max_bytes)} at most); "
                    "give a smaller file")
    try:  # non-blocking open: a FIFO swapped in since the stat cannot block, and fstat catches it
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if not stat.S_ISREG(mode):
                raise error(f"{path} is not a regular file ({file_kind(mode)}); give {what}")
            data = f.read(max_bytes + 1)  # a file that grew since the stat is cut here, and refused
    except OSError as exc:
        raise error(f"cannot read {path} ({exc.strerror or exc}); give {what}") from None
    if len(data) > max_bytes:
        raise error(f"{path} is more than {_mib(max_bytes)}, more than {what} can be; give a smaller file")
    return data


def read_text(path: str | os.PathLike, what: str, error: type[ChoreoError], max_bytes: int) -> str:
    """UTF-8 text of the regular file ``path`` (at most ``max_bytes``); ``error`` if it is not UTF-8."""
    data = read_bytes(path, what, error, max_bytes)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path} is not UTF-8 text ({exc.reason} at byte {exc.start}); give {what}") from None


def parse_json(text: str, where: str, error: type[ChoreoError]) -> Any:
    """``json.loads(text)``, its arrays and objects at most :data:`MAX_NESTING` deep.

    ``where`` names the text in messages (a path, or "the metadata of PATH"). Raises ``error`` for
    invalid JSON and for nesting too deep, whether Python's parser gave up (``RecursionError``) or not.
    """
    return _parse(json.loads, json.JSONDecodeError, "JSON", text, where, error)


def optional_json_object(text: str) -> dict[str, Any]:
    """The JSON object in ``text`` (e.g. a metadata comment), or {} if it is none: invalid, not an object,
    or nested too deep."""
    try:
        value = parse_json(text, "the text", ChoreoError)
    except ChoreoError:
        return {}
    return value if isinstance(value, dict) else {}


def read_json(path: str | os.PathLike, what: str, error: type[ChoreoError], max_bytes: int) -> Any:
    """:func:`parse_json` of the regular UTF-8 file ``path`` of at most ``max_bytes``."""
    return parse_json(read_text(path, what, error, max_bytes), str(path), error)


def parse_toml(text: str, where: str, error: type[ChoreoError]) -> dict[str, Any]:
    """``tomllib.loads(text)`` with the same nesting bound as :func:`parse_json`."""
    import tomllib

    return _parse(tomllib.loads, tomllib.TOMLDecodeError, "TOML", text, where, error)


def _parse(loads: Callable[[str], Any], invalid: type[Exception], language: str, text: str, where: str,
           error: type[ChoreoError]) -> Any:
    """``loads(text)``; ``invalid`` (the parser's own error), recursion or nesting past
    :data:`MAX_NESTING` become ``error`` naming ``where``."""
    try:
        value = loads(text)
    except invalid as exc:
        raise error(f"{where} is not valid {language} ({exc})") from None
    except RecursionError:
        raise error(_too_deep(where, language)) from None
    if nesting_depth(value, MAX_NESTING) > MAX_NESTING:
        raise error(_too_deep(where, language))
    return value


def nesting_depth(value: Any, limit: int = MAX_NESTING) -> int:
    """Nesting depth of lists and dicts in ``value`` (a scalar: 0, ``[1]``: 1), counted up to ``limit + 1``.

    Iterative, so that it works on any depth without recursion; it stops as soon as ``limit`` is exceeded.
    """
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, list):
            children = item
        else:
            continue
        depth += 1
        deepest = max(deepest, depth)
        if deepest > limit:
            return deepest
        stack.extend((child, depth) for child in children if isinstance(child, (dict, list)))
    return deepest


def _too_deep(where: str, language: str) -> str:
    return (f"{where} nests {language} arrays or objects more than {MAX_NESTING} levels deep; "
            f"choreo reads at most {MAX_NESTING}: give a file choreo or the robot's tools wrote")


def _mib(size: int) -> str:
    return f"{size / 2**20:.1f} MiB"
