"""Playing dances in MuJoCo and detecting falls (the paper's Eq. 1-2).

The robot starts in the dance's first pose with its feet on the floor. Every control period
(NAO 20 ms, OP2 8 ms) its position servos get the dance's angles at that instant (linear
interpolation between frames), held for the physics sub-steps. A fall is the first physics
step at which the torso drops below ``min_height_ratio`` of its standing height, tilts beyond
``max_tilt_deg``, or a body other than the feet touches the floor. A first pose that already
meets the height or tilt criterion is reported as such (:func:`start_pose_problem`), fallen at 0 s,
and not simulated.

A simulation that diverges is not scored: a state that MuJoCo reset (its "Nan, Inf or huge value in
QACC" warnings: the simulated time jumps back to 0), a NaN or huge (|x| > :data:`~choreo.motion.divergence.HUGE_STATE`)
position or velocity, or a control MuJoCo refuses (NaN or |x| > :data:`~choreo.motion.divergence.MAX_VALUE`, e.g. a 1e30 rad
angle) ends that rollout. The result is :attr:`SimulationResult.unstable`, with the reason; it also
counts as a fall at the divergence time (``fell``, ``fall_time_s``), so that no caller takes it for
standing, and a fall it follows within :data:`DIVERGENCE_LEAD_S` is its doing. The checks cost two
reductions per array and chunk when nothing diverged.

Batches run in C threads through ``mujoco.rollout``, in chunks of :data:`CHUNK_S` seconds of
simulated time; a rollout that has fallen is dropped after its chunk, so a dance that falls
early costs little.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from choreo.logs import route_mujoco_messages
from choreo.motion.divergence import MAX_VALUE, Divergence, bad
from choreo.motion.snapshots import Snapshots, best_resume, chunk_digest
from choreo.motion.trajectory import FPS, Trajectory
from choreo.robot.model import Robot

CHUNK_S = 1.0
_STATE_SPEC = mujoco.mjtState.mjSTATE_FULLPHYSICS
DIVERGENCE_LEAD_S = 0.05
"""A fall that the divergence follows within this (s) is the divergence's: a state blowing up tips
the torso a step or two before MuJoCo resets it."""

SimulationProgress = Callable[[float, float], None]
"""``progress(done_s, total_s)``: seconds of dance simulated so far, of ``total_s``."""

route_mujoco_messages()  # MuJoCo's warnings go to Python logging, never to MUJOCO_LOG.TXT


@dataclass(frozen=True)
class Violation:
    """A commanded angle or speed outside the robot's limits (first occurrence per joint and kind)."""

    joint: str
    kind: str  # "position" or "velocity"
    time_s: float
    value: float
    limit: float
    count: int

    def to_dict(self) -> dict[str, Any]:
        return {"joint": self.joint, "kind": self.kind, "time_s": round(self.time_s, 4),
                "value": self.value, "limit": self.limit, "frames": self.count}


@dataclass(frozen=True)
class SimulationResult:
    """Outcome of one playback.

    ``fallen`` (T,) is F_t at the dance's frame times ``times`` (T,): 0 before t_f, 1 from t_f on.
    ``instability`` says why the simulation diverged at ``unstable_time_s`` (then :attr:`unstable`):
    such a playback is not a score; it counts as a fall at that time (``fall_time_s``, ``fallen``)
    unless the robot had fallen before.
    """

    times: np.ndarray
    fallen: np.ndarray
    fall_time_s: float | None
    duration_s: float
    fall_reason: str | None = None
    violations: tuple[Violation, ...] = ()
    simulated_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    instability: str | None = None
    unstable_time_s: float | None = None
    snapshots: Snapshots | None = field(default=None, repr=False, compare=False)  # kept if asked (play_many)

    @property
    def fell(self) -> bool:
        return self.fall_time_s is not None

    @property
    def unstable(self) -> bool:
        """Whether the simulation diverged (the outcome is not a score)."""
        return self.instability is not None

    @property
    def completion_ratio(self) -> float:
        """t_f / T in [0, 1]; 1.0 when the robot never fell."""
        if self.fall_time_s is None or self.duration_s <= 0:
            return 1.0
        return float(min(1.0, max(0.0, self.fall_time_s / self.duration_s)))

    def to_dict(self, per_frame: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "completion_ratio": None if self.unstable else round(self.completion_ratio, 6),  # not a score
            "fell": self.fell,
            "fall_time_s": None if self.fall_time_s is None else round(self.fall_time_s, 4),
            "fall_reason": self.fall_reason,
            "unstable": self.unstable,
            "instability": self.instability,
            "unstable_time_s": None if self.unstable_time_s is None else round(self.unstable_time_s, 4),
            "duration_s": round(self.duration_s, 4),
            "violations": [v.to_dict() for v in self.violations],
        }
        if per_frame:
            out["stability"] = self.fallen.astype(int).tolist()
        return out


@dataclass
class _Outcome:
    """One rollout's events, as physics step counts: the state after step ``n`` is at ``n * timestep``
    (a refused control at step ``n`` is dated when it is applied, ``n * timestep`` too)."""

    fall_step: int | None = None
    reason: str | None = None
    unstable_step: int | None = None
    instability: str | None = None
    done_ticks: int = 0

    def diverged(self, step: int, why: str, lead_steps: int = 0) -> None:
        """Record a divergence at ``step``; it is the fall's cause too unless the robot fell more than
        ``lead_steps`` before (then the fall stands, at its own time)."""
        self.unstable_step, self.instability = step, why
        if self.fall_step is None or step <= self.fall_step + lead_steps:
            self.fall_step = step if self.fall_step is None else min(step, self.fall_step)
            self.reason = why


def limit_violations(robot: Robot, trajectory: Trajectory, tolerance: float = 1e-6) -> tuple[Violation, ...]:
    """Position and velocity limit violations of the commanded angles (not of the simulation)."""
    traj = trajectory.reorder(robot.joint_names)
    a = traj.angles
    out: list[Violation] = []
    for j, name in enumerate(robot.joint_names):
        for mask, value, limit in (
            (a[:, j] < robot.lower[j] - tolerance, a[:, j], robot.lower[j]),
            (a[:, j] > robot.upper[j] + tolerance, a[:, j], robot.upper[j]),
        ):
            if mask.any():
                i = int(np.argmax(mask))
                out.append(Violation(name, "position", float(traj.times[i]), float(value[i]), float(limit), int(mask.sum())))
    if traj.frames > 1:
        speed = np.abs(np.diff(a, axis=0)) / np.diff(traj.times)[:, None]
        over = speed > robot.velocity_limit[None, :] * (1 + 1e-6) + tolerance
        for j in np.flatnonzero(over.any(axis=0)):
            i = int(np.argmax(over[:, j]))
            out.append(Violation(robot.joint_names[j], "velocity", float(traj.times[i + 1]), float(speed[i, j]),
                                 float(robot.velocity_limit[j]), int(over[:, j].sum())))
    return tuple(out)


class _FallCriteria:
    """robot.toml ``[fall]`` as checks on the root body's pose (its free joint's qpos) and contact sensors."""

    def __init__(self, robot: Robot) -> None:
        cfg = robot.config.fall
        self.stand_height = robot.stand_torso_height
        self.height_ratio, self.max_tilt_deg = cfg.min_height_ratio, cfg.max_tilt_deg
        self.min_height = cfg.min_height_ratio * robot.stand_torso_height
        self.cos_tilt = math.cos(math.radians(cfg.max_tilt_deg))
        m = robot.mj_model
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) for i in range(m.nsensor)]
        self.contact_cols = np.array(
            [m.sensor_adr[i] for i, n in enumerate(names) if n and n.startswith("choreo_contact_")], dtype=int
        )
        self.contact_names = robot.contact_sensor_bodies

    @staticmethod
    def torso(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Height (N,) m and cosine of the tilt (N,) of the root body from ``qpos`` (N, >= 7), free joint first."""
        qx, qy = qpos[:, 4], qpos[:, 5]
        return qpos[:, 2], 1.0 - 2.0 * (qx * qx + qy * qy)

    def first_fall(self, state: np.ndarray, sensor: np.ndarray) -> tuple[int | None, str | None]:
        """First row of ``state`` (N, nstate) / ``sensor`` (N, nsensordata) at which the robot has fallen, and why."""
        height, cos_tilt = self.torso(state[:, 1:8])  # state = [time, qpos, ...]
        low = height < self.min_height
        tilted = cos_tilt < self.cos_tilt
        touching = sensor[:, self.contact_cols] > 0 if self.contact_cols.size else np.zeros((len(state), 0), bool)
        fallen = low | tilted | touching.any(axis=1)
        if not fallen.any():
            return None, None
        k = int(np.argmax(fallen))
        if low[k]:
            why = f"torso height {height[k]:.4f} m below {self.min_height:.4f} m"
        elif tilted[k]:
            why = f"torso tilted {_degrees(cos_tilt[k]):.0f} deg"
        else:
            body = self.contact_names[int(np.argmax(touching[k]))]
            why = f"{body} touched the floor"
        return k, why

    def start_problem(self, qpos: np.ndarray) -> str | None:
        """Why a dance cannot start with the root body at ``qpos`` (>= 7,) (already fallen), or None."""
        height, cos_tilt = (float(v[0]) for v in self.torso(np.asarray(qpos)[None]))
        fix = "start the dance from a standing pose (choreo dance ramps in from the stand pose)"
        if height < self.min_height:
            return (f"the first pose is below the fall height: torso at {height:.3f} m, fall below "
                    f"{self.min_height:.3f} m (fall.min_height_ratio {self.height_ratio:g} in robot.toml, of the "
                    f"{self.stand_height:.3f} m standing height); {fix}")
        if cos_tilt < self.cos_tilt:
            return (f"the first pose is tilted past the fall tilt: torso at {_degrees(cos_tilt):.0f} deg, fall beyond "
                    f"{self.max_tilt_deg:g} deg (fall.max_tilt_deg in robot.toml); {fix}")
        return None


def _degrees(cos_angle: float) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(cos_angle)))))


def start_pose_problem(robot: Robot, angles: np.ndarray) -> str | None:
    """Why ``angles`` (J,) rad, in ``robot.joint_names`` order, cannot start a dance, or None if it can.

    The simulation starts the robot in a dance's first pose with its feet on the floor; a pose whose
    torso is already below the fall height or tilted past the fall tilt (robot.toml ``[fall]``) would
    count as fallen at once. NaN, infinite or huge angles cannot start one either.
    """
    angles = np.asarray(angles, dtype=np.float64)
    if bad(robot.ctrl_from_angles(angles), MAX_VALUE).any():
        return "the first pose has NaN, infinite or huge angles; fix or regenerate the dance"
    return _FallCriteria(robot).start_problem(robot.data_at(angles).qpos)


class Simulator:
    """Plays batches of dances for one robot on ``nthread`` C threads (default: all cores).

    ``model``: play on this compiled scene instead of ``robot.mj_model`` (the same scene with other
    physics figures, e.g. a servo variant of :mod:`choreo.motion.servos`); it must have the robot's
    state, actuator and sensor layout. Poses, controls and fall criteria still come from ``robot``.
    """

    def __init__(self, robot: Robot, nthread: int | None = None, model: mujoco.MjModel | None = None) -> None:
        self.robot = robot
        self.model = robot.mj_model if model is None else _same_layout(robot.mj_model, model)
        self.nthread = max(1, nthread or os.cpu_count() or 1)
        self._datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self._pool = mj_rollout.Rollout(nthread=self.nthread) if self.nthread > 1 else None
        cfg = robot.config
        self.timestep = float(self.model.opt.timestep)
        self.substeps = cfg.substeps
        self.control_period = self.substeps * self.timestep
        self._fall = _FallCriteria(robot)
        self._divergence = Divergence(self.model, _STATE_SPEC)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def initial_state(self, angles0: np.ndarray) -> np.ndarray:
        """Full physics state (nstate,) with the robot posed at ``angles0`` (J,) on the floor."""
        d = self.robot.data_at(angles0)
        state = np.empty(mujoco.mj_stateSize(self.model, _STATE_SPEC))
        mujoco.mj_getState(self.model, d, state, _STATE_SPEC)
        return state

    def play(self, trajectory: Trajectory, stop_at_fall: bool = True,
             progress: SimulationProgress | None = None) -> SimulationResult:
        """Play one dance (its columns in any order); ``progress`` as in :meth:`play_many`."""
        return self.play_many([trajectory], stop_at_fall=stop_at_fall, progress=progress)[0]

    def play_many(self, trajectories: list[Trajectory], stop_at_fall: bool = True,
                  progress: SimulationProgress | None = None,
                  models: Sequence[mujoco.MjModel | None] | None = None,
                  stop_batch_at_fall: bool = False, until_s: float | None = None,
                  resume: Sequence[Sequence[Snapshots]] | None = None, keep: bool = False) -> list[SimulationResult]:
        """Play several dances of possibly different lengths together.

        ``progress(done_s, total_s)`` is called after each chunk with the simulated time of the
        batch (its longest dance: ``total_s``), and with ``(total_s, total_s)`` at the end.
        ``models``: one scene per dance to play it on (the robot's layout, e.g. servo variants of
        :mod:`choreo.motion.servos`; None: this simulator's own), so one batch plays a dance on
        several servo models at once. ``stop_batch_at_fall``: the whole batch stops after the chunk
        (:data:`CHUNK_S`) in which a dance first falls or diverges, for a test that only asks whether
        every dance stands (:meth:`all_stand`); the earliest fall is among the results, and a dance
        cut short shows it in its ``simulated_s`` (below its duration, no fall). ``until_s``: no dance
        is played past this time (s; rounded up to a control period): a fall before it is found as in
        a full play, a dance that stands until then is cut short in the same way. ``keep``: each
        result holds its rollout's :class:`~choreo.motion.snapshots.Snapshots`; ``resume``: per dance,
        snapshots of earlier plays (on the same scenes) it may start from where its controls are
        still the same as theirs, bit for bit (the results are the same as a fresh play's).
        """
        ordered = [t.reorder(self.robot.joint_names) for t in trajectories]
        if models is not None and len(models) != len(ordered):
            raise ValueError(f"{len(models)} models for {len(ordered)} dances")
        scenes = [self.model if m is None else _same_layout(self.robot.mj_model, m)
                  for m in (models if models is not None else [None] * len(ordered))]
        if resume is not None and len(resume) != len(ordered):
            raise ValueError(f"{len(resume)} resume lists for {len(ordered)} dances")
        outcomes, kept = self._run(ordered, stop_at_fall, progress, scenes, stop_batch_at_fall, until_s, resume, keep)
        return [self._result(traj, out, snaps) for traj, out, snaps in zip(ordered, outcomes, kept)]

    def all_stand(self, trajectories: list[Trajectory],
                  models: Sequence[mujoco.MjModel | None] | None = None) -> bool:
        """Whether the robot stands through every one of ``trajectories`` (on ``models`` as in
        :meth:`play_many`): the same answer as playing them all, stopped at the first fall."""
        results = self.play_many(trajectories, models=models, stop_batch_at_fall=True)
        return not any(r.fell for r in results)

    def play_angles(self, angles: np.ndarray, fps: float = FPS, stop_at_fall: bool = True) -> list[SimulationResult]:
        """Play a batch ``angles`` (B, T, J) sampled at ``fps``; columns in :attr:`Robot.joint_names` order."""
        angles = np.asarray(angles, dtype=np.float64)
        trajs = [Trajectory.from_fps(self.robot.joint_names, a, fps) for a in angles]
        return self.play_many(trajs, stop_at_fall=stop_at_fall)

    # ------------------------------------------------------------------------------------------
    def _result(self, traj: Trajectory, out: _Outcome, snapshots: Snapshots | None = None) -> SimulationResult:
        """The :class:`SimulationResult` of one rollout's events; events after the dance's end are dropped."""
        fell = self._fell_within(traj, out)
        fall_time, reason = (out.fall_step * self.timestep, out.reason) if fell else (None, None)
        unstable_time = None if out.unstable_step is None else out.unstable_step * self.timestep
        instability = out.instability
        if unstable_time is not None and unstable_time > traj.duration_s:
            unstable_time, instability = None, None
        fallen = np.zeros(traj.frames, dtype=bool) if fall_time is None else traj.times >= fall_time - 1e-9
        return SimulationResult(
            times=traj.times, fallen=fallen, fall_time_s=fall_time, duration_s=traj.duration_s,
            fall_reason=reason, violations=limit_violations(self.robot, traj),
            simulated_s=out.done_ticks * self.control_period, instability=instability, unstable_time_s=unstable_time,
            snapshots=snapshots,
        )

    def _controls(self, traj: Trajectory, first_tick: int, nticks: int) -> np.ndarray:
        times = (first_tick + np.arange(nticks)) * self.control_period
        return self.robot.ctrl_from_angles(traj.sample(times))

    def _start(self, trajs: list[Trajectory]) -> tuple[np.ndarray, list[_Outcome]]:
        """Initial states (B, nstate) and outcomes; a first pose that has already fallen is a fall at step 0."""
        states = np.stack([self.initial_state(t.angles[0]) for t in trajs])
        outcomes = [_Outcome() for _ in trajs]
        for traj, state, out in zip(trajs, states, outcomes):
            ctrl0 = self.robot.ctrl_from_angles(traj.angles[0])
            if bad(ctrl0, MAX_VALUE).any() or bad(state, MAX_VALUE).any():
                continue  # not a pose: the rollout reports the refused control
            problem = self._fall.start_problem(state[1:])
            if problem is not None:
                out.fall_step, out.reason = 0, problem
            elif (diverged := self._divergence.first_step(state, ctrl0)) is not None:
                out.diverged(*diverged)
        return states, outcomes

    def _fell_within(self, traj: Trajectory, out: _Outcome) -> bool:
        """Whether ``out`` holds a fall (a divergence is one too) within the dance: :meth:`_result`
        drops one after the dance's end."""
        return out.fall_step is not None and out.fall_step * self.timestep <= traj.duration_s

    def _run(self, trajs: list[Trajectory], stop_at_fall: bool, progress: SimulationProgress | None,
             scenes: list[mujoco.MjModel], stop_batch: bool = False, until_s: float | None = None,
             resume: Sequence[Sequence[Snapshots]] | None = None,
             keep: bool = False) -> tuple[list[_Outcome], list[Snapshots | None]]:
        total_ticks = [max(1, math.ceil(t.duration_s / self.control_period - 1e-9)) for t in trajs]
        cap = math.inf if until_s is None else max(1, math.ceil(until_s / self.control_period - 1e-9))
        last_ticks = [min(total, cap) for total in total_ticks]  # where each rollout stops at the latest
        states, outcomes = self._start(trajs)
        chunk_ticks = max(1, round(CHUNK_S / self.control_period))
        kept: list[Snapshots | None] = [Snapshots(s, chunk_ticks, [states[i].copy()]) if keep else None
                                        for i, s in enumerate(scenes)]
        at = np.zeros(len(trajs), dtype=np.int64)  # each rollout's next control tick
        active = [i for i, out in enumerate(outcomes) if out.fall_step is None]
        if resume is not None:
            for i in active:
                at[i] = self._resume(trajs[i], scenes[i], states, i, outcomes[i], resume[i], kept, chunk_ticks,
                                     total_ticks[i])
            active = [i for i in active if at[i] < last_ticks[i]]  # resumed past ``until_s``: stood until then
        if stop_batch and any(self._fell_within(t, o) for t, o in zip(trajs, outcomes)):
            active = []
        while active:
            steps = chunk_ticks * self.substeps
            ctrl = np.zeros((len(active), steps, self.model.nu))
            played = [min(chunk_ticks, last_ticks[i] - int(at[i])) for i in active]
            digests: list[bytes | None] = []
            for row, (i, ticks) in enumerate(zip(active, played)):
                c = self._controls(trajs[i], int(at[i]), chunk_ticks)
                digests.append(chunk_digest(c[:ticks]) if kept[i] is not None else None)
                if ticks < chunk_ticks:
                    c[ticks:] = c[max(0, ticks - 1)]
                ctrl[row] = np.repeat(c, self.substeps, axis=0)
            state, sensor = self._rollout([scenes[i] for i in active], states[active], ctrl)
            next_active = []
            for row, (i, ticks) in enumerate(zip(active, played)):
                tick, nvalid = int(at[i]), ticks * self.substeps
                self._judge(outcomes[i], trajs[i], states[i], state[row, :nvalid], sensor[row, :nvalid],
                            ctrl[row, :nvalid], tick, stop_at_fall, more=tick + ticks < total_ticks[i],
                            scene=scenes[i])
                outcomes[i].done_ticks = tick + ticks
                states[i] = state[row, nvalid - 1]
                at[i] = tick + ticks
                clean = outcomes[i].fall_step is None and outcomes[i].unstable_step is None
                if kept[i] is not None and len(kept[i].states) == len(kept[i].digests) + 1:
                    kept[i].record(digests[row], states[i] if clean and ticks == chunk_ticks else None)
                if at[i] < last_ticks[i] and outcomes[i].unstable_step is None \
                        and not (stop_at_fall and outcomes[i].fall_step is not None):
                    next_active.append(i)
            if stop_batch and self._first_fall_found(trajs, outcomes, next_active, at):
                next_active = []
            active = next_active
            if progress is not None:
                done = min(int(at.max()), max(total_ticks))
                progress(done * self.control_period, max(total_ticks) * self.control_period)
        if progress is not None and int(at.max(initial=0)) < max(total_ticks):  # the batch fell before its end
            progress(max(total_ticks) * self.control_period, max(total_ticks) * self.control_period)
        return outcomes, kept

    def _first_fall_found(self, trajs: list[Trajectory], outcomes: list[_Outcome], active: list[int],
                          at: np.ndarray) -> bool:
        """Whether a rollout fell (or diverged) within its dance, and every rollout still ``active`` has
        been played past the earliest such fall: no earlier one can come (rollouts resumed from
        snapshots may be ahead of the others)."""
        falls = [out.fall_step for traj, out in zip(trajs, outcomes) if self._fell_within(traj, out)]
        if not falls:
            return False
        return all(int(at[i]) * self.substeps >= min(falls) for i in active)

    def _resume(self, traj: Trajectory, scene: mujoco.MjModel, states: np.ndarray, i: int, out: _Outcome,
                candidates: Sequence[Snapshots], kept: list[Snapshots | None], chunk_ticks: int,
                last_tick: int) -> int:
        """Start rollout ``i`` from the latest state of ``candidates`` it shares its controls up to
        (:func:`choreo.motion.snapshots.best_resume`): sets ``states[i]``, ``out`` and ``kept[i]``;
        returns the control tick it resumes at (0: from the floor)."""

        def digest_of(k: int) -> bytes | None:
            if (k + 1) * chunk_ticks > last_tick:
                return None
            return chunk_digest(self._controls(traj, k * chunk_ticks, chunk_ticks))

        snaps, chunks = best_resume(candidates, scene, chunk_ticks, states[i], digest_of)
        if snaps is None:
            return 0
        states[i] = snaps.states[chunks]
        out.done_ticks = chunks * chunk_ticks
        if kept[i] is not None:
            kept[i] = snaps.prefix(chunks)
        return chunks * chunk_ticks

    def _judge(self, out: _Outcome, traj: Trajectory, start: np.ndarray, state: np.ndarray, sensor: np.ndarray,
               ctrl: np.ndarray, tick: int, stop_at_fall: bool, more: bool, scene: mujoco.MjModel) -> None:
        """Record in ``out`` the fall and the divergence in one rollout's chunk from ``start`` (nstate,):
        ``state`` (N, nstate), ``sensor`` (N, nsensordata) and ``ctrl`` (N, nu) per step, from control
        ``tick`` on; ``more``: the dance goes on after it. A fall the divergence follows within
        :data:`DIVERGENCE_LEAD_S` is the divergence's (looked for past the chunk's end if need be)."""
        first, lead = tick * self.substeps, round(DIVERGENCE_LEAD_S / self.timestep)
        step, why = self._fall.first_fall(state, sensor)
        if step is not None and out.fall_step is None:
            out.fall_step, out.reason = first + step + 1, why
        diverged = self._divergence.first(start, state, ctrl, self.substeps, first)
        end = first + len(state)
        if diverged is None and more and stop_at_fall and out.fall_step is not None and out.fall_step + lead > end:
            ahead = math.ceil((out.fall_step + lead - end) / self.substeps)
            c = np.repeat(self._controls(traj, tick + len(state) // self.substeps, ahead), self.substeps, axis=0)
            ahead_state, _ = mj_rollout.rollout(scene, self._datas[0], state[-1][None], c[None])
            diverged = self._divergence.first(state[-1], ahead_state[0], c, self.substeps, end)
        if diverged is not None and not (stop_at_fall and out.fall_step is not None
                                         and diverged[0] > out.fall_step + lead):
            out.diverged(*diverged, lead_steps=lead)

    def _rollout(self, scenes: list[mujoco.MjModel], initial: np.ndarray,
                 ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        model = scenes[0] if all(s is scenes[0] for s in scenes) else scenes
        if self._pool is not None and initial.shape[0] > 1:
            return self._pool.rollout(model, self._datas, initial, ctrl)
        return mj_rollout.rollout(model, self._datas[0], initial, ctrl)


def _same_layout(scene: mujoco.MjModel, model: mujoco.MjModel) -> mujoco.MjModel:
    """``model`` if its state, controls and sensors are laid out as in ``scene``; ValueError if not."""
    sizes = ("nq", "nv", "nu", "na", "nsensordata", "nbody")
    differ = [n for n in sizes if getattr(scene, n) != getattr(model, n)]
    if differ:
        raise ValueError(f"the model is not the robot's scene with other figures: {', '.join(differ)} differ")
    return model


def simulate(robot: Robot, trajectory: Trajectory, stop_at_fall: bool = True, nthread: int | None = 1) -> SimulationResult:
    """Play one dance on ``robot`` and report F_t, t_f, the completion ratio and limit violations."""
    robot.check_joint_names(trajectory.joint_names)
    with Simulator(robot, nthread=nthread) as sim:
        return sim.play(trajectory, stop_at_fall=stop_at_fall)


def hold_pose(robot: Robot, pose: dict[str, float], duration_s: float) -> SimulationResult:
    """Hold ``pose`` (joint -> rad, missing joints at 0) for ``duration_s``, starting on the floor;
    the result says if it fell. ``choreo add-robot``'s stand test (:mod:`choreo.importer.stand`)."""
    angles = np.array([pose.get(n, 0.0) for n in robot.joint_names])
    frames = int(round(duration_s * FPS)) + 1
    traj = Trajectory.from_fps(robot.joint_names, np.repeat(angles[None], frames, axis=0), FPS)
    return simulate(robot, traj)
