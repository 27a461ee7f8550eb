"""The stages after G (choreo.body.stages) and where a checkpoint keeps them: beside G's config
(format 2), or, in checkpoints written before, as three flags inside it (format 1, still read)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from choreo.body.balance import DanceStabilizer
from choreo.body.stages import FLAGS, StageConfig, build_stages
from choreo.body.stepping import TRAINING_STEPS, StepConfig, Stepper
from choreo.errors import CheckpointError
from choreo.model.checkpoint import MODEL_FILE, MODEL_VERSION, ModelCheckpoint, load_model, save_torch_atomic
from choreo.model.generate import dance_angles, generate
from choreo.model.generator import Generator, GeneratorConfig, generate_angles
from choreo.paths import builtin_checkpoints_dir


def _checkpoint(robot, stages: StageConfig) -> ModelCheckpoint:
    torch.manual_seed(0)
    config = GeneratorConfig(joints=robot.dof, channels=8)
    g = Generator(config, robot.lower, robot.upper, base_pose=robot.stand_pose)
    return ModelCheckpoint(
        robot=robot.name, joint_names=robot.joint_names, lower=robot.lower, upper=robot.upper,
        stand_pose=robot.stand_pose, velocity_limit=robot.velocity_limit,
        feature_mean=np.zeros(18), feature_std=np.ones(18), generator_config=config.to_dict(),
        generators={"dancehat": g.state_dict(), "g_only": g.state_dict()}, stages=stages)


def test_stage_config_round_trips_and_refuses_unknown_flags():
    stages = StageConfig(plant_feet=True, balance_filter=True)
    assert StageConfig.from_dict(stages.to_dict()) == stages and stages.any
    assert not StageConfig.none().any and StageConfig.from_dict({}) == StageConfig.none()
    assert set(stages.to_dict()) == set(FLAGS)
    with pytest.raises(ValueError, match="unknown stage flags"):
        StageConfig.from_dict({"plant_feet": True, "wobble": True})
    with pytest.raises(TypeError):
        GeneratorConfig.from_dict({"joints": 3, "plant_feet": True})  # the flags are no part of G's shape


def test_split_moves_the_old_flags_out_of_gs_config():
    old = {**GeneratorConfig(joints=3).to_dict(), "balance_filter": True, "plant_feet": True, "step_feet": False}
    rest, stages = StageConfig.split(old)
    assert stages == StageConfig(plant_feet=True, balance_filter=True)
    assert GeneratorConfig.from_dict(rest) == GeneratorConfig(joints=3)
    assert StageConfig.split(rest) == (rest, StageConfig())


def test_build_stages_is_the_one_builder(nao):
    base = nao.stand_pose
    assert build_stages(nao, StageConfig(), base) is None
    both = build_stages(nao, StageConfig(plant_feet=True, balance_filter=True), base)
    assert isinstance(both, DanceStabilizer) and both.plant and both.balance is not None
    only_filter = build_stages(nao, StageConfig(balance_filter=True), base)
    assert not only_filter.plant and only_filter.balance is not None
    assert build_stages(nao, StageConfig(step_feet=True), base).config == StepConfig()
    training = build_stages(nao, StageConfig(step_feet=True), base, guards=False)
    assert isinstance(training, Stepper) and training.config == TRAINING_STEPS


def test_a_checkpoint_keeps_its_stages_beside_g(nao, tmp_path):
    stages = StageConfig(balance_filter=True)
    _checkpoint(nao, stages).save(tmp_path / MODEL_FILE)
    raw = torch.load(tmp_path / MODEL_FILE, weights_only=True)
    assert raw["version"] == MODEL_VERSION == 2
    assert raw["generator"]["stages"] == stages.to_dict()
    assert not set(FLAGS) & set(raw["generator"]["config"])
    loaded = load_model(tmp_path, nao)
    assert loaded.stages == stages
    features = torch.randn(200, 18, generator=torch.Generator().manual_seed(0)).numpy()
    g = loaded.generator("dancehat")
    expected = build_stages(nao, stages, g.base_pose.numpy()).apply(generate_angles(g, features))
    np.testing.assert_array_equal(generate(tmp_path, features), expected)  # the robot named by the checkpoint
    np.testing.assert_array_equal(dance_angles(g, features, loaded.stages, nao), expected)
    np.testing.assert_array_equal(generate(g, features), generate_angles(g, features))  # a bare G: no stages


def test_a_format_1_checkpoint_loads_with_its_flags_moved(nao, tmp_path):
    """Written before the stages had their own entry: the flags in G's config, version 1."""
    new = _checkpoint(nao, StageConfig()).to_dict()
    old = {**new, "version": 1}
    old["generator"] = {"config": {**new["generator"]["config"], "balance_filter": True, "plant_feet": True,
                                   "step_feet": False}, "states": new["generator"]["states"]}
    save_torch_atomic(tmp_path / MODEL_FILE, old)
    loaded = load_model(tmp_path, nao)
    assert loaded.stages == StageConfig(plant_feet=True, balance_filter=True)
    assert not set(FLAGS) & set(loaded.generator_config)
    assert loaded.generator().config == GeneratorConfig(joints=nao.dof, channels=8)


def test_a_newer_or_damaged_stage_entry_is_refused(nao, tmp_path):
    data = _checkpoint(nao, StageConfig()).to_dict()
    save_torch_atomic(tmp_path / "newer.pt", {**data, "version": MODEL_VERSION + 1})
    with pytest.raises(CheckpointError, match="newer choreo"):
        load_model(tmp_path / "newer.pt")
    data["generator"]["stages"] = {"plant_feet": True, "hover": True}
    save_torch_atomic(tmp_path / "bad.pt", data)
    with pytest.raises(CheckpointError, match="incomplete"):
        load_model(tmp_path / "bad.pt")


@pytest.mark.parametrize("name, stages", [("nao", StageConfig(plant_feet=True, balance_filter=True)),
                                          ("op2", StageConfig(step_feet=True))])
def test_the_shipped_checkpoints_read_their_stages(name, stages, tmp_path):
    """The shipped models hold their stages; the same model in format 1 (the flags in G's config, as the
    models before them were saved) reads the same stages from its flags."""
    path = builtin_checkpoints_dir() / name / MODEL_FILE
    data = torch.load(path, weights_only=True)
    assert data["version"] == MODEL_VERSION and load_model(path).stages == stages
    flags = data["generator"].pop("stages")
    data["generator"]["config"] = {**data["generator"]["config"], **flags}
    save_torch_atomic(tmp_path / "format1.pt", {**data, "version": 1})
    loaded = load_model(tmp_path / "format1.pt")
    assert loaded.stages == stages and not set(FLAGS) & set(loaded.generator_config)
