"""Robustness as a metric: a dance played on seeded, perturbed copies of the robot.

A dance that stands on the one robot model choreo simulates may stand only by chance. Issue 24's
metric plays it on ``N`` copies of the robot, each with other physical figures drawn from
:data:`RANGES` (uniform in each range):

==================  ==============  ============================================================
figure              range           what changes in the copy of ``robot.mj_model``
==================  ==============  ============================================================
``friction``        x0.6 - 1.3      every geom's sliding friction (one scale for the copy)
``mass``            x0.9 - 1.1      each link's mass and inertia (one draw per link)
``torso``           +0 - 15 %       the root body's mass and inertia, on top (a payload)
``kp``              x0.8 - 1.2      every servo's position gain (one scale)
``damping``         x0.8 - 1.25     every joint's passive damping (one scale)
``latency``         0 - 2 periods   every command reaches the servos this many control periods late
==================  ==============  ============================================================

- :class:`RobotVariant` names one copy's figures; :func:`robot_variants` draws ``N`` with a seed
  (same seed, same copies); :func:`variant_model` builds the copy (the robot is never touched).
- :func:`play_robust` plays dances on every copy in one batch and gives each dance's
  :class:`Robustness`: its mean completion ratio over the copies and the share that completed.
- :func:`robust_members` gives copies as members of a :class:`choreo.motion.servos.ServoEnsemble`
  (:class:`RobustMember`), so that ``choreo dance`` verifies on them beside the servo variants.

Everything is scaled from the robot's own compiled model, so it works for any robot.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np

from choreo.motion.servos import ServoVariant, delayed, servo_model, times
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot

#: The ranges of the perturbed figures (issue 24, point 5): scales, except ``torso`` (an added share of the
#: root body's mass) and ``latency`` (control periods, an integer drawn in the range).
RANGES = {"friction": (0.6, 1.3), "mass": (0.9, 1.1), "torso": (0.0, 0.15), "kp": (0.8, 1.2),
          "damping": (0.8, 1.25), "latency": (0, 2)}


@dataclass(frozen=True)
class RobotVariant:
    """One perturbed copy's figures (:data:`RANGES`); ``seed`` draws the per-link mass scales."""

    friction: float
    mass_seed: int
    torso: float
    kp: float
    damping: float
    latency_periods: int

    def to_dict(self) -> dict[str, float]:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class Robustness:
    """How one dance did on the perturbed copies: ``completion`` (N,) each copy's completion ratio."""

    completion: tuple[float, ...]

    @property
    def mean_completion(self) -> float:
        return float(np.mean(self.completion)) if self.completion else float("nan")

    @property
    def complete_share(self) -> float:
        """The share of the copies on which the dance completed (stood to its end)."""
        return float(np.mean([c >= 1.0 for c in self.completion])) if self.completion else float("nan")

    def to_dict(self) -> dict[str, float | int]:
        return {"copies": len(self.completion), "mean_completion": round(self.mean_completion, 6),
                "complete_share": round(self.complete_share, 6)}


def robot_variants(count: int, seed: int = 0) -> tuple[RobotVariant, ...]:
    """``count`` copies' figures drawn uniformly in :data:`RANGES` with ``seed``."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        lo, hi = RANGES["latency"]
        out.append(RobotVariant(friction=float(rng.uniform(*RANGES["friction"])),
                                mass_seed=int(rng.integers(2**31)),
                                torso=float(rng.uniform(*RANGES["torso"])),
                                kp=float(rng.uniform(*RANGES["kp"])),
                                damping=float(rng.uniform(*RANGES["damping"])),
                                latency_periods=int(rng.integers(lo, hi + 1))))
    return tuple(out)


def root_body(model: mujoco.MjModel) -> int:
    """The body of the model's free joint (the robot's root: its torso or pelvis)."""
    free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
    return int(model.jnt_bodyid[free[0]]) if free.size else 1


def variant_model(robot: Robot, variant: RobotVariant) -> mujoco.MjModel:
    """A copy of ``robot.mj_model`` with ``variant``'s figures (the latency is the dance's: :func:`play_robust`)."""
    m = servo_model(robot, ServoVariant("robust", kp=times(variant.kp), damping=times(variant.damping)))
    m.geom_friction[:, 0] *= variant.friction
    scale = np.random.default_rng(variant.mass_seed).uniform(*RANGES["mass"], size=m.nbody)
    scale[0] = 1.0  # the world
    scale[root_body(m)] *= 1.0 + variant.torso
    m.body_mass[:] *= scale
    m.body_inertia[:] *= scale[:, None]
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


@dataclass(frozen=True)
class RobustMember:
    """One perturbed copy as a member of a servo ensemble: ``copy``'s figures, its latency in s."""

    name: str
    copy: RobotVariant
    latency_s: float

    nominal = False

    def model(self, robot: Robot) -> mujoco.MjModel:
        return variant_model(robot, self.copy)

    def describe(self) -> str:
        c = self.copy
        return (f"friction x{c.friction:.2f}, link masses x0.9-1.1, torso +{100 * c.torso:.0f} %, "
                f"kp x{c.kp:.2f}, damping x{c.damping:.2f}, latency {1000 * self.latency_s:.0f} ms")

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **self.copy.to_dict(), "latency_s": round(self.latency_s, 6)}


def robust_members(robot: Robot, count: int, seed: int = 0) -> tuple[RobustMember, ...]:
    """The first ``count`` copies of :func:`robot_variants` (``seed``) as ensemble members, named
    ``perturbed 1``, ``perturbed 2``, ..."""
    return tuple(RobustMember(f"perturbed {i + 1}", v, v.latency_periods * robot.control_period_s)
                 for i, v in enumerate(robot_variants(count, seed)))


def play_robust(robot: Robot, trajectories: list[Trajectory], count: int, seed: int = 0,
                nthread: int | None = None) -> list[Robustness]:
    """Each of ``trajectories`` played on the ``count`` copies of :func:`robot_variants` (``seed``), one
    batch; a copy whose simulation diverged counts as completion 0."""
    if count <= 0:
        return [Robustness(()) for _ in trajectories]
    variants = robot_variants(count, seed)
    models = [variant_model(robot, v) for v in variants]
    with Simulator(robot, nthread=nthread) as sim:
        period = sim.control_period
        trajs = [delayed(t, v.latency_periods * period) for t in trajectories for v in variants]
        results = sim.play_many(trajs, models=[m for _ in trajectories for m in models])
    return [Robustness(tuple(0.0 if r.unstable else r.completion_ratio for r in results[i * count:(i + 1) * count]))
            for i in range(len(trajectories))]
