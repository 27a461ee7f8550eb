"""Shell completion (typer's): ``--robot`` offers the known robots, ``--show-completion`` prints the script,
``--install-completion`` writes it and sources it from ``~/.bashrc``.

Completion runs the way the shell script runs it: ``choreo`` with ``_CHOREO_COMPLETE=complete_bash`` and
the words typed so far in ``COMP_WORDS``/``COMP_CWORD``; it prints one candidate a line and exits 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_cli

from choreo.cli.main import main

#: Every command with a --robot option, with what comes before it on the command line.
ROBOT_COMMANDS = [["dance", "song.mp3"], ["simulate", "dance.json"], ["preview", "dance.json"], ["retarget", "D"],
                  ["prepare", "data"], ["train"], ["evaluate", "data"]]


def _complete(monkeypatch, capsys, words: list[str]) -> list[str]:
    """The candidates bash would offer for the last of ``words`` (``""``: a new word)."""
    monkeypatch.setenv("_CHOREO_COMPLETE", "complete_bash")
    monkeypatch.setenv("COMP_WORDS", " ".join(["choreo", *words]))
    monkeypatch.setenv("COMP_CWORD", str(len(words)))
    with pytest.raises(SystemExit) as stop:
        main(words)
    assert stop.value.code == 0
    return capsys.readouterr().out.split()


@pytest.mark.parametrize("before", ROBOT_COMMANDS, ids=lambda words: words[0])
def test_robot_option_offers_the_known_robots(before, monkeypatch, capsys):
    offered = _complete(monkeypatch, capsys, [*before, "--robot", ""])
    assert {"nao", "op2"} <= set(offered)
    assert _complete(monkeypatch, capsys, [*before, "-r", "o"]) == ["op2"]


def test_robot_completion_loads_no_robot(monkeypatch, capsys):
    """Completion reads the robot folders' names only: no robot.toml parsed, no MuJoCo model compiled."""
    from choreo.robot import registry

    def refuse(*_args, **_kwargs):
        raise AssertionError("completion loaded a robot")

    monkeypatch.setattr(registry.Robot, "from_dir", refuse)
    monkeypatch.setattr(registry, "_CACHE", {})
    assert {"nao", "op2"} <= set(_complete(monkeypatch, capsys, ["dance", "song.mp3", "--robot", ""]))


def test_remove_robot_offers_imported_robots_only(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path))
    (tmp_path / "robots" / "mine").mkdir(parents=True)
    (tmp_path / "robots" / "mine" / "robot.toml").write_text("")
    assert _complete(monkeypatch, capsys, ["remove-robot", ""]) == ["mine"]
    assert "mine" in _complete(monkeypatch, capsys, ["simulate", "d.json", "--robot", ""])


def test_commands_complete(monkeypatch, capsys):
    assert _complete(monkeypatch, capsys, ["da"]) == ["dance"]


def test_show_completion_prints_the_script(monkeypatch, capsys):
    # typer takes the shell as a value (instead of detecting the shell it runs in) with this variable
    monkeypatch.setenv("_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION", "1")
    with pytest.raises(SystemExit) as stop:
        main(["--show-completion", "bash"])
    assert stop.value.code == 0
    script = capsys.readouterr().out
    assert "_CHOREO_COMPLETE=complete_bash" in script and "complete -o default -F _choreo_completion choreo" in script
    monkeypatch.delenv("_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION")
    monkeypatch.setenv("_CHOREO_COMPLETE", "source_bash")  # what the script's installer asks for
    with pytest.raises(SystemExit):
        main([])
    assert capsys.readouterr().out.strip() == script.strip()


def test_install_completion_writes_the_script_that_bashrc_sources(capsys, tmp_path):
    """``choreo --install-completion bash`` in a process of its own, HOME in tmp_path; then a real bash
    sources that .bashrc and its completion function offers the robots."""
    assert main(["--help"]) == 0
    assert "--install-completion" in capsys.readouterr().out
    # the shell as a value, not detected from the process that runs the test
    env = {"HOME": str(tmp_path), "_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION": "1"}
    proc = run_cli("--install-completion", "bash", env=env)
    script = tmp_path / ".bash_completions" / "choreo.sh"
    assert proc.returncode == 0, proc.stderr
    assert f"completion installed in {script}" in proc.stdout
    assert "complete -o default -F _choreo_completion choreo" in script.read_text()
    assert f"source '{script}'" in (tmp_path / ".bashrc").read_text().splitlines()
    assert run_cli("--install-completion", "bash", env=env).returncode == 0  # again: sourced once
    assert (tmp_path / ".bashrc").read_text().count("source ") == 1
    words = 'COMP_WORDS=(choreo dance song.mp3 --robot n); COMP_CWORD=4; _choreo_completion choreo'
    shell = subprocess.run(["bash", "--norc", "--noprofile", "-c",
                            f'source "$HOME/.bashrc"; {words}; printf "%s\\n" "${{COMPREPLY[@]}}"'],
                           check=False, capture_output=True, text=True, timeout=120,
                           env={**os.environ, **env, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"})
    assert shell.returncode == 0, shell.stderr
    assert shell.stdout.split() == ["nao"]


def test_completion_through_the_installed_entry_point():
    """As the shell calls it: a process of its own, the candidates on stdout, exit code 0."""
    proc = run_cli(env={"_CHOREO_COMPLETE": "complete_bash", "COMP_WORDS": "choreo dance song.mp3 --robot n",
                        "COMP_CWORD": "4"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["nao"] and proc.stderr == ""
