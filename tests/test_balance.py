"""The balance filter (choreo.body.balance): the ZMP it computes is where MuJoCo's floor pushes, and
moving the CoM against it keeps a robot standing that otherwise falls. Real MuJoCo physics."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import torch

from choreo.body.balance import BalanceFilter, DanceStabilizer, centroidal_motion, zero_moment_point
from choreo.body.stages import StageConfig
from choreo.body.support import leg_mask, plant_feet
from choreo.errors import ChoreoError
from choreo.model.generate import dance_angles
from choreo.model.generator import Generator, GeneratorConfig, generate_angles
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot import load_robot
from choreo.robot.kinematics import Kinematics
from choreo.signal import exponential_smoother


def _arm_swing(robot, amplitude: float, frequency: float, seconds: float = 10.0) -> np.ndarray:
    """(T, J) the stand pose with both shoulders pitching together (faded in over 1 s)."""
    T = int(seconds * 100)
    t = np.arange(T) / 100
    angles = np.repeat(robot.stand_pose[None], T, axis=0)
    for name in ("LShoulderPitch", "RShoulderPitch"):
        j = robot.joint_names.index(name)
        angles[:, j] -= amplitude * np.sin(2 * np.pi * frequency * t) * np.clip(t, 0.0, 1.0)
    return np.clip(angles, robot.lower, robot.upper)


def test_zmp_of_a_still_pose_is_under_its_centre_of_mass(nao):
    still = np.repeat(nao.stand_pose[None], 20, axis=0)
    com, momentum = centroidal_motion(nao, still)
    np.testing.assert_allclose(momentum, 0.0, atol=1e-9)
    np.testing.assert_allclose(zero_moment_point(nao, still), com[:, :2], atol=1e-9)
    assert 0.15 < com[0, 2] < 0.35  # m: NAO's CoM height when standing


def test_zmp_is_where_mujoco_floor_pushes(nao):
    """Arms swinging at 1 Hz: the centre of pressure of MuJoCo's contact forces follows the ZMP
    computed from the joint angles the robot reached."""
    m, cfg = nao.mj_model, nao.config
    commanded = Trajectory.from_fps(nao.joint_names, _arm_swing(nao, 0.5, 1.0, seconds=6.0))
    d = nao.data_at(commanded.angles[0])
    period = cfg.substeps * m.opt.timestep
    matrix, offset = nao._ctrl_map
    reached, pressure, force = [], [], np.zeros(6)
    for tick in range(int(6.0 / period)):
        d.ctrl[:] = nao.ctrl_from_angles(commanded.sample(np.array([tick * period])))[0]
        for _ in range(cfg.substeps):
            mujoco.mj_step(m, d)
        normal, moment = 0.0, np.zeros(2)
        for i in range(d.ncon):
            mujoco.mj_contactForce(m, d, i, force)
            normal += force[0]
            moment += force[0] * d.contact[i].pos[:2]
        pressure.append(moment / normal)
        reached.append(np.linalg.lstsq(matrix, d.qpos[nao.qpos_index] - offset, rcond=None)[0])
    assert d.qpos[2] > 0.8 * nao.stand_torso_height  # it stood
    zmp = zero_moment_point(nao, np.array(reached), reference=commanded.angles[0], fps=1.0 / period)
    pressure = np.array(pressure)
    late = slice(len(zmp) // 5, None)
    assert np.ptp(zmp[late, 0]) > 0.03  # the swing moves the ZMP by centimetres
    assert np.abs(zmp[late] - pressure[late]).mean() < 0.005  # m
    assert np.corrcoef(zmp[late, 0], pressure[late, 0])[0, 1] > 0.95


def test_exponential_smoother_solves_the_cart_table_equation():
    t = np.arange(3000) / 100
    signal = np.stack([np.sin(2 * np.pi * 0.7 * t), np.cos(2 * np.pi * 1.3 * t)], axis=1)
    tau = 17.0  # frames
    x = exponential_smoother(signal, tau)
    residual = x - tau ** 2 * np.gradient(np.gradient(x, axis=0), axis=0) - signal
    assert np.abs(residual[200:-200]).max() < 0.02
    np.testing.assert_allclose(exponential_smoother(np.ones((50, 1)), tau), 1.0)


def test_balance_filter_keeps_a_falling_dance_standing(nao):
    """Both arms swinging 0.8 rad at 1.5 Hz topple NAO; with its legs moving the CoM against the
    ZMP (feet kept planted, arms untouched) it stands through the same 10 s."""
    swing = _arm_swing(nao, 0.8, 1.5)
    balance = BalanceFilter(nao, nao.stand_pose)
    balanced = balance.apply(swing)
    legs = leg_mask(nao)
    np.testing.assert_array_equal(balanced[:, ~legs], swing[:, ~legs])
    assert np.all(balanced >= nao.lower) and np.all(balanced <= nao.upper)
    before = np.abs(balance.zmp(swing) - balance.target)[100:].max()
    after = np.abs(balance.zmp(balanced) - balance.target)[100:].max()
    assert after < 0.5 * before
    kinematics = Kinematics(nao)
    p0, r0, _ = kinematics.relative_feet(nao.stand_pose)
    for a in balanced[::50]:
        p, r, _ = kinematics.relative_feet(a)
        assert np.abs(p - p0).max() < 0.002 and np.abs(pin.log3(r0.T @ r)).max() < 0.01  # feet planted
    with Simulator(nao, nthread=1) as sim:
        raw_result, balanced_result = sim.play_many([Trajectory.from_fps(nao.joint_names, swing),
                                                     Trajectory.from_fps(nao.joint_names, balanced)])
    assert raw_result.fell
    assert not balanced_result.fell


def test_a_model_with_a_balance_filter_needs_its_robot(nao):
    g = Generator(GeneratorConfig(joints=nao.dof, channels=8), nao.lower, nao.upper, base_pose=nao.stand_pose)
    g.set_smoothed_joints(leg_mask(nao))
    stages = StageConfig(balance_filter=True)
    features = torch.randn(300, 18, generator=torch.Generator().manual_seed(0)).numpy()
    with pytest.raises(ChoreoError, match="robot"):
        dance_angles(g, features, stages)
    expected = BalanceFilter(nao, g.base_pose.numpy().astype(np.float64)).apply(generate_angles(g, features))
    np.testing.assert_allclose(dance_angles(g, features, stages, robot=nao), expected, atol=1e-9)


def test_a_model_that_plants_its_feet_plants_them_before_the_filter(nao):
    g = Generator(GeneratorConfig(joints=nao.dof, channels=8), nao.lower, nao.upper, base_pose=nao.stand_pose)
    g.set_smoothed_joints(leg_mask(nao))
    stages = StageConfig(balance_filter=True, plant_feet=True)
    with torch.no_grad():
        g.head.weight.mul_(5.0)  # legs far enough from the base for the planting to matter
    features = torch.randn(300, 18, generator=torch.Generator().manual_seed(1)).numpy()
    with pytest.raises(ChoreoError, match="robot"):
        dance_angles(g, features, stages)
    raw = generate_angles(g, features)
    base = g.base_pose.numpy().astype(np.float64)
    planted = plant_feet(nao, raw, base, stride=4)
    assert np.abs(planted - raw).max() > 1e-4  # the case is exercised
    expected = BalanceFilter(nao, base).apply(planted)
    np.testing.assert_allclose(dance_angles(g, features, stages, robot=nao), expected, atol=1e-9)
    np.testing.assert_allclose(DanceStabilizer(nao, base, plant=True, balance=False).apply(raw), planted, atol=1e-12)


@pytest.mark.parametrize("name", ["nao", "op2"])
def test_zmp_frame_is_the_resting_robots(name):
    """A leaning pose (stand + 3/4 of the way to the human dancers' median, soles coplanar) tips
    onto its soles when it is put down; the filter's frame is the settled one, so the ZMP of the
    still pose is where MuJoCo's floor pushes once the robot rests (relative to the left foot)."""
    from choreo.body.support import flatten_feet

    robot = load_robot(name)
    lean = robot.stand_pose.copy()
    legs = leg_mask(robot)
    lean[legs] += 0.25 * np.sign(robot.stand_pose[legs] + 1e-9) * np.minimum(0.4, robot.upper[legs] - robot.stand_pose[legs])
    lean = flatten_feet(robot, np.clip(lean, robot.lower, robot.upper))
    balance = BalanceFilter(robot, lean)
    m = robot.mj_model
    d = robot.data_at(lean)
    d.ctrl[:] = robot.ctrl_from_angles(lean)
    foot = m.body(robot.config.left_foot).id
    tipped = np.degrees(np.arccos(np.clip(d.xmat[foot].reshape(3, 3)[2, 2], -1, 1)))
    assert tipped > 2.0  # put down with its torso upright, the pose is not on its soles
    for _ in range(int(2.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    force, normal, moment = np.zeros(6), 0.0, np.zeros(2)
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, force)
        normal += force[0]
        moment += force[0] * d.contact[i].pos[:2]
    rotation = d.xmat[foot].reshape(3, 3)
    assert rotation[2, 2] > np.cos(np.radians(1.0))  # it rests on its sole
    measured = rotation.T[:2, :2] @ (moment / normal - d.xpos[foot][:2])
    foot_rotation, foot_position = balance._kinematics.rest  # the world of the filter's kinematics
    computed = foot_rotation.T[:2, :2] @ (balance.target - foot_position[:2])
    np.testing.assert_allclose(computed, measured, atol=0.006)


def test_a_zmp_spike_does_not_throw_the_legs(nao, shared):
    """The paper-mode NAO model's G (checkpoints/nao/paper.pt, no stages of its own) on the first 10 s of
    a Waltz it never saw, through the shipped model's stages: where the motion's vertical acceleration
    nears -g its ZMP spikes by metres; unclipped, the filter turns that into leg moves of two radians.
    Clipped to the robot's height, the filter's leg moves stay a third of that. (The shipped model's own
    dances have no such spike: it was found on the model before it, whose W_14 then stood clipped.)"""
    from choreo.model.checkpoint import default_checkpoint, load_model
    from choreo.music.features import features_for_file
    from choreo.paths import builtin_checkpoints_dir

    model = load_model(default_checkpoint("nao"), nao)
    base = model.generator("dancehat").base_pose.double().numpy()
    g = load_model(builtin_checkpoints_dir() / "nao" / "paper.pt", nao).generator("dancehat")
    features = features_for_file(shared / "reference" / "dance" / "tang2018" / "DANCE_W_22" / "audio.mp3").values[:1000]
    raw = generate_angles(g, features)  # G's own angles
    stages = DanceStabilizer(nao, base)
    filter_ = stages.balance
    planted = plant_feet(nao, raw, base, stride=4)
    error = np.linalg.norm(filter_.zmp(planted) - filter_.target, axis=1)
    assert error.max() > 10 * filter_.max_error_m  # the spike is there
    clipped = stages.apply(raw)
    filter_.max_error_m = np.inf
    unclipped = stages.apply(raw)
    legs = leg_mask(nao)
    thrown, kept = (np.abs(a[:, legs] - planted[:, legs]).max() for a in (unclipped, clipped))
    assert thrown > 1.5 and kept < thrown / 2.5


@pytest.mark.parametrize("name", ["nao", "op2"])
def test_nao_and_op2_keep_the_undamped_com_to_legs_map(name):
    """Their legs move the CoM well every way (above 0.28 of its height per rad): the damping
    (choreo.body.support.COM_REGION) leaves their map the plain pseudo-inverse."""
    from choreo.body.support import COM_REGION, support_jacobians

    robot = load_robot(name)
    balance = BalanceFilter(robot, robot.stand_pose)
    assert balance.com_singular_values.min() > 0.25 * balance.com_height_m > COM_REGION * balance.com_height_m
    feet, com = support_jacobians(robot, robot.stand_pose)
    _, singular, vt = np.linalg.svd(feet)
    null = vt[int((singular > 1e-6 * max(1.0, singular.max())).sum()):].T
    np.testing.assert_allclose(balance.com_to_legs, null @ np.linalg.pinv(com @ null), atol=1e-10)
    assert balance.max_gain == pytest.approx(1.0 / balance.com_singular_values.min())
