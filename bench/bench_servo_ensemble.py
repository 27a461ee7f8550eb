"""Issue 27's table: every dance ``choreo dance`` exports, replayed on every servo ensemble member.

Usage: python bench/bench_servo_ensemble.py [--robots nao op2] [--songs demo C_4 R_3 W_7 W_14 W_22]
       [--checkpoint model.pt] [--json out.json]

For each robot and song, the dance is made twice with the library call behind ``choreo dance``
(:func:`choreo.dance.pipeline.make_dance`): ``verify="nominal"`` (the single check) and ``verify="ensemble"``
(the default), both as ``.npz``; NAO's demo also as NAOqi ``.json``. The ensemble-verified file is then
replayed on the full seeded ensemble (:func:`choreo.motion.servos.servo_ensemble`, seed 0: 11 members on
NAO, 9 on OP2) and on 4 perturbed copies of the robot (:func:`choreo.motion.robustness.robust_members`,
seed 0), which holds members ``choreo dance`` did not verify on. Printed per row: the completion
on each member, whether it needed a repair, the wall time of ``make_dance``, and the motion: the mean joint
speed of the ensemble-verified dance over the nominal-verified one's (1: nothing held back), and for the
shared songs the motion ratio of both to the human dance retargeted to the robot (the *Table II* metric).

Songs: ``demo`` is ``examples/demo.ogg``; the others ``$CHOREO_SHARED/reference/dance/tang2018/DANCE_X``
(``audio.mp3`` and, for the motion ratio, its motion).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CHOREO_SHARED", ROOT.parent / "shared"))
TANG = SHARED / "reference" / "dance" / "tang2018"


PERTURBED_COPIES = 4
"""Perturbed copies of the robot replayed after the servo ensemble: ``choreo dance`` verifies on the first 2."""


def song_path(name: str) -> Path:
    return ROOT / "examples" / "demo.ogg" if name == "demo" else TANG / f"DANCE_{name}" / "audio.mp3"


def dance_of(robot, song: Path, out: Path, verify: str, checkpoint: Path | None) -> tuple[dict, float]:
    from choreo.dance.pipeline import make_dance

    start = time.perf_counter()
    report = make_dance(song, robot, out, verify=verify, force=True, checkpoint=checkpoint)
    return report.to_dict(), time.perf_counter() - start


def human_angles(robot, name: str) -> np.ndarray | None:
    """The human dance retargeted to ``robot`` (T, J) rad, or None for the demo song."""
    if name == "demo":
        return None
    from choreo.training.data import load_many

    return load_many([TANG / f"DANCE_{name}"], robot)[0].angles


def dance_frames(robot, traj, frames: int | None) -> np.ndarray:
    """``traj`` sampled at 100 fps in the robot's joint order on its first ``frames`` frames (all if None)."""
    traj = traj.reorder(robot.joint_names)
    t = np.arange(int(traj.duration_s * 100) if frames is None else frames) / 100.0
    return traj.sample(t)


def mean_speed(angles: np.ndarray) -> float:
    from choreo.training.metrics import mean_joint_speed

    return float(mean_joint_speed(angles, 100.0).mean())


def row(robot, name: str, suffix: str, folder: Path, checkpoint: Path | None = None) -> dict:
    from choreo.export import read_dance
    from choreo.motion.robustness import robust_members
    from choreo.motion.servos import play_on_ensemble, servo_ensemble
    from choreo.training.metrics import motion_ratio

    nominal_path, ensemble_path = folder / f"{robot.name}_{name}_nominal.npz", folder / f"{robot.name}_{name}{suffix}"
    nominal, _ = dance_of(robot, song_path(name), nominal_path, "nominal", checkpoint)
    ensemble, wall = dance_of(robot, song_path(name), ensemble_path, "ensemble", checkpoint)
    exported = read_dance(ensemble_path, robot)
    members = play_on_ensemble(robot, exported, (*servo_ensemble(robot), *robust_members(robot, PERTURBED_COPIES)))
    human = human_angles(robot, name)
    frames = None if human is None else len(human)
    a_nom, a_ens = dance_frames(robot, read_dance(nominal_path, robot), frames), dance_frames(robot, exported, frames)
    out = {"robot": robot.name, "song": name, "file": suffix, "duration_s": ensemble["duration_s"],
           "repaired": ensemble["repaired"], "repair_rounds": ensemble["repair_rounds"],
           "nominal_repaired": nominal["repaired"], "make_dance_s": round(wall, 1),
           "speed_share": round(mean_speed(a_ens) / mean_speed(a_nom), 3),
           "members": {m.variant.name: {"completion": m.result.completion_ratio, "fall_time_s": m.result.fall_time_s}
                       for m in members}}
    if human is not None:
        out["motion_ratio_nominal"] = round(motion_ratio(a_nom, human), 3)
        out["motion_ratio_ensemble"] = round(motion_ratio(a_ens, human), 3)
    return out


def markdown(rows: list[dict]) -> str:
    names = list(rows[0]["members"])
    lines = ["| dance | T s | " + " | ".join(names) + " | repaired | speed ens/nom | motion ratio nom -> ens |",
             "|---|---|" + "---|" * len(names) + "---|---|---|"]
    for r in rows:
        cells = []
        for n in names:
            m = r["members"][n]
            cells.append("100 %" if m["fall_time_s"] is None else f"**{100 * m['completion']:.1f} %** ({m['fall_time_s']:.1f} s)")
        mr = f"{r['motion_ratio_nominal']} -> {r['motion_ratio_ensemble']}" if "motion_ratio_nominal" in r else "-"
        rep = f"yes ({r['repair_rounds']})" if r["repaired"] else "no"
        lines.append(f"| {r['song']}{'' if r['file'] == '.npz' else ' (' + r['file'] + ')'} | {r['duration_s']:.1f} | "
                     + " | ".join(cells) + f" | {rep} | {r['speed_share']} | {mr} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="+", default=["nao", "op2"])
    parser.add_argument("--songs", nargs="+", default=["demo", "C_4", "R_3", "W_7", "W_14", "W_22"])
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a model other than the robot's shipped one (with one robot only)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.checkpoint is not None and len(args.robots) != 1:
        parser.error("--checkpoint needs exactly one robot")
    from choreo.logs import quiet_libraries
    from choreo.robot import load_robot

    quiet_libraries()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.robots:
            robot, rows = load_robot(name), []
            for song in args.songs:
                suffixes = [".json", ".npz"] if (name == "nao" and song == "demo") else [".npz"]
                for suffix in suffixes:
                    rows.append(row(robot, song, suffix, Path(tmp), args.checkpoint))
                    print(json.dumps(rows[-1]), flush=True)
            print(f"\n**{name}**\n\n{markdown(rows)}\n", flush=True)
            results += rows
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
