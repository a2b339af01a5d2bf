"""`agrilog train`, `agrilog score`, `agrilog export-model`: the background model."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from ._common import (
    JsonFlag,
    console,
    exit_empty,
    exit_on_failures,
    print_json,
    print_warnings,
    progress_bar,
    refuse_bad_input,
    report_interrupt,
    reported_errors,
)
from .choices import QUICK, TRAIN_DEFAULTS, Device, ExportFormat, Head, Keep, Method
from .options import (
    Force,
    ModelArg,
    ModelDir,
    Quiet,
    Rule,
    Scheduler,
    Workers,
    a_share,
    more_than_zero,
)

if TYPE_CHECKING:
    from agrilog.fleet import Outcome
    from agrilog.model.store import Model
    from agrilog.model.summary import ScoreSummary, TrainSummary

_DEFAULT = SimpleNamespace(**TRAIN_DEFAULTS)  # TrainConfig() without importing torch
_NETWORK_OPTIONS = ("quick_", "epochs", "lr", "weight_decay", "batch_size", "width", "head")
_METHOD_OF_OPTION = {
    **dict.fromkeys(_NETWORK_OPTIONS, "svdd"),
    "centre_eps": "svdd",
    "keep": "svdd",
    "nu": "ocsvm",
    "trees": "iforest",
}
"""train's options that one method alone reads: typed with another, they would be ignored."""


def _refuse_options_of_other_methods(ctx: typer.Context, method: str) -> None:
    """A usage error for an option typed that `--method` does not read (silence would mislead)."""
    for name, owner in _METHOD_OF_OPTION.items():
        source = ctx.get_parameter_source(name)
        if owner != method and source is not None and source.name == "COMMANDLINE":
            option = "--" + name.rstrip("_").replace("_", "-")
            raise typer.BadParameter(
                f"only --method {owner} reads it; --method {method} would ignore it",
                param_hint=option,
            )


def train_command(
    ctx: typer.Context,
    dataset: Annotated[Path, typer.Argument(help="Dataset directory written by `agrilog label`.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Model directory to write.")],
    method: Annotated[
        Method, typer.Option(help="svdd (the paper's Deep SVDD), or the ocsvm / iforest baselines.")
    ] = _DEFAULT.method,
    quick_: Annotated[
        bool,
        typer.Option(
            "--quick",
            help=f"A usable model in minutes on a CPU: {QUICK['epochs']} epochs at lr "
            f"{QUICK['lr']:g} instead of the paper's 100 at 1e-5 (explicit options win).",
        ),
    ] = False,
    epochs: Annotated[int | None, typer.Option(min=1, help="Training epochs [paper: 100].")] = None,
    lr: Annotated[
        float | None,
        typer.Option(callback=more_than_zero, help="Adam learning rate, > 0 [paper: 1e-5]."),
    ] = None,
    weight_decay: Annotated[
        float,
        typer.Option(
            min=0,
            help="Adam's weight decay wd, which adds (wd/2)||w||^2 to the SVDD loss: the paper's "
            "lambda is wd/2.",
        ),
    ] = _DEFAULT.weight_decay,
    batch_size: Annotated[
        int, typer.Option(min=2, help="Training batch size.")
    ] = _DEFAULT.batch_size,
    width: Annotated[
        int, typer.Option(min=1, help="Channels of the first block (doubling up to 128).")
    ] = _DEFAULT.width,
    head: Annotated[
        Head,
        typer.Option(
            help="conv: the last block is its convolution alone (default); block: with "
            "BatchNorm and LeakyReLU like the others (see docs/architecture.md)."
        ),
    ] = _DEFAULT.head,
    centre_eps: Annotated[
        float,
        typer.Option(min=0, help="Components of c nearer zero than this are pushed to +-eps."),
    ] = _DEFAULT.centre_eps,
    keep: Annotated[
        Keep,
        typer.Option(
            help="Keep the best epoch (validation AUC; the latest of equals) or the last."
        ),
    ] = _DEFAULT.keep,
    device: Annotated[
        Device, typer.Option(help="Where to train; auto: CUDA when there is one.")
    ] = _DEFAULT.device,
    seed: Annotated[int, typer.Option(min=0, help="Seed of initialisation and shuffling.")] = 0,
    nu: Annotated[
        float,
        typer.Option(callback=a_share, help="ocsvm: bound on the outlier fraction, in (0, 1]."),
    ] = _DEFAULT.nu,
    trees: Annotated[int, typer.Option(min=1, help="iforest: number of trees.")] = _DEFAULT.trees,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue an interrupted training of OUT.")
    ] = False,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Train the background model on the normal training images and calibrate its decision rule."""
    _refuse_options_of_other_methods(ctx, str(method))
    refuse_bad_input(dataset, "dataset")
    from dataclasses import replace

    from agrilog.model.staging import TrainingInterrupted
    from agrilog.model.train import TrainConfig, quick, train_model

    quiet = quiet or as_json
    with reported_errors():
        config = TrainConfig(
            method=method,  # type: ignore[arg-type]
            weight_decay=weight_decay,
            batch_size=batch_size,
            width=width,
            head=head,  # type: ignore[arg-type]
            centre_eps=centre_eps,
            keep=keep,  # type: ignore[arg-type]
            device=device,
            seed=seed,
            nu=nu,
            trees=trees,
        )
        if quick_:
            config = quick(config)
        if epochs is not None:
            config = replace(config, epochs=epochs)
        if lr is not None:
            config = replace(config, lr=lr)
        with progress_bar("training", enabled=not quiet) as progress:
            try:
                result = train_model(
                    dataset, out, config=config, resume=resume, force=force, progress=progress
                )
            except TrainingInterrupted as err:
                again = f"; continue with: {_resume_command(dataset, out)}"
                report_interrupt(f"{err}{again if err.resumable else ''}")
    if as_json:
        print_json(model_json(result.summary))
    else:
        print_model_summary(result.summary)


def _resume_command(dataset: Path, out: Path) -> str:
    """The interrupted command as it was typed, with --resume: the same options continue it."""
    typed = sys.argv[1:] if "train" in sys.argv[1:] else ["train", str(dataset), "--out", str(out)]
    return escape(shlex.join(["agrilog", *(a for a in typed if a != "--resume"), "--resume"]))


def model_json(model: TrainSummary) -> dict[str, Any]:
    """`train --json` (schemas/cli-train.schema.json)."""
    rule = model.rule
    return {
        "model_dir": str(model.model_dir),
        "method": model.method,
        "samples": model.samples,
        "seconds": model.seconds,
        "epochs_run": model.epochs_run,
        "chosen_epoch": model.chosen_epoch,
        "validation_auc": model.validation_auc,
        "rule": {
            "threshold": rule.threshold,
            "sigma_normal": rule.sigma_normal,
            "sigma_anomalous": rule.sigma_anomalous,
            "kind": rule.kind,
            "steady_centre_score": None if rule.steady is None else rule.steady.score_at(0.5),
        },
        "warnings": list(model.warnings),
    }


def print_model_summary(model: TrainSummary) -> None:
    """Validation AUC, the decision rule, and where the files are."""
    rule, auc = model.rule, model.validation_auc
    console.print(
        f"[green]wrote[/] {model.model_dir}  ({model.method}, {model.samples} training "
        f"samples, {model.seconds:.0f} s)"
    )
    table = Table(
        "validation ROC-AUC",
        "th",
        "sigma_n",
        "sigma_a",
        "s = 0 below",
        "s = 1 above",
        title="the paper's rule (--rule paper)",
    )
    table.add_row(
        "-" if auc is None else f"{auc:.4f}",
        f"{rule.threshold:.4g}",
        f"{rule.sigma_normal:.4g}",
        f"{rule.sigma_anomalous:.4g}",
        f"{rule.lower:.4g}",
        f"{rule.upper:.4g}",
    )
    console.print(table)
    if rule.steady is not None:
        steady = rule.steady
        space = "log score" if steady.transform == "log" else "score"  # identity: a baseline's
        console.print(
            f"  the steady rule{' (the default)' if rule.kind == 'steady' else ''}: delta 0.5 at "
            f"score {steady.score_at(0.5):.4g}, soft from {steady.score_at(0.02):.4g} to "
            f"{steady.score_at(0.98):.4g}, held against flicker by a play of "
            f"{steady.play:.3g} in {space}",
            highlight=False,
        )
    if model.chosen_epoch:
        why = ""
        if model.chosen_epoch != model.epochs_run:
            why = (
                ": no validation ROC-AUC to choose by"
                if model.validation_auc is None
                else ": the best validation ROC-AUC, the latest of equals (--keep last keeps the last)"
            )
        console.print(f"  kept epoch {model.chosen_epoch} of {model.epochs_run}{why}")
    print_warnings(model.warnings)


def score_command(
    targets: Annotated[
        list[Path],
        typer.Argument(help="Runs (agrilog ingest) or datasets; several, folders or globs."),
    ],
    model: ModelDir,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Write per-frame scores to a .parquet or .csv file (by its extension); a name "
            "without one, or a .parquet name for several inputs, is a folder of parquet "
            "partitioned run=<name>/ that pandas, DuckDB and Spark read as one table.",
        ),
    ] = None,
    workers: Workers = 1,
    scheduler: Scheduler = None,
    rule: Rule = None,
    force: Force = False,
    as_json: JsonFlag = False,
    quiet: Quiet = False,
) -> None:
    """Raw anomaly score, s and delta (confidence in the LiDAR tracking) for every frame."""
    refuse_bad_input(model, "model")
    from agrilog.fleet import expand_runs, in_fleet
    from agrilog.manifest import check_output_file
    from agrilog.model.score_table import SCORES_FILE, check_scores_dir, is_scores_file

    with reported_errors():  # what is cheap to refuse, before torch loads (seconds)
        paths = expand_runs(targets, datasets=True)
        # A folder as --out (one there, or a name without an extension) is a fleet score's,
        # even for one run: its partition, so a script's output does not change with the count.
        folder_out = out is not None and (out.is_dir() or not out.suffix)
        fleet = in_fleet(workers, scheduler, many=len(paths) > 1 or folder_out)
        option = None  # what made one input a fleet score, for a refused --out to name
        if len(paths) == 1 and not folder_out:
            option = f"--workers {workers}" if scheduler is None else "--scheduler"
        table_format = None if out is None else scores_format(out, fleet=fleet, option=option)
        if out is not None and not fleet:
            check_output_file(
                out, (f".{table_format}",), force=force, ours=(SCORES_FILE, is_scores_file)
            )
        elif out is not None:
            check_scores_dir(out, force=force)
    from agrilog.model.score import score_each, score_path, score_to_file
    from agrilog.model.store import load_model

    with reported_errors():
        loaded = load_model(model)  # a bad model is refused before any input is read
        loaded.rule.kind_of(rule)
        if fleet:
            with progress_bar("scoring runs", enabled=not quiet and not as_json) as progress:
                outcomes = score_each(
                    paths,
                    model,
                    out,
                    workers=workers,
                    scheduler=scheduler,
                    progress=progress,
                    rule=rule,
                )
            _print_fleet_scores(outcomes, out, as_json, loaded, rule)
            exit_on_failures(outcomes)
            if not sum(o.value.frames for o in outcomes if o.value is not None):
                exit_empty("no input holds a frame to score")
            return
        with progress_bar("scoring", enabled=not quiet and not as_json) as progress:
            if out is None:
                summary = score_path(paths[0], loaded, progress, rule).summary()
            else:  # written as it is scored: a season's table is never held whole
                summary = score_to_file(paths[0], loaded, out, table_format, progress, rule=rule)
    if as_json:
        print_json({**summary.as_dict(), "out": None if out is None else str(out)})
    else:
        _print_scores(summary, paths[0], out)
        print_warnings(summary.warnings)
    if not summary.frames:
        exit_empty(f"{paths[0]}: no frame to score (the {summary.kind} holds none)")


def _print_scores(summary: ScoreSummary, source: Path, out: Path | None) -> None:
    share = summary.share_delta_ge_0_5
    table = Table("frames", "label", "mean score", "delta >= 0.5", title=f"scores of {source}")
    mean = "-" if summary.score_mean is None else f"{summary.score_mean:.4g}"
    table.add_row(str(summary.frames), "all", mean, "-" if share is None else f"{share:.1%}")
    for label, part in (summary.per_label or {}).items():
        table.add_row(
            str(part.frames),
            label,
            f"{part.score_mean:.4g}",
            f"{part.share_delta_ge_0_5:.1%}",
        )
    console.print(table)
    if out is not None:
        console.print(f"[green]wrote[/] {out}")


def scores_format(out: Path, *, fleet: bool, option: str | None = None) -> str:
    """'parquet' or 'csv' from `--out`'s extension; anything else is refused before scoring.

    `option` is what made a single input's score a fleet's (`--workers 2`), for the refusal.
    """
    from agrilog.errors import ConfigError

    suffix = out.suffix.lower()
    if fleet:
        if suffix not in ("", ".parquet"):
            if option is not None:
                why = f"{option} makes a fleet score"
                alone = f" (one input without {option} is scored to a file)"
            else:
                why, alone = "several inputs or a folder as --out make a fleet score", ""
            raise ConfigError(
                f"--out {out}: {why}, a directory of parquet partitions: name it without an "
                f"extension, or with .parquet{alone}"
            )
        return "parquet"
    if suffix not in (".parquet", ".csv"):
        raise ConfigError(f"--out {out}: expected a .parquet or .csv file name")
    return suffix.removeprefix(".")


def _print_fleet_scores(
    outcomes: list[Outcome[ScoreSummary]],
    out: Path | None,
    as_json: bool,
    model: Model,
    rule: str | None,
) -> None:
    if as_json:
        inputs = [
            {
                "name": o.name,
                "summary": None if o.value is None else o.value.as_dict(),
                "error": o.error,
            }
            for o in outcomes
        ]
        print_json({"inputs": inputs, "out": None if out is None else str(out)})
        return
    table = Table("input", "frames", "mean score", "delta >= 0.5", title="scores")
    for o in outcomes:
        if o.value is not None:
            share, mean = o.value.share_delta_ge_0_5, o.value.score_mean
            table.add_row(
                o.name,
                str(o.value.frames),
                "-" if mean is None else f"{mean:.4g}",
                "-" if share is None else f"{share:.1%}",
            )
        else:
            table.add_row(o.name, "[red]failed[/]", "-", "-")
    console.print(table)
    warnings = [w for o in outcomes if o.value is not None for w in o.value.warnings]
    warnings += [
        f"{o.name}: no frame to score (the {o.value.kind} holds none)"
        for o in outcomes
        if o.value is not None and not o.value.frames
    ]
    if out is not None and any(o.value is not None for o in outcomes):
        written = sum(o.value is not None for o in outcomes)
        console.print(
            f"[green]wrote[/] {out}: a parquet dataset, run=NAME/part-0.parquet for each of "
            f"{written} input{'s' if written > 1 else ''}"
        )
        from agrilog.model.score import scored_by
        from agrilog.model.score_table import scored_elsewhere

        about = scored_by(model, rule)
        others = scored_elsewhere(out, about)
        if others:
            warnings.append(
                f"{out}: {', '.join(others)} were scored by another model or rule than "
                f"{model.path} with the {about['rule']} rule (their parquet metadata, "
                "agrilog.model and agrilog.rule, say which): the folder mixes two models' scores"
            )
    print_warnings(warnings)


def export_command(
    model: ModelArg,
    format: Annotated[
        ExportFormat, typer.Option("--format", help="Scorer file format.")
    ] = "torchscript",
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="File to write, .pt or .onnx as the format [MODEL/scorer.pt|.onnx]."
        ),
    ] = None,
    force: Force = False,
    as_json: JsonFlag = False,
) -> None:
    """Export the scorer with its decision rule (images to score, delta) for the robot."""
    refuse_bad_input(model, "model")
    from agrilog.model.export import export_model, graph_rule_warning, sidecar_of
    from agrilog.model.store import load_model

    with reported_errors():
        loaded = load_model(model)
        path = export_model(loaded, format, out, force=force)
    warnings = [w for w in (graph_rule_warning(loaded),) if w]
    if as_json:
        print_json({"scorer": str(path), "metadata": str(sidecar_of(path)), "warnings": warnings})
        return
    console.print(f"[green]wrote[/] {path} and {sidecar_of(path)} (Hough parameters, rule)")
    print_warnings(warnings)
