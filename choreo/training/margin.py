"""The margin a training asks of a stable dance: it must stand on small servo variants too.

A dance that stands only just on the nominal robot stands by chance (docs/training.md, *margin*).
:class:`Margin` holds two sets of variants drawn from the robot's plausible servo ranges narrowed
to ``margin_share`` (:func:`choreo.motion.servos.margin_variants`): ``margin_servos`` of them that
every stable epoch (and the gate's start) must stand on, and ``best_margin_servos`` more, drawn with
another seed, that a stable epoch must also stand on before it becomes the kept model, and
``noise_copies`` copies of each dance with Gaussian angle noise of ``noise_rad`` (rad, per frame and
joint, within the joint limits) on the nominal servos: a dance that a 1e-6 rad change fells (G on
another thread count, float32 rounding) stands on an edge no servo variant sees.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from choreo.motion.servos import ServoEnsemble, margin_variants
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot


class Margin:
    """The margin variants of one training (built on first use: each compiles a scene)."""

    def __init__(self, robot: Robot, count: int, best_count: int, share: float, seed: int,
                 noise_copies: int = 0, noise_rad: float = 0.0) -> None:
        self.robot, self.count, self.best_count, self.share, self.seed = robot, count, best_count, share, seed
        self.noise_copies, self.noise_rad = noise_copies, noise_rad
        self._epoch: ServoEnsemble | None = None
        self._best: ServoEnsemble | None = None
        self._verdicts: dict[str, bool] = {}  # stands_for_best's verdict by the digest of the G state checked

    def _ensemble(self, count: int, seed: int) -> ServoEnsemble:
        return ServoEnsemble(self.robot, margin_variants(self.robot, count, self.share, seed=seed))

    def plays(self, dances: list[Trajectory]) -> list[tuple[Trajectory, Any]]:
        """Each of ``dances`` as played on each epoch variant (its latency applied): (dance, scene)."""
        if self._epoch is None:
            self._epoch = self._ensemble(self.count, self.seed)
        return list(zip(*self._epoch.plays(dances)))

    def noisy(self, dances: list[Trajectory]) -> list[Trajectory]:
        """``noise_copies`` copies of each of ``dances`` with the angle noise (the same draws each call)."""
        rng = np.random.default_rng(self.seed + 2)
        lower, upper = self.robot.lower, self.robot.upper
        out = []
        for _ in range(self.noise_copies if self.noise_rad > 0 else 0):
            for dance in dances:
                order = [dance.joint_names.index(n) for n in self.robot.joint_names]
                noise = np.zeros_like(dance.angles)
                noise[:, order] = rng.normal(0.0, self.noise_rad, (len(dance.times), len(order)))
                angles = dance.angles + noise
                angles[:, order] = np.clip(angles[:, order], lower, upper)
                out.append(replace(dance, angles=angles))
        return out

    def stands_for_best(self, simulator: Simulator, dances: list[Trajectory], state: str | None = None) -> bool:
        """Whether ``dances`` stand on every one of the ``best_count`` variants kept for a new best
        model, and their noisy copies (:meth:`noisy`) on the nominal servos. ``state``: the digest of
        the G state that made ``dances`` (:func:`choreo.model.checkpoint.state_digest`; its dances are
        the same bits each time): a state checked before gets its verdict again without a simulation
        (a rollback returns G to a state checked at its stable epoch)."""
        if state is not None and state in self._verdicts:
            return self._verdicts[state]
        verdict = self._stands_for_best(simulator, dances)
        if state is not None:
            self._verdicts[state] = verdict
        return verdict

    def _stands_for_best(self, simulator: Simulator, dances: list[Trajectory]) -> bool:
        trajs, models = [], []
        if self.best_count > 0:
            if self._best is None:
                self._best = self._ensemble(self.best_count, self.seed + 1)
            trajs, models = self._best.plays(dances)
        noisy = self.noisy(dances)
        trajs, models = list(trajs) + noisy, list(models) + [None] * len(noisy)
        return not trajs or simulator.all_stand(trajs, models=models)
