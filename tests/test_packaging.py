"""A plain (non-editable) wheel carries the built-in robots and checkpoints."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_contains_builtin_robots(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    wheel = next(tmp_path.glob("choreo-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for robot in ("nao", "op2"):
        for part in ("robot.toml", "README.md"):
            assert f"choreo/_data/robots/{robot}/{part}" in names
    assert "choreo/_data/robots/nao/nao.xml" in names and "choreo/_data/robots/op2/op2.xml" in names
    assert any(n.startswith("choreo/_data/checkpoints/") for n in names)
    assert "choreo/cli/main.py" in names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "choreo = choreo.cli.main:main" in zipfile.ZipFile(wheel).read(entry).decode()
