"""``choreo dance`` end to end: wall time, stage breakdown and peak memory.

Usage: python bench/bench_dance.py [--robot nao] [--checkpoint PATH] [--minutes 3 10]

The song is the project's demo song looped to the given length (written as WAV to a temp folder).
Each run is a fresh ``choreo dance ... --json`` process (so start-up and imports count); the first
run of each song fills the feature cache, the second is timed warm. Peak memory is the child's max RSS.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import soundfile as sf

ROOT = Path(__file__).resolve().parents[1]


def looped_song(minutes: float, folder: Path) -> Path:
    y, sr = sf.read(ROOT / "examples" / "demo.ogg", dtype="float32")
    n = int(minutes * 60 * sr)
    reps = int(np.ceil(n / len(y)))
    out = folder / f"demo_{minutes:g}min.wav"
    sf.write(out, np.tile(y, (reps, 1) if y.ndim == 2 else reps)[:n], sr)
    return out


def run(song: Path, robot: str, out: Path, checkpoint: str | None) -> tuple[dict, float, float]:
    cmd = [sys.executable, "-m", "choreo", "dance", str(song), "--robot", robot, "--export", str(out),
           "--force", "--json"]
    if checkpoint:
        cmd += ["--checkpoint", checkpoint]
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    peak_mb = max(before, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) / 1024
    if proc.returncode not in (0, 3):
        raise SystemExit(proc.stderr)
    report = json.loads(proc.stdout) if proc.returncode == 0 else {"error": proc.stderr.strip()}
    return report, wall, peak_mb


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--robot", default="nao")
    parser.add_argument("--checkpoint")
    parser.add_argument("--minutes", type=float, nargs="+", default=[3.0, 10.0])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for minutes in args.minutes:
            song = looped_song(minutes, folder)
            for label in ("cold cache", "warm cache"):
                report, wall, peak = run(song, args.robot, folder / "dance.json", args.checkpoint)
                stages = report.get("timings_s", {})
                print(f"{args.robot} {minutes:g} min ({label}): wall {wall:.2f} s, peak RSS {peak:.0f} MB, "
                      f"verified {report.get('verified')}, repaired {report.get('repaired')}, "
                      f"rounds {report.get('repair_rounds')}, keys {report.get('keys')}, stages "
                      + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))


if __name__ == "__main__":
    main()
