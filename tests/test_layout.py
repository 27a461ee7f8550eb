"""The layout (issue 25): the network, the model-based stages and the checkpoint import one way.

Imports are read from the source with ``ast``, those inside functions included (a deferred import
is still an arrow), and resolved to choreo's modules: ``from choreo.training import checkpoint``
is an arrow to ``choreo.model.checkpoint``, ``from choreo.robot import load_robot`` one to
``choreo.robot``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "choreo"

#: the generation chain, top to bottom; among these modules every arrow must point down
CHAIN = ("choreo.training.evaluate", "choreo.training.trainer", "choreo.model.generate", "choreo.model.checkpoint",
         "choreo.model.generator", "choreo.body.stages", "choreo.body.stepping", "choreo.body.balance", "choreo.body.support", "choreo.signal")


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


def _family(name: str, modules: dict[str, Path]) -> set[str]:
    """``name`` and, for a package, every module in it."""
    return {m for m in modules if m == name or m.startswith(name + ".")}


def _within(imported: set[str], prefixes: tuple[str, ...]) -> set[str]:
    return {m for m in imported if any(m == p or m.startswith(p + ".") for p in prefixes)}


def test_the_generator_is_the_network_only():
    """G's module builds no stage, loads no checkpoint and needs no robot."""
    modules = _modules()
    imported = _choreo_imports("choreo.model.generator", modules)
    banned = ("choreo.body.balance", "choreo.body.stepping", "choreo.body.support", "choreo.body.stages", "choreo.model.generate",
              "choreo.training", "choreo.robot", "choreo.motion.simulation")
    assert not _within(imported, banned), imported
    assert imported <= {"choreo.errors", "choreo.signal", "choreo.runtime"}, imported  # runtime: torch threads


def test_signal_is_numpy_only():
    modules = _modules()
    outside = {m.split(".")[0] for m in _imports(modules["choreo.signal"], modules)}
    assert outside <= {"__future__", "numpy", "scipy"}, outside


@pytest.mark.parametrize("name", ["choreo.body.balance", "choreo.body.stepping", "choreo.body.support", "choreo.signal"])
def test_nothing_below_the_stages_imports_them(name):
    """The stages' module sits above balance, stepping and support; the network and the training
    sit above it. A package counts with every module in it."""
    modules = _modules()
    imported = set().union(*(_choreo_imports(m, modules) for m in _family(name, modules)))
    assert not _within(imported, ("choreo.body.stages", "choreo.model.generate", "choreo.model.generator", "choreo.training")), imported


def test_the_generation_chain_points_one_way():
    """Among the modules from evaluation down to the signal helpers, each imports only modules
    listed after it in :data:`CHAIN` (so no circle is left among them)."""
    modules = _modules()
    above: set[str] = set()
    for name in CHAIN:
        family = _family(name, modules)
        upward = set().union(*(_choreo_imports(m, modules) for m in family)) & above
        above |= family
        assert not upward, f"{name} imports {sorted(upward)}, above it"


def test_no_import_circle_through_the_generator():
    """No chain of choreo imports leads from choreo.model.generator back to itself."""
    modules = _modules()
    graph = {name: _choreo_imports(name, modules) for name in modules}
    seen, todo = set(), list(graph["choreo.model.generator"])
    while todo:
        name = todo.pop()
        assert name != "choreo.model.generator", "an import chain leads back to choreo.model.generator"
        if name not in seen:
            seen.add(name)
            todo.extend(graph.get(name, ()))


def _robot_modules(modules: dict[str, Path]) -> list[str]:
    return [name for name in modules if name == "choreo.robot" or name.startswith("choreo.robot.")]


def test_robot_imports_nothing_from_the_simulation():
    """``robot/`` sits below the simulation: the stand test gets its simulation from the caller
    (``choreo add-robot`` hands :func:`choreo.motion.simulation.hold_pose` in)."""
    modules = _modules()
    for name in _robot_modules(modules):
        imported = _choreo_imports(name, modules)
        assert not _within(imported, ("choreo.motion.simulation", "choreo.motion.trajectory", "choreo.motion.safety")), (name, imported)


def test_robot_imports_only_the_floor_below_it():
    """Outside ``robot/`` itself, a robot module imports only the package's base (errors, paths,
    files, input parsing, the version) and the signal helpers."""
    modules = _modules()
    floor = {"choreo", "choreo.errors", "choreo.paths", "choreo.fileio", "choreo.inputs", "choreo.signal"}
    for name in _robot_modules(modules):
        outside = {m for m in _choreo_imports(name, modules) if m not in _robot_modules(modules)}
        assert outside <= floor, (name, sorted(outside - floor))


def _calls(path: Path) -> set[str]:
    """The names of every function ``path`` calls (``f(...)`` and ``x.f(...)`` both give ``f``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Call):
            if isinstance(node.func, ast.Name):
                out.add(node.func.id)
            elif isinstance(node.func, ast.Attribute):
                out.add(node.func.attr)
    return out


def _imported_names(path: Path) -> set[str]:
    """``module.name`` for every ``from module import name`` in ``path``."""
    return {f"{node.module}.{a.name}" for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
            if isinstance(node, ast.ImportFrom) and node.module for a in node.names}


def _defined(path: Path) -> set[str]:
    """The names of the functions and classes ``path`` defines, at any depth."""
    kinds = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
    return {n.name for n in ast.walk(ast.parse(path.read_text(encoding="utf-8"))) if isinstance(n, kinds)}


def test_the_trainer_builds_eq_9_with_the_losses_module():
    """Eq. 9 is written once, in :func:`choreo.training.losses.generator_loss`: the trainer calls it
    and puts no similarity term of its own beside it; the replay buffer's F_t is
    :func:`~choreo.training.losses.fall_labels`."""
    modules = _modules()
    trainer = modules["choreo.training.trainer"]
    calls = _calls(trainer)
    assert "generator_loss" in calls
    assert "similarity_loss" not in calls  # L_sim over whole dances: losses.mean_similarity
    assert "choreo.training.losses.generator_loss" in _imported_names(trainer)
    assert "fall_labels" in _calls(modules["choreo.training.replay"])
    source = trainer.read_text(encoding="utf-8")
    assert "sim_loss + stab" not in source and "similarity_loss(o[None]" not in source


def test_one_timer_and_one_seeding():
    """The trainer and ``choreo dance`` time their stages with :class:`choreo.runtime.Stopwatch` and
    seed through :func:`choreo.runtime.seed_everything`; no other module seeds torch or numpy's global RNG."""
    modules = _modules()
    for name in ("choreo.training.trainer", "choreo.dance.pipeline"):
        assert {"choreo.runtime.Stopwatch", "choreo.runtime.seed_everything"} <= _imported_names(modules[name]), name
        assert not {"_Clock", "_Stopwatch", "configure_torch", "_seed_everything"} & _defined(modules[name]), name
    for name, path in modules.items():
        if name != "choreo.runtime":
            assert not {"manual_seed", "seed", "set_num_threads"} & _calls(path), name


#: The floors of the house, bottom to top (README "Layout", docs/architecture.md). A module may
#: import its own folder, the base, and any folder on a lower floor; folders on one floor do not
#: import each other.
BASE = {"choreo", "choreo.errors", "choreo.paths", "choreo.fileio", "choreo.inputs", "choreo.logs",
        "choreo.runtime", "choreo.signal"}
FLOORS = (("robot", "music", "human"), ("motion",), ("body", "export", "retarget", "importer", "report"),
          ("model", "preview", "nao"), ("training",), ("dance",), ("cli",), ("__main__",))


def _folder(name: str) -> str:
    return name.split(".")[1]


def _floor(folder: str) -> int:
    return next(i for i, floor in enumerate(FLOORS) if folder in floor)


def test_every_module_lives_on_a_floor():
    modules = _modules()
    for name in modules:
        if name not in BASE:
            assert any(_folder(name) in floor for floor in FLOORS), f"{name} is on no floor of FLOORS"


def test_every_arrow_points_down_the_house():
    """Every import between choreo's folders points to a lower floor (none up, none sideways)."""
    modules = _modules()
    wrong = []
    for name in modules:
        if name in BASE:
            assert _within(_choreo_imports(name, modules), ("choreo",)) <= BASE, name
            continue
        for other in _choreo_imports(name, modules) - BASE:
            if _folder(other) != _folder(name) and _floor(_folder(other)) >= _floor(_folder(name)):
                wrong.append(f"{name} -> {other}")
    assert not wrong, wrong


#: Rooms stay small: issue 25's "no module over about 500 lines, no function over about 80".
MAX_MODULE_LINES = 550
MAX_FUNCTION_LINES = 85


def test_no_module_or_function_is_a_big_room():
    big = []
    for name, path in _modules().items():
        source = path.read_text(encoding="utf-8")
        if source.count("\n") > MAX_MODULE_LINES:
            big.append(f"{name}: {source.count(chr(10))} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    big.append(f"{name}.{node.name}: {length} lines")
    assert not big, big


def test_each_command_module_owns_its_group_and_main_joins_them():
    """Commands register on their own module's ``commands`` group, never on the root app by
    importing a module for its side effects; ``choreo.cli.main`` joins every group."""
    import choreo.cli.main as cli_main

    joined = {group.typer_instance for group in cli_main.app.registered_groups}
    modules = _modules()
    for name, path in modules.items():
        if not name.startswith("choreo.cli.") or name in ("choreo.cli.app", "choreo.cli.main"):
            continue
        source = path.read_text(encoding="utf-8")
        assert "@app.command" not in source, name
        if "@commands.command" in source:
            module = __import__(name, fromlist=["commands"])
            assert module.commands in joined, f"{name}'s commands are not joined in choreo.cli.main"
    assert "noqa: F401" not in modules["choreo.cli.main"].read_text(encoding="utf-8")
