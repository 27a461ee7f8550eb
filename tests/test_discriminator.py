"""D as a fall predictor: its model-based inputs, old checkpoints, and falls it was not fitted to.
Real MuJoCo and torch."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch

from choreo.model.discriminator import Discriminator, DiscriminatorConfig
from choreo.model.support_features import POSITION_SCALE, ROTATION_SCALE, SupportFeatures
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.kinematics import Kinematics
from choreo.runtime import seed_everything
from choreo.training.config import TrainConfig
from choreo.training.fall_prediction import roc_auc
from choreo.training.losses import discriminator_loss, fall_labels
from choreo.training.networks import build_discriminator


def _axial(rotation: np.ndarray) -> np.ndarray:
    return 0.5 * np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])


@pytest.mark.parametrize("which", ["nao", "op2", "tiny"])
def test_support_features_are_mujocos_feet_and_centre_of_mass(which, nao, op2, tiny_robot):
    robot = {"nao": nao, "op2": op2, "tiny": tiny_robot}[which]
    features, kinematics = SupportFeatures.from_robot(robot), Kinematics(robot)
    rng = np.random.default_rng(0)
    poses = robot.lower + rng.random((20, robot.dof)) * (robot.upper - robot.lower)
    raw = features.raw(torch.from_numpy(poses)).numpy()  # float64 angles: computed in float64
    scale = POSITION_SCALE * float(features.length)
    for pose, row in zip(poses, raw):
        position, rotation, com = kinematics.relative_feet(pose)
        np.testing.assert_allclose(row[:3] * scale, position, atol=1e-6)
        np.testing.assert_allclose(row[3:6] * ROTATION_SCALE, _axial(rotation), atol=1e-6)
        np.testing.assert_allclose(row[6:] * scale, com, atol=1e-6)
    stand = torch.as_tensor(robot.stand_pose, dtype=torch.float32)
    np.testing.assert_allclose(features(stand).numpy(), 0.0, atol=1e-5)  # zero at the stand pose


def test_support_features_pass_gradients_to_the_angles(nao):
    features = SupportFeatures.from_robot(nao)
    pose = torch.as_tensor(nao.stand_pose + 0.1, dtype=torch.float64)[None].requires_grad_()
    assert torch.autograd.gradcheck(features, (pose,), eps=1e-6, atol=1e-5)


def test_old_discriminators_load_and_read_what_they_read_before(nao, tmp_path):
    old = {"joints": nao.dof, "hidden": 64, "layers": 1, "embed": 64, "fps": 100.0, "stride": 2}
    config = DiscriminatorConfig.from_dict(old)
    assert not (config.support or config.accel or config.hazard) and config.inputs == 2 * nao.dof
    made = Discriminator(config, nao.lower, nao.upper, nao.velocity_limit)
    torch.save({"config": old, "state": made.state_dict()}, tmp_path / "d.pt")  # as saved before the new fields
    saved = torch.load(tmp_path / "d.pt", weights_only=True)
    D = Discriminator.from_state(saved["config"], saved["state"])
    assert D.support is None and D.embed[0].in_features == 2 * nao.dof
    angles = torch.as_tensor(np.tile(nao.stand_pose, (1, 50, 1)), dtype=torch.float32)
    unit = 2 * (angles - D.lower) / (D.upper - D.lower) - 1
    torch.testing.assert_close(D.inputs(angles), torch.cat([unit, torch.zeros_like(unit)], dim=-1))
    assert not TrainConfig.from_dict({}).d_support and TrainConfig().d_support  # old trainings resume without


def test_a_support_discriminator_round_trips_through_its_saved_state(nao, tmp_path):
    D = build_discriminator(nao, TrainConfig(d_hidden=16), torch.device("cpu"))
    assert D.config.support and D.support is not None
    torch.save({"config": D.spec()["config"], "state": D.state_dict()}, tmp_path / "d.pt")
    saved = torch.load(tmp_path / "d.pt", weights_only=True)
    again = Discriminator.from_state(saved["config"], saved["state"])  # no robot needed
    angles = torch.as_tensor(nao.stand_pose + 0.2 * np.random.default_rng(1).standard_normal((2, 60, nao.dof)),
                             dtype=torch.float32)
    with torch.no_grad():
        torch.testing.assert_close(again(angles), D.eval()(angles))


def test_support_features_computed_before_give_the_same_logits(nao):
    """The training keeps each window's support features in the replay buffer; D reads them as it
    would have computed them."""
    D = build_discriminator(nao, TrainConfig(d_hidden=16), torch.device("cpu"))
    angles = torch.as_tensor(nao.stand_pose + 0.2 * np.random.default_rng(3).standard_normal((2, 61, nao.dof)),
                             dtype=torch.float32)
    with torch.no_grad():
        cached = D.support_inputs(angles)
        assert cached.shape == (2, 61, 9) and float(cached.abs().max()) > 0.1
        torch.testing.assert_close(D.logits(angles, support=cached), D.logits(angles))


def test_a_hazard_discriminator_never_lowers_its_fall_probability(nao):
    config = DiscriminatorConfig(joints=nao.dof, hidden=16, hazard=True)
    D = Discriminator(config, nao.lower, nao.upper, nao.velocity_limit)
    angles = torch.as_tensor(nao.stand_pose + 0.3 * np.random.default_rng(2).standard_normal((3, 80, nao.dof)),
                             dtype=torch.float32)
    with torch.no_grad():
        p = D(angles)
        logits = D.logits(angles)
    assert bool((p[:, 1:] >= p[:, :-1] - 1e-6).all()) and bool((p > 0).all())
    torch.testing.assert_close(torch.sigmoid(logits), p)  # the logits are those of the probability


def _tiny_windows(robot, rng: np.random.Generator, count: int, frames: int = 200) -> np.ndarray:
    """Windows (count, frames, J) of sums of sines on every joint, each of its own amplitude, rising
    from the stand pose over 0.5 s: some stand, some topple the tiny biped."""
    t = np.arange(frames) / 100.0
    amplitude = rng.uniform(0.0, 0.4, (count, 1, robot.dof))
    frequency = rng.uniform(0.3, 2.0, (count, 1, robot.dof))
    phase = rng.uniform(0.0, 2 * np.pi, (count, 1, robot.dof))
    motion = amplitude * (np.sin(2 * np.pi * frequency * t[:, None] + phase) - np.sin(phase))
    return np.clip(robot.stand_pose + motion * np.minimum(1.0, t / 0.5)[:, None], robot.lower, robot.upper)


def _labelled(robot, windows: np.ndarray) -> torch.Tensor:
    with Simulator(robot, nthread=1) as sim:
        results = sim.play_many([Trajectory.from_fps(robot.joint_names, w) for w in windows])
    frames = windows.shape[1]
    return torch.tensor([int(np.argmax(r.fallen)) if r.fell else frames for r in results])


def test_d_predicts_falls_of_motions_it_was_not_fitted_to(tiny_robot):
    """D as a new training builds it, fitted briefly to MuJoCo's falls of one set of motions, ranks
    the fallen frames of another set above the standing ones (per-frame ROC AUC against F_t)."""
    begin = time.perf_counter()
    seed_everything(0, threads=1)
    rng = np.random.default_rng(0)
    fit_x, held_x = _tiny_windows(tiny_robot, rng, 140), _tiny_windows(tiny_robot, rng, 60)
    fit_f, held_f = _labelled(tiny_robot, fit_x), _labelled(tiny_robot, held_x)
    for falls in (fit_f, held_f):
        assert 0.2 < float((falls < 200).float().mean()) < 0.8  # both classes are there
    D = build_discriminator(tiny_robot, TrainConfig(d_hidden=32), torch.device("cpu"))
    assert D.config.support
    opt = torch.optim.Adam(D.parameters(), lr=3e-3)
    x, y = torch.as_tensor(fit_x, dtype=torch.float32), fall_labels(fit_f, 200)
    inputs = D.inputs(x)  # no gradients needed: fitting moves D's weights only
    for _ in range(150):
        rows = torch.from_numpy(rng.integers(0, len(x), 32))
        loss = discriminator_loss(D.read(inputs[rows]), y[rows])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        prob = D.eval()(torch.as_tensor(held_x, dtype=torch.float32)).numpy()
    auc = roc_auc(prob, fall_labels(held_f, 200).numpy())
    assert auc >= 0.85, (auc, time.perf_counter() - begin)
