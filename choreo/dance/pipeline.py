"""``choreo dance``: from a song to a verified, safe dance file for one robot.

The path a song takes: features (:mod:`choreo.music.features`, analysed in a child process while torch and
the model load, :mod:`choreo.music.prefetch`) -> generator G (:mod:`choreo.model.generator`)
-> dense dance (:class:`~choreo.motion.trajectory.Trajectory`) -> safety (:func:`choreo.motion.safety.make_safe`,
ramps from and back to the stand pose) -> the exact keys of the export format
(:func:`choreo.export.plan_export`) -> MuJoCo verification of those keys -> repair if the robot fell
(:mod:`choreo.dance.repair`) -> export.

Verification plays the keys on the robot's servo ensemble by default (``verify="ensemble"``,
:func:`dance_ensemble`: its own servo model and variants across the plausible ranges of its servo
figures, :mod:`choreo.motion.servos`), in one batch; the dance is verified when it stands on every
member, and repair acts on the earliest fall of any. ``verify="nominal"`` plays the robot's own
servo model only (faster). The file's metadata records the members and how each did (``servo_check``).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

import choreo
from choreo.dance.repair import repair
from choreo.errors import VerificationError
from choreo.export import ExportPlan, ExportResult, check_output, format_for, plan_export, write_dance
from choreo.export.base import sha256_file
from choreo.motion.safety import make_safe, resafe_near
from choreo.motion.robustness import RANGES as PERTURBATION_RANGES
from choreo.motion.robustness import robust_members
from choreo.motion.servos import EnsembleResult, ServoEnsemble, servo_ensemble, servo_ranges
from choreo.motion.simulation import SimulationResult, Simulator
from choreo.motion.trajectory import FPS, Trajectory
from choreo.music.audio import audio_hash
from choreo.music.prefetch import FeaturePrefetch
from choreo.robot.model import Robot
from choreo.runtime import Stopwatch, seed_everything


@dataclass
class DanceReport:
    """What ``choreo dance`` did: the file, the verdict, and how long each stage took (s)."""

    output: Path | None
    format: str
    duration_s: float
    completion_ratio: float
    verified: bool
    repaired: bool
    keys: int
    seed: int
    checkpoint: str
    song_sha256: str
    timings_s: dict[str, float] = field(default_factory=dict)
    repair_history: list[dict] = field(default_factory=list)
    fall_time_s: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "output": None if self.output is None else str(self.output),
            "format": self.format,
            "duration_s": round(self.duration_s, 3),
            "completion_ratio": round(self.completion_ratio, 6),
            "verified": self.verified,
            "repaired": self.repaired,
            "keys": self.keys,
            "seed": self.seed,
            "checkpoint": self.checkpoint,
            "song_sha256": self.song_sha256,
            "fall_time_s": self.fall_time_s,
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
            "repair_rounds": max(0, len(self.repair_history) - 1),
            **self.extra,
        }


ProgressCallback = Callable[[str, float, float], None]
"""``progress(stage, done, total)``: ``done`` of ``total`` units of one of :data:`STAGES` (seconds of
dance for ``verification``, simulations for ``repair``, 1 for the others). A stage is reported at 0
when it starts and at ``total`` when it ends; in between ``done`` only grows."""

STAGES = ("features", "generation", "safety", "export_fit", "verification", "repair", "write")

VERIFY_MODES = ("ensemble", "nominal")
DANCE_RANDOM_MEMBERS = 1
"""Random members of :func:`dance_ensemble` besides the fixed ones (nominal, the sluggish corner,
weak torque and, on NAO, the two HULKs-based models)."""


RESUME_PLAYS = 4
"""Plays of the ensemble a verification may resume from (:mod:`choreo.motion.snapshots`): a repair's
candidate changes the dance it was made from, which was one of the last few played."""

DANCE_PERTURBED_COPIES = 2
"""Perturbed copies of the robot in :func:`dance_ensemble` (:func:`choreo.motion.robustness.robust_members`:
friction, link masses, a torso payload, kp, damping and latency drawn in the robustness metric's ranges)."""


def dance_ensemble(robot: Robot) -> tuple:
    """The members ``choreo dance`` verifies on, seeded (the same members every run): the servo
    variants of :func:`choreo.motion.servos.servo_ensemble` and :data:`DANCE_PERTURBED_COPIES`
    perturbed copies of the robot."""
    return (*servo_ensemble(robot, random_members=DANCE_RANDOM_MEMBERS),
            *robust_members(robot, DANCE_PERTURBED_COPIES))


class _Judge:
    """Plays dances for the verdict on the robot's own servo model (``nominal``) or on every member of
    :func:`dance_ensemble` in one batch (``ensemble``: the verdict is the worst member's).

    After a verdict that fell, the next dance (a repair's candidate) is played first on the member
    it fell on, and the others only until that member's fall if it falls again
    (:meth:`ServoEnsemble.play`'s ``lead``): a round that still falls costs the time to its fall. A
    play without a lead stops every member after the chunk in which the first falls. Each member
    resumes from the states of the last :data:`RESUME_PLAYS` plays where its controls are the same
    as theirs (:mod:`choreo.motion.snapshots`): a candidate changed from some time on replays only
    from there. :meth:`settle` plays a verdict cut short in full."""

    def __init__(self, robot: Robot, mode: str) -> None:
        if mode not in VERIFY_MODES:
            raise ValueError(f"verify must be one of {VERIFY_MODES}, not {mode!r}")
        self.ensemble = ServoEnsemble(robot, dance_ensemble(robot)) if mode == "ensemble" else None
        members = len(self.ensemble.variants) if self.ensemble is not None else 1
        self.simulator = Simulator(robot, nthread=min(members, os.cpu_count() or 1))
        self.robot = robot
        self._played: dict[int, tuple[EnsembleResult, Trajectory]] = {}  # id of each verdict -> its play
        self._lead: int | None = None  # the member the last verdict fell on
        self._recent: deque[EnsembleResult] = deque(maxlen=RESUME_PLAYS)  # the last plays, newest first

    def play(self, trajectory: Trajectory, progress: Any = None, first_fall: bool = True) -> SimulationResult:
        """The verdict on ``trajectory``: its simulation, or the worst member's (with ``first_fall``
        and no lead, the members stop after the chunk of the first fall)."""
        if self.ensemble is None:
            return self.simulator.play(trajectory, progress=progress)
        played = self.ensemble.play(self.simulator, trajectory, progress, lead=self._lead, first_fall=first_fall,
                                    resume=tuple(self._recent), keep=True)
        self._recent.appendleft(played)
        worst = played.worst
        self._lead = self.ensemble.variants.index(worst.variant) if worst.result.fell else None
        self._played[id(worst.result)] = (played, trajectory)
        return worst.result

    def settle(self, verdict: SimulationResult) -> SimulationResult:
        """``verdict`` (one :meth:`play` returned), or, where its members after the lead's fall were
        played only until it, the verdict of ``trajectory`` played in full on every member."""
        played = self._played.get(id(verdict))
        if played is None or not played[0].partial:
            return verdict
        self._lead = None
        return self.play(played[1], first_fall=False)

    def worst(self, verdict: SimulationResult) -> str:
        """The servo model a fallen ``verdict`` (one :meth:`play` returned) fell on ('' for the nominal check)."""
        played = self._played.get(id(verdict))
        return played[0].worst.variant.name if played is not None and verdict.fell else ""

    def record(self, verdict: SimulationResult) -> dict[str, Any]:
        """What the file says of the check that gave ``verdict``: the servo models and how each did."""
        if id(verdict) not in self._played:
            return {"servos": "nominal"}
        played = self._played[id(verdict)][0]
        return {"servos": "ensemble", "passed": played.passed, "ranges": servo_ranges(self.robot).source,
                "perturbations": {k: list(v) for k, v in PERTURBATION_RANGES.items()},
                "members": [{"member": m.variant.name, "servos": m.variant.describe(),
                             "completion_ratio": None if m.result.unstable else round(m.result.completion_ratio, 6)}
                            for m in played.members]}

    def close(self) -> None:
        self.simulator.close()


class _Tick:
    """``tick(done)``: reports one stage's progress, clipped to [last reported, ``total``]."""

    def __init__(self, progress: ProgressCallback, name: str, total: float) -> None:
        self._progress, self._name, self._total = progress, name, total
        self.last = 0.0

    def __call__(self, done: float) -> None:
        if done > self.last:
            self.last = min(float(self._total), float(done))
            self._progress(self._name, self.last, self._total)


class _Stages:
    """Times each stage (s, summed if it runs again) and reports its progress to ``progress``."""

    def __init__(self, progress: ProgressCallback | None) -> None:
        self._watch = Stopwatch()
        self.timings = self._watch.laps
        self._progress = progress or (lambda _stage, _done, _total: None)

    @contextmanager
    def stage(self, name: str, total: float = 1.0) -> Iterator[_Tick]:
        """Run a stage; the :class:`_Tick` it yields reports progress within it."""
        self._progress(name, 0.0, total)
        with self._watch.measure(name):
            yield _Tick(self._progress, name, total)
        self._progress(name, total, total)


@dataclass
class _Verdict:
    """The dance to write: its export plan, the simulation of the plan's keys, and the repair rounds."""

    plan: ExportPlan
    result: SimulationResult
    repaired: bool
    history: list[dict]
    check: dict[str, Any] = field(default_factory=dict)  # _Judge.record(): the servo models it was played on
    worst: str = ""  # the servo model the verdict's result is from ('' for the nominal check)


def make_dance(
    song: Path,
    robot: Robot,
    output: Path,
    *,
    format: str | None = None,
    checkpoint: Path | None = None,
    seed: int = 0,
    force: bool = False,
    max_repair_rounds: int = 15,
    progress: ProgressCallback | None = None,
    verify: str = "ensemble",
) -> DanceReport:
    """Generate, make safe, verify (repairing if needed) and export a dance of ``song`` for ``robot``.
    ``verify``: on the servo ensemble or the nominal model only (module docstring).

    ``progress(stage, done, total)`` hears each stage (:data:`ProgressCallback`). Raises
    :class:`~choreo.errors.VerificationError` (exit code 3) and writes nothing if the dance still
    falls after repair, unless ``force`` (then it is written and marked unverified), and, even with
    ``force``, if its simulation diverged (:attr:`~choreo.motion.simulation.SimulationResult.unstable`).
    """
    stages = _Stages(progress)
    output, song = Path(output), Path(song)
    fmt = format_for(output, format)
    check_output(output, fmt, force, audio=song)  # a Choregraphe project copies the song in
    with FeaturePrefetch(song) as music:  # the music is analysed while torch and the model load
        ckpt_path = _checkpoint_path(robot, checkpoint)
        model = _load_model(robot, ckpt_path)  # a missing or mismatched model is said before the music's errors
        with stages.stage("features"):  # the wait for the analysis: what of it the model's loading did not hide
            features, song_sha = music.result(), audio_hash(song)
    with stages.stage("generation"):
        raw = _generate(robot, model, features.values, seed)
    with stages.stage("safety"):
        dense = make_safe(robot, raw)
    verdict = _verify(robot, dense, fmt, stages, max_repair_rounds, verify)
    _refuse_unverified(verdict, force)
    metadata = _file_metadata(verdict, seed, song, song_sha, ckpt_path, features.tempo_bpm)
    with stages.stage("write"):
        written = write_dance(output, robot, verdict.plan, fmt, force=force, metadata=metadata, audio=song)
    return _report(robot, fmt, verdict, written, seed, ckpt_path, song_sha, stages.timings)


def _checkpoint_path(robot: Robot, checkpoint: Path | None) -> Path:
    """The checkpoint given, else the robot's default one."""
    from choreo.model.checkpoint import default_checkpoint

    return Path(checkpoint) if checkpoint is not None else default_checkpoint(robot.name)


def _load_model(robot: Robot, ckpt_path: Path) -> Any:
    """The checkpoint's model (:class:`choreo.model.checkpoint.ModelCheckpoint`), checked against ``robot``."""
    from choreo.model.checkpoint import load_model

    return load_model(ckpt_path, robot)


def _generate(robot: Robot, model: Any, features: np.ndarray, seed: int) -> Trajectory:
    """The model's raw dance for ``features`` (T, 18) at 100 fps: (T, J) rad in ``robot.joint_names`` order."""
    from choreo.model.generate import generate

    seed_everything(seed)
    angles = generate(model, features, robot=robot)
    return Trajectory.from_fps(robot.joint_names, angles, FPS)


def _verify(robot: Robot, dense: Trajectory, fmt: str, stages: _Stages, max_rounds: int, mode: str) -> _Verdict:
    """Plan the keys of ``dense`` for ``fmt``, play them in MuJoCo (on the servo models of ``mode``),
    and repair the dance if the robot fell."""
    judge = _Judge(robot, mode)
    try:
        with stages.stage("export_fit"):
            plan: ExportPlan = plan_export(robot, dense, fmt)
        with stages.stage("verification", plan.played.duration_s) as tick:
            result = judge.play(plan.played, progress=lambda done_s, _total_s: tick(done_s))
        if not result.fell or result.unstable:  # a diverged simulation is not repaired: _refuse_unverified says why
            verdict = _Verdict(plan, result, repaired=False, history=[{"round": 0, "fall_time_s": result.fall_time_s}])
        else:
            verdict = _repair(robot, dense, fmt, judge, stages, max_rounds)
            verdict.result = judge.settle(verdict.result)
        verdict.check, verdict.worst = judge.record(verdict.result), judge.worst(verdict.result)
        return verdict
    finally:
        judge.close()


def _refuse_unverified(verdict: _Verdict, force: bool) -> None:
    """Raise :class:`~choreo.errors.VerificationError` (exit 3) if the dance falls, unless ``force``, or if
    its simulation diverged (even with ``force``: such a dance was never verified, nor can it be repaired)."""
    final = verdict.result
    on = f" on the servo model {verdict.worst!r}" if verdict.worst else ""
    if final.unstable:
        raise VerificationError(f"{final.instability}{on}; the dance cannot be verified on this model, "
                                "nothing was written")
    if final.fell and not force:
        raise VerificationError(
            f"the dance still falls at {final.fall_time_s:.2f} s{on} ({final.fall_reason}) after "
            f"{len(verdict.history) - 1} repair rounds; nothing was written (pass --force to export it unverified"
            f"{', or --verify nominal to check the nominal servo model only' if verdict.worst else ''})"
        )


def _file_metadata(verdict: _Verdict, seed: int, song: Path, song_sha: str, ckpt_path: Path,
                   tempo_bpm: float) -> dict[str, Any]:
    """What the dance file records of its verdict, seed, song and model (names and hashes, no paths)."""
    return {
        "completion_ratio": verdict.result.completion_ratio,
        "verified": not verdict.result.fell,
        "repaired": verdict.repaired,
        "servo_check": verdict.check,
        "seed": seed,
        "song_file": song.name,
        "song_sha256": song_sha,
        **checkpoint_metadata(ckpt_path),
        "tempo_bpm": tempo_bpm,
        "music_offset_s": 0.0,
    }


def _report(robot: Robot, fmt: str, verdict: _Verdict, written: ExportResult, seed: int, ckpt_path: Path,
            song_sha: str, timings: dict[str, float]) -> DanceReport:
    """The :class:`DanceReport` of a written dance."""
    final = verdict.result
    extra: dict[str, Any] = {"robot": robot.name, "choreo_version": choreo.__version__, "servo_check": verdict.check,
                             "fit_error_deg": round(float(np.degrees(written.fit_error_rad)), 4),
                             "extra_paths": [str(p) for p in getattr(written, "extra_paths", ())]}
    if "start_page" in written.details:
        extra["start_page"] = written.details["start_page"]
    return DanceReport(
        output=written.path, format=fmt, duration_s=verdict.plan.played.duration_s,
        completion_ratio=final.completion_ratio, verified=not final.fell, repaired=verdict.repaired,
        keys=written.key_count, seed=seed, checkpoint=str(ckpt_path), song_sha256=song_sha,
        timings_s=timings, repair_history=verdict.history, fall_time_s=final.fall_time_s, extra=extra,
    )


class _RepairJudge:
    """Plays the repair's candidates on the verdict's judge, counting simulations for the ``tick`` of the
    repair stage; :meth:`keys` also keeps the export plan of the last dance it judged."""

    def __init__(self, robot: Robot, fmt: str, judge: _Judge, tick: _Tick) -> None:
        self._robot, self._fmt, self._judge, self._tick = robot, fmt, judge, tick
        self.done = 0
        self.plan: ExportPlan | None = None

    def dense(self, trajectory: Trajectory) -> SimulationResult:
        """Play ``trajectory`` as it is (the fast judge)."""
        done = self.done
        result = self._judge.play(trajectory, progress=lambda d, t: self._tick(done + (d / t if t > 0 else 0.0)))
        self.done += 1
        self._tick(self.done)
        return result

    def keys(self, trajectory: Trajectory) -> SimulationResult:
        """Play the keys the file will hold (after fitting and quantisation)."""
        self.plan = plan_export(self._robot, trajectory, self._fmt)
        return self.dense(self.plan.played)


def _repair(robot: Robot, dense: Trajectory, fmt: str, judge: _Judge, stages: _Stages,
            max_rounds: int) -> _Verdict:
    """Repair a dance whose keys fell: the result of its final keys, their plan and the rounds' history.

    The search runs on the dense dance (fast), then the exact keys are checked; if only the keys
    fall, it goes on with the exact keys as the judge. Progress counts simulations (at most
    ``max_rounds + 1``, one for the keys, ``max(2, max_rounds // 3) + 1``).
    """
    resafe = partial(make_safe, robot, ramps=False)  # the dance has its ramps: a candidate keeps them as they are
    second_rounds = max(2, max_rounds // 3)
    with stages.stage("repair", (max_rounds + 1) + 1 + (second_rounds + 1)) as tick:
        player = _RepairJudge(robot, fmt, judge, tick)
        near = partial(resafe_near, robot)  # a candidate is made safe again near its change only
        fixed = repair(robot, dense, player.dense, make_safe=resafe, near=near, max_rounds=max_rounds)
        history = fixed.history
        final = player.keys(fixed.trajectory)
        plan = player.plan
        history.append({"round": "keys", "fall_time_s": final.fall_time_s})
        if final.fell and fixed.completed and max_rounds > 0:
            again = repair(robot, fixed.trajectory, player.keys, make_safe=resafe, near=near, max_rounds=second_rounds)
            history += [{**h, "judge": "keys"} for h in again.history[1:]]
            final = again.result
            plan = plan_export(robot, again.trajectory, fmt)
    return _Verdict(plan, final, repaired=True, history=history)


def checkpoint_metadata(path: Path) -> dict[str, str]:
    """What a dance file says of its model: ``checkpoint`` (its folder and file name, e.g.
    ``nao/model.pt``, no absolute path) and ``checkpoint_sha256`` (of the file's bytes)."""
    from choreo.model.checkpoint import model_path

    file = model_path(Path(path))
    return {"checkpoint": f"{file.parent.name}/{file.name}", "checkpoint_sha256": sha256_file(file)}
