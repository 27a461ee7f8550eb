"""D's fall prediction inside a short training, with and without the support features (issue 24).

Usage: python bench/bench_d_in_training.py [--epochs 60] [--pretrain-epochs 200] [--out DIR]

Trains NAO twice from the same seed on the same data (DANCE_C_2, R_3, C_4 and R_7 of
``../shared``, each cropped to 10-30 s; one MuJoCo and one torch thread), once with D on joint
angles and speeds (``d_support=False``) and once with the support features too (the default),
and prints per training its stable epochs, the DanceHAT MSE, D's held-out ROC AUC (each epoch's
new windows scored before D is fitted to them: the mean over all adversarial epochs and over the
last 20), the median seconds of D's and G's steps per epoch, and the wall time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

import numpy as np

SONGS = ("C_2", "R_3", "C_4", "R_7")


def run(support: bool, pretrain: int, epochs: int, out: Path) -> dict:
    from choreo.paths import shared_dir
    from choreo.robot import load_robot
    from choreo.training.data import load_many
    from choreo.training.trainer import TrainConfig, Trainer

    robot = load_robot("nao")
    base = shared_dir() / "reference" / "dance" / "tang2018"
    dances = [d.crop(10.0, 30.0) for d in load_many([base / f"DANCE_{n}" for n in SONGS], robot)]
    config = TrainConfig(seed=0, pretrain_epochs=pretrain, epochs=epochs, d_support=support, threads=1,
                         torch_threads=1, time_limit_s=0.0)
    records: list[dict] = []
    summary = Trainer(robot, dances, out, config=config).run(
        lambda r: records.append(r) if r["phase"] == "adversarial" else None)
    auc = [r["d_auc"] for r in records if r.get("d_auc") is not None]
    return {"support": support, "stable_epochs": summary["stable_epochs"], "dancehat_mse": summary["dancehat_mse"],
            "d_auc_mean": float(np.mean(auc)) if auc else None, "d_auc_last20": float(np.mean(auc[-20:])) if auc else None,
            "d_step_s": statistics.median(r["timing"]["discriminator"] for r in records),
            "g_step_s": statistics.median(r["timing"]["generator_step"] for r in records),
            "elapsed_s": summary["elapsed_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--pretrain-epochs", type=int, default=200)
    parser.add_argument("--out", type=Path, default=None, help="folder for the two trainings (default: a temporary one)")
    args = parser.parse_args()
    from choreo.logs import quiet_libraries

    quiet_libraries()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        for support in (False, True):
            print(json.dumps(run(support, args.pretrain_epochs, args.epochs, root / ("support" if support else "angles"))),
                  flush=True)


if __name__ == "__main__":
    main()
