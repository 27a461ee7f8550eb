"""The margin a training asks of a stable dance: it must stand on small servo variants too.

A dance that stands only just on the nominal robot stands by chance (docs/training.md, *margin*).
:class:`Margin` holds two sets of variants drawn from the robot's plausible servo ranges narrowed
to ``margin_share`` (:func:`choreo.motion.servos.margin_variants`): ``margin_servos`` of them that
every stable epoch (and the gate's start) must stand on, and ``best_margin_servos`` more, drawn with
another seed, that a stable epoch must also stand on before it becomes the kept model.
"""

from __future__ import annotations

from typing import Any

from choreo.motion.servos import ServoEnsemble, margin_variants
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot


class Margin:
    """The margin variants of one training (built on first use: each compiles a scene)."""

    def __init__(self, robot: Robot, count: int, best_count: int, share: float, seed: int) -> None:
        self.robot, self.count, self.best_count, self.share, self.seed = robot, count, best_count, share, seed
        self._epoch: ServoEnsemble | None = None
        self._best: ServoEnsemble | None = None

    def _ensemble(self, count: int, seed: int) -> ServoEnsemble:
        return ServoEnsemble(self.robot, margin_variants(self.robot, count, self.share, seed=seed))

    def plays(self, dances: list[Trajectory]) -> list[tuple[Trajectory, Any]]:
        """Each of ``dances`` as played on each epoch variant (its latency applied): (dance, scene)."""
        if self._epoch is None:
            self._epoch = self._ensemble(self.count, self.seed)
        return list(zip(*self._epoch.plays(dances)))

    def stands_for_best(self, simulator: Simulator, dances: list[Trajectory]) -> bool:
        """Whether ``dances`` stand on every one of the ``best_count`` variants kept for a new best model."""
        if self.best_count <= 0:
            return True
        if self._best is None:
            self._best = self._ensemble(self.best_count, self.seed + 1)
        trajs, models = self._best.plays(dances)
        return not any(r.fell for r in simulator.play_many(trajs, models=models))
