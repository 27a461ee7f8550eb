"""``choreo dance``: from a song to a verified, safe dance file for one robot.

The path a song takes: features (:mod:`choreo.features`) -> generator G (:mod:`choreo.generator`)
-> dense dance (:class:`~choreo.trajectory.Trajectory`) -> safety (:func:`choreo.safety.make_safe`,
ramps from and back to the stand pose) -> the exact keys of the export format
(:func:`choreo.export.plan_export`) -> MuJoCo verification of those keys
(:func:`choreo.simulation.simulate`) -> repair if the robot fell (:mod:`choreo.repair`) -> export.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import choreo
from choreo.audio import audio_hash
from choreo.errors import VerificationError
from choreo.export import ExportPlan, ExportResult, format_for, plan_export, write_dance
from choreo.features import features_for_file
from choreo.fileio import check_output_path
from choreo.repair import repair
from choreo.robot.model import Robot
from choreo.safety import make_safe
from choreo.simulation import SimulationResult, Simulator
from choreo.trajectory import FPS, Trajectory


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


class _Stopwatch:
    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start


def make_dance(
    song: Path,
    robot: Robot,
    output: Path,
    *,
    format: str | None = None,
    checkpoint: Path | None = None,
    seed: int = 0,
    force: bool = False,
    max_repair_rounds: int = 12,
    progress: Callable[[str], None] | None = None,
) -> DanceReport:
    """Generate, make safe, verify (repairing if needed) and export a dance of ``song`` for ``robot``.

    Raises :class:`~choreo.errors.VerificationError` (exit code 3) and writes nothing if the dance
    still falls after repair, unless ``force`` (then it is written and marked unverified).
    """
    from choreo.generator import generate
    from choreo.training.checkpoint import default_checkpoint, load_model

    say = progress or (lambda _msg: None)
    clock = _Stopwatch()
    output = Path(output)
    fmt = format_for(output, format)
    check_output_path(output, force)
    song = Path(song)

    with clock.stage("features"):
        say("analysing the music")
        features = features_for_file(song)
        song_sha = audio_hash(song)
    with clock.stage("generation"):
        say("generating the dance")
        ckpt_path = Path(checkpoint) if checkpoint is not None else default_checkpoint(robot.name)
        model = load_model(ckpt_path, robot)
        _seed_everything(seed)
        angles = generate(model, features.values, robot=robot)
        raw = Trajectory.from_fps(robot.joint_names, angles, FPS)
    with clock.stage("safety"):
        dense = make_safe(robot, raw)

    simulator = Simulator(robot, nthread=1)
    resafe = lambda t: make_safe(robot, t, ramps=True)  # noqa: E731

    def exact(traj: Trajectory) -> SimulationResult:
        """Play the keys the file will hold (after fitting and quantisation)."""
        nonlocal plan
        plan = plan_export(robot, traj, fmt)
        return simulator.play(plan.played)

    try:
        say("verifying in MuJoCo")
        with clock.stage("export_fit"):
            plan: ExportPlan = plan_export(robot, dense, fmt)
        with clock.stage("verification"):
            final = simulator.play(plan.played)
        history: list[dict] = [{"round": 0, "fall_time_s": final.fall_time_s}]
        repaired = final.fell
        if final.fell:
            say(f"the robot fell at {final.fall_time_s:.2f} s: repairing")
            with clock.stage("repair"):
                # Search on the dense dance (fast), then check the exact keys; if only the keys fall,
                # go on with the exact keys as the judge.
                fixed = repair(robot, dense, simulator.play, make_safe=resafe, max_rounds=max_repair_rounds)
                history = fixed.history
                final = exact(fixed.trajectory)
                history.append({"round": "keys", "fall_time_s": final.fall_time_s})
                if final.fell and fixed.completed and max_repair_rounds > 0:
                    again = repair(robot, fixed.trajectory, exact, make_safe=resafe,
                                   max_rounds=max(2, max_repair_rounds // 3))
                    history += [{**h, "judge": "keys"} for h in again.history[1:]]
                    final = again.result
                    plan = plan_export(robot, again.trajectory, fmt)
    finally:
        simulator.close()

    verified = not final.fell
    if not verified and not force:
        raise VerificationError(
            f"the dance still falls at {final.fall_time_s:.2f} s ({final.fall_reason}) after "
            f"{len(history) - 1} repair rounds; nothing was written (pass --force to export it unverified)"
        )
    metadata = {
        "completion_ratio": final.completion_ratio,
        "verified": verified,
        "repaired": repaired,
        "seed": seed,
        "song_path": str(song.resolve()),
        "song_sha256": song_sha,
        "checkpoint": str(ckpt_path),
        "tempo_bpm": features.tempo_bpm,
        "music_offset_s": 0.0,
    }
    with clock.stage("write"):
        say(f"writing {output}")
        written: ExportResult = write_dance(output, robot, plan, fmt, force=True, metadata=metadata)
    return DanceReport(
        output=written.path, format=fmt, duration_s=plan.played.duration_s,
        completion_ratio=final.completion_ratio, verified=verified, repaired=repaired,
        keys=written.key_count, seed=seed, checkpoint=str(ckpt_path), song_sha256=song_sha,
        timings_s=clock.timings, repair_history=history, fall_time_s=final.fall_time_s,
        extra={"robot": robot.name, "choreo_version": choreo.__version__,
               "fit_error_deg": round(float(np.degrees(written.fit_error_rad)), 4),
               "extra_paths": [str(p) for p in getattr(written, "extra_paths", ())],
               **({"start_page": written.details["start_page"]} if "start_page" in written.details else {})},
    )


def _seed_everything(seed: int) -> None:
    import torch

    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
