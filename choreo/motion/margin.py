"""The fall margin: how close the centre of pressure (CoP) of the feet comes to the edge of their support.

Every control tick of a MuJoCo playback (NAO 20 ms, OP2 8 ms; the robot, its start and its controls
as :class:`choreo.motion.simulation.Simulator` has them), the normal forces of the contacts between
the feet and the floor give

- the CoP: the force-weighted mean of the contact points, world ``xy`` in m;
- the support polygon: the convex hull of the soles of the feet that push on the floor (each foot
  body's sole outline, taken where the soles are flat in the stand pose, moved with the body; world
  ``xy``, m), so that a sole rocking by a fraction of a millimetre does not shrink it;
- the margin: the CoP's distance to the polygon's nearest edge, in m, positive inside.

The CoP is a weighted mean of the points that push, so it reaches a sole's edge when all of the force
is there: a foot rolling onto its edge, the robot tipping about it. When the contacts that push lie on
a line or a point (a foot on its edge, a corner), the margin is 0 at most. A tick with no foot on the
floor (airborne, or lying on other bodies) has no CoP and no margin (NaN). The feet are the robot's
``[feet]`` bodies, the bodies below them and ``fall.ignore_contact_bodies`` (robot.toml).

Standing still, both soles flat, the margin is about half the polygon's smaller extent (NAO: 0.16 m
soles, about 0.07 m, the CoP a little behind the soles' middle).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from choreo.motion.trajectory import Trajectory
from choreo.robot.geometry import body_points, convex_hull, polygon_margin, sole_points
from choreo.robot.model import Robot
from choreo.robot.scene import FLOOR_NAME

MIN_FORCE_N = 1e-3
"""A contact pushing with less than this (N) is no part of the support."""
MIN_AREA_M2 = 1e-8
"""Contacts spanning less than this (m²) are a line or a point: the margin is 0 at most."""


@dataclass(frozen=True)
class MarginTrace:
    """The fall margin over one playback: ``times`` (N,) s, the state after each control tick;
    ``cop`` (N, 2) m world ``xy`` and ``margin`` (N,) m (NaN where no foot touches the floor);
    ``force`` (N,) N, the feet's total normal force."""

    times: np.ndarray
    cop: np.ndarray
    margin: np.ndarray
    force: np.ndarray

    def lowest(self, until_s: float | None = None) -> tuple[float, float | None]:
        """The smallest margin (m) up to ``until_s`` (s; default the whole trace) and its time (s);
        (NaN, None) if none was measured."""
        end = np.inf if until_s is None else until_s + 1e-9
        margin = np.where(self.times <= end, self.margin, np.nan)
        if not np.isfinite(margin).any():
            return float("nan"), None
        k = int(np.nanargmin(margin))
        return float(margin[k]), float(self.times[k])


class Soles:
    """The feet of ``robot``: their bodies and each one's sole outline (K, 3) in its own frame, m
    (the bottom of its collision geometry where the soles are flat, in the stand pose)."""

    def __init__(self, robot: Robot) -> None:
        m = robot.mj_model
        named = {robot.config.left_foot, robot.config.right_foot, *robot.config.fall.ignore_contact_bodies}
        roots = {m.body(n).id for n in named if n}
        stand = robot.stand_data
        self.outline: dict[int, np.ndarray] = {}
        for body in range(1, m.nbody):
            if _below(m, body, roots) and body_points(m, stand, [body], collision_only=True).size:
                world = sole_points(m, stand, [body])
                self.outline[body] = (world - stand.xpos[body]) @ stand.xmat[body].reshape(3, 3)
        self.geom_body = {g: int(m.geom_bodyid[g]) for g in range(m.ngeom) if m.geom_bodyid[g] in self.outline}
        self.floor = m.geom(FLOOR_NAME).id

    def polygon(self, d: mujoco.MjData, bodies: set[int]) -> np.ndarray:
        """The convex hull (K, 2) world ``xy`` of the soles of ``bodies`` as posed in ``d``."""
        points = [d.xpos[b] + self.outline[b] @ d.xmat[b].reshape(3, 3).T for b in sorted(bodies)]
        return convex_hull(np.vstack(points)[:, :2])


def _below(m: mujoco.MjModel, body: int, roots: set[int]) -> bool:
    """Whether ``body`` is one of ``roots`` or below one."""
    while body > 0 and body not in roots:
        body = int(m.body_parentid[body])
    return body > 0


def foot_contacts(m: mujoco.MjModel, d: mujoco.MjData, soles: Soles) -> tuple[np.ndarray, np.ndarray, set[int]]:
    """The feet's contacts with the floor in ``d`` (after a forward pass) that push with at least
    :data:`MIN_FORCE_N`: points (K, 2) world ``xy`` in m, normal forces (K,) in N, and the foot bodies they are on."""
    points, forces, bodies, wrench = [], [], set(), np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        foot = c.geom2 if c.geom1 == soles.floor else c.geom1 if c.geom2 == soles.floor else -1
        if foot not in soles.geom_body:
            continue
        mujoco.mj_contactForce(m, d, i, wrench)  # contact frame: the normal first
        if wrench[0] >= MIN_FORCE_N:
            points.append(c.pos[:2].copy())
            forces.append(wrench[0])
            bodies.add(soles.geom_body[foot])
    return np.reshape(points, (-1, 2)), np.asarray(forces, dtype=np.float64), bodies


def support_margin(cop: np.ndarray, polygon: np.ndarray, points: np.ndarray) -> float:
    """Signed distance (m) from ``cop`` (2,) to the edge of the support ``polygon`` (K, 2), positive
    inside; at most 0 when the contact ``points`` (P, 2) that push span no area (a line, a point)."""
    margin = polygon_margin(cop, polygon)
    if len(points) < 3 or _area(convex_hull(points)) < MIN_AREA_M2:
        return min(margin, 0.0)
    return margin


def _area(polygon: np.ndarray) -> float:
    if len(polygon) < 3:
        return 0.0
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)))


def fall_margin(robot: Robot, trajectory: Trajectory, duration_s: float | None = None) -> MarginTrace:
    """Play ``trajectory`` (any column order) and measure the CoP and the margin every control tick,
    for ``duration_s`` (s; default the dance's length). The physics goes on after a fall."""
    traj = trajectory.reorder(robot.joint_names)
    m, soles = robot.mj_model, Soles(robot)
    substeps, period = robot.config.substeps, robot.control_period_s
    total = traj.duration_s if duration_s is None else float(duration_s)
    ticks = max(1, int(np.ceil(total / period - 1e-9)))
    ctrl = robot.ctrl_from_angles(traj.sample(np.arange(ticks) * period))
    d = robot.data_at(traj.angles[0])  # the robot on the floor in the first pose, as the Simulator starts it
    cop, margin, force = np.full((ticks, 2), np.nan), np.full(ticks, np.nan), np.zeros(ticks)
    for k in range(ticks):
        d.ctrl[:] = ctrl[k]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)  # contacts and forces of the state after the tick
        points, forces, bodies = foot_contacts(m, d, soles)
        if forces.size:
            force[k] = forces.sum()
            cop[k] = forces @ points / force[k]
            margin[k] = support_margin(cop[k], soles.polygon(d, bodies), points)
    return MarginTrace(times=(np.arange(ticks) + 1) * period, cop=cop, margin=margin, force=force)
