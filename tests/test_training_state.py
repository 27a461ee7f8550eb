"""The training state and the checkpoint folder's rules (choreo.training.state), and the training
pairs (choreo.training.data.TrainingDance from choreo.training.prepared.PreparedDance). Real torch,
real MuJoCo, real files."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest
import torch

from choreo.cli.main import main as cli_main
from choreo.errors import CheckpointError, ChoreoError, OutputExistsError
from choreo.model.checkpoint import STATE_FILE, load_torch, save_torch_atomic
from choreo.robot import load_robot
from choreo.training import state
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance, training_dances
from choreo.training.prepared import PreparedDance
from choreo.training.trainer import Trainer

HEADER = {"format", "kind", "version", "robot", "joint_names", "config", "dataset"}


def _dance(nao, name: str = "sway", seconds: float = 3.0) -> TrainingDance:
    """A real-shaped pair: noise music features, the arms swaying around the stand pose at 1 Hz."""
    frames = int(seconds * 100)
    rng = np.random.default_rng(0)
    t = np.arange(frames)[:, None] / 100.0
    arms = np.array(["Shoulder" in n or "Elbow" in n for n in nao.joint_names])
    angles = nao.stand_pose + 0.3 * np.sin(2 * np.pi * t) * arms
    return TrainingDance.validated(name, rng.normal(size=(frames, 18)), angles, nao.dof)


def _config(**kw) -> TrainConfig:
    base = dict(seed=1, pretrain_epochs=2, epochs=2, windows_per_epoch=2, window_s=1.0, ramp_s=0.25, d_steps=2,
                d_batch=4, buffer_size=16, threads=1, channels=8, d_hidden=8, base_fractions=(0.5,),
                gate_start_refine_steps=1, d_warmup_epochs=0)
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def trained(nao, tmp_path_factory):
    """A finished tiny training: 2 pre-training and 2 adversarial epochs saved in its folder."""
    folder = tmp_path_factory.mktemp("trained")
    trainer = Trainer(nao, [_dance(nao)], folder, _config())
    trainer.run()
    return folder, trainer


def _same(a, b, where: str = "") -> list[str]:
    """Where two saved values differ (tensors bit for bit, the rest by type and value)."""
    if isinstance(a, torch.Tensor):
        return [] if isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b) else [where]
    if isinstance(a, dict):
        if not isinstance(b, dict) or set(a) != set(b):
            return [where]
        return [w for k in a for w in _same(a[k], b[k], f"{where}/{k}")]
    if isinstance(a, (list, tuple)):
        if type(a) is not type(b) or len(a) != len(b):
            return [where]
        return [w for k, (x, y) in enumerate(zip(a, b)) for w in _same(x, y, f"{where}[{k}]")]
    return [] if type(a) is type(b) and a == b else [where]


def test_the_state_holds_the_header_the_parts_and_the_progress_each_once(trained):
    folder, trainer = trained
    saved = load_torch(folder / STATE_FILE, "training state")
    parts = {p.key for p in state.PARTS}
    progress = {f.name for f in fields(state.Progress)}
    assert not HEADER & parts and not HEADER & progress and not parts & progress
    assert set(saved) == HEADER | parts | progress
    p = trainer.progress  # the tiny training reached every kind of bookkeeping
    assert p.pretrain_done == 2 and p.adversarial_done == 2 and len(p.history) == 4
    assert p.g_only is not None and p.best is not None and p.anchor is not None
    assert p.leg_gate_start is not None and isinstance(p.best_key, tuple)


def test_a_resumed_trainer_holds_exactly_the_saved_state(trained, nao):
    """Every part and every field of the state file comes back: the resumed trainer's own state
    equals the file's, tensor for tensor, type for type."""
    folder, _ = trained
    saved = load_torch(folder / STATE_FILE, "training state")
    resumed = Trainer(nao, [_dance(nao)], folder, resume=True)
    resumed.close()
    assert _same(saved, resumed.training_state()) == []


def test_progress_round_trips_every_field_through_the_file(tmp_path):
    """Each field set away from its default survives ``to_state``, a weights-only file and ``from_state``."""
    weights = {"w": torch.arange(3.0)}
    progress = state.Progress(
        history=[{"phase": "pretrain", "epoch": 1, "mse": 0.5}], pretrain_done=3, adversarial_done=2,
        stable_epochs=1, last_falls=[None, 17], g_only=weights, best=weights, best_key=(0.0, -1.0, 0.25),
        best_epoch=5, elapsed_s=12.5, leg_scale=0.75, blend_share=0.5, base_fraction=0.75, leg_gate_start=0.3,
        body_gate_start=0.95, anchor={"generator": weights, "opt_g": {"state": {}, "param_groups": []}},
        step_scale=0.6, stability_boost=1.8, body_share=0.25, leg_margin=0.125, start_note="fell", limit_reaction=True,
        stop_reason="time limit", d_histograms=[[[3, 0], [1, 2]]])
    defaults = state.Progress()
    changed = [f.name for f in fields(progress) if _same(getattr(progress, f.name), getattr(defaults, f.name))]
    assert len(changed) == len(fields(progress))  # the test covers every field
    save_torch_atomic(tmp_path / "progress.pt", progress.to_state())
    back = state.Progress.from_state(torch.load(tmp_path / "progress.pt", weights_only=True))
    for f in fields(progress):
        assert _same(getattr(progress, f.name), getattr(back, f.name)) == [], f.name


def test_states_saved_before_the_later_fields_load_with_their_defaults():
    progress = state.Progress(last_falls=[None], step_scale=0.5, leg_gate_start=0.3)
    saved = progress.to_state()
    optional = [f.name for f in fields(state.Progress) if f.metadata["optional"]]
    assert {"leg_gate_start", "body_gate_start", "anchor", "step_scale", "stability_boost", "body_share",
            "leg_margin", "start_note", "stop_reason", "limit_reaction", "d_histograms"} == set(optional)
    old = {k: v for k, v in saved.items() if k not in optional}
    assert state.Progress.from_state(old) == replace(progress, step_scale=1.0, leg_gate_start=None)
    with pytest.raises(KeyError):
        state.Progress.from_state({k: v for k, v in saved.items() if k != "stable_epochs"})


def test_the_folder_rules(trained, nao, tmp_path):
    folder, _ = trained
    state.check_training_folder(tmp_path / "new", nao, resume=False, force=False)  # nothing there yet
    state.check_training_folder(folder, nao, resume=True, force=False)
    state.check_training_folder(folder, nao, resume=False, force=True)  # start over
    with pytest.raises(OutputExistsError, match="--force"):
        state.check_training_folder(folder, nao, resume=False, force=False)
    with pytest.raises(CheckpointError, match="nothing to resume"):
        state.check_training_folder(tmp_path / "new", nao, resume=True, force=False)
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(OutputExistsError, match="is a file"):
        state.check_training_folder(tmp_path / "a_file", nao, resume=False, force=True)
    with pytest.raises(CheckpointError, match="nao"):
        state.check_training_folder(folder, load_robot("op2"), resume=True, force=False)
    with pytest.raises(CheckpointError, match="other dances"):
        state.load_for_resume(folder, nao, [_dance(nao, "another")])


def test_the_cli_applies_the_folder_rules_before_reading_the_data(tmp_path, capsys):
    missing_data = str(tmp_path / "no_such_data")  # never read: the folder is refused first
    assert cli_main(["train", "--robot", "nao", "--data", missing_data, "--out", str(tmp_path), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: nothing to resume") and "Traceback" not in err
    (tmp_path / "file").write_text("x")
    assert cli_main(["train", "--robot", "nao", "--data", missing_data, "--out", str(tmp_path / "file")]) == 2
    assert "is a file" in capsys.readouterr().err


def test_a_resume_keeps_its_config_but_takes_new_epochs_and_threads(trained):
    folder, trainer = trained
    saved = load_torch(folder / STATE_FILE, "training state")
    cfg = state.resolved_config(saved, TrainConfig(seed=99), epochs=7, threads=3)
    assert cfg == replace(trainer.config, epochs=7, threads=3)
    fresh = TrainConfig(seed=99)
    assert state.resolved_config(None, fresh) == replace(fresh, torch_threads=fresh.resolved_torch_threads())
    assert fresh.torch_threads == 0  # the caller's config is not changed


# --- training pairs ------------------------------------------------------------------------------
def test_a_training_dance_is_checked_and_trimmed(nao):
    good = _dance(nao)
    dance = TrainingDance.validated("x", good.features[:250], good.angles, nao.dof)
    assert dance.frames == 250 and dance.features.dtype == np.float32 and dance.angles.dtype == np.float64
    bad = {"(frames, 18)": (good.features[:, :17], good.angles), "joints": (good.features, good.angles[:, :5]),
           "shorter than 2 s": (good.features[:150], good.angles[:150])}
    for message, (features, angles) in bad.items():
        with pytest.raises(ChoreoError, match=message):
            TrainingDance.validated("x", features, angles, nao.dof)
    angles = good.angles.copy()
    angles[10, 3] = np.nan
    with pytest.raises(ChoreoError, match="NaN"):
        TrainingDance.validated("x", good.features, angles, nao.dof)


def test_a_prepared_dance_becomes_a_training_dance_in_the_robots_joint_order(nao):
    good = _dance(nao)
    order = np.random.default_rng(1).permutation(nao.dof)
    names = tuple(nao.joint_names[j] for j in order)
    prepared = PreparedDance("p", good.features, good.angles[:, order], names, None, 0.0, "nao")
    (dance,) = training_dances([prepared], nao)
    np.testing.assert_array_equal(dance.angles, good.angles)
    with pytest.raises(ChoreoError, match="prepared for robot 'op2'"):
        training_dances([replace(prepared, robot="op2")], nao)
    with pytest.raises(ChoreoError, match="no column for joints"):
        training_dances([replace(prepared, angles=good.angles[:, order[1:]], joint_names=names[1:])], nao)
