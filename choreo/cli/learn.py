"""``choreo train`` (DanceHAT training with MuJoCo in the loop) and ``choreo evaluate`` (Table II)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import typer

from choreo.cli.app import complete_robot, console, emit_json

#: This module's commands; choreo.cli.main joins them into the one app.
commands = typer.Typer()

_LABELS = {"direct": "Direct", "g_only": "G-only", "dancehat": "DanceHAT", "exported": "DanceHAT, exported"}


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _percent(ratio: float | None, spec: str = ".1f") -> str:
    return "-" if ratio is None else f"{format(100 * ratio, spec)} %"


def _stage_levels(text: str) -> tuple[str, ...]:
    from choreo.training.ablation import parse_levels

    try:
        return parse_levels(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--stages") from None


def _say_page(page: Path, json_out: bool) -> None:
    if not json_out:
        console.print(f"wrote {page}")


def _print_ablation(bot, dances, model, levels: tuple[str, ...], threads: int | None,
                    json_out: bool) -> dict[str, Any]:
    """``choreo evaluate --stages``: G-only and DanceHAT at each stage level (table or JSON); returns the ablation."""
    from rich.console import Console
    from rich.table import Table

    from choreo.training.ablation import GENERATORS, ablation

    result = ablation(bot, dances, model, levels, nthread=threads)
    if json_out:
        emit_json(result)
        return result
    table = Table("stages", "method", "MSE rad²", "completion", "beat align", "motion ratio",
                  title=f"{bot.name}: stages' ablation, {len(dances)} dances")
    for level, row in result["levels"].items():
        for k, which in enumerate(GENERATORS):
            s = row[which]
            table.add_row(level if k == 0 else "", _LABELS[which], _fmt(s["mse"], ".4f"),
                          _percent(s["completion_ratio"], ".2f"), _fmt(s["beat_alignment"], ".3f"),
                          _fmt(s["motion_ratio"], ".2f"), end_section=k == len(GENERATORS) - 1)
    screen = Console()
    screen.print(table)
    screen.print("MSE to the training targets p^H (the retargeted human dance, feet flat); levels: docs/training.md, "
                 "*The stages' ablation*.")
    return result


def _progress():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.fields[phase]}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("MSE {task.fields[mse]}  BCE {task.fields[bce]}  completion {task.fields[cr]}  "
                   "stable {task.fields[stable]}"),
        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
        console=console,
    )


@commands.command("train")
def train_command(
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    data: list[Path] = typer.Option(..., "--data", "-d",
                                    help="Dataset folder (Tang 2018 DANCE_* folders), one sequence folder, or a "
                                         "'choreo prepare' output. Repeat for several."),
    out: Path | None = typer.Option(None, "--out", "-o",
                                    help="Checkpoint folder (default: the user's checkpoints folder / ROBOT)."),
    epochs: int | None = typer.Option(None, "--epochs", min=0, help="Adversarial epochs (default 300)."),
    pretrain_epochs: int | None = typer.Option(None, "--pretrain-epochs", min=0,
                                               help="Epochs of pre-training on L_sim alone (default 800)."),
    channels: int | None = typer.Option(None, "--channels", min=4,
                                        help="Width of G's convolutions (default 64; a new training only)."),
    smooth_leg_targets: bool = typer.Option(False, "--smooth-leg-targets",
                                            help="Fit G's legs to p^H through G's own leg filter (the shipped "
                                                 "models; a new training only)."),
    step_feet: bool = typer.Option(False, "--step-feet",
                                   help="Let the feet step where G's go (choreo.body.stepping; the shipped OP2 model): nearer "
                                        "the dancer than planted feet (the shipped NAO model), but it falls more "
                                        "on new songs (docs/training.md; a new training only)."),
    stages: str = typer.Option("all", "--stages",
                               help="'all': G's gate and the model-based stages after it (the shipped models); "
                                    "'none': the paper's method alone, G and D (docs/training.md, *Paper mode*; "
                                    "a new training only)."),
    stability_music: list[Path] | None = typer.Option(
        None, "--stability-music", exists=True, dir_okay=False, readable=True,
        help="An audio file G also dances in the adversarial phase, for D and the stable-epoch check only (no "
             "dancer to imitate), its first 60 s; repeat for several (docs/training.md; a new training only)."),
    stability_tail: float = typer.Option(0.0, "--stability-tail", min=0, metavar="SECONDS",
                                         help="Also dance each training song's music after its dance, up to "
                                              "SECONDS, in the same way (docs/training.md; a new training only)."),
    judge_exported: bool = typer.Option(False, "--judge-exported",
                                        help="MuJoCo and D judge G's dances inside make_safe's speed and acceleration "
                                             "bounds, as choreo dance exports them (docs/training.md; a new training "
                                             "only)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the training saved in the checkpoint folder."),
    force: bool = typer.Option(False, "--force", help="Start over even if the folder holds a training."),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives the same model with --time-limit 0 "
                                               "(a time limit makes fewer epochs on a slower machine)."),
    threads: int | None = typer.Option(None, "--threads", min=1, help="MuJoCo threads (default: all cores)."),
    time_limit: float | None = typer.Option(None, "--time-limit", min=0,
                                            help="Minutes of training (default 45; 0: none). It stops between "
                                                 "epochs, keeps the best stable epoch; --resume with a larger "
                                                 "limit continues."),
    json_out: bool = typer.Option(False, "--json", help="Print the training summary as JSON."),
) -> None:
    """Train the generator G and discriminator D for a robot (pre-training, then adversarial training)."""
    from choreo.logs import quiet_libraries
    from choreo.paths import user_checkpoints_dir
    from choreo.robot import load_robot
    from choreo.training.data import load_many
    from choreo.training.state import check_training_folder, training_files
    from choreo.training.trainer import TrainConfig, Trainer

    if stages not in ("all", "none"):
        raise typer.BadParameter(f"'{stages}' is not a training's stages; give 'all' or 'none'", param_hint="--stages")
    if stages == "none" and step_feet:
        raise typer.BadParameter("--step-feet is a stage; --stages none trains without stages", param_hint="--stages")
    quiet_libraries()
    bot = load_robot(robot)
    folder = out if out is not None else user_checkpoints_dir() / bot.name
    check_training_folder(folder, bot, resume=resume, force=force)  # before the data is prepared
    dances = load_many(list(data), bot)
    options = {"pretrain_epochs": pretrain_epochs, "channels": channels}
    make = TrainConfig.paper if stages == "none" else TrainConfig
    music = tuple(str(p.resolve()) for p in stability_music or ())
    config = make(seed=seed, leg_target_smoothing=smooth_leg_targets, step_feet=step_feet, stability_music=music,
                  stability_tail_s=stability_tail, judge_as_exported=judge_exported,
                  **{k: v for k, v in options.items() if v is not None})
    trainer = Trainer(bot, dances, folder, config=config, resume=resume, epochs=epochs, threads=threads,
                      time_limit_s=None if time_limit is None else 60.0 * time_limit)
    start = trainer.progress
    share = f"; {start.start_note}" if start.start_note else ""
    how = "the paper's method: G and D, no gate, no stages" if trainer.config.is_paper else \
        f"base pose {100 * start.base_fraction:.0f} % of the way to the human posture{share}"
    console.print(f"{bot.name}: {len(dances)} dances, {sum(d.duration_s for d in dances):.1f} s of music; "
                  f"{how}; checkpoints in {folder}")
    summary = _run_with_progress(trainer, bot.name, folder)
    if json_out:
        emit_json(train_json(bot.name, folder, summary))
        return
    _print_summary(summary, training_files(folder))


def _print_summary(summary: dict[str, Any], files: dict[str, Path]) -> None:
    """``choreo train``'s closing lines: epochs, time, the kept model's figures, the notes, the files."""
    verdict = "" if summary["dancehat_stable"] else ", [red]not yet stable[/red]"
    console.print(
        f"done: {summary['pretrain_epochs']} pre-training + {summary['adversarial_epochs']} adversarial epochs in "
        f"{summary['elapsed_s']:.0f} s; {summary['stable_epochs']} stable epochs; DanceHAT model from epoch "
        f"{summary['dancehat_epoch']} (MSE {_fmt(summary['dancehat_mse'], '.4f')}, "
        f"completion {_percent(summary['dancehat_completion_ratio'])}, motion ratio "
        f"{_fmt(summary['dancehat_motion_ratio'], '.2f')}{verdict})"
    )
    for line in (summary["stop_reason"], summary["verdict"], summary["motion_note"],
                 _fall_prediction_line(summary["fall_prediction"])):
        if line:
            console.print(f"  {line}")
    console.print("  ".join(f"{k}: {v}" for k, v in files.items()))


def train_json(robot: str, folder: Path, summary: dict[str, Any]) -> dict[str, Any]:
    """What ``choreo train --json`` prints: the robot, the checkpoint folder and its files, and the
    training summary (:func:`choreo.training.report.training_summary`; docs/json.md)."""
    from choreo.training.state import training_files

    files = training_files(folder)
    return {"robot": robot, "out": str(folder), "files": {k: str(v) for k, v in files.items()}, **summary}


def _fall_prediction_line(figures: dict[str, Any] | None) -> str:
    """``D predicts falls: ROC AUC 0.93 on 120000 held-out frames (12.0 % fallen), last 20 epochs``, or ''."""
    if not figures or figures["auc"] is None:
        return ""
    return (f"D predicts falls: ROC AUC {figures['auc']:.3f} on {figures['frames']} held-out frames "
            f"({100 * figures['fallen_share']:.1f} % fallen), last {figures['epochs']} epochs")


def _run_with_progress(trainer: Any, robot: str, folder: Path) -> dict[str, Any]:
    """``trainer.run()`` under a progress bar; Ctrl-C stops it between epochs (exit code 130) and
    says how to resume. Returns the training summary."""

    def phase() -> str:
        return "pre-train" if trainer.pretraining else "adversarial"

    with _progress() as progress:
        task = progress.add_task("train", total=trainer.total_epochs, completed=trainer.done_epochs, phase=phase(),
                                 mse="-", bce="-", cr="-", stable=trainer.progress.stable_epochs)

        def on_epoch(rec: dict[str, Any]) -> None:
            progress.update(task, completed=rec["epoch"], phase=phase(), mse=_fmt(rec["mse"], ".4f"),
                            bce=_fmt(rec.get("bce"), ".3f"), cr=_percent(rec.get("completion_ratio")),
                            stable=rec.get("stable_epochs", 0))

        try:
            return trainer.run(on_epoch)
        except KeyboardInterrupt:
            progress.stop()
            console.print(f"[yellow]interrupted[/yellow]; epochs 1-{trainer.saved_epochs} are saved; continue with "
                          f"'choreo train --robot {robot} --data ... --out {folder} --resume'")
            raise typer.Exit(130) from None


@commands.command("evaluate")
def evaluate_command(
    data: list[Path] = typer.Argument(..., help="Dataset folders, sequence folders or 'choreo prepare' outputs."),
    robot: str = typer.Option(..., "--robot", "-r", help="Robot name (see 'choreo robots').",
                              autocompletion=complete_robot),
    checkpoint: Path | None = typer.Option(
        None, "--checkpoint", "-c", help="model.pt or its folder (default: your trained model, else the shipped one)."),
    threads: int | None = typer.Option(None, "--threads", min=1, help="Simulation threads (default: all cores)."),
    json_out: bool = typer.Option(False, "--json", help="Print the results as JSON."),
    robust: int = typer.Option(0, "--robust", min=0, max=64,
                               help="Also play every dance on N seeded, perturbed copies of the robot (friction, "
                                    "masses, torso, kp, damping, latency): mean completion and share completed."),
    robust_seed: int = typer.Option(0, "--robust-seed", help="Seed of the perturbed copies."),
    stages: str | None = typer.Option(
        None, "--stages", help="Instead: the stages' ablation, G-only and DanceHAT at each of these levels "
                               "(comma-separated: none, support, planting, balance, all; docs/training.md)."),
    page: Path | None = typer.Option(None, "--report",
                                     help="Also write an HTML page: the table, completion bars, the robustness or "
                                          "the ablation, the checkpoint's training curves; viewable offline."),
    force: bool = typer.Option(False, "--force", help="Overwrite the --report page if it exists."),
) -> None:
    """Table II: Direct, G-only and DanceHAT on each dance (MSE, completion ratio, beat alignment, motion
    ratio), and DanceHAT as exported; with --robust N, robustness on N perturbed robots; with --stages, the
    stages' ablation."""
    from rich.console import Console
    from rich.table import Table

    from choreo.logs import quiet_libraries
    from choreo.model.checkpoint import default_checkpoint, load_model
    from choreo.report.html import check_page_path
    from choreo.robot import load_robot
    from choreo.training.data import load_many
    from choreo.training.evaluate import METHODS, evaluate
    from choreo.training.evaluation_page import write_evaluation_page

    quiet_libraries()
    if page is not None:
        check_page_path(page, force)  # before any work
    bot = load_robot(robot)
    model = load_model(checkpoint if checkpoint is not None else default_checkpoint(bot.name), bot)
    levels = _stage_levels(stages) if stages is not None else None
    dances = load_many(list(data), bot)
    if levels is not None:
        ablation = _print_ablation(bot, dances, model, levels, threads, json_out)
        if page is not None:
            write_evaluation_page(page, model, ablation=ablation, force=force)
            _say_page(page, json_out)
        return
    result = evaluate(bot, dances, model, nthread=threads, robust=robust, robust_seed=robust_seed)
    if page is not None:
        write_evaluation_page(page, model, result, force=force)
        _say_page(page, json_out)
    if json_out:
        emit_json(result)
        return
    columns = ["dance", "method", "MSE rad²", "completion", "beat align", "motion ratio"]
    if robust:
        columns += [f"robust completion ({robust})", "robust complete"]
    table = Table(*columns, title=f"{bot.name}: {result['checkpoint']}")
    rows = [(r["name"], {**r["methods"], "exported": r["exported"]}) for r in result["per_dance"]]
    rows.append(("average", {**result["methods"], "exported": result["exported"]}))
    shown = (*METHODS, "exported")
    for name, methods in rows:
        for k, m in enumerate(shown):
            s = methods[m]
            cells = [name if k == 0 else "", _LABELS[m], _fmt(s["mse"], ".4f"), _percent(s["completion_ratio"], ".2f"),
                     _fmt(s["beat_alignment"], ".3f"), _fmt(s["motion_ratio"], ".2f")]
            if robust:
                cells += [_percent(s["robust_completion"], ".1f"), _percent(s["robust_complete"], ".0f")]
            table.add_row(*cells, end_section=k == len(shown) - 1)
    screen = Console()
    screen.print(table)
    screen.print("DanceHAT, exported: the DanceHAT dance as 'choreo dance' writes it (inside the joint, "
                    "velocity and acceleration limits; docs/training.md, Metrics).")
