"""The layout (issue 25): the network, the model-based stages and the checkpoint import one way.

Imports are read from the source with ``ast``, those inside functions included (a deferred import
is still an arrow), and resolved to choreo's modules: ``from choreo.training import checkpoint``
is an arrow to ``choreo.training.checkpoint``, ``from choreo.robot import load_robot`` one to
``choreo.robot``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "choreo"

#: the generation chain, top to bottom; among these modules every arrow must point down
CHAIN = ("choreo.training.evaluate", "choreo.training.trainer", "choreo.generate", "choreo.training.checkpoint",
         "choreo.generator", "choreo.stages", "choreo.stepping", "choreo.balance", "choreo.support", "choreo.signal")


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Every module ``path`` imports (top-level names for outside packages, full names for choreo's)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules)
    return out


def _choreo_imports(name: str, modules: dict[str, Path]) -> set[str]:
    return {m for m in _imports(modules[name], modules) if m in modules and m != name}


def _within(imported: set[str], prefixes: tuple[str, ...]) -> set[str]:
    return {m for m in imported if any(m == p or m.startswith(p + ".") for p in prefixes)}


def test_the_generator_is_the_network_only():
    """G's module builds no stage, loads no checkpoint and needs no robot."""
    modules = _modules()
    imported = _choreo_imports("choreo.generator", modules)
    banned = ("choreo.balance", "choreo.stepping", "choreo.support", "choreo.stages", "choreo.generate",
              "choreo.training", "choreo.robot", "choreo.simulation")
    assert not _within(imported, banned), imported
    assert imported <= {"choreo.errors", "choreo.signal"}, imported


def test_signal_is_numpy_only():
    modules = _modules()
    outside = {m.split(".")[0] for m in _imports(modules["choreo.signal"], modules)}
    assert outside <= {"__future__", "numpy", "scipy"}, outside


@pytest.mark.parametrize("name", ["choreo.balance", "choreo.stepping", "choreo.support", "choreo.signal"])
def test_nothing_below_the_stages_imports_them(name):
    """The stages' module sits above balance, stepping and support; the network and the training
    sit above it."""
    modules = _modules()
    imported = _choreo_imports(name, modules)
    assert not _within(imported, ("choreo.stages", "choreo.generate", "choreo.generator", "choreo.training")), imported


def test_the_generation_chain_points_one_way():
    """Among the modules from evaluation down to the signal helpers, each imports only modules
    listed after it in :data:`CHAIN` (so no circle is left among them)."""
    modules = _modules()
    for i, name in enumerate(CHAIN):
        upward = _choreo_imports(name, modules) & set(CHAIN[:i])
        assert not upward, f"{name} imports {sorted(upward)}, above it"


def test_no_import_circle_through_the_generator():
    """No chain of choreo imports leads from choreo.generator back to itself."""
    modules = _modules()
    graph = {name: _choreo_imports(name, modules) for name in modules}
    seen, todo = set(), list(graph["choreo.generator"])
    while todo:
        name = todo.pop()
        assert name != "choreo.generator", "an import chain leads back to choreo.generator"
        if name not in seen:
            seen.add(name)
            todo.extend(graph.get(name, ()))
