"""The NumPy forward kinematics over frames (choreo.robot.hinge_tree) against MuJoCo's own, pose by pose:
frames, inertial frames, the CoM and the Jacobians, with the root moving too; and ``Kinematics.sweep``
the same whichever way it runs."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from choreo.robot.hinge_tree import HingeTree
from choreo.robot.kinematics import Kinematics


def _poses(robot, frames: int = 60, seed: int = 0) -> np.ndarray:
    """(frames, nq): random joint angles within the limits, the free root moved and turned too."""
    m, rng = robot.mj_model, np.random.default_rng(seed)
    angles = np.clip(robot.stand_pose + rng.uniform(-0.6, 0.6, (frames, robot.dof)), robot.lower, robot.upper)
    qpos = np.tile(m.qpos0, (frames, 1))
    qpos[:, robot.qpos_index] = robot.ctrl_from_angles(angles)
    qpos[:, :3] += rng.normal(0.0, 0.1, (frames, 3))
    qpos[:, 3:7] += rng.normal(0.0, 0.3, (frames, 4))  # not normalised: MuJoCo normalises it
    return qpos


@pytest.mark.parametrize("name", ["tiny", "nao", "op2"])
def test_every_pose_is_mujocos_to_rounding(name, tiny_robot, nao, op2):
    robot = {"tiny": tiny_robot, "nao": nao, "op2": op2}[name]
    m = robot.mj_model
    assert HingeTree.supports(m)
    qpos = _poses(robot)
    posed = HingeTree(m).pose(qpos)
    ximat, com, com_jac = posed.ximat(), posed.com(), posed.com_jacobian()
    bodies = range(1, m.nbody)
    jacobians = {b: posed.body_jacobian(b) for b in bodies}
    d = mujoco.MjData(m)
    for t in range(len(qpos)):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        np.testing.assert_allclose(posed.xpos[..., t], d.xpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(posed.xmat[..., t], d.xmat.reshape(-1, 3, 3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(posed.xipos[..., t], d.xipos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ximat[..., t], d.ximat.reshape(-1, 3, 3), rtol=0, atol=1e-12)
        np.testing.assert_allclose(com[:, t], d.subtree_com[0], rtol=0, atol=1e-12)
        for b in bodies:
            jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
            mujoco.mj_jacBody(m, d, jp, jr, b)
            np.testing.assert_allclose(jacobians[b][0][..., t], jp, rtol=0, atol=1e-12)
            np.testing.assert_allclose(jacobians[b][1][..., t], jr, rtol=0, atol=1e-12)
        jc = np.zeros((3, m.nv))
        mujoco.mj_jacSubtreeCom(m, d, jc, 0)
        np.testing.assert_allclose(com_jac[..., t], jc, rtol=0, atol=1e-12)


def test_a_sweep_is_the_same_on_the_fast_path_and_the_loop_over_frames(nao):
    fast, loop = Kinematics(nao), Kinematics(nao)
    loop._tree = None  # MuJoCo's mj_kinematics frame by frame, the path of models with other joints
    assert fast._tree is not None
    rng = np.random.default_rng(3)
    angles = np.clip(nao.stand_pose + rng.uniform(-0.5, 0.5, (40, nao.dof)), nao.lower, nao.upper)
    a = fast.sweep(angles, fast.feet, com=True, jacobians=True, com_jacobian=True, all_bodies=True)
    b = loop.sweep(angles, loop.feet, com=True, jacobians=True, com_jacobian=True, all_bodies=True)
    for field in ("positions", "rotations", "com", "linear", "angular", "com_jacobian", "body_com", "body_rotation"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape, field
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=field)
    plain = fast.sweep(angles, [])
    assert plain.positions.shape == (0, 40, 3) and plain.com is None and plain.linear is None


def test_a_model_with_a_slide_or_ball_joint_takes_mujocos_loop():
    slide = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><freejoint/><geom size="0.1"/>'
        '<body pos="0 0 0.2"><joint type="slide" axis="0 0 1"/><geom size="0.05"/></body>'
        '<body pos="0 0 -0.2"><joint type="ball"/><geom size="0.05"/></body></body></worldbody></mujoco>')
    hinges = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="hinge"/><geom size="0.1"/></body></worldbody></mujoco>')
    assert not HingeTree.supports(slide) and HingeTree.supports(hinges)
