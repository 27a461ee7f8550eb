"""Build the simulation scene of a robot: its MJCF, a floor, position servos and contact sensors.

The robot's MJCF describes only the robot (bodies, hinge joints with damping, armature and
friction, collision geoms). Everything choreo adds around it is made here, from ``robot.toml``,
so that every robot (built-in or imported) is simulated the same way.
"""

from __future__ import annotations

import mujoco
import numpy as np

from choreo.errors import RobotConfigError
from choreo.robot.config import RobotConfig

FLOOR_NAME = "choreo_floor"
CONTACT_SENSOR_PREFIX = "choreo_contact_"


def _root_body(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    children = [b for b in spec.worldbody.bodies]
    if len(children) != 1:
        names = [b.name for b in children]
        raise RobotConfigError(f"the MJCF must have exactly one root body under <worldbody>, found {names}")
    return children[0]


def ensure_free_joint(spec: mujoco.MjSpec) -> None:
    """Give the root body a free joint if it has none (a fixed or missing root becomes a floating base)."""
    root = _root_body(spec)
    if not any(j.type == mujoco.mjtJoint.mjJNT_FREE for j in root.joints):
        if len(root.joints):
            raise RobotConfigError(f"root body {root.name} has non-free joints; give it a free joint or none")
        root.add_freejoint(name="root")


def build_spec(config: RobotConfig) -> mujoco.MjSpec:
    """The scene spec: robot, floor, one position actuator per joint (coupled ones too), contact sensors."""
    if not config.mjcf.is_file():
        raise RobotConfigError(f"{config.mjcf} does not exist; robot.toml 'mjcf' must name the robot's MJCF")
    try:
        spec = mujoco.MjSpec.from_file(str(config.mjcf))
    except Exception as exc:  # mujoco raises ValueError with the parser message
        raise RobotConfigError(f"{config.mjcf} does not load in MuJoCo: {exc}") from None
    ensure_free_joint(spec)
    spec.option.timestep = config.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for act in list(spec.actuators):
        spec.delete(act)
    for sensor in list(spec.sensors):
        spec.delete(sensor)

    joints = {j.name: j for j in spec.joints}
    specs = {j.name: j for j in config.joints}
    driven: list[tuple[str, float, float, float]] = []
    for j in config.joints:
        driven.append((j.name, j.effort, j.kp if j.kp is not None else config.kp, j.kv if j.kv is not None else config.kv))
    for c in config.coupled:
        src = specs[c.source]
        driven.append((c.name, src.effort, src.kp if src.kp is not None else config.kp,
                       src.kv if src.kv is not None else config.kv))
    for name, effort, kp, kv in driven:
        if name not in joints:
            raise RobotConfigError(f"joint {name} of robot.toml is not in {config.mjcf.name}")
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kv)
        act.forcelimited = 1
        act.forcerange = np.array([-effort, effort])
        act.ctrllimited = 0

    if FLOOR_NAME not in {g.name for g in spec.geoms}:
        floor = spec.worldbody.add_geom(name=FLOOR_NAME, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
        floor.friction = [1.0, 0.005, 0.0001]
        # Explicit, so the robot MJCF's top-level defaults cannot switch the floor's contacts off;
        # every bit set: the floor touches any geom that collides with anything.
        floor.contype = floor.conaffinity = 0x7FFFFFFF
        floor.condim = 3
        floor.rgba = [0.55, 0.58, 0.62, 1.0]
    feet = {config.left_foot, config.right_foot} | set(config.fall.ignore_contact_bodies)
    for body in spec.bodies:
        if body.name in feet or body.name == "world" or not _has_collision_geom(body):
            continue
        spec.add_sensor(
            name=CONTACT_SENSOR_PREFIX + body.name,
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=body.name,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=FLOOR_NAME,
            intprm=[1, 1, 1],  # data = found, reduce = mindist, num = 1
            dim=1,
        )
    if not any(light for light in spec.lights):
        spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    return spec


def _has_collision_geom(body: mujoco.MjsBody) -> bool:
    return any(g.contype or g.conaffinity for g in body.geoms)


def compile_scene(config: RobotConfig) -> mujoco.MjModel:
    """Compile :func:`build_spec` into an ``MjModel``."""
    spec = build_spec(config)
    try:
        return spec.compile()
    except Exception as exc:
        raise RobotConfigError(f"robot {config.name} does not compile in MuJoCo: {exc}") from None
