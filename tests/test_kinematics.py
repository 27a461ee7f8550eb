"""Run-time kinematics (choreo.robot.kinematics): CoM, momentum and foot Jacobians agree with MuJoCo's own."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from choreo.errors import RobotConfigError
from choreo.retarget.kinematics import RobotKinematics
from choreo.robot import load_robot
from choreo.robot.kinematics import Kinematics
from tests.test_retarget import smooth_random_angles


@pytest.fixture(scope="module", params=["nao", "op2"])
def robot(request):
    return load_robot(request.param)


def _floating(robot, angles: np.ndarray, seed: int = 0) -> mujoco.MjData:
    """MuJoCo data at ``angles`` (J,) with the root somewhere off the origin and turned (kinematics,
    CoM computed)."""
    m = robot.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    d.qpos[:3] = rng.uniform(-0.5, 0.5, 3)
    quaternion = rng.normal(size=4)
    d.qpos[3:7] = quaternion / np.linalg.norm(quaternion)
    d.qpos[robot.qpos_index] = robot.ctrl_from_angles(angles)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    return d


def _placed_by_left_foot(kin: Kinematics, data: list[mujoco.MjData]):
    """The placement that puts each frame's left foot where ``data`` has it."""
    left = kin.feet[0]
    return (np.full(len(data), left), np.stack([d.xmat[left].reshape(3, 3) for d in data]),
            np.stack([d.xpos[left] for d in data]))


def test_com_is_mujocos_subtree_com_wherever_a_foot_places_the_robot(robot):
    kin = Kinematics(robot)
    angles = smooth_random_angles(robot, 4, seed=1)
    data = [_floating(robot, a, seed=t) for t, a in enumerate(angles)]
    com, _ = kin.centroidal(angles, 100.0, [_placed_by_left_foot(kin, data)])[0]
    np.testing.assert_allclose(com, np.stack([d.subtree_com[0] for d in data]), atol=1e-12)
    swept = kin.sweep(angles, com=True)  # the model's own frame: the root fixed at qpos0
    for a, c in zip(angles, swept.com):  # MuJoCo's pose by pose, to rounding (the sweep runs in NumPy)
        np.testing.assert_allclose(kin.update(a, com=True).subtree_com[0], c, rtol=0, atol=1e-12)


def test_angular_momentum_is_mujocos(robot):
    """Arms swinging (the legs, hence the placement, still): the momentum from differences of the
    body frames matches MuJoCo's ``subtree_angmom`` at the analytic joint rates."""
    fps, frames = 2000.0, 41
    kin = Kinematics(robot)
    arms = np.array([n in set(robot.chains["left_arm"]) | set(robot.chains["right_arm"]) for n in robot.joint_names])
    t = np.arange(frames)[:, None] / fps
    phase = np.random.default_rng(2).uniform(0, 2 * np.pi, robot.dof)
    angles = robot.stand_pose + arms * 0.4 * np.sin(2 * np.pi * t + phase)
    rates = arms * 0.4 * 2 * np.pi * np.cos(2 * np.pi * t + phase)  # rad/s
    data = [_floating(robot, a, seed=7) for a in angles]
    _, momentum = kin.centroidal(angles, fps, [_placed_by_left_foot(kin, data)])[0]
    m = robot.mj_model
    for k in (frames // 4, frames // 2):
        d = data[k]
        d.qvel[:] = kin.dof_from_angles @ rates[k]
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        expected = d.subtree_angmom[0]
        assert np.linalg.norm(expected) > 1e-4
        np.testing.assert_allclose(momentum[k], expected, atol=1e-5 * np.linalg.norm(expected))


def test_foot_and_com_jacobians_match_finite_differences(robot):
    kin = Kinematics(robot)
    pose = smooth_random_angles(robot, 2, seed=3)[1]
    swept = kin.sweep(pose[None], kin.feet, com=True, jacobians=True, com_jacobian=True)
    step = 1e-6
    for j in range(robot.dof):
        up, down = pose.copy(), pose.copy()
        up[j] += step
        down[j] -= step
        a = kin.sweep(np.stack([up, down]), kin.feet, com=True)
        for k in range(2):
            linear = (a.positions[k, 0] - a.positions[k, 1]) / (2 * step)
            angular = pin.log3(a.rotations[k, 0] @ a.rotations[k, 1].T) / (2 * step)
            np.testing.assert_allclose(kin.to_angles(swept.linear[k, 0])[:, j], linear, atol=1e-7)
            np.testing.assert_allclose(kin.to_angles(swept.angular[k, 0])[:, j], angular, atol=1e-7)
        np.testing.assert_allclose(kin.to_angles(swept.com_jacobian[0])[:, j], (a.com[0] - a.com[1]) / (2 * step), atol=1e-7)


def test_chunked_centroidal_is_the_one_pass_result(nao_kinematics):
    """A song longer than one kinematics pass gives what a single pass over it gives."""
    kin = nao_kinematics
    angles = smooth_random_angles(kin.robot, 2300, seed=5)
    com, momentum = kin.centroidal(angles, 100.0)[0]
    positions, rotations = kin.placed_bodies(angles, [None])[0]
    whole_com, whole_momentum = kin._momentum(positions, rotations, 100.0)
    np.testing.assert_array_equal(com, whole_com)
    np.testing.assert_allclose(momentum, whole_momentum, rtol=0, atol=1e-15)


def test_the_default_placement_rests_the_left_sole_level_on_the_floor(nao_kinematics):
    kin = nao_kinematics
    rotation, position = kin.rest
    np.testing.assert_allclose(rotation[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
    reference = kin.robot.data_at(kin.reference)
    np.testing.assert_array_equal(position, reference.xpos[kin.feet[0]])
    com, _ = kin.centroidal(np.repeat(kin.reference[None], 3, axis=0), 100.0)[0]
    assert 0.0 < com[1, 2] < kin.robot.height_m


def test_retargeting_point_jacobians_are_the_run_time_ones(robot):
    """The retargeter's batched kinematics (root frame) and this one's (MuJoCo) move the feet alike."""
    kin = Kinematics(robot)
    names = [robot.config.left_foot, robot.config.right_foot]
    points = RobotKinematics(robot, names)
    angles = smooth_random_angles(robot, 2, seed=6)
    fk, origins, axes = points.forward(angles)
    root = 1  # the root body under <worldbody>, fixed in the model's frame
    swept = kin.sweep(angles, [root, *kin.feet], jacobians=True)
    for t in range(len(angles)):
        to_root = swept.rotations[0, t].T
        for p in range(2):
            mine = to_root @ kin.to_angles(swept.linear[p + 1, t])
            theirs = points.point_jacobians(fk, origins, axes, p, list(range(robot.dof)))[t]
            np.testing.assert_allclose(theirs, mine, atol=1e-9)
            np.testing.assert_allclose(fk[t, p], to_root @ (swept.positions[p + 1, t] - swept.positions[0, t]), atol=1e-9)


def test_a_robot_without_feet_has_kinematics_but_no_foot_frames(tiny_robot):
    config = dataclasses.replace(tiny_robot.config, left_foot="", right_foot="")
    footless = type(tiny_robot)(config)
    kin = Kinematics(footless)
    assert np.isfinite(kin.update(footless.stand_pose, com=True).subtree_com[0]).all()
    with pytest.raises(RobotConfigError, match="names no feet"):
        kin.relative_feet(footless.stand_pose)


@pytest.fixture(scope="module")
def nao_kinematics():
    return Kinematics(load_robot("nao"))
