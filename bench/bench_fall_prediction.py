"""D as a fall predictor on rollouts it was never fitted to (issue 24, point 1): per-frame ROC AUC.

Usage: python bench/bench_fall_prediction.py --robot nao [--checkpoint PATH] [--windows 96] [--seed 0]
       [--songs W_7 W_14 W_22] [--json out.json]

The windows are made the way the training makes D's (:mod:`choreo.training.windows`), but from songs
the checkpoint was not trained on (default: three Waltz sequences of ``$CHOREO_SHARED/reference/dance/
tang2018``): the checkpoint's DanceHAT dance of each song through its stages, ``--windows`` windows of
1 s ramp + 4 s at random starts and song starts, and two variants of each: scaled about G's base pose
(:func:`~choreo.training.windows.perturb`, legs x0-1.5, the rest x0.3-1.5) and blended toward the
human dance (:func:`~choreo.training.windows.blend_toward`). MuJoCo labels every frame (F_t); D gives
its probability. Printed: the AUC over all frames and per kind, the share of fallen frames, and the
reliability table (:mod:`choreo.training.fall_prediction`).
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


def _window_shape() -> tuple[int, int]:
    """The training's ramp and window lengths (frames at 100 fps: 1 s and 4 s by default)."""
    from choreo.training.config import TrainConfig

    return TrainConfig().ramp_frames, TrainConfig().window_frames


def windows_of(robot, ckpt, dances, count: int, rng: np.random.Generator):
    """(G's windows, scaled variants, blended variants) each (N, ramp + length, J), and the valid frames (N,)."""
    from choreo.body.support import leg_mask
    from choreo.model.generate import base_pose_of, dance_angles
    from choreo.training.windows import blend_toward, build_windows, perturb, sample_windows

    ramp, length = _window_shape()
    g = ckpt.generator("dancehat")
    outs = [torch.from_numpy(dance_angles(g, d.features, ckpt.stages, robot)) for d in dances]
    humans = [torch.from_numpy(d.angles) for d in dances]
    picked = sample_windows(rng, [d.frames for d in dances], count, ramp, length, 0.25, 0.0, [None] * len(dances))
    stand = torch.from_numpy(robot.stand_pose.astype(np.float64))
    win, valid = build_windows(outs, picked, stand, ramp, length)
    human, _ = build_windows(humans, picked, stand, ramp, length)
    legs = leg_mask(robot)
    scaled = perturb(rng, win.numpy(), base_pose_of(g), robot.lower, robot.upper, legs, leg_scale=(0.0, 1.5))
    blended = blend_toward(rng, win.numpy(), human.numpy(), legs)
    return win.numpy(), scaled, blended, valid


def fall_frames_of(robot, batches, valid, nthread: int | None = None) -> list[np.ndarray]:
    """MuJoCo's first fallen frame (N,) of each batch of windows (N, W, J), W where it stood; each
    window is played for its ``valid`` frames on ``nthread`` threads (default: all cores)."""
    from choreo.motion.simulation import Simulator
    from choreo.motion.trajectory import Trajectory

    flat = [w[:n] for b in batches for w, n in zip(b, valid)]
    with Simulator(robot, nthread=nthread) as sim:
        results = sim.play_many([Trajectory.from_fps(robot.joint_names, a) for a in flat])
    frames = batches[0].shape[1]
    first = np.array([int(np.argmax(r.fallen)) if r.fell else frames for r in results], dtype=np.int64)
    return np.split(first, len(batches))


def labels_of(robot, batches, valid, nthread: int | None = None) -> list[np.ndarray]:
    """MuJoCo's F_t (N, W) for each batch of windows (frames past ``valid`` are masked later)."""
    frames = batches[0].shape[1]
    t = np.arange(frames)[None, :]
    return [(t >= first[:, None]).astype(float) for first in fall_frames_of(robot, batches, valid, nthread)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="nao")
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--windows", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--songs", nargs="+", default=["W_7", "W_14", "W_22"])
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from choreo.logs import quiet_libraries
    from choreo.model.checkpoint import default_checkpoint, load_model
    from choreo.robot import load_robot
    from choreo.training.data import load_many
    from choreo.training.fall_prediction import auc_from_histogram, histogram, reliability

    quiet_libraries()
    robot = load_robot(args.robot)
    ckpt = load_model(args.checkpoint or default_checkpoint(robot.name), robot)
    dances = load_many([TANG / f"DANCE_{s}" for s in args.songs], robot)
    rng = np.random.default_rng(args.seed)
    batches = windows_of(robot, ckpt, dances, args.windows, rng)
    valid = batches[-1]
    labels = labels_of(robot, batches[:3], valid)
    D = ckpt.discriminator().eval()
    mask = (np.arange(batches[0].shape[1])[None, :] < valid[:, None]).astype(float)
    result = {"robot": robot.name, "checkpoint": str(ckpt.path), "songs": args.songs, "windows": args.windows,
              "seed": args.seed, "kinds": {}}
    pooled = np.zeros((2, 1000), dtype=np.int64)
    for kind, angles, y in zip(("dancehat", "scaled", "blended"), batches[:3], labels):
        with torch.no_grad():
            prob = D(torch.from_numpy(np.asarray(angles, dtype=np.float32))).numpy()
        hist = histogram(prob, y, mask)
        pooled += hist
        result["kinds"][kind] = {"auc": auc_from_histogram(hist), "frames": int(hist.sum()),
                                 "fallen_share": float(hist[1].sum() / max(hist.sum(), 1))}
    result.update({"auc": auc_from_histogram(pooled), "frames": int(pooled.sum()),
                   "fallen_share": float(pooled[1].sum() / max(pooled.sum(), 1)), "reliability": reliability(pooled)})
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
