"""Can a robot step the dancers' steps? p^H itself through the stepper, as if G had made it.

Usage::

    python bench/bench_step_oracle.py --robot g1 --checkpoint PATH [--scales 1:1 0.5:1 0.5:0]
                                      [--dances DANCE_C_2 DANCE_C_4 ...] [--planted-limit]

For each ``LEGS:REST`` pair, each training dance's p^H (the human dance retargeted to the robot,
``choreo.training.data``) has every joint low-passed (a 0.1 s Gaussian, G's leg filter), its legs' deviation from the
checkpoint's base pose times LEGS and the other joints' times REST, faded in from the base pose
over 2 s, and put through :class:`choreo.body.stepping.Stepper` (the generation-time stepper,
guards on); MuJoCo plays the result on the nominal robot. ``--planted-limit`` first holds the upper
body back by the factor the planted stages' reaction limit finds for the same dance
(:class:`choreo.body.reaction.ReactionLimit`, which the stepper does not have). Prints per pair the
mean completion ratio (and per dance) and the motion ratio over all joints, the legs and the rest
(:func:`choreo.training.metrics.motion_parts`): what a stepping G could at best keep.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", required=True)
    ap.add_argument("--checkpoint", type=Path, required=True, help="the model whose base pose the dances move about")
    ap.add_argument("--scales", nargs="+", default=["1:1", "0.5:1", "0.5:0"], help="LEGS:REST factors")
    ap.add_argument("--dances", nargs="+", default=None, help="default: every Rumba and Cha-cha sequence")
    ap.add_argument("--planted-limit", action="store_true")
    args = ap.parse_args()

    from choreo.body.balance import DanceStabilizer
    from choreo.body.stages import StageConfig, build_stages
    from choreo.body.support import leg_mask
    from choreo.model.checkpoint import load_model
    from choreo.model.generate import base_pose_of
    from choreo.motion.simulation import Simulator
    from choreo.motion.trajectory import FPS, Trajectory
    from choreo.paths import shared_dir
    from choreo.robot import load_robot
    from choreo.signal import gaussian_low_pass
    from choreo.training.data import load_many
    from choreo.training.metrics import motion_parts

    robot = load_robot(args.robot)
    base = base_pose_of(load_model(args.checkpoint, robot).generator("dancehat"))
    legs = leg_mask(robot)
    folder = shared_dir() / "reference" / "dance" / "tang2018"
    names = args.dances or sorted(p.name for p in folder.iterdir() if p.name.startswith(("DANCE_R_", "DANCE_C_")))
    dances = load_many([folder / name for name in names], robot)
    stepper = build_stages(robot, StageConfig(step_feet=True), base)
    planted = DanceStabilizer(robot, base, limit=True) if args.planted_limit else None
    rows = []
    for pair in args.scales:
        leg_scale, rest_scale = (float(x) for x in pair.split(":"))
        start = time.perf_counter()
        outs = []
        for dance in dances:
            a = gaussian_low_pass(dance.angles, 0.1 * FPS)
            a = base + (a - base) * np.where(legs, leg_scale, rest_scale)
            a = base + np.clip(np.arange(len(a)) / (2.0 * FPS), 0.0, 1.0)[:, None] * (a - base)
            a = np.clip(a, robot.lower, robot.upper)
            if planted is not None:
                planted.apply(a)
                a = planted.limit.scaled(a, planted.last_share)
            outs.append(stepper.apply(a))
        seconds = time.perf_counter() - start
        with Simulator(robot) as sim:
            runs = sim.play_many([Trajectory.from_fps(robot.joint_names, a) for a in outs])
        parts = motion_parts(outs, [d.angles for d in dances], legs)
        rows.append({"legs": leg_scale, "rest": rest_scale,
                     "completion_ratio": float(np.mean([r.completion_ratio for r in runs])),
                     "per_dance": {d.name: round(r.completion_ratio, 4) for d, r in zip(dances, runs)},
                     "motion": {k: round(v, 3) for k, v in parts.items()}, "stages_s": round(seconds, 1)})
        print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    sys.exit(main())
