"""Synthesise choreo's demo song: 24 s at 120 BPM, drums + bass + chords + melody, no recording involved.

Usage: python examples/make_demo_song.py [--out examples/demo.ogg] [--seconds 24] [--force]

Everything is generated here from sine waves, sawtooths and seeded noise, so the song is ours to
ship (same licence as choreo). The samples are deterministic; the Ogg container's stream serial number
may differ between runs, so compare decoded audio, not file bytes.

Arrangement (4/4, one chord per bar, A minor: Am F C G):
  kick on beats 1 and 3 (and the "and" of 3 every second bar), snare on 2 and 4, closed hi-hat on
  every eighth note, bass on the chord root in eighths, soft triad pads, and a pentatonic melody
  from bar 3 on. The first bar is drums only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import soundfile as sf

SR = 22_050
BPM = 120.0
SEED = 20240607
CHORDS = [(57, 60, 64), (53, 57, 60), (48, 52, 55), (55, 59, 62)]  # Am F C G as MIDI notes
MELODY = [  # (beat offset within the 2-bar phrase, MIDI note, length in beats)
    (0.0, 76, 1.0), (1.0, 74, 0.5), (1.5, 72, 0.5), (2.0, 69, 1.5), (3.5, 72, 0.5),
    (4.0, 74, 1.0), (5.0, 72, 0.5), (5.5, 69, 0.5), (6.0, 67, 1.0), (7.0, 69, 1.0),
]


def midi_hz(note: float) -> float:
    return 440.0 * 2.0 ** ((note - 69) / 12)


def envelope(n: int, attack_s: float, decay_s: float) -> np.ndarray:
    """(n,) linear attack then exponential decay."""
    t = np.arange(n) / SR
    attack = np.clip(t / max(attack_s, 1e-4), 0, 1)
    return attack * np.exp(-np.maximum(t - attack_s, 0) / decay_s)


def kick() -> np.ndarray:
    n = int(0.35 * SR)
    t = np.arange(n) / SR
    freq = 45 + 110 * np.exp(-t / 0.04)  # pitch drop 155 -> 45 Hz
    return np.sin(2 * np.pi * np.cumsum(freq) / SR) * envelope(n, 0.002, 0.12)


def snare(rng: np.random.Generator) -> np.ndarray:
    n = int(0.25 * SR)
    t = np.arange(n) / SR
    noise = np.diff(rng.standard_normal(n + 1))  # first difference: brighter noise
    body = np.sin(2 * np.pi * 190 * t)
    return (0.45 * noise * envelope(n, 0.001, 0.07) + 0.6 * body * envelope(n, 0.001, 0.05))


def hat(rng: np.random.Generator) -> np.ndarray:
    n = int(0.06 * SR)
    noise = np.diff(np.diff(rng.standard_normal(n + 2)))  # second difference: mostly above 5 kHz
    return 0.15 * noise * envelope(n, 0.0005, 0.012)


def saw(freq: float, n: int, harmonics: int = 12) -> np.ndarray:
    t = np.arange(n) / SR
    return sum(np.sin(2 * np.pi * k * freq * t) / k for k in range(1, harmonics + 1)) * (2 / np.pi)


def tone(freq: float, n: int) -> np.ndarray:
    """A soft square-ish lead: odd harmonics 1, 3, 5."""
    t = np.arange(n) / SR
    return np.sin(2 * np.pi * freq * t) + np.sin(6 * np.pi * freq * t) / 3 + np.sin(10 * np.pi * freq * t) / 5


def place(track: np.ndarray, sound: np.ndarray, at_s: float, gain: float = 1.0) -> None:
    start = int(round(at_s * SR))
    end = min(len(track), start + len(sound))
    if start < end:
        track[start:end] += gain * sound[: end - start]


def synthesise(seconds: float = 24.0) -> np.ndarray:
    """(N,) float32 mono song at :data:`SR` Hz; beat k starts at k * 0.5 s."""
    rng = np.random.default_rng(SEED)
    beat = 60.0 / BPM
    n = int(round(seconds * SR))
    drums, bass, pads, lead = (np.zeros(n) for _ in range(4))
    kick_s = kick()
    for bar in range(int(np.ceil(seconds / (4 * beat)))):
        t0 = bar * 4 * beat
        root, third, fifth = CHORDS[bar % len(CHORDS)]
        for b in (0, 2):
            place(drums, kick_s, t0 + b * beat, 0.9)
        for b in (1, 3):
            place(drums, snare(rng), t0 + b * beat, 0.7)
        if bar % 2 == 1:
            place(drums, kick_s, t0 + 2.5 * beat, 0.6)
        for e in range(8):
            place(drums, hat(rng), t0 + e * beat / 2, 1.0 if e % 2 else 0.6)
        if bar == 0:
            continue
        note_n = int(0.45 * beat * SR)
        for e in range(8):
            octave = 12 if e in (3, 7) else 0
            place(bass, saw(midi_hz(root - 24 + octave), note_n, 8) * envelope(note_n, 0.005, 0.12), t0 + e * beat / 2, 0.35)
        pad_n = int(4 * beat * SR)
        pad = sum(np.sin(2 * np.pi * midi_hz(m) * np.arange(pad_n) / SR) for m in (root, third, fifth))
        place(pads, pad * envelope(pad_n, 0.2, 1.5), t0, 0.06)
        if bar >= 2 and bar % 2 == 0:  # a 2-bar phrase starts
            for offset, note, length in MELODY:
                m = int(length * beat * SR * 0.9)
                place(lead, tone(midi_hz(note), m) * envelope(m, 0.01, 0.25), t0 + offset * beat, 0.12)
    song = drums + bass + pads + lead
    fade = int(0.05 * SR)
    song[:fade] *= np.linspace(0, 1, fade)
    song[-fade:] *= np.linspace(1, 0, fade)
    return (0.89 * song / np.max(np.abs(song))).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("demo.ogg"))
    parser.add_argument("--seconds", type=float, default=24.0)
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    args = parser.parse_args(argv)
    from choreo.errors import ChoreoError
    from choreo.fileio import atomic_path, check_output_path

    try:
        check_output_path(args.out, args.force)
    except ChoreoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    song = synthesise(args.seconds)
    with atomic_path(args.out, suffix=".ogg", force=args.force) as tmp:
        sf.write(tmp, song, SR, format="OGG", subtype="VORBIS", compression_level=0.6)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KB, {len(song) / SR:.1f} s at {BPM:.0f} BPM)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
