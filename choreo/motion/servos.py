"""Servo variants: the robot's own scene with other servo figures, and a seeded ensemble of them.

choreo's servo model (:mod:`choreo.robot.scene`) is a MuJoCo position actuator per joint,
``tau = clip(kp (q* - q) - kv dq, +-torque)``, on a hinge with passive ``damping`` (N m s/rad),
reflected rotor inertia ``armature`` (kg m^2) and Coulomb ``frictionloss`` (N m). Nobody knows
exactly which figures a real robot's servos have (robots/nao/README.md, robots/op2/README.md,
*Servo dynamics*), so a dance can be checked against several:

- :class:`ServoVariant` names one set of figures, each a scale of the robot's own figure or a value
  for every joint, plus a command ``latency_s``;
- :func:`servo_model` applies it to a **copy** of ``robot.mj_model`` (the shared model is never touched);
- :func:`servo_ensemble` is a seeded set of variants spanning the plausible ranges of
  :func:`servo_ranges`: the nominal model, the sluggish corner of the ranges, the weak end of the
  torque range, for NAO the two servo
  models built from the HULKs team's MJCF figures (issue 27), and random members;
- :class:`ServoEnsemble` compiles the variants once and plays a dance on all of them in one batch
  (:class:`EnsembleResult`: each member's :class:`~choreo.motion.simulation.SimulationResult`, the
  worst of them); :func:`play_on_ensemble` is the one-call form.

Everything works for any robot: the figures are scaled from the robot's own compiled model.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from choreo.motion.simulation import SimulationResult, Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot


@dataclass(frozen=True)
class Figure:
    """One servo figure of a variant: ``value`` for every joint if given, else ``scale`` x the robot's own."""

    scale: float = 1.0
    value: float | None = None

    def of(self, nominal: np.ndarray) -> np.ndarray:
        """The figure per joint, from the robot's own ``nominal`` (n,) (same units)."""
        if self.value is not None:
            return np.full_like(nominal, self.value, dtype=np.float64)
        return nominal * self.scale

    @property
    def nominal(self) -> bool:
        return self.value is None and self.scale == 1.0

    def text(self) -> str:
        """``x0.5`` or ``=21.1`` (``nominal`` figures are not described)."""
        return f"={self.value:g}" if self.value is not None else f"x{self.scale:.2g}"


def times(scale: float) -> Figure:
    """The robot's own figure times ``scale``."""
    return Figure(scale=float(scale))


def fixed(value: float) -> Figure:
    """``value`` for every joint."""
    return Figure(value=float(value))


NOMINAL = Figure()

_FIGURES = ("kp", "kv", "damping", "armature", "frictionloss", "torque")


@dataclass(frozen=True)
class ServoVariant:
    """Servo figures of every actuated joint (coupled ones too), as :class:`Figure`\\ s.

    ``kp`` N m/rad (position gain), ``kv`` N m s/rad (the actuator's velocity gain, inside the torque
    clip: choreo's NAO puts the motor's back-EMF there), ``damping`` N m s/rad (the joint's passive
    damping, outside the clip), ``armature`` kg m^2, ``frictionloss`` N m, ``torque`` N m (the
    actuator's force range +-torque), ``latency_s`` s (every command reaches the servo this late).
    """

    name: str
    kp: Figure = NOMINAL
    kv: Figure = NOMINAL
    damping: Figure = NOMINAL
    armature: Figure = NOMINAL
    frictionloss: Figure = NOMINAL
    torque: Figure = NOMINAL
    latency_s: float = 0.0

    @property
    def nominal(self) -> bool:
        """Whether the variant is the robot's own servo model."""
        return self.latency_s == 0.0 and all(getattr(self, f).nominal for f in _FIGURES)

    def model(self, robot: Robot) -> mujoco.MjModel | None:
        """The scene of this member (:func:`servo_model`); None for the robot's own (``robot.mj_model``)."""
        return None if self.nominal else servo_model(robot, self)

    def describe(self) -> str:
        """``kp x0.5, torque =5, latency 20 ms`` (``nominal`` when nothing changes); ``damping+kv`` when
        both dampings change alike."""
        both = self.kv == self.damping and not self.kv.nominal
        parts = [f"{'damping+kv' if both and f == 'damping' else f} {getattr(self, f).text()}"
                 for f in _FIGURES if not getattr(self, f).nominal and not (both and f == "kv")]
        if self.latency_s:
            parts.append(f"latency {1000 * self.latency_s:.0f} ms")
        return ", ".join(parts) or "nominal"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name}
        for f in _FIGURES:
            fig = getattr(self, f)
            out[f] = {"value": fig.value} if fig.value is not None else {"scale": round(fig.scale, 6)}
        out["latency_s"] = round(self.latency_s, 6)
        return out


def servo_model(robot: Robot, variant: ServoVariant) -> mujoco.MjModel:
    """A copy of ``robot.mj_model`` with ``variant``'s figures on every actuated joint (``robot.mj_model``
    is not changed). Latency is not a model figure: :func:`delayed` applies it to the dance."""
    m = copy.deepcopy(robot.mj_model)
    dofs = m.jnt_dofadr[m.actuator_trnid[:, 0]]
    kp = variant.kp.of(m.actuator_gainprm[:, 0].copy())
    kv = variant.kv.of(-m.actuator_biasprm[:, 2].copy())
    m.actuator_gainprm[:, 0] = kp
    m.actuator_biasprm[:, 1] = -kp
    m.actuator_biasprm[:, 2] = -kv
    torque = variant.torque.of(m.actuator_forcerange[:, 1].copy())
    m.actuator_forcerange[:] = np.stack([-torque, torque], axis=1)
    m.dof_damping[dofs] = variant.damping.of(m.dof_damping[dofs].copy())
    m.dof_frictionloss[dofs] = variant.frictionloss.of(m.dof_frictionloss[dofs].copy())
    if not variant.armature.nominal:
        m.dof_armature[dofs] = variant.armature.of(m.dof_armature[dofs].copy())
        mujoco.mj_setConst(m, mujoco.MjData(m))  # constraint weights that depend on the inertia
    return m


def delayed(trajectory: Trajectory, latency_s: float) -> Trajectory:
    """The dance as servos ``latency_s`` late receive it: at frame time t the command is the dance at
    t - latency_s (the first pose before that); same frame times, so the same duration is judged."""
    if latency_s <= 0:
        return trajectory
    late = np.maximum(trajectory.times - latency_s, trajectory.times[0])
    return Trajectory(trajectory.joint_names, trajectory.times, trajectory.sample(late), dict(trajectory.metadata))


@dataclass(frozen=True)
class ServoRanges:
    """The range (low, high) each figure can plausibly take, as scales of the robot's own figure
    (``damping`` scales ``kv`` and the joint damping together: all the velocity damping), and the
    latency range in s. ``source``: where the ranges come from."""

    kp: tuple[float, float]
    damping: tuple[float, float]
    armature: tuple[float, float]
    frictionloss: tuple[float, float]
    torque: tuple[float, float]
    latency_s: tuple[float, float]
    source: str

    def sluggish(self, torque: float = 1.0) -> ServoVariant:
        """The slow corner: low kp, high damping, armature, friction and latency; torque x ``torque``."""
        damping = times(self.damping[1])
        return ServoVariant("sluggish corner", kp=times(self.kp[0]), kv=damping, damping=damping,
                            armature=times(self.armature[1]), frictionloss=times(self.frictionloss[1]),
                            torque=times(torque), latency_s=self.latency_s[1])

    def narrowed(self, share: float) -> ServoRanges:
        """These ranges shrunk toward the robot's own figures: each scale bound ``b`` becomes
        ``b ** share`` (log-scale), the latency bounds ``share`` of theirs (0: nominal only, 1: these)."""
        def narrow(bounds: tuple[float, float]) -> tuple[float, float]:
            return (float(bounds[0] ** share), float(bounds[1] ** share))

        return ServoRanges(kp=narrow(self.kp), damping=narrow(self.damping), armature=narrow(self.armature),
                           frictionloss=narrow(self.frictionloss), torque=narrow(self.torque),
                           latency_s=(self.latency_s[0] * share, self.latency_s[1] * share),
                           source=f"{self.source}, narrowed to {share:g} (log-scale)")

    def draw(self, rng: np.random.Generator, name: str) -> ServoVariant:
        """A random member: each scale log-uniform in its range, the latency uniform."""
        def scale(bounds: tuple[float, float]) -> Figure:
            lo, hi = np.log(bounds[0]), np.log(bounds[1])
            return times(round(float(np.exp(rng.uniform(lo, hi))), 3))

        kp, damping, armature, friction, torque = (scale(b) for b in (self.kp, self.damping, self.armature,
                                                                      self.frictionloss, self.torque))
        latency = round(float(rng.uniform(*self.latency_s)), 3)
        return ServoVariant(name, kp=kp, kv=damping, damping=damping, armature=armature, frictionloss=friction,
                            torque=torque, latency_s=latency)


#: Plausible ranges of the built-in robots' servo figures; every bound's source and derivation is in
#: robots/<name>/README.md, *Servo dynamics* (figures and plausible ranges).
BUILTIN_RANGES = {
    "nao": ServoRanges(
        kp=(0.3, 1.2),            # [U] no published gain; HULKs' fitted 21.1 N m/rad is 0.25-0.64 of ours
        damping=(0.6, 1.5),       # [D] back-EMF: motor stall/no-load tolerances x gearbox efficiency 0.5-0.9
        armature=(0.7, 2.0),      # [D/U] rotor time constant 5-10 ms (not 7), plus up to 40 % gear-train inertia
        frictionloss=(0.5, 2.0),  # [U] no source
        torque=(0.6, 1.5),        # [D] ~continuous rating x ratio x 0.7 .. ideal stall (arms), HULKs 5 N m (legs)
        latency_s=(0.0, 0.04),    # [U] one or two 20 ms ALMotion cycles
        source="robots/nao/README.md",
    ),
    "op2": ServoRanges(
        kp=(0.7, 1.3),            # [D/U] stall torque over the 3S LiPo's voltage x BAM's duty slope (+-15 %, MX-64)
        damping=(0.75, 1.3),      # [D] datasheet torque-speed lines at 11.1/12/14.8 V; gearbox efficiency
        armature=(0.75, 1.5),     # [D/U] coreless rotor x 193^2 .. BAM's MX-64 scaled, plus gear inertia
        frictionloss=(0.5, 2.0),  # [U] BAM's MX-64 friction scaled by stall torque; no MX-28 figure
        torque=(0.8, 1.1),        # [D] BAM: 82 % of datasheet stall .. 2.5 N m at 12 V
        latency_s=(0.0, 0.016),   # [U] one or two 8 ms motion-manager ticks
        source="robots/op2/README.md",
    ),
}

#: Imported robots: no source; broad ranges around the robot's own figures.
GENERIC_RANGES = ServoRanges(kp=(0.5, 1.2), damping=(0.6, 1.5), armature=(0.7, 2.0), frictionloss=(0.5, 2.0),
                             torque=(0.7, 1.3), latency_s=(0.0, 0.03),
                             source="generic (no source for this robot's servos)")


def servo_ranges(robot: Robot) -> ServoRanges:
    """The plausible ranges for ``robot``: the built-in NAO's and OP2's from their sources, else generic."""
    return BUILTIN_RANGES.get(robot.name, GENERIC_RANGES) if robot.builtin else GENERIC_RANGES


#: HULKs' NAO MJCF (shared/reference/robots/nao/hulks_mujoco, GPL: figures read only), every joint.
HULKS_KP, HULKS_TORQUE, HULKS_DAMPING, HULKS_ARMATURE, HULKS_FRICTIONLOSS = 21.1, 5.0, 1.084, 0.045, 0.03


def hulks_variants() -> tuple[ServoVariant, ServoVariant]:
    """The two servo models issue 27 measured on NAO: all of HULKs' servo figures (kp 21.1, no actuator
    damping, +-5 N m, joint damping 1.084, armature 0.045, frictionloss 0.03), and the same dynamics with
    choreo's own torque limits (the URDF efforts)."""
    dynamics = {"kp": fixed(HULKS_KP), "kv": fixed(0.0), "damping": fixed(HULKS_DAMPING),
                "armature": fixed(HULKS_ARMATURE), "frictionloss": fixed(HULKS_FRICTIONLOSS)}
    return (ServoVariant("HULKs servo figures", torque=fixed(HULKS_TORQUE), **dynamics),
            ServoVariant("HULKs dynamics, choreo torque", **dynamics))


DEFAULT_RANDOM_MEMBERS = 6


def servo_ensemble(robot: Robot, random_members: int = DEFAULT_RANDOM_MEMBERS, seed: int = 0) -> tuple[ServoVariant, ...]:
    """The nominal model, the sluggish corner of :func:`servo_ranges`, the low end of its torque range
    (every other figure nominal), for the built-in NAO the two
    :func:`hulks_variants`, and ``random_members`` members drawn with ``seed`` (same seed, same members)."""
    ranges = servo_ranges(robot)
    members = [ServoVariant("nominal"), ranges.sluggish(), ServoVariant("weak torque", torque=times(ranges.torque[0]))]
    if robot.builtin and robot.name == "nao":
        members.extend(hulks_variants())
    rng = np.random.default_rng(seed)
    members.extend(ranges.draw(rng, f"random {i + 1}") for i in range(random_members))
    return tuple(members)


def margin_variants(robot: Robot, count: int, share: float, seed: int = 0) -> tuple[ServoVariant, ...]:
    """``count`` servo variants drawn with ``seed`` from :func:`servo_ranges` narrowed to ``share``
    (:meth:`ServoRanges.narrowed`): the small, plausible changes a dance that only just stands on the
    nominal model does not survive (training's stable epochs, :class:`choreo.training.config.TrainConfig`)."""
    ranges = servo_ranges(robot).narrowed(share)
    rng = np.random.default_rng(seed)
    return tuple(ranges.draw(rng, f"margin {i + 1}") for i in range(count))


@dataclass(frozen=True)
class MemberResult:
    """One ensemble member's playback of a dance."""

    variant: ServoVariant
    result: SimulationResult = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        r = self.result
        return {"member": self.variant.name, "servos": self.variant.to_dict(), "describe": self.variant.describe(),
                "completion_ratio": None if r.unstable else round(r.completion_ratio, 6), "fell": r.fell,
                "fall_time_s": None if r.fall_time_s is None else round(r.fall_time_s, 4),
                "fall_reason": r.fall_reason, "unstable": r.unstable, "instability": r.instability}


@dataclass(frozen=True)
class EnsembleResult:
    """A dance played on every member of an ensemble: ``members`` in the ensemble's order (the
    nominal model first)."""

    members: tuple[MemberResult, ...]
    partial: bool = False  # the members after a lead's fall were played only until it (ServoEnsemble.play)

    @property
    def passed(self) -> bool:
        """Whether the robot stood through the dance on every member."""
        return not any(m.result.fell for m in self.members)

    @property
    def worst(self) -> MemberResult:
        """The member that did worst: one whose simulation diverged, else the earliest fall, else the first."""
        unstable = [m for m in self.members if m.result.unstable]
        if unstable:
            return unstable[0]
        fell = [m for m in self.members if m.result.fell]
        return min(fell, key=lambda m: m.result.fall_time_s) if fell else self.members[0]

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "members": [m.to_dict() for m in self.members]}


class ServoEnsemble:
    """A robot's servo variants, compiled once, played as one batch on a :class:`Simulator`
    (one rollout per member, on the simulator's threads).

    A member is a :class:`ServoVariant` or anything with its ``name``, ``latency_s``, ``nominal``,
    ``describe()``, ``to_dict()`` and ``model(robot)`` (the perturbed copies of
    :class:`choreo.motion.robustness.RobustMember`)."""

    def __init__(self, robot: Robot, variants: tuple[Any, ...] | list[Any]) -> None:
        self.robot = robot
        self.variants = tuple(variants)
        self.models = [v.model(robot) for v in self.variants]

    def plays(self, trajectories: list[Trajectory]) -> tuple[list[Trajectory], list[mujoco.MjModel | None]]:
        """Every trajectory on every member, member by member: the dances (each member's latency
        applied) and the scenes, as :meth:`Simulator.play_many` takes them."""
        trajs = [delayed(t, v.latency_s) for v in self.variants for t in trajectories]
        return trajs, [m for m in self.models for _ in trajectories]

    def play(self, simulator: Simulator, trajectory: Trajectory, progress: Any = None, lead: int | None = None,
             first_fall: bool = False, resume: Sequence[EnsembleResult] = (), keep: bool = False) -> EnsembleResult:
        """Play ``trajectory`` (its columns in any order) on every member; ``progress`` as
        :meth:`Simulator.play_many`'s.

        ``lead``: the index of a member to play first, alone (the one a close dance fell on last,
        in a repair). If the robot falls on it, the others are played only until that fall
        (``until_s``): the earliest fall is found as in a full play, at the cost of the time up to
        it, and the result is ``partial`` (the others' results end there; a divergence after the
        lead's fall is not seen). If it stands, the others are played in full. ``first_fall``
        (without a lead): every member stops after the chunk in which the first falls (``partial``
        too). ``keep`` and ``resume``: each member's snapshots kept, and those of the ``resume``
        results (plays of this ensemble) to start from (:meth:`Simulator.play_many`)."""
        self.robot.check_joint_names(trajectory.joint_names)
        trajs, models = self.plays([trajectory])
        starts = [[s for r in resume if (s := r.members[i].result.snapshots) is not None] for i in range(len(trajs))]
        if lead is None or len(trajs) < 2:
            results = simulator.play_many(trajs, progress=progress, models=models, stop_batch_at_fall=first_fall,
                                          resume=starts, keep=keep)
            return EnsembleResult(tuple(MemberResult(v, r) for v, r in zip(self.variants, results)),
                                  partial=first_fall and any(r.fell for r in results))
        first = simulator.play_many([trajs[lead]], models=[models[lead]], resume=[starts[lead]], keep=keep)[0]
        rest = [i for i in range(len(trajs)) if i != lead]
        until = None if not first.fell else first.fall_time_s + simulator.control_period
        others = simulator.play_many([trajs[i] for i in rest], progress=progress, models=[models[i] for i in rest],
                                     until_s=until, resume=[starts[i] for i in rest], keep=keep)
        results = dict(zip(rest, others)) | {lead: first}
        return EnsembleResult(tuple(MemberResult(v, results[i]) for i, v in enumerate(self.variants)),
                              partial=first.fell)


def play_on_ensemble(robot: Robot, trajectory: Trajectory, variants: tuple[ServoVariant, ...] | list[ServoVariant],
                     nthread: int | None = 1) -> list[MemberResult]:
    """Play ``trajectory`` (its columns in any order) on every variant of ``robot``'s servos (one
    batch on ``nthread`` threads); the nominal variant plays on ``robot.mj_model`` itself."""
    with Simulator(robot, nthread=nthread) as sim:
        return list(ServoEnsemble(robot, variants).play(sim, trajectory).members)
