"""Every ``--json`` output has a documented shape, and the real output matches it.

Each command with ``--json`` has ``docs/schemas/<command>.schema.json`` (JSON Schema draft 2020-12) and a
table in ``docs/json.md`` rendered from it (``tools/json_tables.py``); a command that gains ``--json``
without a schema, or a schema of no such command, fails here, and so does a stale table.

Validated against its schema, the output of the command itself (run in-process, on small inputs):
``robots``, ``add-robot`` (the tiny test biped), ``remove-robot``, ``simulate`` (``--servos nominal`` with
``--per-frame``, and ``--servos ensemble``) on a 1.5 s dance, ``features`` and ``dance`` on a 4 s song
(an untrained model), ``preview --png``, ``retarget`` and ``prepare`` on a 4 s cut of a shared Tang 2018
sequence (skipped without the shared data), ``evaluate`` (Table II with ``--robust 1``, and ``--stages``)
on that prepared set, and ``play --dry-run`` against the stand-in NAO of tests/test_play.py (skipped
without ``qi``).

Validated on what its real result-building code returns, the command being too slow for this file:
``train`` (:func:`choreo.cli.learn.train_json` of :func:`choreo.training.report.training_summary` on a
small :class:`~choreo.training.state.Progress` of real :class:`~choreo.training.report.EpochRecord`\\ s;
tests/test_add_robot.py runs the real ``choreo train --json``, marked slow).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch
from jsonschema import Draft202012Validator

from choreo.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ROOT / "docs" / "schemas"
DOC = ROOT / "docs" / "json.md"
DATA = Path(__file__).parent / "data"


def _tables():
    spec = importlib.util.spec_from_file_location("json_tables", ROOT / "tools" / "json_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _schema(command: str) -> dict:
    return json.loads((SCHEMAS / f"{command}.schema.json").read_text(encoding="utf-8"))


def _strict(text: str):
    """``text`` parsed as strict JSON (NaN and Infinity are not JSON)."""
    def refuse(constant: str):
        raise AssertionError(f"{constant} in the JSON output")

    return json.loads(text, parse_constant=refuse)


def check(command: str, doc) -> None:
    """``doc`` is valid against the command's schema (every error listed)."""
    validator = Draft202012Validator(_schema(command))
    errors = []
    for error in validator.iter_errors(doc):
        for e in error.context or [error]:  # a oneOf: why each alternative does not match
            errors.append(f"{'/'.join(map(str, e.absolute_path)) or '(root)'}: {e.message[:300]}")
    assert not errors, f"choreo {command} --json does not match docs/schemas/{command}.schema.json:\n" + "\n".join(errors)


def run_json(capsys, command: str, *args: str, code: int = 0):
    """``choreo COMMAND ARGS --json`` in-process: its exit code, then its stdout validated and returned."""
    capsys.readouterr()
    assert main([command, *args, "--json"]) == code, capsys.readouterr().err
    doc = _strict(capsys.readouterr().out)
    check(command, doc)
    return doc


# --- every --json has a schema, every schema a --json, every schema a table ---------------------
def _json_commands() -> set[str]:
    import typer

    from choreo.cli.app import app

    group = typer.main.get_command(app)
    return {name for name, command in group.commands.items()
            if any("--json" in getattr(p, "opts", ()) for p in command.params)}


def test_every_json_output_has_a_schema_and_every_schema_a_command():
    schemas = {p.name.removesuffix(".schema.json") for p in SCHEMAS.glob("*.schema.json")}
    commands = _json_commands()
    assert commands - schemas == set(), "commands with --json but no docs/schemas/<command>.schema.json"
    assert schemas - commands == set(), "schemas of no command with --json"
    assert len(commands) >= 12


@pytest.mark.parametrize("path", sorted(SCHEMAS.glob("*.schema.json")), ids=lambda p: p.name)
def test_schemas_are_valid_draft_2020_12(path):
    schema = json.loads(path.read_text(encoding="utf-8"))
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    Draft202012Validator.check_schema(schema)
    assert schema["title"] == f"choreo {path.name.removesuffix('.schema.json')} --json"


def test_docs_json_md_has_every_table_up_to_date():
    tables = _tables()
    text = DOC.read_text(encoding="utf-8")
    assert sorted(tables.blocks(text)) == sorted(tables.schemas()), "docs/json.md needs one block per schema"
    assert tables.rendered_doc(text, tables.schemas()) == text, "docs/json.md is stale: python tools/json_tables.py"


def test_emit_json_prints_strict_json(capsys):
    from choreo.cli.app import emit_json

    emit_json({"ratio": float("nan"), "values": np.array([1.0, np.inf]), "count": np.int64(3), "path": Path("a")})
    assert _strict(capsys.readouterr().out) == {"ratio": None, "values": [1.0, None], "count": 3, "path": "a"}


# --- the commands' real output ------------------------------------------------------------------
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("json_shapes")


@pytest.fixture(scope="module")
def song(work) -> Path:
    """4 s of clicks at 120 bpm over a quiet tone."""
    sr = 22_050
    t = np.arange(4 * sr) / sr
    y = 0.1 * np.sin(2 * np.pi * 220 * t) + 0.6 * (np.mod(t, 0.5) < 0.02) * np.sin(2 * np.pi * 1000 * t)
    path = work / "song.wav"
    sf.write(path, y.astype(np.float32), sr)
    return path


@pytest.fixture(scope="module")
def checkpoint(nao, work) -> Path:
    """An untrained G (16 channels) whose dance stays near the stand pose."""
    from choreo.model.checkpoint import ModelCheckpoint
    from choreo.model.generator import Generator, GeneratorConfig

    torch.manual_seed(0)
    config = GeneratorConfig(joints=nao.dof, channels=16)
    g = Generator(config, nao.lower, nao.upper, init_pose=nao.stand_pose)
    folder = work / "model"
    folder.mkdir()
    ModelCheckpoint(robot=nao.name, joint_names=nao.joint_names, lower=nao.lower, upper=nao.upper,
                    stand_pose=nao.stand_pose, velocity_limit=nao.velocity_limit, feature_mean=np.zeros(18),
                    feature_std=np.ones(18), generator_config=config.to_dict(),
                    generators={"dancehat": g.state_dict(), "g_only": g.state_dict()}).save(folder / "model.pt")
    return folder


@pytest.fixture(scope="module")
def short_dance(nao, work) -> Path:
    """1.5 s of the head and an arm swinging, as choreo's .npz."""
    from choreo.motion.safety import make_safe
    from choreo.motion.trajectory import Trajectory

    t = np.arange(150)[:, None] / 100.0
    angles = np.repeat(nao.stand_pose[None], len(t), axis=0)
    angles[:, nao.joint_names.index("HeadYaw")] += 0.3 * np.sin(2 * np.pi * t[:, 0])
    angles[:, nao.joint_names.index("LShoulderPitch")] -= 0.3 * np.sin(np.pi * t[:, 0])
    path = work / "short.npz"
    make_safe(nao, Trajectory.from_fps(nao.joint_names, angles)).save(path)
    return path


@pytest.fixture(scope="module")
def tang_cut(work, song) -> Path:
    """The first 4 s of the shared DANCE_C_2 (25 fps) with the 4 s test song as its audio."""
    from choreo.paths import shared_dir

    source = shared_dir() / "reference" / "dance" / "tang2018" / "DANCE_C_2"
    if not source.is_dir():
        pytest.skip(f"{source} not in the shared data")
    data = json.loads((source / "skeletons.json").read_text())
    frames = 100
    folder = work / "tang" / "DANCE_T_1"
    folder.mkdir(parents=True)
    (folder / "skeletons.json").write_text(json.dumps(
        {"length": frames, "center": data["center"][:frames], "skeletons": data["skeletons"][:frames]}))
    (folder / "config.json").write_text(json.dumps({"start_position": 0, "end_position": frames}))
    (folder / "audio.wav").write_bytes(song.read_bytes())
    return folder


def test_robots(capsys):
    rows = run_json(capsys, "robots")
    assert {"nao", "op2"} <= {r["name"] for r in rows}


def test_add_robot_and_remove_robot(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path))
    added = run_json(capsys, "add-robot", str(DATA / "tiny_biped" / "tiny.xml"), "--name", "shape_biped")
    assert added["name"] == "shape_biped" and added["stands"]
    assert "shape_biped" in {r["name"] for r in run_json(capsys, "robots")}
    removed = run_json(capsys, "remove-robot", "shape_biped")
    assert removed["removed"] == "shape_biped"


def test_simulate_nominal_and_ensemble(capsys, short_dance):
    nominal = run_json(capsys, "simulate", str(short_dance), "--robot", "nao", "--per-frame")
    assert nominal["completion_ratio"] == 1.0 and len(nominal["stability"]) >= 150  # and the ramps
    ensemble = run_json(capsys, "simulate", str(short_dance), "--robot", "nao", "--servos", "ensemble")
    assert ensemble["members"][0]["member"] == "nominal"


def test_features(capsys, song):
    summary = run_json(capsys, "features", str(song))
    assert summary["dims"] == 18 and summary["out"] is None


def test_dance(capsys, song, checkpoint, work):
    report = run_json(capsys, "dance", str(song), "--robot", "nao", "--export", str(work / "dance.json"),
                      "--checkpoint", str(checkpoint))
    assert report["verified"] and report["servo_check"]["servos"] == "ensemble"


def test_preview_png(capsys, short_dance, work):
    result = run_json(capsys, "preview", str(short_dance), "--robot", "nao", "--png", str(work / "still.png"),
                      "--size", "160x120")
    assert result["kind"] == "png"


def test_retarget(capsys, tang_cut, work):
    result = run_json(capsys, "retarget", str(tang_cut), "--robot", "nao", "--out", str(work / "direct.npz"))
    assert result["human"]["format"] == "tang2018" and result["limb_errors"]


@pytest.fixture(scope="module")
def prepared(tang_cut, work) -> tuple[Path, dict]:
    """``choreo prepare --json`` on the cut: the folder and the JSON (validated by test_prepare)."""
    import contextlib
    import io

    out = work / "prepared"
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert main(["prepare", str(tang_cut.parent), "--robot", "nao", "--out", str(out), "--json"]) == 0
    return out, _strict(stdout.getvalue())


def test_prepare(prepared):
    _, doc = prepared
    check("prepare", doc)
    assert [s["name"] for s in doc["samples"]] == ["DANCE_T_1"]


def test_evaluate_table_robust_and_stages(capsys, prepared, checkpoint):
    folder, _ = prepared
    common = ["--robot", "nao", str(folder), "--checkpoint", str(checkpoint), "--threads", "2"]
    table = run_json(capsys, "evaluate", *common, "--robust", "1")
    assert table["robust"]["copies"] == 1 and "robust_completion" in table["methods"]["dancehat"]
    ablation = run_json(capsys, "evaluate", *common, "--stages", "none,all")
    assert list(ablation["levels"]) == ["none", "all"]


def _printed(obj, capsys):
    """``obj`` as :func:`choreo.cli.app.emit_json` prints it, read back."""
    from choreo.cli.app import emit_json

    capsys.readouterr()
    emit_json(obj)
    return _strict(capsys.readouterr().out)


def test_train_summary(capsys):
    """``choreo train --json`` as :func:`choreo.cli.learn.train_json` builds it from the summary of a
    training of 2 pre-training and 2 adversarial epochs (the second stable), D's predictions pooled."""
    from choreo.cli.learn import train_json
    from choreo.training.config import TrainConfig
    from choreo.training.report import EpochRecord, training_summary
    from choreo.training.state import Progress

    history = [EpochRecord("pretrain", 1, 0.08, 1.0).to_dict(), EpochRecord("pretrain", 2, 0.05, 2.0).to_dict(),
               EpochRecord("adversarial", 3, 0.06, 4.0, bce=0.7, completion_ratio=0.8, min_completion_ratio=0.6,
                           completion=[1.0, 0.6], d_auc=float("nan")).to_dict(),
               EpochRecord("adversarial", 4, 0.065, 6.0, bce=0.6, completion_ratio=1.0, min_completion_ratio=1.0,
                           completion=[1.0, 1.0], stable=True, stable_epochs=1, d_auc=0.9, gate_legs=0.3,
                           motion_all=0.45, motion_legs=0.2, motion_rest=0.7, upper_share=0.5).to_dict()]
    bins = 20
    histogram = [[30] * bins, [0] * (bins - 5) + [4] * 5]
    progress = Progress(history=history, pretrain_done=2, adversarial_done=2, stable_epochs=1, best_epoch=4,
                        elapsed_s=6.5, base_fraction=0.75, leg_gate_start=0.5, body_gate_start=1.0,
                        d_histograms=[histogram, histogram])
    summary = training_summary(progress, "nao", ["a", "b"], TrainConfig(pretrain_epochs=2, epochs=2))
    doc = _printed(train_json("nao", Path("ck"), summary), capsys)
    check("train", doc)
    assert doc["dancehat_epoch"] == 4 and doc["fall_prediction"]["epochs"] == 2
    assert doc["dancehat_motion_ratio"] == 0.45  # below 0.6: the note says what was measured
    assert doc["motion_note"] == ("motion ratio 0.45 of the dancer's, below the target 0.6: legs 0.20 (G's leg "
                                  "gate 0.30; it started at 0.50, where wider starts fell), the rest 0.70 (the reaction "
                                  "limit kept a factor of 0.50 of it on average, where the planted feet cannot give "
                                  "the floor reaction it asks for)")
    from choreo.cli.learn import _print_summary

    _print_summary(summary, {"model": Path("ck/model.pt")})  # what train prints without --json
    printed = " ".join(capsys.readouterr().err.split())  # the console is stderr
    assert "done: 2 pre-training + 2 adversarial epochs" in printed and "DanceHAT model from epoch 4" in printed
    assert "motion ratio 0.45 of the dancer's" in printed and "model: ck/model.pt" in printed
    history[-1]["motion_all"] = 0.6
    assert training_summary(progress, "nao", ["a", "b"], TrainConfig())["motion_note"] == ""  # the target met
    before = training_summary(Progress(), "nao", [], TrainConfig())  # nothing trained yet: nulls
    check("train", _printed(train_json("nao", Path("ck"), before), capsys))


def test_play_dry_run(capsys, short_dance, nao, work):
    pytest.importorskip("qi")
    from naoqi_standin import StandInNao
    from test_play import BODY_NAMES, nao_limits, stand_init

    from choreo.export.naoqi import write_naoqi
    from choreo.motion.trajectory import Trajectory

    dance = work / "play.json"
    write_naoqi(dance, nao, Trajectory.load(short_dance))
    robot = StandInNao(BODY_NAMES, nao_limits(), stand_init())
    try:
        host, port = robot.url.removeprefix("tcp://").rsplit(":", 1)
        result = run_json(capsys, "play", str(dance), "--ip", host, "--port", port, "--audio", StandInNao.SONG,
                          "--dry-run")
    finally:
        robot.close()
    assert result["dry_run"] and {c["name"] for c in result["checks"]} >= {"joints", "angles", "speeds"}


def test_an_undocumented_key_or_a_wrong_type_fails(capsys, song):
    """The schemas are closed: a key that docs/json.md does not list is an error, as is a wrong type."""
    from jsonschema import ValidationError

    summary = run_json(capsys, "features", str(song))
    with pytest.raises(ValidationError, match="surprise"):
        Draft202012Validator(_schema("features")).validate({**summary, "surprise": 1})
    with pytest.raises(ValidationError):
        Draft202012Validator(_schema("features")).validate({**summary, "tempo_bpm": "fast"})
