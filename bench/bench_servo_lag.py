"""The balance filter on the commands and on the servos' motion (``StageConfig.servo_lag``), on the ensemble.

Usage: CHOREO_SHARED=../shared python bench/bench_servo_lag.py [--robot nao] [--songs C_2,C_4,R_3,R_7] [--threads 2]

The shipped checkpoint's DanceHAT dance of each training song through its own stages, once with
``servo_lag`` off and once on, then ``make_safe`` (as exported, no repair), played on every member
of :func:`choreo.motion.servos.servo_ensemble`; prints per dance its motion ratio and each member's
completion ratio.
"""

from __future__ import annotations

import argparse
import dataclasses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="nao")
    parser.add_argument("--songs", default="C_2,C_4,R_3,R_7")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    from choreo.logs import quiet_libraries
    from choreo.model.checkpoint import default_checkpoint, load_model
    from choreo.model.generate import dance_angles
    from choreo.motion.servos import ServoEnsemble, servo_ensemble
    from choreo.motion.simulation import Simulator
    from choreo.paths import shared_dir
    from choreo.robot import load_robot
    from choreo.training.data import load_many
    from choreo.training.evaluate import exported_dance
    from choreo.training.metrics import motion_ratio

    quiet_libraries()
    robot = load_robot(args.robot)
    ckpt = load_model(default_checkpoint(robot.name), robot)
    base = shared_dir() / "reference" / "dance" / "tang2018"
    dances = load_many([base / f"DANCE_{s}" for s in args.songs.split(",")], robot)
    ensemble = ServoEnsemble(robot, servo_ensemble(robot))
    print("members:", ", ".join(v.name for v in ensemble.variants))
    G = ckpt.generator("dancehat")
    with Simulator(robot, nthread=args.threads) as sim:
        for lag in (False, True):
            stages = dataclasses.replace(ckpt.stages, servo_lag=lag)
            exported = [exported_dance(robot, dance_angles(G, d.features, stages, robot)) for d in dances]
            trajs, models = ensemble.plays([t for t, _ in exported])
            results = sim.play_many(trajs, models=models)
            print(f"servo_lag {lag}: {stages}")
            n = len(dances)
            for i, (d, (_, safe)) in enumerate(zip(dances, exported)):
                row = [results[k * n + i].completion_ratio for k in range(len(ensemble.variants))]
                print(f"  {d.name:10s} motion {motion_ratio(safe, d.angles):.3f}, falls on {sum(c < 1 for c in row)} of "
                      f"{len(row)}: " + " ".join(f"{c:.2f}" for c in row), flush=True)


if __name__ == "__main__":
    main()
