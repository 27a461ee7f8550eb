"""Run-time kinematics: the one place that sets a robot's joint angles on its MuJoCo model and runs
forward kinematics (like mink's ``Configuration.update``).

:class:`Kinematics` poses ``robot.mj_model`` with its root fixed where ``qpos0`` has it and gives:

- :meth:`Kinematics.update`: one pose (J,) into :attr:`Kinematics.data` (MuJoCo's ``mj_kinematics``,
  with ``com`` also ``mj_comPos``: the CoM and what the Jacobians need);
- :meth:`Kinematics.sweep`: many poses (T, J) in one pass: body frames, the CoM, every body's
  centre of mass and inertial frame, and MuJoCo's analytic Jacobians (``mj_jacBody``,
  ``mj_jacSubtreeCom``), which :meth:`Kinematics.to_angles` turns into Jacobians in the joint angles
  (all frames at once in NumPy, :mod:`choreo.robot.hinge_tree`, where the joints are hinges; else
  MuJoCo frame by frame);
- :meth:`Kinematics.relative_feet`: the right foot's pose and the CoM in the left foot's frame (the
  double support of :mod:`choreo.body.support`);
- :meth:`Kinematics.placed_bodies` and :meth:`Kinematics.centroidal`: the bodies, the CoM and the
  angular momentum about it in a world where a standing foot is placed (by default the left foot
  where it rests at the reference pose, its sole level): what the ZMP of :mod:`choreo.body.balance`
  and the stepping stage needs.

Angles are the robot's J independent joints (``robot.joint_names`` order), rad; coupled joints follow
their source; model joints outside ``robot.toml`` stay at ``qpos0``. Positions in m, rotations (3, 3)
body-to-world, Jacobians per rad of joint angle (m/rad linear, rad/rad angular), momentum kg m^2/s.
Body arrays (B,) leave out MuJoCo's world body 0. Velocities are central differences at ``fps``.

Two other kinematics stay where they serve: :mod:`choreo.importer.kinematics` (Pinocchio's view of
a raw description, for ``add-robot``) and :mod:`choreo.retarget.kinematics` (the retargeter's batched
NumPy forward kinematics of a few named points; its module docstring says why it is separate).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np

from choreo.errors import RobotConfigError
from choreo.robot.hinge_tree import HingeTree
from choreo.robot.model import Robot

#: per frame: the body id that places the robot (a standing foot), its world rotation and position
Placement = tuple[np.ndarray, np.ndarray, np.ndarray]
_CHUNK = 2000  # frames per kinematics pass of :meth:`Kinematics.centroidal` (bounded memory on long songs)


def level(rotation: np.ndarray) -> np.ndarray:
    """``rotation`` (3, 3) turned by the least rotation that makes its z axis vertical."""
    import pinocchio as pin  # imported where used, as elsewhere in choreo (start-up time)

    z = rotation[:, 2]
    axis = np.cross(z, [0.0, 0.0, 1.0])
    sine = np.linalg.norm(axis)
    if sine < 1e-12:
        return rotation.copy()
    return pin.exp3(axis / sine * np.arctan2(sine, z[2])) @ rotation


@dataclass(frozen=True)
class Sweep:
    """What one :meth:`Kinematics.sweep` over T poses recorded (the model's frame: root at ``qpos0``).

    Attributes:
        positions: (K, T, 3) m, the origins of the asked bodies' frames (MuJoCo ``xpos``).
        rotations: (K, T, 3, 3) their rotations (``xmat``).
        com: (T, 3) m, the robot's centre of mass (``subtree_com[0]``); None unless asked.
        linear, angular: (K, T, 3, nv) the asked bodies' frame Jacobians in MuJoCo's velocities
            (``mj_jacBody``; m and rad per unit of ``qvel``); None unless asked.
        com_jacobian: (T, 3, nv) the CoM's (``mj_jacSubtreeCom``); None unless asked.
        body_com: (T, B, 3) m, every body's centre of mass (``xipos``); None unless asked.
        body_rotation: (T, B, 3, 3) every body's inertial frame (``ximat``); None unless asked.
    """

    positions: np.ndarray
    rotations: np.ndarray
    com: np.ndarray | None = None
    linear: np.ndarray | None = None
    angular: np.ndarray | None = None
    com_jacobian: np.ndarray | None = None
    body_com: np.ndarray | None = None
    body_rotation: np.ndarray | None = None


class Kinematics:
    """Forward kinematics, CoM, momentum and foot frames of ``robot`` (module docstring).

    Args:
        robot: the robot; its feet (``[feet]`` in ``robot.toml``) are needed only by the foot methods.
        reference: (J,) rad, the pose whose left foot, resting on the floor with its sole turned
            level, fixes the world of :meth:`placed_bodies` and :meth:`centroidal` where no
            placement is given (default: the stand pose).

    Attributes:
        model, data: the robot's ``MjModel`` and this object's own ``MjData`` (not thread-safe).
        mass: (B,) kg, inertia: (B, 3) kg m^2 (principal, in the inertial frames) of the bodies.
    """

    def __init__(self, robot: Robot, reference: np.ndarray | None = None) -> None:
        self.robot = robot
        self.model = robot.mj_model
        self.data = mujoco.MjData(self.model)
        self.mass = self.model.body_mass[1:].copy()
        self.inertia = self.model.body_inertia[1:].copy()
        self.reference = robot.stand_pose if reference is None else np.asarray(reference, dtype=np.float64).copy()
        self._tree = HingeTree(self.model) if HingeTree.supports(self.model) else None  # sweep's fast path

    # --- posing ----------------------------------------------------------------------------------
    def update(self, angles: np.ndarray, com: bool = False) -> mujoco.MjData:
        """Pose :attr:`data` at ``angles`` (J,) rad: frames, and with ``com`` the CoM and Jacobian terms."""
        m, d = self.model, self.data
        d.qpos[:] = m.qpos0
        d.qpos[self.robot.qpos_index] = self.robot.ctrl_from_angles(angles)
        mujoco.mj_kinematics(m, d)
        if com:
            mujoco.mj_comPos(m, d)
        return d

    def sweep(self, angles: np.ndarray, bodies: Sequence[int] = (), com: bool = False, jacobians: bool = False,
              com_jacobian: bool = False, all_bodies: bool = False) -> Sweep:
        """One kinematics pass over ``angles`` (T, J) rad recording, per frame, the frames of
        ``bodies`` (K ids), with ``com`` the CoM, with ``jacobians`` those of ``bodies``, with
        ``com_jacobian`` the CoM's, with ``all_bodies`` every body's centre of mass and inertial
        frame (:class:`Sweep`)."""
        m, d = self.model, self.data
        angles = np.asarray(angles, dtype=np.float64)
        T, B, nv = len(angles), m.nbody - 1, m.nv
        ids = [int(b) for b in bodies]
        ctrl = self.robot.ctrl_from_angles(angles)
        if self._tree is not None and T > 0:
            return self._sweep_tree(ctrl, ids, com, jacobians, com_jacobian, all_bodies)
        positions, rotations = np.empty((len(ids), T, 3)), np.empty((len(ids), T, 9))
        centre = np.empty((T, 3)) if com else None
        linear = np.zeros((len(ids), T, 3, nv)) if jacobians else None
        angular = np.zeros((len(ids), T, 3, nv)) if jacobians else None
        com_jac = np.zeros((T, 3, nv)) if com_jacobian else None
        body_com = np.empty((T, B, 3)) if all_bodies else None
        body_rotation = np.empty((T, B, 9)) if all_bodies else None
        run_com = com or jacobians or com_jacobian
        d.qpos[:] = m.qpos0
        qpos, index = d.qpos, self.robot.qpos_index
        xpos, xmat, xipos, ximat, subtree_com = d.xpos, d.xmat, d.xipos, d.ximat, d.subtree_com  # views
        rows = np.array(ids, dtype=np.intp)
        for t in range(T):  # what update does, but only MuJoCo and copies in the loop (the hot path)
            qpos[index] = ctrl[t]
            mujoco.mj_kinematics(m, d)
            if run_com:
                mujoco.mj_comPos(m, d)
            if ids:
                positions[:, t], rotations[:, t] = xpos[rows], xmat[rows]
            if com:
                centre[t] = subtree_com[0]
            if all_bodies:
                body_com[t], body_rotation[t] = xipos[1:], ximat[1:]
            if jacobians:
                for k, body in enumerate(ids):
                    mujoco.mj_jacBody(m, d, linear[k, t], angular[k, t], body)
            if com_jacobian:
                mujoco.mj_jacSubtreeCom(m, d, com_jac[t], 0)
        return Sweep(positions, rotations.reshape(len(ids), T, 3, 3), centre, linear, angular, com_jac, body_com,
                     None if body_rotation is None else body_rotation.reshape(T, B, 3, 3))

    def _sweep_tree(self, ctrl: np.ndarray, ids: list[int], com: bool, jacobians: bool, com_jacobian: bool,
                    all_bodies: bool) -> Sweep:
        """What :meth:`sweep` records, from :class:`~choreo.robot.hinge_tree.HingeTree` (all frames at once)."""
        qpos = np.tile(self.model.qpos0, (len(ctrl), 1))
        qpos[:, self.robot.qpos_index] = ctrl
        posed = self._tree.pose(qpos)

        def frames_first(a: np.ndarray) -> np.ndarray:  # (..., T) -> (T, ...)
            return np.ascontiguousarray(np.moveaxis(a, -1, 0))

        positions = np.stack([frames_first(posed.xpos[b]) for b in ids]) if ids else np.empty((0, len(ctrl), 3))
        rotations = np.stack([frames_first(posed.xmat[b]) for b in ids]) if ids else np.empty((0, len(ctrl), 3, 3))
        linear = angular = None
        if jacobians:
            pairs = [posed.body_jacobian(b) for b in ids]
            linear = np.stack([frames_first(p) for p, _ in pairs]) if ids else np.zeros((0, len(ctrl), 3, self.model.nv))
            angular = np.stack([frames_first(r) for _, r in pairs]) if ids else np.zeros_like(linear)
        return Sweep(positions, rotations, frames_first(posed.com()) if com else None, linear, angular,
                     frames_first(posed.com_jacobian()) if com_jacobian else None,
                     frames_first(posed.xipos[1:]) if all_bodies else None,
                     frames_first(posed.ximat()[1:]) if all_bodies else None)

    @cached_property
    def dof_from_angles(self) -> np.ndarray:
        """(nv, J): d(MuJoCo velocities) / d(joint angle rates); zero rows for the root and unused joints."""
        m = self.model
        dofs = np.array([m.jnt_dofadr[m.actuator_trnid[a, 0]] for a in range(m.nu)])
        out = np.zeros((m.nv, self.robot.dof))
        out[dofs] = self.robot.ctrl_jacobian
        return out

    def to_angles(self, jacobian: np.ndarray, columns: np.ndarray | None = None) -> np.ndarray:
        """A Jacobian (..., nv) of :meth:`sweep` in the joint angles: (..., J), or (..., len(columns))."""
        return jacobian @ (self.dof_from_angles if columns is None else self.dof_from_angles[:, columns])

    # --- feet ------------------------------------------------------------------------------------
    @cached_property
    def feet(self) -> tuple[int, int]:
        """Body ids of the left and right foot (``[feet]`` in ``robot.toml``)."""
        config = self.robot.config
        if not config.left_foot or not config.right_foot:
            raise RobotConfigError(f"robot {self.robot.name} names no feet ([feet] left/right in robot.toml)")
        return self.model.body(config.left_foot).id, self.model.body(config.right_foot).id

    def relative_feet(self, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At ``angles`` (J,): the right foot's position (3,) m and rotation (3, 3) in the left foot's
        frame, and the CoM (3,) m in the left foot's orientation relative to the midpoint of the feet."""
        left, right = self.feet
        d = self.update(angles, com=True)
        p_left, p_right = d.xpos[left], d.xpos[right]
        r_left = d.xmat[left].reshape(3, 3)
        r_right = d.xmat[right].reshape(3, 3)
        com = d.subtree_com[0] - 0.5 * (p_left + p_right)
        return r_left.T @ (p_right - p_left), r_left.T @ r_right, r_left.T @ com

    @cached_property
    def rest(self) -> tuple[np.ndarray, np.ndarray]:
        """The left foot's world rotation (3, 3), turned level, and position (3,) m at :attr:`reference`
        with the feet on the floor and the root upright: the default placement."""
        left = self.model.body(self.robot.config.left_foot).id
        placed = self.robot.data_at(self.reference)
        return level(placed.xmat[left].reshape(3, 3)), placed.xpos[left].copy()

    # --- the placed robot: bodies, CoM, momentum ---------------------------------------------------
    def placed_bodies(self, angles: np.ndarray,
                      placements: Sequence[Placement | None]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per placement, body CoM positions (T, B, 3) m and inertial frame rotations (T, B, 3, 3)
        in the world, from one kinematics pass over ``angles`` (T, J).

        A placement (body ids (T,), rotations (T, 3, 3), positions (T, 3)) puts frame t's body
        ``ids[t]`` (a foot that stands) where it says; None keeps the left foot where :attr:`rest`
        has it."""
        T = len(angles)
        left = self.model.body(self.robot.config.left_foot).id if any(p is None for p in placements) else -1
        ids = [np.full(T, left) if p is None else np.asarray(p[0]) for p in placements]
        bodies = np.unique(np.concatenate(ids)) if ids else np.zeros(0, int)
        swept = self.sweep(angles, bodies, all_bodies=True)
        frames = np.arange(T)
        out = []
        for k, p in enumerate(placements):
            slot = np.searchsorted(bodies, ids[k])
            foot_rotation, foot_position = swept.rotations[slot, frames], swept.positions[slot, frames]
            world_rotation, world_position = self.rest if p is None else (p[1], p[2])
            to_world = world_rotation @ foot_rotation.transpose(0, 2, 1)  # (T, 3, 3)
            offset = world_position - np.einsum("tij,tj->ti", to_world, foot_position)
            out.append((swept.body_com @ to_world.transpose(0, 2, 1) + offset[:, None],
                        to_world[:, None] @ swept.body_rotation))
        return out

    def centroidal(self, angles: np.ndarray, fps: float,
                   placements: Sequence[Placement | None] = (None,)) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per placement (:meth:`placed_bodies`), the CoM (T, 3) m and the angular momentum about it
        (T, 3) kg m^2/s of ``angles`` (T, J) played at ``fps``; long songs in chunks (same result)."""
        T = len(angles)
        out = [(np.empty((T, 3)), np.empty((T, 3))) for _ in placements]
        for start in range(0, T, _CHUNK):
            stop = min(T, start + _CHUNK)
            lo, hi = max(0, start - 1), min(T, stop + 1)  # one frame each side for the differences
            parts = [None if p is None else tuple(a[lo:hi] for a in p) for p in placements]
            for (com, momentum), (positions, rotations) in zip(out, self.placed_bodies(angles[lo:hi], parts)):
                c, L = self._momentum(positions, rotations, fps)
                com[start:stop], momentum[start:stop] = c[start - lo:stop - lo], L[start - lo:stop - lo]
        return out

    def _momentum(self, positions: np.ndarray, rotations: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
        """CoM (T, 3) and angular momentum about it (T, 3) of body CoMs (T, B, 3) and frames (T, B, 3, 3)."""
        dt = 1.0 / fps
        weights = self.mass[None, :, None]
        com = (weights * positions).sum(1) / self.mass.sum()
        if len(positions) < 2:
            return com, np.zeros_like(com)
        velocity = np.gradient(positions, dt, axis=0)
        com_velocity = np.gradient(com, dt, axis=0)
        rate = np.gradient(rotations, dt, axis=0)

        def spin(i: int, j: int) -> np.ndarray:  # (R' R^T)[i, j], R' R^T skew: its rows i and j alone
            return np.einsum("tbk,tbk->tb", rate[..., i, :], rotations[..., j, :])

        omega = 0.5 * np.stack([spin(2, 1) - spin(1, 2), spin(0, 2) - spin(2, 0), spin(1, 0) - spin(0, 1)], axis=-1)
        body_omega = np.einsum("tbji,tbj->tbi", rotations, omega)  # R^T w, the body frame, where inertia is diagonal
        own = np.einsum("tbij,tbj->ti", rotations, self.inertia * body_omega)  # R I R^T w, summed over the bodies
        orbital = (weights * np.cross(positions - com[:, None], velocity - com_velocity[:, None])).sum(1)
        return com, orbital + own
