"""Forward kinematics of many poses at once, in NumPy, for a MuJoCo body tree of hinge joints.

MuJoCo's ``mj_kinematics`` poses one configuration per call; the stages after G pose every frame of
a dance (tens of thousands), where a Python loop over frames costs more than the kinematics itself.
:class:`HingeTree` computes what :meth:`choreo.robot.kinematics.Kinematics.sweep` records for all T
frames together, body by body down the tree: each body's frame (``xpos``, ``xmat``), its centre of
mass and inertial frame (``xipos``, ``ximat``), the robot's CoM (``subtree_com[0]``) and the
Jacobians of ``mj_jacBody`` and ``mj_jacSubtreeCom`` (body 0), following MuJoCo's own definitions
(a hinge turns by ``qpos - qpos0`` about its axis through its anchor; a free joint places its body
from ``qpos``, its angular velocity in the body's frame). It covers models whose joints are all
hinges, besides free joints on bodies attached to the world (:meth:`HingeTree.supports`); the
results equal MuJoCo's to rounding (tests/test_hinge_tree.py).

Rotations are stored as (3, 3, T) and products written per element over the frames, which NumPy
runs several times faster than a stack of (T, 3, 3) matrix products. Positions in m, Jacobians per
unit of MuJoCo velocity (m and rad per ``qvel``), arrays (..., T) with the frames last inside.
"""

from __future__ import annotations

import mujoco
import numpy as np

_HINGE, _FREE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_FREE)


def _matrix(quat: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a unit quaternion (w, x, y, z)."""
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat))
    return out.reshape(3, 3)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3, T) @ (3, 3, T) per frame."""
    return (a[:, :, None, :] * b[None, :, :, :]).sum(axis=1)


def _apply(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, 3, T) @ (3,) -> (3, T)."""
    return r[:, 0] * v[0] + r[:, 1] * v[1] + r[:, 2] * v[2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, T) x (3, T)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class HingeTree:
    """The body tree of ``model`` as constants, posed over many frames by :meth:`pose`.

    Attributes:
        ancestors: per body, the joints from the root down to it (its own included) that move it.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        m = self.model = model
        self.nbody, self.nv = m.nbody, m.nv
        self.parent = m.body_parentid.copy()
        self.body_pos = m.body_pos.copy()
        self.body_rot = np.stack([_matrix(q) for q in m.body_quat])
        self.ipos = m.body_ipos.copy()
        self.irot = np.stack([_matrix(q) for q in m.body_iquat])
        self.mass = m.body_mass.copy()
        self.joints = [list(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])) for b in range(m.nbody)]
        self.ancestors: list[list[int]] = [[]]
        for b in range(1, m.nbody):
            self.ancestors.append(self.ancestors[self.parent[b]] + self.joints[b])
        # a hinge's turn by angle a about its unit axis: I + sin(a) K + (1 - cos(a)) K^2, K the axis' skew matrix
        self._turn = {}
        for j in range(m.njnt):
            if m.jnt_type[j] == _HINGE:
                axis = m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j])
                k = _skew(axis)
                self._turn[j] = (axis, k, k @ k)

    @staticmethod
    def supports(model: mujoco.MjModel) -> bool:
        """Whether every joint is a hinge, or a free joint on a body attached to the world (and no
        body is a mocap body, which ``mj_kinematics`` places from ``mocap_pos``)."""
        if model.nmocap:
            return False
        for j in range(model.njnt):
            kind, body = int(model.jnt_type[j]), int(model.jnt_bodyid[j])
            if kind == _FREE and model.body_parentid[body] == 0 and model.body_jntnum[body] == 1:
                continue
            if kind != _HINGE:
                return False
        return True

    def pose(self, qpos: np.ndarray) -> Posed:
        """Every body posed at each of ``qpos`` (T, nq)."""
        m, T = self.model, len(qpos)
        q = np.ascontiguousarray(np.asarray(qpos, dtype=np.float64).T)  # (nq, T)
        xpos = np.zeros((m.nbody, 3, T))
        xmat = np.zeros((m.nbody, 3, 3, T))
        xmat[0] = np.eye(3)[:, :, None]
        anchor, axis = np.zeros((m.njnt, 3, T)), np.zeros((m.njnt, 3, T))
        for b in range(1, m.nbody):
            p = self.parent[b]
            x = xpos[p] + _apply(xmat[p], self.body_pos[b])
            r = np.einsum("ijt,jk->ikt", xmat[p], self.body_rot[b])
            for j in self.joints[b]:
                adr = m.jnt_qposadr[j]
                if m.jnt_type[j] == _FREE:
                    x = q[adr:adr + 3].copy()
                    quat = q[adr + 3:adr + 7] / np.linalg.norm(q[adr + 3:adr + 7], axis=0)
                    r = np.empty((3, 3, T))
                    w, a, c, d = quat
                    r[0, 0], r[0, 1], r[0, 2] = 1 - 2 * (c * c + d * d), 2 * (a * c - w * d), 2 * (a * d + w * c)
                    r[1, 0], r[1, 1], r[1, 2] = 2 * (a * c + w * d), 1 - 2 * (a * a + d * d), 2 * (c * d - w * a)
                    r[2, 0], r[2, 1], r[2, 2] = 2 * (a * d - w * c), 2 * (c * d + w * a), 1 - 2 * (a * a + c * c)
                    anchor[j], axis[j] = x, np.array([0.0, 0.0, 1.0])[:, None]
                    continue
                unit, k, k2 = self._turn[j]
                here = x + _apply(r, m.jnt_pos[j])
                anchor[j], axis[j] = here, _apply(r, unit)
                angle = q[adr] - m.qpos0[adr]
                turn = np.eye(3)[:, :, None] + k[:, :, None] * np.sin(angle) + k2[:, :, None] * (1.0 - np.cos(angle))
                r = _product(r, turn)
                x = here - _apply(r, m.jnt_pos[j])
            xpos[b], xmat[b] = x, r
        return Posed(self, xpos, xmat, anchor, axis)


class Posed:
    """One :meth:`HingeTree.pose`: the bodies' frames (B, 3, T), (B, 3, 3, T), the joints' anchors
    and world axes (njnt, 3, T), and what is derived from them on demand."""

    def __init__(self, tree: HingeTree, xpos: np.ndarray, xmat: np.ndarray, anchor: np.ndarray,
                 axis: np.ndarray) -> None:
        self.tree, self.xpos, self.xmat, self.anchor, self.axis = tree, xpos, xmat, anchor, axis
        self._xipos: np.ndarray | None = None

    @property
    def xipos(self) -> np.ndarray:
        """(B, 3, T) m: each body's centre of mass (world body 0 included, at the origin)."""
        if self._xipos is None:
            t = self.tree
            self._xipos = self.xpos + np.einsum("bijt,bj->bit", self.xmat, t.ipos)
        return self._xipos

    def ximat(self) -> np.ndarray:
        """(B, 3, 3, T): each body's inertial frame."""
        return np.einsum("bijt,bjk->bikt", self.xmat, self.tree.irot)

    def com(self) -> np.ndarray:
        """(3, T) m: the CoM of every body (MuJoCo's ``subtree_com[0]``)."""
        mass = self.tree.mass
        return np.einsum("b,bit->it", mass, self.xipos) / mass.sum()

    def _columns(self, joint: int, point: np.ndarray, out_p: np.ndarray, out_r: np.ndarray | None,
                 weight: float = 1.0) -> None:
        """Add ``weight`` times joint ``joint``'s Jacobian columns at ``point`` (3, T) to ``out_p``
        (3, nv, T) and ``out_r``."""
        m = self.tree.model
        dof = m.jnt_dofadr[joint]
        if m.jnt_type[joint] == _FREE:
            out_p[:, dof:dof + 3] += weight * np.eye(3)[:, :, None]
            body = m.jnt_bodyid[joint]
            frame, origin = self.xmat[body], self.xpos[body]
            for k in range(3):
                out_p[:, dof + 3 + k] += weight * _cross(frame[:, k], point - origin)
                if out_r is not None:
                    out_r[:, dof + 3 + k] += weight * frame[:, k]
            return
        out_p[:, dof] += weight * _cross(self.axis[joint], point - self.anchor[joint])
        if out_r is not None:
            out_r[:, dof] += weight * self.axis[joint]

    def body_jacobian(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(3, nv, T) each: ``mj_jacBody``'s translational and rotational Jacobian of ``body``'s frame origin."""
        T = self.xpos.shape[-1]
        jp, jr = np.zeros((3, self.tree.nv, T)), np.zeros((3, self.tree.nv, T))
        for j in self.tree.ancestors[body]:
            self._columns(j, self.xpos[body], jp, jr)
        return jp, jr

    def com_jacobian(self) -> np.ndarray:
        """(3, nv, T): ``mj_jacSubtreeCom`` of body 0, the CoM's Jacobian: each joint's columns at
        the CoM of the bodies it moves, weighted by their share of the mass."""
        t = self.tree
        T = self.xpos.shape[-1]
        mass_sub = t.mass.copy()
        moment = t.mass[:, None, None] * self.xipos  # (B, 3, T): m x summed over each subtree
        for b in range(t.nbody - 1, 0, -1):
            mass_sub[t.parent[b]] += mass_sub[b]
            moment[t.parent[b]] += moment[b]
        total = t.mass.sum()
        out = np.zeros((3, t.nv, T))
        for b in range(1, t.nbody):
            if mass_sub[b] <= 0:
                continue
            centre = moment[b] / mass_sub[b]
            for j in t.joints[b]:
                self._columns(j, centre, out, None, weight=mass_sub[b] / total)
        return out
