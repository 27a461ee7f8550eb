"""The stages' ablation: G-only and DanceHAT with the model-based stages after G added one at a time.

What keeps a dance standing is partly learned (G, trained against D) and partly model-based (the
stages of :mod:`choreo.body.stages`). This table separates them. For each level below, both of a
checkpoint's generators make every dance and MuJoCo plays it (the metrics of
:func:`choreo.training.evaluate.score`, against the same p^H: the checkpoint's training targets):

============  =====================================================================================
level         what acts on G's angles
============  =====================================================================================
``none``      nothing: G's support map set to the identity, no stage (the paper's G and D alone)
``support``   G's own support map (its leg motion kept on two planted feet, to first order)
``planting``  and :func:`choreo.body.support.plant_feet` (the double support made exact)
``balance``   and :class:`choreo.body.balance.BalanceFilter` (the ZMP kept under the feet)
``all``       the checkpoint's own stages (``balance`` plus the reaction limit or the stepper where
              the model has them): what ``choreo dance`` uses
============  =====================================================================================

A model trained with stepping (OP2) has the identity as its support map: its ``none`` and
``support`` rows are the same dance.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from choreo.body.stages import StageConfig
from choreo.model.checkpoint import ModelCheckpoint
from choreo.model.generate import dance_angles
from choreo.model.generator import Generator
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot
from choreo.training.data import TrainingDance
from choreo.training.evaluate import METRICS, score

LEVELS = ("none", "support", "planting", "balance", "all")
GENERATORS = ("g_only", "dancehat")


def parse_levels(text: str) -> tuple[str, ...]:
    """``"none,balance"`` -> ``("none", "balance")``; ValueError naming the known levels otherwise."""
    levels = tuple(part.strip() for part in text.split(",") if part.strip())
    unknown = [lv for lv in levels if lv not in LEVELS]
    if not levels or unknown:
        raise ValueError(f"unknown stage level(s) {', '.join(unknown) or '(none given)'}; known: {', '.join(LEVELS)}")
    return levels


def level_stages(level: str, own: StageConfig) -> tuple[bool, StageConfig]:
    """(whether G keeps its support map, the stages after G) at ``level``; ``own``: the checkpoint's."""
    return {
        "none": (False, StageConfig()),
        "support": (True, StageConfig()),
        "planting": (True, StageConfig(plant_feet=True)),
        "balance": (True, StageConfig(plant_feet=True, balance_filter=True)),
        "all": (True, own),
    }[level]


def _generator_at(ckpt: ModelCheckpoint, which: str, keep_support: bool) -> Generator:
    g = ckpt.generator(which)
    if not keep_support:
        g.set_support(np.eye(g.joints))
    return g


def ablation(robot: Robot, dances: list[TrainingDance], ckpt: ModelCheckpoint, levels: tuple[str, ...] = LEVELS,
             nthread: int | None = None) -> dict[str, Any]:
    """The table for ``levels``: ``{"levels": {level: {"stages": {...}, "support_map": bool,
    generator: {metric: mean over the dances}}}, "per_dance": [{"name", level: {generator: {metric, "fall_time_s"}}}]}``."""
    dances_out: list[tuple[str, str, int, np.ndarray]] = []
    configs = {}
    for level in levels:
        keep, stages = level_stages(level, ckpt.stages)
        configs[level] = {"stages": stages.to_dict(), "support_map": keep}
        for which in GENERATORS:
            g = _generator_at(ckpt, which, keep)
            for i, d in enumerate(dances):
                dances_out.append((level, which, i, dance_angles(g, d.features, stages, robot)))
    with Simulator(robot, nthread=nthread) as sim:
        results = sim.play_many([Trajectory.from_fps(robot.joint_names, a) for *_, a in dances_out])
    per_dance: list[dict[str, Any]] = [{"name": d.name} for d in dances]
    for (level, which, i, angles), res in zip(dances_out, results):
        d = dances[i]
        row = score(angles, d.angles, res.completion_ratio, d.beat_times())
        per_dance[i].setdefault(level, {})[which] = {**row, "fall_time_s": res.fall_time_s}
    table = {level: {**configs[level],
                     **{which: {k: float(np.mean([r[level][which][k] for r in per_dance])) for k in METRICS}
                        for which in GENERATORS}}
             for level in levels}
    return {"robot": robot.name, "checkpoint": str(ckpt.path) if ckpt.path else None, "levels": table,
            "per_dance": per_dance}
