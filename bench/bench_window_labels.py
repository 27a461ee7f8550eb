"""Whether D's windows played from a stand see the falls of the whole dances (issue 24, paper mode).

Usage: python bench/bench_window_labels.py --robot nao [--checkpoint checkpoints/nao/paper.pt]
       [--songs C_2 C_4 C_7 R_3 R_4 R_7 R_8 R_9] [--json out.json]

The checkpoint's DanceHAT dance of each song (``$CHOREO_SHARED/reference/dance/tang2018/DANCE_X``,
through its stages) is played whole; for each that falls (first fallen frame f), 4 *hard* windows
(:func:`choreo.training.windows.build_windows`: a 1 s ramp from the stand pose to G's pose, then 4 s
of the dance) are placed as the training places them, the fall 0.3, 0.5, 0.7 and 0.9 of the 4 s
past the ramp, and played from a stand. Printed per dance: the whole dance's fall time and, per
window, whether it fell and how far from the whole dance's fall (s). A window that stands where the
whole dance fell gives D the label "stands" there; a *fall window*
(:func:`choreo.training.windows.fall_windows`) takes its labels from the whole dance's rollout.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CHOREO_SHARED", ROOT.parent / "shared"))
TANG = SHARED / "reference" / "dance" / "tang2018"
PLACES = (0.3, 0.5, 0.7, 0.9)  # where the fall lies in each hard window, as a share of the window length


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="nao")
    parser.add_argument("--checkpoint", type=Path, default=ROOT / "checkpoints" / "nao" / "paper.pt")
    parser.add_argument("--songs", nargs="+", default=["C_2", "C_4", "C_7", "R_3", "R_4", "R_7", "R_8", "R_9"])
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from choreo.logs import quiet_libraries
    from choreo.model.checkpoint import load_model
    from choreo.model.generate import dance_angles
    from choreo.motion.simulation import Simulator
    from choreo.motion.trajectory import Trajectory
    from choreo.robot import load_robot
    from choreo.training.config import TrainConfig
    from choreo.training.data import load_many
    from choreo.training.windows import Window, build_windows

    quiet_libraries()
    torch.set_num_threads(1)
    ramp, length = TrainConfig().ramp_frames, TrainConfig().window_frames  # the training's 1 s ramp, 4 s window
    robot = load_robot(args.robot)
    model = load_model(args.checkpoint, robot)
    g = model.generator("dancehat")
    stand = torch.from_numpy(robot.stand_pose.astype(np.float64))
    rows, stood, played = [], 0, 0
    with Simulator(robot, nthread=1) as sim:
        for song, dance in zip(args.songs, load_many([TANG / f"DANCE_{s}" for s in args.songs], robot)):
            angles = dance_angles(g, dance.features, model.stages, robot)
            whole = sim.play(Trajectory.from_fps(robot.joint_names, angles))
            if not whole.fell:
                rows.append({"song": song, "fall_s": None, "windows": []})
                continue
            fall = int(np.argmax(whole.fallen))
            picked = [Window(0, max(ramp, fall - int(u * length)), True) for u in PLACES]
            win, valid = build_windows([torch.from_numpy(angles)], picked, stand, ramp, length)
            results = sim.play_many([Trajectory.from_fps(robot.joint_names, w[:n]) for w, n in zip(win.numpy(), valid)])
            windows = [None if not r.fell else round((int(np.argmax(r.fallen)) - ramp + w.start - fall) / 100, 2)
                       for r, w in zip(results, picked)]
            stood, played = stood + sum(x is None for x in windows), played + len(windows)
            rows.append({"song": song, "fall_s": fall / 100, "windows": windows})
            shown = ", ".join("stood" if x is None else f"fell {x:+.2f} s" for x in windows)
            print(f"{song}: the whole dance falls at {fall / 100:.1f} s; windows from a stand: {shown}")
    print(f"{stood} of {played} hard windows stood where their whole dance fell")
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "rows": rows, "stood": stood,
                                         "played": played}, indent=1))


if __name__ == "__main__":
    main()
