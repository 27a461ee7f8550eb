"""D fitted offline to MuJoCo's falls, judged on rollouts of other songs (issue 24, point 1).

Usage: python bench/fit_discriminator.py --robot nao [--checkpoint PATH] [--fit-windows 256]
       [--variants baseline ...] [--seeds 0] [--threads 1] [--json out.json]

Two sets of windows, made as :mod:`bench_fall_prediction` makes them (its :func:`windows_of`: the
checkpoint's DanceHAT dance of each song through its stages, 1 s ramp + 4 s windows at random
starts and song starts, one variant each scaled about G's base pose and one blended toward the
human dance) and labelled by MuJoCo (its :func:`fall_frames_of`):

- the **fitting set**: ``--fit-windows`` windows (times 3 with the variants) of the 8 dances the
  shipped models were trained on (``DANCE_{C_2,C_4,C_7,R_3,R_4,R_7,R_8,R_9}``), seed 100;
- two **held-out sets** of Waltz songs none of them was trained on: ``bench`` is exactly what
  ``bench/bench_fall_prediction.py`` measures by default (``W_7 W_14 W_22``, 96 windows, seed 0),
  ``other`` the five other Waltz sequences (``W_8 W_15 W_20 W_23 W_25``, 96 windows, seed 1).

Each set is cached in ``--cache`` (``$CHOREO_DFIT_CACHE``, else ``fit_discriminator/`` in choreo's
cache) as .npz: the window angles, valid frames, first fallen frames and kinds. Each variant (:data:`VARIANTS`: a D config and a fitting recipe)
is fitted from scratch on the fitting set and judged on both held-out sets: the per-frame ROC AUC
against MuJoCo's F_t (:mod:`choreo.training.fall_prediction`), pooled and per kind, and the
calibration (expected calibration error over 10 bins and the reliability table). The checkpoint's
own D is judged the same way (``shipped``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fall_prediction import RAMP, TANG, fall_frames_of, windows_of  # noqa: E402

FIT_SONGS = ("C_2", "C_4", "C_7", "R_3", "R_4", "R_7", "R_8", "R_9")
HELD_OUT = {"bench": (("W_7", "W_14", "W_22"), 96, 0), "other": (("W_8", "W_15", "W_20", "W_23", "W_25"), 96, 1)}
FIT_SEED = 100
KINDS = ("dancehat", "scaled", "blended")
def _cache() -> Path:
    from choreo.paths import cache_dir

    return Path(os.environ.get("CHOREO_DFIT_CACHE") or cache_dir() / "fit_discriminator")


CACHE = _cache()


# --- the labelled windows ----------------------------------------------------------------------
@dataclass(frozen=True)
class WindowSet:
    """Labelled windows: angles (N, W, J) float32 rad, valid frames (N,), first fallen frame (N,) (W:
    stood), kind (N,) (0 G's window, 1 scaled, 2 blended)."""

    angles: np.ndarray
    valid: np.ndarray
    fall: np.ndarray
    kind: np.ndarray

    @property
    def frames(self) -> int:
        return int(self.angles.shape[1])

    def labels(self) -> np.ndarray:
        """F_t (N, W) float32."""
        return (np.arange(self.frames)[None, :] >= self.fall[:, None]).astype(np.float32)

    def mask(self) -> np.ndarray:
        """(N, W) float32: 1 on the frames that hold the dance."""
        return (np.arange(self.frames)[None, :] < self.valid[:, None]).astype(np.float32)

    def fallen_share(self) -> float:
        m = self.mask()
        return float((self.labels() * m).sum() / m.sum())


def _key(robot, ckpt_path: Path, songs, count: int, seed: int) -> str:
    st = Path(ckpt_path).stat()
    text = f"{robot.name}|{Path(ckpt_path).resolve()}|{st.st_size}|{st.st_mtime_ns}|{','.join(songs)}|{count}|{seed}"
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def window_set(robot, ckpt, songs, count: int, seed: int, cache: Path = CACHE, nthread: int = 1) -> WindowSet:
    """``count`` windows of ``songs`` and their two variants (:func:`bench_fall_prediction.windows_of`),
    labelled by MuJoCo on ``nthread`` threads; read from / written to ``cache``."""
    from choreo.training.data import load_many

    path = Path(cache) / f"{robot.name}_{'-'.join(songs)}_{count}_{seed}_{_key(robot, ckpt.path, songs, count, seed)}.npz"
    if path.is_file():
        z = np.load(path)
        return WindowSet(z["angles"], z["valid"], z["fall"], z["kind"])
    dances = load_many([TANG / f"DANCE_{s}" for s in songs], robot)
    rng = np.random.default_rng(seed)
    *batches, valid = windows_of(robot, ckpt, dances, count, rng)
    begin = time.perf_counter()
    falls = fall_frames_of(robot, batches, valid, nthread=nthread)
    print(f"simulated {3 * count} windows of {robot.name} {songs} in {time.perf_counter() - begin:.0f} s", flush=True)
    out = WindowSet(np.concatenate(batches).astype(np.float32), np.tile(valid, 3), np.concatenate(falls),
                    np.repeat(np.arange(3), count))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, angles=out.angles, valid=out.valid, fall=out.fall, kind=out.kind)
    tmp.replace(path)
    return out


def build_sets(robot, ckpt, fit_windows: int, cache: Path = CACHE, nthread: int = 1) -> tuple[WindowSet, dict[str, WindowSet]]:
    """The fitting set and the held-out sets (module docstring)."""
    fit = window_set(robot, ckpt, FIT_SONGS, fit_windows, FIT_SEED, cache, nthread)
    held = {name: window_set(robot, ckpt, songs, count, seed, cache, nthread)
            for name, (songs, count, seed) in HELD_OUT.items()}
    return fit, held


# --- fitting D ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Recipe:
    """How D is fitted: ``steps`` Adam steps (rate ``lr``, gradient norm clipped to ``grad_clip``) on
    batches of ``batch`` windows drawn uniformly from the fitting set; Eq. 10's BCE with the fallen
    frames weighted ``pos_weight``, and with ``lead_s`` > 0 the frames that long before a fall
    counted as fallen too (the held-out labels stay MuJoCo's F_t); with ``window_s`` > 0 only the
    ramp and the first ``window_s`` of each fitting window are used (what a training with
    ``TrainConfig.window_s`` that long would simulate; the held-out windows stay 1 + 4 s). The default is the training's:
    the shipped NAO D took 50 adversarial epochs x ``d_steps`` 12 steps of 64 windows, lr 2e-3."""

    steps: int = 600
    batch: int = 64
    lr: float = 2e-3
    grad_clip: float = 1.0
    pos_weight: float = 1.0
    lead_s: float = 0.0
    window_s: float = 0.0


@dataclass(frozen=True)
class Variant:
    """A D to fit: ``config`` overrides :class:`~choreo.model.discriminator.DiscriminatorConfig`
    (as the trainer builds it: ``hidden`` = ``TrainConfig.d_hidden`` 64), fitted by ``recipe``."""

    name: str
    config: dict[str, Any] = field(default_factory=dict)
    recipe: Recipe = Recipe()


VARIANTS = {v.name: v for v in [
    Variant("baseline"),
    Variant("steps x4", recipe=Recipe(steps=2400)),
    Variant("accel", {"accel": True}),
    Variant("hazard", {"hazard": True}),
    Variant("pos_weight 3", recipe=Recipe(pos_weight=3.0)),
    Variant("lead 0.3 s", recipe=Recipe(lead_s=0.3)),
    Variant("hidden 128", {"hidden": 128}),
    Variant("2 layers", {"layers": 2}),
    Variant("stride 4", {"stride": 4}),
    Variant("support", {"support": True}),
    Variant("support+hazard", {"support": True, "hazard": True}),
    Variant("support+accel", {"support": True, "accel": True}),
    Variant("support+hazard+accel", {"support": True, "hazard": True, "accel": True}),
    Variant("support, steps x4", {"support": True}, Recipe(steps=2400)),
    Variant("support, pos_weight 3", {"support": True}, Recipe(pos_weight=3.0)),
    Variant("support, lead 0.3 s", {"support": True}, Recipe(lead_s=0.3)),
    Variant("support, hidden 128", {"support": True, "hidden": 128}),
    Variant("support, stride 4", {"support": True, "stride": 4}),
    Variant("support, 2 s windows", {"support": True}, Recipe(window_s=2.0)),
]}


def make_discriminator(robot, variant: Variant):
    """A fresh D for ``robot`` as ``variant`` configures it."""
    from choreo.model.discriminator import Discriminator, DiscriminatorConfig
    from choreo.model.support_features import SupportFeatures

    config = DiscriminatorConfig(**{"joints": robot.dof, "hidden": 64, **variant.config})
    support = SupportFeatures.from_robot(robot) if config.support else None
    return Discriminator(config, robot.lower, robot.upper, robot.velocity_limit, support)


def inputs_of(D, angles: np.ndarray, chunk: int = 64) -> torch.Tensor:
    """D's per-frame inputs (N, W, I) of windows (N, W, J), in chunks, without gradients."""
    with torch.no_grad():
        return torch.cat([D.inputs(torch.from_numpy(angles[i:i + chunk])) for i in range(0, len(angles), chunk)])


def fit(robot, variant: Variant, data: WindowSet, seed: int = 0):
    """D fitted from scratch on ``data`` (:class:`Recipe`); returns (D in eval mode, seconds)."""
    from torch.nn import functional as F

    from choreo.runtime import seed_everything

    seed_everything(seed, threads=torch.get_num_threads())
    rng = np.random.default_rng(seed)
    recipe = variant.recipe
    begin = time.perf_counter()
    D = make_discriminator(robot, variant)
    if recipe.window_s > 0:
        frames = RAMP + int(round(recipe.window_s * 100))
        data = WindowSet(data.angles[:, :frames], np.minimum(data.valid, frames), np.minimum(data.fall, frames), data.kind)
    x = inputs_of(D, data.angles)
    lead = int(round(recipe.lead_s * 100))
    fall = np.where(data.fall < data.frames, np.maximum(data.fall - lead, 0), data.fall)
    target = torch.from_numpy((np.arange(data.frames)[None, :] >= fall[:, None]).astype(np.float32))
    mask = torch.from_numpy(data.mask())
    weight = torch.tensor(recipe.pos_weight)
    opt = torch.optim.Adam(D.parameters(), lr=recipe.lr)
    D.train()
    for _ in range(recipe.steps):
        rows = torch.from_numpy(rng.integers(0, len(x), size=recipe.batch))
        bce = F.binary_cross_entropy_with_logits(D.read(x[rows]), target[rows], pos_weight=weight, reduction="none")
        m = mask[rows]
        loss = ((bce * m).sum(1) / m.sum(1).clamp_min(1)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(D.parameters(), recipe.grad_clip)
        opt.step()
    return D.eval(), time.perf_counter() - begin


def judge(D, data: WindowSet) -> dict[str, Any]:
    """D's per-frame ROC AUC on ``data`` against MuJoCo's F_t, pooled and per kind; the fallen
    share; the calibration: expected calibration error over 10 bins (``ece``) and the table."""
    from choreo.training.fall_prediction import auc_from_histogram, histogram, reliability

    x = inputs_of(D, data.angles)
    with torch.no_grad():
        prob = torch.cat([torch.sigmoid(D.read(x[i:i + 64])) for i in range(0, len(x), 64)]).numpy()
    labels, mask = data.labels(), data.mask()
    hists = {k: histogram(prob[data.kind == i], labels[data.kind == i], mask[data.kind == i]) for i, k in enumerate(KINDS)}
    pooled = sum(hists.values())
    table = reliability(pooled)
    total = sum(r["frames"] for r in table)
    return {"auc": auc_from_histogram(pooled), "kinds": {k: auc_from_histogram(h) for k, h in hists.items()},
            "fallen_share": float(pooled[1].sum() / pooled.sum()), "frames": int(pooled.sum()),
            "ece": float(sum(r["frames"] * abs(r["predicted"] - r["observed"]) for r in table) / total),
            "reliability": table}


def com_reference(robot, data: WindowSet) -> dict[str, Any]:
    """No D at all: the score of frame t is the largest horizontal offset of the commanded CoM from
    its place at the stand pose, relative to the feet (:class:`SupportFeatures`), up to t. Its AUC
    says how much of the falls the support features alone explain."""
    from choreo.model.support_features import SupportFeatures
    from choreo.training.fall_prediction import roc_auc

    features = SupportFeatures.from_robot(robot)
    with torch.no_grad():
        offset = torch.cat([features(torch.from_numpy(data.angles[i:i + 64]))[..., 6:8].norm(dim=-1)
                            for i in range(0, len(data.angles), 64)]).numpy()
    score, keep = np.maximum.accumulate(offset, axis=1), data.mask() > 0.5
    labels = data.labels()
    return {"auc": roc_auc(score[keep], labels[keep]),
            "kinds": {k: roc_auc(score[(data.kind == i)[:, None] & keep], labels[(data.kind == i)[:, None] & keep])
                      for i, k in enumerate(KINDS)}}


def pooled_sets(sets: dict[str, WindowSet]) -> WindowSet:
    return WindowSet(*(np.concatenate([getattr(s, f) for s in sets.values()]) for f in ("angles", "valid", "fall", "kind")))


def markdown(result: dict[str, Any]) -> str:
    """The variants of a ``--json`` result as a markdown table: held-out AUC (mean over the seeds,
    and the range), per held-out set and per kind (pooled sets), the calibration error, the AUC
    on the fitting set and the fitting time."""
    lines = ["| variant | seeds | held-out AUC (min-max) | bench | other | G's windows / scaled / blended | ECE | fit AUC | fit s |",
             "|---|---|---|---|---|---|---|---|---|"]
    mean = lambda values: float(np.mean(values))  # noqa: E731
    for name, r in [("shipped D", None), ("CoM offset, running max (no fit)", None), *result["variants"].items()]:
        if r is None:
            ref = result["shipped"] if name == "shipped D" else result.get("com_reference")
            if ref is None:
                continue
            kinds = " / ".join("-" if np.isnan(v) else f"{v:.3f}" for v in ref["pooled"]["kinds"].values())
            ece = f"{ref['pooled']['ece']:.3f}" if "ece" in ref["pooled"] else "-"
            lines.append(f"| {name} | - | {ref['pooled']['auc']:.3f} | {ref['bench']['auc']:.3f} | {ref['other']['auc']:.3f} "
                         f"| {kinds} | {ece} | - | - |")
            continue
        runs = r["runs"]
        pooled = [x["pooled"]["auc"] for x in runs]
        kinds = " / ".join("-" if np.isnan(v) else f"{v:.3f}" for v in
                           (mean([x["pooled"]["kinds"][k] for x in runs]) for k in KINDS))
        lines.append(f"| {name} | {len(runs)} | **{mean(pooled):.3f}** ({min(pooled):.3f}-{max(pooled):.3f}) "
                     f"| {mean([x['bench']['auc'] for x in runs]):.3f} | {mean([x['other']['auc'] for x in runs]):.3f} "
                     f"| {kinds} | {mean([x['pooled']['ece'] for x in runs]):.3f} | {mean([x['fit_auc'] for x in runs]):.3f} "
                     f"| {mean([x['seconds'] for x in runs]):.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="nao")
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--fit-windows", type=int, default=256)
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), help=f"of: {', '.join(VARIANTS)}")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--threads", type=int, default=1, help="torch and MuJoCo threads")
    parser.add_argument("--cache", type=Path, default=CACHE)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--show", type=Path, nargs="+", default=None,
                        help="print the table of these --json results (merged, later files win) and stop")
    args = parser.parse_args()
    if args.show:
        merged = json.loads(args.show[0].read_text())
        for extra in args.show[1:]:
            other = json.loads(extra.read_text())
            merged["variants"].update(other["variants"])
            merged.setdefault("com_reference", other.get("com_reference"))
        print(markdown(merged))
        return
    from choreo.logs import quiet_libraries
    from choreo.model.checkpoint import default_checkpoint, load_model
    from choreo.robot import load_robot

    quiet_libraries()
    torch.set_num_threads(args.threads)
    robot = load_robot(args.robot)
    ckpt = load_model(args.checkpoint or default_checkpoint(robot.name), robot)
    fit_set, held = build_sets(robot, ckpt, args.fit_windows, args.cache, args.threads)
    held["pooled"] = pooled_sets(held)
    describe = {name: {"windows": len(s.fall), "fallen_share": round(s.fallen_share(), 4)} for name, s in
                [("fit", fit_set), *held.items()]}
    result: dict[str, Any] = {"robot": robot.name, "checkpoint": str(ckpt.path), "fit_songs": FIT_SONGS,
                              "held_out": {k: {"songs": v[0], "windows": v[1], "seed": v[2]} for k, v in HELD_OUT.items()},
                              "sets": describe, "seeds": args.seeds, "variants": {}}
    print(json.dumps(describe))
    shipped = ckpt.discriminator()
    result["shipped"] = {name: judge(shipped, s) for name, s in held.items()}
    row = lambda name, r, extra="": print(f"{name:28s} " + " ".join(f"{k} {r[k]['auc']:.3f}" for k in held)  # noqa: E731
                                          + f" | kinds {' '.join(f'{v:.3f}' for v in r['pooled']['kinds'].values())}"
                                          + f" | ece {r['pooled']['ece']:.3f} {extra}", flush=True)
    row("shipped", result["shipped"])
    result["com_reference"] = {name: com_reference(robot, s) for name, s in held.items()}
    print(f"{'CoM offset, running max':28s} " + " ".join(f"{k} {r['auc']:.3f}" for k, r in result["com_reference"].items())
          + f" | kinds {' '.join(f'{v:.3f}' for v in result['com_reference']['pooled']['kinds'].values())} | no fitting",
          flush=True)
    for name in args.variants:
        variant = VARIANTS[name]
        runs = []
        for seed in args.seeds:
            D, seconds = fit(robot, variant, fit_set, seed)
            r = {k: judge(D, s) for k, s in held.items()}
            r["fit_auc"], r["seconds"], r["seed"] = judge(D, fit_set)["auc"], seconds, seed
            runs.append(r)
            row(f"{name} (seed {seed})", r, f"| fit {r['fit_auc']:.3f} | {seconds:.0f} s")
        result["variants"][name] = {"config": variant.config, "recipe": variant.recipe.__dict__, "runs": runs,
                                    "mean_auc": {k: float(np.mean([r[k]["auc"] for r in runs])) for k in held}}
        if args.json:  # after each variant: a long run stopped early keeps what it measured
            args.json.write_text(json.dumps(result, indent=1))
    print(markdown(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
