"""Retargeting speed and quality on the shared Rumba and Cha-cha sequences.

For each robot and each ``DANCE_R_*`` / ``DANCE_C_*`` folder of the shared Tang 2018 data:
load the dance, retarget it (timed, one core), and measure the angle between the robot's limb
directions (forward kinematics) and the human's, per limb, split into frames where a joint of
the limb sits at a limit and frames where none does.

    python bench/bench_retarget.py                       # markdown tables
    python bench/bench_retarget.py --robots nao --json   # machine-readable
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from choreo.human import HumanMotion
from choreo.human.tang import load_tang
from choreo.paths import shared_dir
from choreo.retarget import Retargeter, limb_errors
from choreo.robot import load_robot

LIMBS = ("head", "upper_arm", "forearm", "thigh", "shin", "foot", "sole")


def sequences(root: Path) -> list[Path]:
    return sorted(p for p in root.glob("DANCE_[RC]_*") if (p / "skeletons.json").is_file())


def bench_robot(name: str, folders: list[Path]) -> dict:
    robot = load_robot(name)
    retargeter = Retargeter(robot)
    retargeter.solve(HumanMotion(load_tang(folders[0]).positions[:200]))  # warm-up
    per_limb: dict[str, list[tuple[int, float, float, float, int]]] = {k: [] for k in LIMBS}
    frames = 0
    seconds = 0.0
    load_seconds = 0.0
    over_velocity = []
    for folder in folders:
        t0 = time.perf_counter()
        human = load_tang(folder)
        load_seconds += time.perf_counter() - t0
        t0 = time.process_time()
        angles = retargeter.solve(human)
        seconds += time.process_time() - t0
        frames += human.frames
        over_velocity.append(np.mean(np.abs(np.diff(angles, axis=0)) * 100 > robot.velocity_limit))
        for e in limb_errors(retargeter, human, angles):
            limb = e.segment.split("_", 1)[-1] if e.segment != "head" else "head"
            n_lim = int(round(e.limited_fraction * human.frames))
            per_limb[limb].append((human.frames, e.mean_deg, e.free_mean_deg, e.limited_mean_deg, n_lim))
    table = {}
    for limb, rows in per_limb.items():
        if not rows:
            continue
        n = sum(r[0] for r in rows)
        n_lim = sum(r[4] for r in rows)
        n_free = n - n_lim
        table[limb] = {
            "mean_deg": sum(r[0] * r[1] for r in rows) / n,
            "free_mean_deg": sum((r[0] - r[4]) * r[2] for r in rows if r[0] > r[4]) / n_free if n_free else None,
            "limited_mean_deg": sum(r[4] * r[3] for r in rows if r[4]) / n_lim if n_lim else None,
            "limited_fraction": n_lim / n,
        }
    return {
        "robot": name,
        "sequences": [f.name for f in folders],
        "frames": frames,
        "retarget_s": seconds,
        "frames_per_s": frames / seconds,
        "load_s": load_seconds,
        "joint_velocity_over_limit_fraction": float(np.mean(over_velocity)),
        "limbs": table,
    }


def markdown(result: dict) -> str:
    lines = [f"### {result['robot']}: {result['frames']} frames ({len(result['sequences'])} sequences), "
             f"{result['frames_per_s']:.0f} frames/s on one core", "",
             "| limb (both sides) | mean error deg | no limit active deg | a joint at its limit deg | frames at a limit |",
             "| --- | --- | --- | --- | --- |"]

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    for limb, row in result["limbs"].items():
        lines.append(f"| {limb} | {f(row['mean_deg'])} | {f(row['free_mean_deg'])} | {f(row['limited_mean_deg'])} | "
                     f"{100 * row['limited_fraction']:.0f} % |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", default=["nao", "op2"])
    parser.add_argument("--data", type=Path, default=shared_dir() / "reference" / "dance" / "tang2018")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    folders = sequences(args.data)
    if not folders:
        print(f"no DANCE_R_*/DANCE_C_* folders in {args.data}", file=sys.stderr)
        return 2
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    results = [bench_robot(name, folders) for name in args.robots]
    if args.json:
        print(json.dumps({"machine": platform.processor() or platform.machine(), "results": results}, indent=2))
    else:
        for r in results:
            print(markdown(r))
            print(f"\nload {r['load_s']:.1f} s; joint speed above the robot's nominal limit in "
                  f"{100 * r['joint_velocity_over_limit_fraction']:.1f} % of joint-frames\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
