"""Cross-validation of a robot's training: train on 6 of the 8 training dances, judge on the 2 left out.

Usage::

    python bench/bench_folds.py --robot nao --out DIR [--folds 1 2 3 4] [--summarize]
                                [-- TRAIN_OPTIONS...]

The 8 Rumba and Cha-cha sequences of the shared Tang 2018 set are split into 4 folds, each leaving
out one pair (``FOLDS``: a Cha-cha and a Rumba where there are enough of each). For each fold,
``choreo train --robot ROBOT --data (the 6 others) --out DIR/ROBOT_foldF TRAIN_OPTIONS`` runs (its
``--json`` summary in ``DIR/ROBOT_foldF.json``, its log in ``.log``), then ``choreo evaluate`` on the
2 left-out dances (``DIR/ROBOT_foldF_eval.json``). The default training options are the shipped NAO
model's CLI form (checkpoints/nao/CARD.md) on one MuJoCo thread, so that two folds can share two
cores: ``--epochs 50 --seed 0 --channels 128 --smooth-leg-targets --threads 1``.

``--summarize`` only reads DIR and prints the table: per fold and pooled over the 8 left-out
dances (each dance once), G-only and DanceHAT as generated and DanceHAT as exported (through
``make_safe``, before ``choreo dance``'s repair): completion ratio, MSE to p^H (rad^2), beat
alignment and motion ratio, plus each fold's training time and D's held-out AUC in training.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

FOLDS = {1: ("DANCE_C_2", "DANCE_R_3"), 2: ("DANCE_C_4", "DANCE_R_4"), 3: ("DANCE_C_7", "DANCE_R_7"),
         4: ("DANCE_R_8", "DANCE_R_9")}
TRAINING = tuple(sorted(name for pair in FOLDS.values() for name in pair))  # the 8 Rumba and Cha-cha dances
DEFAULT_TRAIN = ["--epochs", "50", "--seed", "0", "--channels", "128", "--smooth-leg-targets", "--threads", "1"]
ROWS = (("g_only", "G-only"), ("dancehat", "DanceHAT"), ("exported", "DanceHAT as exported"))
FIGURES = ("completion_ratio", "mse", "beat_alignment", "motion_ratio")


def shared_dances() -> Path:
    root = Path(os.environ.get("CHOREO_SHARED", Path(__file__).resolve().parents[2] / "shared"))
    return root / "reference" / "dance" / "tang2018"


def run_fold(robot: str, fold: int, out: Path, train_options: list[str]) -> None:
    """Train on the fold's 6 dances and evaluate on its 2 (the files named in the module docstring)."""
    dances = shared_dances()
    held = FOLDS[fold]
    stem = out / f"{robot}_fold{fold}"
    train = [sys.executable, "-m", "choreo", "train", "--robot", robot, "--out", str(stem), "--json", *train_options]
    for name in TRAINING:
        if name not in held:
            train += ["--data", str(dances / name)]
    with open(f"{stem}.json", "w") as summary, open(f"{stem}.log", "w") as log:
        subprocess.run(train, stdout=summary, stderr=log, check=True)
    evaluate = [sys.executable, "-m", "choreo", "evaluate", "--robot", robot, "--checkpoint", str(stem / "model.pt"),
                "--json", *[str(dances / name) for name in held]]
    with open(f"{stem}_eval.json", "w") as report, open(f"{stem}.log", "a") as log:
        subprocess.run(evaluate, stdout=report, stderr=log, check=True)


def _figures(entry: dict) -> dict[str, float]:
    return {k: float(entry[k]) for k in FIGURES}


def fold_rows(report: dict) -> dict[str, list[dict[str, float]]]:
    """Per row name, the left-out dances' figures (one dict per dance) of one ``evaluate --json``."""
    rows: dict[str, list[dict[str, float]]] = {name: [] for name, _ in ROWS}
    for dance in report["per_dance"]:
        for name, _ in ROWS:
            entry = dance["exported"] if name == "exported" else dance["methods"][name]
            rows[name].append(_figures(entry))
    return rows


def summarize(robot: str, out: Path, folds: list[int]) -> str:
    """The markdown table of the folds found in ``out``."""
    lines = ["| fold (left out) | row | completion | MSE | beat alignment | motion ratio |",
             "|---|---|---|---|---|---|"]
    pooled: dict[str, list[dict[str, float]]] = {name: [] for name, _ in ROWS}
    notes = []
    for fold in folds:
        stem = out / f"{robot}_fold{fold}"
        report = json.loads(Path(f"{stem}_eval.json").read_text())
        rows = fold_rows(report)
        held = ", ".join(d.removeprefix("DANCE_") for d in FOLDS[fold])
        for name, label in ROWS:
            mean = {k: np.mean([d[k] for d in rows[name]]) for k in FIGURES}
            per = " / ".join(f"{100 * d['completion_ratio']:.1f}" for d in rows[name])
            lines.append(f"| {fold} ({held}) | {label} | {100 * mean['completion_ratio']:.1f} % ({per}) | "
                         f"{mean['mse']:.4f} | {mean['beat_alignment']:.3f} | {mean['motion_ratio']:.2f} |")
            pooled[name] += rows[name]
        summary = json.loads(Path(f"{stem}.json").read_text())
        auc = (summary.get("fall_prediction") or {}).get("auc")
        notes.append(f"fold {fold}: {summary.get('pretrain_epochs')} + {summary.get('adversarial_epochs')} epochs, "
                     f"{summary.get('stable_epochs')} stable, {summary.get('elapsed_s', 0) / 60:.1f} min, "
                     f"D's held-out AUC in training {auc if auc is None else round(float(auc), 3)}")
    for name, label in ROWS:
        mean = {k: np.mean([d[k] for d in pooled[name]]) for k in FIGURES}
        complete = sum(d["completion_ratio"] >= 1.0 for d in pooled[name])
        lines.append(f"| all {len(pooled[name])} left out | {label} | **{100 * mean['completion_ratio']:.1f} %** "
                     f"({complete} to the end) | {mean['mse']:.4f} | {mean['beat_alignment']:.3f} | "
                     f"{mean['motion_ratio']:.2f} |")
    return "\n".join(lines + [""] + notes)


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else None
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", default="nao")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--folds", type=int, nargs="+", default=sorted(FOLDS), choices=sorted(FOLDS))
    ap.add_argument("--summarize", action="store_true", help="only read --out and print the table")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.summarize:
        for fold in args.folds:
            run_fold(args.robot, fold, args.out, DEFAULT_TRAIN if extra is None else extra)
    print(summarize(args.robot, args.out, args.folds))


if __name__ == "__main__":
    main()
