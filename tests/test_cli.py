"""Usage mistakes on the command line: one ``error:`` line naming the command's help, exit code 2."""

from __future__ import annotations

import pytest

from choreo.cli.main import main


@pytest.mark.parametrize(("argv", "expected"), [
    (["prepare", "data", "--robot", "op2", "--out", "x", "--genre", "rumba"], "No such option: --genre; see 'choreo prepare --help'"),
    (["dance"], "Missing argument 'song'; see 'choreo dance --help'"),
    (["dnace", "song.mp3"], "No such command 'dnace'"),
    (["train", "--robot", "nao", "--data", "d", "--epochs", "many"], "Invalid value for '--epochs'"),
    (["train", "--robot", "nao", "--data", "d", "--stages", "some"], "'some' is not a training's stages; give 'all' or 'none'"),
    (["train", "--robot", "nao", "--data", "d", "--stages", "none", "--step-feet"], "--step-feet is a stage"),
])
def test_usage_error_is_one_line_with_exit_2(argv, expected, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert expected in err


def test_help_exits_0(capsys):
    assert main(["--help"]) == 0
    assert "dance" in capsys.readouterr().out
