"""The stages after G on a looped demo song: the sweep's NumPy path against MuJoCo's loop over frames.

Usage: python bench/bench_stages.py [--robot g1] [--checkpoint PATH] [--minutes 3] [--repeats 2]

G's dance of the demo song looped to the length given, then the model's stages
(:func:`choreo.body.stages.build_stages`) timed ``repeats`` times each way, alternating: with
:class:`choreo.robot.hinge_tree.HingeTree` posing all frames at once (the default where the joints
are hinges) and with ``Kinematics.sweep`` calling ``mj_kinematics`` frame by frame. Prints both
times and the largest difference between the two dances (rad).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import soundfile as sf

from choreo.body.stages import build_stages
from choreo.model.checkpoint import default_checkpoint, load_model
from choreo.model.generate import base_pose_of, generate_angles
from choreo.music.features import music_features
from choreo.robot import hinge_tree
from choreo.robot.registry import load_robot

ROOT = Path(__file__).resolve().parents[1]


def looped_features(minutes: float) -> np.ndarray:
    """(T, 18) features of the demo song looped to ``minutes``."""
    y, sr = sf.read(ROOT / "examples" / "demo.ogg", dtype="float32")
    y = y.mean(axis=1) if y.ndim == 2 else y
    n = int(minutes * 60 * sr)
    return music_features(np.tile(y, int(np.ceil(n / len(y))))[:n], sr).values


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--robot", default="g1")
    parser.add_argument("--checkpoint")
    parser.add_argument("--minutes", type=float, default=3.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    robot = load_robot(args.robot)
    model = load_model(Path(args.checkpoint) if args.checkpoint else default_checkpoint(robot.name), robot)
    generator = model.generator("dancehat")
    if build_stages(robot, model.stages, base_pose_of(generator)) is None:
        raise SystemExit(f"the model of {robot.name} has no stages after G")
    raw = generate_angles(generator, looped_features(args.minutes))
    supports = hinge_tree.HingeTree.supports
    dances: dict[str, np.ndarray] = {}
    for _ in range(args.repeats):
        for path in ("numpy", "mujoco loop"):
            if path == "mujoco loop":
                hinge_tree.HingeTree.supports = staticmethod(lambda model: False)
            try:
                stages = build_stages(robot, model.stages, base_pose_of(generator))
                begin = time.perf_counter()
                dances[path] = stages.apply(raw)
                print(f"{robot.name} {len(raw)} frames, sweep by {path}: stages {time.perf_counter() - begin:.2f} s")
            finally:
                hinge_tree.HingeTree.supports = supports
    print(f"largest difference between the dances: {np.abs(dances['numpy'] - dances['mujoco loop']).max():.1e} rad")


if __name__ == "__main__":
    main()
