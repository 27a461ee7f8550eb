"""What the MSE to p^H costs when the legs move less: a floor under paper mode's MSE (issue 24).

Usage: python bench/bench_leg_bound.py [--robots nao op2] [--songs C_2 C_4 C_7 R_3 R_4 R_7 R_8 R_9]

For each training dance (``$CHOREO_SHARED/reference/dance/tang2018/DANCE_X``, retargeted to the robot:
p^H, the targets of L_sim) the legs' angles (:func:`choreo.body.support.leg_mask`) are scaled
about their own mean pose by ``s`` and every other joint is left as the dancer's; printed: the MSE
to p^H (rad^2, all joints, the paper's and Table II's measure), its mean over the dances, and the
least share ``s`` of the leg motion a dance must keep for a mean MSE of at most 0.03 (issue 24's
target). The MSE of such a dance is ``(1 - s)^2`` times that of frozen legs. No simulation: a dance
whose legs are frozen at their mean is not claimed to stand.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CHOREO_SHARED", ROOT.parent / "shared"))
TANG = SHARED / "reference" / "dance" / "tang2018"
TARGET_MSE = 0.03


def leg_scaled_mse(angles: np.ndarray, legs: np.ndarray, share: float) -> float:
    """MSE (rad^2) to ``angles`` (T, J) of the same dance with the ``legs`` (J,) bool columns scaled by
    ``share`` about their mean pose."""
    mean = angles[:, legs].mean(axis=0)
    scaled = angles.copy()
    scaled[:, legs] = mean + share * (angles[:, legs] - mean)
    return float(np.mean((scaled - angles) ** 2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", default=["nao", "op2"])
    parser.add_argument("--songs", nargs="+", default=["C_2", "C_4", "C_7", "R_3", "R_4", "R_7", "R_8", "R_9"])
    args = parser.parse_args()
    from choreo.body.support import leg_mask
    from choreo.robot.registry import load_robot
    from choreo.training.data import load_many

    for name in args.robots:
        robot = load_robot(name)
        dances = load_many([TANG / f"DANCE_{song}" for song in args.songs], robot)
        legs = leg_mask(robot)
        frozen = [leg_scaled_mse(d.angles, legs, 0.0) for d in dances]
        half = [leg_scaled_mse(d.angles, legs, 0.5) for d in dances]
        least = 1.0 - float(np.sqrt(TARGET_MSE / np.mean(frozen)))
        print(f"{name}: {int(legs.sum())} leg joints of {robot.dof}; MSE to p^H with the legs frozen at their mean "
              f"{np.mean(frozen):.4f} ({', '.join(f'{m:.3f}' for m in frozen)}), with half their motion "
              f"{np.mean(half):.4f}; MSE <= {TARGET_MSE} needs at least {max(0.0, least):.2f} of the leg motion")


if __name__ == "__main__":
    main()
