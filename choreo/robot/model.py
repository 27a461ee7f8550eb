"""The :class:`Robot`: joints and limits, its MuJoCo scene and its Pinocchio model."""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

from choreo.errors import RobotConfigError, TrajectoryError
from choreo.robot.config import RobotConfig, load_config
from choreo.robot.scene import CONTACT_SENSOR_PREFIX, compile_scene


def spans_full_turn(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """(J,) bool: the joints whose limits ``lower``, ``upper`` (J,) rad span a full turn or more, i.e.
    no real limit (MuJoCo Menagerie's OP3: +-pi on every joint)."""
    return (np.asarray(upper, dtype=np.float64) - np.asarray(lower, dtype=np.float64)) >= 2 * math.pi - 1e-3


class Robot:
    """A robot choreo can dance: limits from ``robot.toml``, physics from its MJCF.

    Joint arrays are ordered as :attr:`joint_names` (the J independent DOF). Angles are in rad.
    """

    def __init__(self, config: RobotConfig, builtin: bool = False) -> None:
        self.config = config
        self.builtin = builtin

    @classmethod
    def from_dir(cls, root: Path, builtin: bool = False) -> Robot:
        return cls(load_config(Path(root)), builtin=builtin)

    # --- joints and limits -------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.config.name

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.config.joint_names

    @property
    def dof(self) -> int:
        return len(self.config.joints)

    @cached_property
    def lower(self) -> np.ndarray:
        """Lower position limits (J,), rad."""
        return np.array([j.lower for j in self.config.joints])

    @cached_property
    def upper(self) -> np.ndarray:
        """Upper position limits (J,), rad."""
        return np.array([j.upper for j in self.config.joints])

    @cached_property
    def velocity_limit(self) -> np.ndarray:
        """Nominal velocity limits (J,), rad/s."""
        return np.array([j.velocity for j in self.config.joints])

    @cached_property
    def effort_limit(self) -> np.ndarray:
        """Torque limits (J,), N*m."""
        return np.array([j.effort for j in self.config.joints])

    @cached_property
    def stand_pose(self) -> np.ndarray:
        """The stand pose (J,), rad."""
        return np.array([self.config.stand.get(n, 0.0) for n in self.joint_names])

    @property
    def chains(self) -> dict[str, tuple[str, ...]]:
        return dict(self.config.chains)

    # --- MuJoCo ------------------------------------------------------------------------------
    @cached_property
    def mj_model(self) -> mujoco.MjModel:
        """The compiled scene (robot, floor, servos, contact sensors)."""
        return compile_scene(self.config)

    @cached_property
    def control_period_s(self) -> float:
        """s between commands in the compiled scene: ``substeps`` physics steps of its timestep."""
        return self.config.substeps * float(self.mj_model.opt.timestep)

    @cached_property
    def _ctrl_map(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.mj_model
        index = {n: i for i, n in enumerate(self.joint_names)}
        matrix = np.zeros((m.nu, self.dof))
        offset = np.zeros(m.nu)
        coupled = {c.name: c for c in self.config.coupled}
        for a in range(m.nu):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)
            if name in index:
                matrix[a, index[name]] = 1.0
            else:
                c = coupled[name]
                matrix[a, index[c.source]] = c.multiplier
                offset[a] = c.offset
        return matrix, offset

    def ctrl_from_angles(self, angles: np.ndarray) -> np.ndarray:
        """Actuator targets (..., nu) for joint angles (..., J); coupled joints follow their source."""
        matrix, offset = self._ctrl_map
        return np.asarray(angles) @ matrix.T + offset

    @property
    def ctrl_jacobian(self) -> np.ndarray:
        """(nu, J): d(actuator targets) / d(joint angles) (``ctrl_from_angles`` is affine)."""
        return self._ctrl_map[0]

    @cached_property
    def qpos_index(self) -> np.ndarray:
        """``qpos`` address of each actuated joint, in actuator order (nu,)."""
        m = self.mj_model
        return np.array([m.jnt_qposadr[m.actuator_trnid[a, 0]] for a in range(m.nu)])

    @cached_property
    def contact_sensor_bodies(self) -> tuple[str, ...]:
        m = self.mj_model
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) for i in range(m.nsensor)]
        return tuple(n[len(CONTACT_SENSOR_PREFIX):] for n in names if n.startswith(CONTACT_SENSOR_PREFIX))

    def data_at(self, angles: np.ndarray | None = None, on_floor: bool = True) -> mujoco.MjData:
        """An ``MjData`` posed at ``angles`` (J,) (default: stand pose), feet resting on the floor."""
        m = self.mj_model
        d = mujoco.MjData(m)
        angles = self.stand_pose if angles is None else np.asarray(angles, dtype=np.float64)
        d.qpos[self.qpos_index] = self.ctrl_from_angles(angles)
        d.ctrl[:] = self.ctrl_from_angles(angles)
        mujoco.mj_kinematics(m, d)
        if on_floor:
            d.qpos[2] += -self.lowest_point(d) + 1e-4
            mujoco.mj_kinematics(m, d)
        mujoco.mj_forward(m, d)
        return d

    def lowest_point(self, d: mujoco.MjData) -> float:
        """Lowest z (m) of the robot's collision geoms in pose ``d`` (kinematics computed)."""
        m = self.mj_model
        lowest = math.inf
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == 0 or not (m.geom_contype[g] or m.geom_conaffinity[g]):
                continue
            lowest = min(lowest, _geom_bottom(m, d, g))
        if not math.isfinite(lowest):
            raise RobotConfigError(f"robot {self.name} has no collision geometry")
        return lowest

    @cached_property
    def stand_data(self) -> mujoco.MjData:
        return self.data_at()

    @cached_property
    def stand_torso_height(self) -> float:
        """Height (m) of the root body above the floor in the stand pose."""
        return float(self.stand_data.qpos[2])

    @cached_property
    def height_m(self) -> float:
        """Overall height (m) in the stand pose: top of the highest geom above the floor."""
        m, d = self.mj_model, self.stand_data
        top = max(-_geom_bottom(m, d, g, up=-1.0) for g in range(m.ngeom) if m.geom_bodyid[g] != 0)
        return float(top)

    @cached_property
    def mass_kg(self) -> float:
        m = self.mj_model
        return float(m.body_mass[1:].sum())

    # --- Pinocchio ---------------------------------------------------------------------------
    @cached_property
    def pin_model(self):  # -> pinocchio.Model
        """The Pinocchio model of the robot (free-flyer root), built from its MJCF."""
        import pinocchio as pin

        try:
            return pin.buildModelFromMJCF(str(self.config.mjcf))
        except Exception as exc:
            raise RobotConfigError(f"Pinocchio cannot load {self.config.mjcf}: {exc}") from None

    # --- checks --------------------------------------------------------------------------------
    def check_joint_names(self, names: tuple[str, ...] | list[str]) -> None:
        """Raise :class:`TrajectoryError` unless ``names`` are exactly this robot's joints (any order)."""
        missing = [n for n in self.joint_names if n not in names]
        extra = [n for n in names if n not in self.joint_names and n not in {c.name for c in self.config.coupled}]
        if missing or extra:
            parts = []
            if missing:
                parts.append(f"missing {missing}")
            if extra:
                parts.append(f"unknown {extra}")
            raise TrajectoryError(
                f"the dance's joints do not match robot {self.name} ({'; '.join(parts)}); "
                f"use a dance made for {self.name} or pass the right --robot"
            )

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, dof={self.dof}, builtin={self.builtin})"


def _geom_bottom(m: mujoco.MjModel, d: mujoco.MjData, g: int, up: float = 1.0) -> float:
    """Lowest (``up=1``) or, negated, highest (``up=-1``) z of geom ``g``, from its bounding geometry."""
    pos = d.geom_xpos[g]
    rot = d.geom_xmat[g].reshape(3, 3)
    size = m.geom_size[g]
    t = m.geom_type[g]
    z = rot[2]  # world z of each local axis
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        extent = size[0]
    elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        extent = size[0] + abs(z[2]) * size[1]
    elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        extent = abs(z[2]) * size[1] + size[0] * math.sqrt(max(0.0, 1 - z[2] ** 2))
    elif t == mujoco.mjtGeom.mjGEOM_BOX:
        extent = float(np.abs(z) @ size)
    elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        extent = float(np.sqrt((z**2) @ (size**2)))
    elif t == mujoco.mjtGeom.mjGEOM_MESH:
        mesh = m.geom_dataid[g]
        start = m.mesh_vertadr[mesh]
        world_z = m.mesh_vert[start:start + m.mesh_vertnum[mesh]] @ z
        return float(pos[2] + world_z.min()) if up > 0 else float(-(pos[2] + world_z.max()))
    else:
        extent = float(m.geom_rbound[g])
    return float(pos[2] - extent) if up > 0 else float(-(pos[2] + extent))
