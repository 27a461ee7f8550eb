"""D's model-based inputs: where the commanded motion puts the feet and the centre of mass, in torch.

A dance played open loop on two planted feet stands while the feet keep their relative pose and the
centre of mass (CoM) stays over them (:mod:`choreo.body.support`). :class:`SupportFeatures` computes,
per frame of commanded joint angles, the robot's forward kinematics in torch (differentiable, so G's
stability gradient passes through it) from the robot's MuJoCo model, its root held fixed, and gives
:data:`FEATURES` numbers, each relative to its value at the stand pose:

- the right foot's position in the left foot's frame (3), per :data:`POSITION_SCALE` leg lengths;
- the right foot's rotation relative to the left foot's (3: the axial vector of the relative
  rotation's antisymmetric part, ``sin`` of the angle times the axis), per :data:`ROTATION_SCALE` rad;
- the CoM relative to the middle of the feet in the left foot's frame (3), per ``POSITION_SCALE``
  leg lengths.

On the held-out windows of ``bench/fit_discriminator.py`` the running maximum of the CoM's horizontal
offset alone ranked fallen frames above standing ones with a per-frame ROC AUC of 0.94 (NAO), where
D on joint angles and speeds reached 0.76 (docs/training.md, *D as a fall predictor*).

The forward kinematics is MuJoCo's ``mj_kinematics`` for a tree of hinge and slide joints (tested
against :class:`choreo.robot.kinematics.Kinematics`): each body's frame is its parent's moved by the
body's offset and then by its joints, each hinge a rotation by ``qpos - qpos0`` about its axis
through its anchor. Joints outside ``robot.toml`` stay at ``qpos0`` (as in
:class:`~choreo.robot.kinematics.Kinematics`), coupled joints follow their source
(``robot.ctrl_from_angles``). The model is kept in buffers, so a saved D needs no robot to load.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from torch import nn

FEATURES = 9
POSITION_SCALE = 0.1  # leg lengths: the feet's and the CoM's offsets are given per 10 % of the leg
ROTATION_SCALE = 0.1  # rad
_MOVING = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=np.float64))
    return m.reshape(3, 3)


def _cross_matrix(axis: torch.Tensor) -> torch.Tensor:
    """(3, 3) K with ``K v = axis x v``."""
    x, y, z = axis
    zero = torch.zeros((), dtype=axis.dtype, device=axis.device)
    return torch.stack([torch.stack([zero, -z, y]), torch.stack([z, zero, -x]), torch.stack([-y, x, zero])])


def _times(rotations: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """``rotations`` (..., 3, 3) times one ``matrix`` (3, n), as one matrix product."""
    return (rotations.reshape(-1, 3) @ matrix).reshape(*rotations.shape[:-1], matrix.shape[-1])


class SupportFeatures(nn.Module):
    """Per-frame feet and CoM features (B, T, :data:`FEATURES`) of joint angles (B, T, J) (module docstring).

    Built from a robot with :meth:`from_robot`; ``SupportFeatures(bodies, joints, dof)`` makes the
    empty shell a saved state loads into. Buffers: per body (the world body and the root left out)
    its parent's slot, offset and rotation, centre of mass and mass; per joint its body's slot,
    type (0 hinge, 1 slide), axis, anchor, and the row of the angle map that drives it; the feet's
    slots; the scale and the stand pose's features.
    """

    size = FEATURES

    def __init__(self, bodies: int, joints: int, dof: int) -> None:
        super().__init__()
        f32 = torch.float32
        self.register_buffer("parent", torch.zeros(bodies, dtype=torch.long))  # -1: the root's frame
        self.register_buffer("offset", torch.zeros(bodies, 3, dtype=f32))
        self.register_buffer("rotation", torch.eye(3, dtype=f32).repeat(bodies, 1, 1))
        self.register_buffer("body_com", torch.zeros(bodies, 3, dtype=f32))
        self.register_buffer("mass", torch.zeros(bodies, dtype=f32))
        self.register_buffer("joint_body", torch.zeros(joints, dtype=torch.long))
        self.register_buffer("joint_slide", torch.zeros(joints, dtype=torch.bool))
        self.register_buffer("joint_axis", torch.zeros(joints, 3, dtype=f32))
        self.register_buffer("joint_anchor", torch.zeros(joints, 3, dtype=f32))
        self.register_buffer("angle_map", torch.zeros(joints, dof, dtype=f32))  # joint angle = map @ angles + bias
        self.register_buffer("angle_bias", torch.zeros(joints, dtype=f32))
        self.register_buffer("feet", torch.zeros(2, dtype=torch.long))
        self.register_buffer("length", torch.ones((), dtype=f32))  # the leg length, m
        self.register_buffer("zero", torch.zeros(FEATURES, dtype=f32))

    @classmethod
    def from_robot(cls, robot) -> SupportFeatures:
        """The features of ``robot`` (its feet named in ``robot.toml``; hinge and slide joints only)."""
        from choreo.body.support import leg_scales

        m = robot.mj_model
        cfg = robot.config
        if not cfg.left_foot or not cfg.right_foot:
            raise ValueError(f"robot {robot.name} names no feet; D's support features need them")
        roots = {b for b in range(1, m.nbody) if m.body_parentid[b] == 0}  # their frames are the fixed reference
        bodies = list(range(1, m.nbody))
        slot = {b: i for i, b in enumerate(bodies)}
        matrix = robot.ctrl_jacobian
        bias = robot.ctrl_from_angles(np.zeros(robot.dof))
        drives = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        joints = [j for b in bodies if b not in roots for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])]
        for j in joints:
            if int(m.jnt_type[j]) not in _MOVING and j in drives:
                raise ValueError(f"robot {robot.name}: joint {m.joint(j).name} is neither hinge nor slide")
        joints = [j for j in joints if int(m.jnt_type[j]) in _MOVING]
        out = cls(len(bodies), len(joints), robot.dof)
        with torch.no_grad():
            for i, b in enumerate(bodies):
                out.parent[i] = -1 if b in roots else slot[int(m.body_parentid[b])]
                if b not in roots:  # a root's frame is the reference: no offset
                    out.offset[i] = torch.from_numpy(m.body_pos[b].copy())
                    out.rotation[i] = torch.from_numpy(_quat_to_matrix(m.body_quat[b]))
                out.body_com[i] = torch.from_numpy(m.body_ipos[b].copy())
                out.mass[i] = float(m.body_mass[b])
            for k, j in enumerate(joints):
                out.joint_body[k] = slot[int(m.jnt_bodyid[j])]
                out.joint_slide[k] = bool(m.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_SLIDE))
                out.joint_axis[k] = torch.from_numpy(m.jnt_axis[j].copy())
                out.joint_anchor[k] = torch.from_numpy(m.jnt_pos[j].copy())
                q0 = float(m.qpos0[m.jnt_qposadr[j]])
                if j in drives:
                    out.angle_map[k] = torch.from_numpy(matrix[drives[j]].copy())
                    out.angle_bias[k] = float(bias[drives[j]]) - q0
            out.feet[0], out.feet[1] = slot[m.body(cfg.left_foot).id], slot[m.body(cfg.right_foot).id]
            out.length.fill_(leg_scales(robot)[0])
            stand = torch.as_tensor(robot.stand_pose, dtype=torch.float32)[None, None]
            out.zero.copy_(out.raw(stand)[0, 0])
        return out

    def walk(self, angles: torch.Tensor) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
        """The CoM (..., 3) and the feet's (position (..., 3), rotation (..., 3, 3)) in the root's frame."""
        dtype, lead = angles.dtype, angles.shape[:-1]
        q = angles @ self.angle_map.T.to(dtype) + self.angle_bias.to(dtype)  # (..., joints): qpos - qpos0
        offset, rotation, body_com = (t.to(dtype) for t in (self.offset, self.rotation, self.body_com))
        axes, anchors, mass = self.joint_axis.to(dtype), self.joint_anchor.to(dtype), self.mass.to(dtype)
        sines = torch.sin(q).movedim(-1, 0)[..., None, None].contiguous()  # (joints, ..., 1, 1)
        versines = (1 - torch.cos(q)).movedim(-1, 0)[..., None, None].contiguous()
        joint_body, slides = self.joint_body.tolist(), self.joint_slide.tolist()
        pivoted = (self.joint_anchor.abs().sum(-1) > 0).tolist()
        turned = (rotation - torch.eye(3, dtype=dtype, device=angles.device)).abs().sum((-1, -2)) > 0
        moment = angles.new_zeros(*lead, 3)  # sum of mass x centre
        frames: list[tuple[torch.Tensor, torch.Tensor]] = []
        for b, parent in enumerate(self.parent.tolist()):
            if parent < 0:  # a root: its frame is the reference
                pos, rot = offset[b].expand(*lead, 3), rotation[b].expand(*lead, 3, 3)
            else:
                p0, r0 = frames[parent]
                pos = p0 + r0 @ offset[b]
                rot = _times(r0, rotation[b]) if bool(turned[b]) else r0
            for k in [k for k, jb in enumerate(joint_body) if jb == b]:
                if slides[k]:
                    pos = pos + (rot @ axes[k]) * q[..., k:k + 1]
                    continue
                pivot = pos + rot @ anchors[k] if pivoted[k] else pos
                turn = _cross_matrix(axes[k])  # rot R(angle) = rot (I + sin K + (1 - cos) K^2) (Rodrigues)
                rot = torch.addcmul(torch.addcmul(rot, sines[k], _times(rot, turn)), versines[k], _times(rot, turn @ turn))
                pos = pivot - rot @ anchors[k] if pivoted[k] else pivot
            frames.append((pos, rot))
            moment = moment + mass[b] * (pos + rot @ body_com[b])
        return moment / mass.sum(), [frames[int(self.feet[0])], frames[int(self.feet[1])]]

    def raw(self, angles: torch.Tensor) -> torch.Tensor:
        """The features (..., 9) before the stand pose's are subtracted."""
        com, ((p_left, r_left), (p_right, r_right)) = self.walk(angles)
        to_left = r_left.transpose(-1, -2)
        scale = POSITION_SCALE * self.length.to(angles.dtype)
        foot = (to_left @ (p_right - p_left)[..., None])[..., 0] / scale
        relative = to_left @ r_right
        turn = 0.5 * torch.stack([relative[..., 2, 1] - relative[..., 1, 2], relative[..., 0, 2] - relative[..., 2, 0],
                                  relative[..., 1, 0] - relative[..., 0, 1]], dim=-1) / ROTATION_SCALE
        centre = (to_left @ (com - 0.5 * (p_left + p_right))[..., None])[..., 0] / scale
        return torch.cat([foot, turn, centre], dim=-1)

    def forward(self, angles: torch.Tensor) -> torch.Tensor:
        """Features (..., 9) of angles (..., J) rad, zero at the stand pose (module docstring)."""
        return self.raw(angles) - self.zero.to(angles.dtype)
