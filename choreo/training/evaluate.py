"""The paper's Table II for any dances: Direct, G-only and DanceHAT, played in MuJoCo.

For every dance (music features m, retargeted human dance p^H):

- ``direct``: p^H played as is (its MSE to p^H is 0 by definition);
- ``g_only``: the generator pre-trained on L_sim alone (stored in the checkpoint);
- ``dancehat``: the adversarially trained generator.

Each gets the MSE to p^H (rad^2), the completion ratio t_f / T of a whole-dance simulation, the
beat alignment score and the motion ratio (:mod:`choreo.training.metrics`). ``methods`` averages
them over the dances (each dance counts once, whatever its length).

These are the paper's measures: of each dance as its method makes it. ``exported`` scores the
DanceHAT dance the way ``choreo dance`` writes it: through :func:`choreo.motion.safety.make_safe` (joint
margins, the velocity and acceleration limits, the ramps from and back to the stand pose), the
metrics taken on the dance's own frames and the completion ratio over the whole file.

With ``robust=N`` every dance (each method's, and as exported) is also played on ``N`` seeded,
perturbed copies of the robot (:mod:`choreo.motion.robustness`): ``robust_completion`` is its mean
completion ratio over the copies, ``robust_complete`` the share of the copies it completed on.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from choreo.model.checkpoint import ModelCheckpoint, default_checkpoint, load_model
from choreo.model.generate import dance_angles
from choreo.motion.robustness import RANGES, Robustness, play_robust
from choreo.motion.safety import make_safe
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import FPS, Trajectory
from choreo.robot.model import Robot
from choreo.training import metrics
from choreo.training.data import TrainingDance

METHODS = ("direct", "g_only", "dancehat")
METRICS = ("mse", "completion_ratio", "beat_alignment", "motion_ratio")
ROBUST_METRICS = ("robust_completion", "robust_complete")


def score(robot_angles: np.ndarray, human_angles: np.ndarray, completion_ratio: float,
          beat_times: np.ndarray) -> dict[str, float]:
    """The four metrics of one method on one dance."""
    return {
        "mse": metrics.mse(robot_angles, human_angles),
        "completion_ratio": completion_ratio,
        "beat_alignment": metrics.beat_alignment_score(robot_angles, beat_times),
        "motion_ratio": metrics.motion_ratio(robot_angles, human_angles),
    }


def _mean(values: list[float]) -> float | None:
    good = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(good)) if good else None


def _robust_row(robustness: list[Robustness] | None, index: int) -> dict[str, float]:
    """The robustness figures of dance ``index`` of the batch (nothing if not measured)."""
    if robustness is None:
        return {}
    r = robustness[index]
    return {"robust_completion": r.mean_completion, "robust_complete": r.complete_share}


def exported_dance(robot: Robot, angles: np.ndarray) -> tuple[Trajectory, np.ndarray]:
    """DanceHAT's ``angles`` (T, J) as ``choreo dance`` exports them: the safe trajectory (longer
    than T frames: the ramp back to the stand pose) and its angles (T, J) on the dance's frames."""
    safe = make_safe(robot, Trajectory.from_fps(robot.joint_names, angles))
    return safe, safe.sample(np.arange(len(angles)) / FPS)


def evaluate(robot: Robot, dances: list[TrainingDance], model: ModelCheckpoint | Path | None = None,
             nthread: int | None = None, exported: bool = True, robust: int = 0, robust_seed: int = 0) -> dict[str, Any]:
    """Table II for ``dances`` on ``robot``; ``model`` defaults to :func:`default_checkpoint`;
    ``robust``: the perturbed copies each dance is also played on (seeded by ``robust_seed``).

    Returns ``{"robot", "checkpoint", "methods": {method: {metric: mean}}, "exported": {metric:
    mean}, "per_dance": [...]}`` (``exported`` and each dance's ``exported`` only if ``exported``).
    """
    if model is None:
        model = default_checkpoint(robot.name)
    ckpt = model if isinstance(model, ModelCheckpoint) else load_model(Path(model), robot)
    ckpt.check_robot(robot)
    generators = {"g_only": ckpt.generator("g_only"), "dancehat": ckpt.generator("dancehat")}
    dances_out: dict[str, list[np.ndarray]] = {m: [] for m in METHODS}
    for d in dances:
        dances_out["direct"].append(d.angles)
        for name, g in generators.items():
            dances_out[name].append(dance_angles(g, d.features, ckpt.stages, robot))
    trajs = [Trajectory.from_fps(robot.joint_names, a) for m in METHODS for a in dances_out[m]]
    safe = [exported_dance(robot, a) for a in dances_out["dancehat"]] if exported else []
    trajs += [t for t, _ in safe]
    with Simulator(robot, nthread=nthread) as sim:
        results = sim.play_many(trajs)
    robustness = play_robust(robot, trajs, robust, robust_seed, nthread) if robust > 0 else None
    per_dance = []
    n = len(dances)
    for i, d in enumerate(dances):
        beats = d.beat_times()
        row: dict[str, Any] = {"name": d.name, "duration_s": round(d.duration_s, 3), "methods": {}}
        for k, m in enumerate(METHODS):
            res = results[k * n + i]
            row["methods"][m] = {
                **score(dances_out[m][i], d.angles, res.completion_ratio, beats),
                "fall_time_s": res.fall_time_s, **_robust_row(robustness, k * n + i),
            }
        if exported:
            res = results[len(METHODS) * n + i]
            row["exported"] = {**score(safe[i][1], d.angles, res.completion_ratio, beats),
                               "fall_time_s": res.fall_time_s, **_robust_row(robustness, len(METHODS) * n + i)}
        per_dance.append(row)
    shown = METRICS + (ROBUST_METRICS if robust > 0 else ())
    methods = {m: {k: _mean([r["methods"][m][k] for r in per_dance]) for k in shown} for m in METHODS}
    result = {
        "robot": robot.name,
        "checkpoint": str(ckpt.path) if ckpt.path else None,
        "dances": n,
        "methods": methods,
        "per_dance": per_dance,
    }
    if exported:
        result["exported"] = {k: _mean([r["exported"][k] for r in per_dance]) for k in shown}
    if robust > 0:
        result["robust"] = {"copies": robust, "seed": robust_seed, "ranges": {k: list(v) for k, v in RANGES.items()}}
    return result
