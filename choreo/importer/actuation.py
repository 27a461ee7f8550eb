"""Joint limits, servo gains and motor dynamics for an imported robot, with documented fallbacks.

Rules (the figures in parentheses are what they give for the reference robots):

- **Position limits** from the source (URDF ``<limit>``, MJCF ``range``); an MJCF joint without a range
  takes its actuator's ``ctrlrange``; a joint with neither (URDF ``continuous``) gets [-pi, pi].
- **Velocity limit** from the source; missing, non-positive or a placeholder (>= 50 rad/s: no geared
  servo turns a joint that fast; the ROBOTIS OP3 xacros say 100) -> :data:`DEFAULT_VELOCITY` = 4 rad/s,
  a conservative figure below the joint speeds of NAO (4.16-8.27 rad/s, naoV50 URDF) and the OP2
  (5.65 rad/s, bit-bots URDF).
- **Effort limit** from the source (URDF ``effort``, MJCF actuator ``forcerange``); missing or a
  placeholder (more than 20x the estimate below; the OP3 xacros say 1000 N*m) -> the mass-based
  estimate ``0.5 * m * g * h_com``: the torque that holds half the robot's weight at the height of its
  centre of mass (3.6 N*m for the bit-bots OP2, 3.2 kg at h_com = 0.23 m, whose URDF says 2.8 N*m).
- **Motor dynamics**, for joints whose source gives neither damping nor armature (URDFs rarely do): a DC
  servo's torque-speed line gives a damping ``b = effort / velocity`` (N*m*s/rad), and its reflected rotor
  inertia is taken as ``armature = b * 0.05 s`` (a 50 ms mechanical time constant). For the OP3
  (5 N*m forcerange; 4.8 rad/s, the XM430-W350 no-load speed in the ROBOTIS e-Manual, not checked
  here) this gives 1.04 and 0.052, against 1.084 and 0.045 in MuJoCo Menagerie's OP3.
  Coupled joints take the figures of the joint they follow.
- **Servo gains** ``[actuation]``: the source's position-servo ``kp`` when it has one (OP3 21.1),
  else ``kp = 3.5 * m * g * h_com`` N*m/rad: 3.5 times the stiffness ``m g h`` that an inverted
  pendulum of the robot's size needs at its ankles not to topple (NAO 54.6, OP2 26). ``kv = 0``: the
  motor damping above already damps the joints.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from choreo.importer.log import ImportLog, name_list
from choreo.importer.source import SourceJoint
from choreo.robot.config import CoupledJoint, JointSpec
from choreo.robot.model import spans_full_turn

GRAVITY = 9.81
DEFAULT_VELOCITY = 4.0  # rad/s
PLACEHOLDER_VELOCITY = 50.0  # rad/s
PLACEHOLDER_EFFORT_FACTOR = 20.0
MOTOR_TIME_CONSTANT_S = 0.05
KP_FACTOR = 3.5


@dataclass(frozen=True)
class Gains:
    """Position-servo gains: ``kp`` N*m/rad, ``kv`` N*m*s/rad."""

    kp: float
    kv: float


def effort_estimate(mass_kg: float, com_height_m: float) -> float:
    """Mass-based torque limit (N*m): 0.5 * m * g * h_com."""
    return 0.5 * mass_kg * GRAVITY * com_height_m


def servo_gains(mass_kg: float, com_height_m: float, source_kp: float | None, source_kv: float | None) -> Gains:
    """``[actuation]`` gains: the source's when given, else kp = 3.5 m g h_com and kv = 0."""
    if source_kp is not None and source_kp > 0:
        return Gains(float(source_kp), max(0.0, float(source_kv or 0.0)))
    return Gains(round(KP_FACTOR * mass_kg * GRAVITY * com_height_m, 3), 0.0)


def with_own_gains(specs: list[JointSpec], joints: list[SourceJoint], gains: Gains) -> list[JointSpec]:
    """``specs`` with a joint's own ``kp``/``kv`` (its source servo's) where it differs from ``gains``, the
    robot-wide default (robot.toml ``[[joints]].kp`` overrides ``[actuation].kp``)."""
    source = {j.name: j for j in joints}
    out = []
    for spec in specs:
        j = source.get(spec.name)
        if j is None or j.kp is None or j.kp <= 0:
            out.append(spec)
            continue
        kp = round(j.kp, 6) if not math.isclose(j.kp, gains.kp, rel_tol=1e-6) else None
        kv = round(j.kv or 0.0, 6) if not math.isclose(j.kv or 0.0, gains.kv, rel_tol=1e-6, abs_tol=1e-9) else None
        out.append(dataclasses.replace(spec, kp=kp, kv=kv))
    return out


def joint_specs(joints: list[SourceJoint], mass_kg: float, com_height_m: float,
                log: ImportLog) -> tuple[list[JointSpec], list[CoupledJoint]]:
    """The independent joints (with limits, fallbacks applied) and the coupled ones, in source order."""
    estimate = effort_estimate(mass_kg, com_height_m)
    no_limits, from_ctrl, velocity_fix, effort_fix = [], [], [], []
    specs, coupled = [], []
    for j in joints:
        if j.mimic is not None:
            coupled.append(CoupledJoint(j.name, j.mimic.source, j.mimic.multiplier, j.mimic.offset))
            continue
        lower, upper = j.lower, j.upper
        if lower is None or upper is None or not lower < upper:
            lower, upper = -math.pi, math.pi
            no_limits.append(j.name)
        elif j.limit_source:
            from_ctrl.append(j.name)
        velocity = j.velocity
        if velocity is None or not 0 < velocity < PLACEHOLDER_VELOCITY:
            velocity = DEFAULT_VELOCITY
            velocity_fix.append(j.name)
        effort = j.effort
        if effort is None or not 0 < effort <= PLACEHOLDER_EFFORT_FACTOR * estimate:
            effort = round(estimate, 4)
            effort_fix.append(j.name)
        specs.append(JointSpec(j.name, float(lower), float(upper), float(velocity), float(effort)))
    if no_limits:
        log.warn(f"joints {name_list(no_limits)} have no position limits: set to [-pi, pi]")
    if from_ctrl:
        log.decide(f"position limits of {name_list(from_ctrl)} taken from their actuators' ctrlrange")
    turns = spans_full_turn(np.array([j.lower for j in specs]), np.array([j.upper for j in specs]))
    full_turn = [j.name for j, turn in zip(specs, turns) if turn]
    if full_turn:
        log.warn(f"joints {name_list(full_turn)} may turn a full circle, no real limit: retargeting keeps them "
                 "within a dancer's reach of the stand pose, and the exports' limit checks cannot protect them; "
                 "set their real limits as lower/upper in robot.toml [[joints]]")
    if velocity_fix:
        log.warn(f"joints {name_list(velocity_fix)} have no usable velocity limit (missing or placeholder): "
                 f"set to {DEFAULT_VELOCITY} rad/s")
    if effort_fix:
        log.warn(f"joints {name_list(effort_fix)} have no usable effort limit (missing or placeholder): "
                 f"set to {estimate:.3g} N*m (0.5 * mass * g * CoM height)")
    return specs, coupled


def apply_motor_dynamics(spec: mujoco.MjSpec, joints: list[SourceJoint], specs: list[JointSpec],
                         log: ImportLog) -> None:
    """Set damping/armature from the motor model on joints whose source gives neither."""
    by_name = {s.name: s for s in specs}
    source = {j.name: j for j in joints}
    changed = []
    for j in joints:
        if (j.damping or 0.0) > 0 or (j.armature or 0.0) > 0:
            continue
        figures = by_name.get(j.name) or by_name.get(j.mimic.source if j.mimic else "")
        if figures is None:
            continue
        damping = figures.effort / figures.velocity
        joint = spec.joint(j.name)
        joint.damping = [damping, 0.0, 0.0]
        joint.armature = damping * MOTOR_TIME_CONSTANT_S
        if (source[j.name].friction or 0.0) > 0:
            joint.frictionloss = source[j.name].friction
        changed.append(j.name)
    if changed:
        log.decide(f"motor model for {len(changed)} joints: damping = effort / velocity, "
                   f"armature = damping * {MOTOR_TIME_CONSTANT_S} s")
