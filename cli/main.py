"""The `agrilog` command: a thin Typer layer over the library.

Start-up is kept cheap: the command modules import only typer and rich at the top and the
library inside their bodies, so `agrilog --help` or `agrilog ingest` never load torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from agrilog import __version__

from . import calibrate, demo, evaluate, export, fuse, label, logs, model, review, simulate
from ._common import reported_errors
from .conventions import CONTEXT_SETTINGS, AgrilogCommand, AgrilogGroup
from .verbosity import configure_logging

app = typer.Typer(
    name="agrilog",
    cls=AgrilogGroup,
    help="Review agricultural-robot runs: where could the LiDAR row tracking be trusted?\n\n"
    "Flow: simulate (or bring logs) -> inspect -> ingest -> label -> train -> score -> evaluate -> fuse; export for Foxglove.",
    epilog="Example:\n\n  agrilog demo --out demo-out --columns 512",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    context_settings=CONTEXT_SETTINGS,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agrilog {__version__}")
        raise typer.Exit


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
    verbose: Annotated[
        int,
        typer.Option(
            "--verbose",
            "-v",
            count=True,
            show_default=False,
            help="Say what happens on stderr: -v the steps and counts, -vv every detail.",
        ),
    ] = 0,
    log_file: Annotated[
        Path | None,
        typer.Option(
            help="Also append the log to this file, with times (at least the steps), to send.",
        ),
    ] = None,
) -> None:
    """Agrilog command line."""
    with reported_errors():
        configure_logging(verbose, log_file)


# (name, function, example); the examples run on the output of the one before.
COMMANDS = [
    ("simulate", simulate.simulate_command, "agrilog simulate sim --rows 4 --columns 512"),
    ("inspect", logs.inspect_command, "agrilog inspect sim/run.mcap"),
    ("ingest", logs.ingest_command, "agrilog ingest sim/run.mcap --out run"),
    ("label", label.label_command, "agrilog label run --field sim/field.geojson --out dataset"),
    ("train", model.train_command, "agrilog train dataset --out model --quick"),
    ("score", model.score_command, "agrilog score run --model model --out scores.parquet"),
    ("export-model", model.export_command, "agrilog export-model model --format onnx"),
    (
        "calibrate",
        calibrate.calibrate_command,
        "agrilog calibrate model run --field sim/field.geojson --out model-here",
    ),
    (
        "evaluate",
        evaluate.evaluate_command,
        "agrilog evaluate run -m model -f sim/field.geojson --row all-test --out review",
    ),
    ("fuse", fuse.fuse_command, "agrilog fuse run -m model -f sim/field.geojson --out fusion"),
    ("export", export.export_command, "agrilog export run -m model --out review.mcap"),
    (
        "review",
        review.review_command,
        "agrilog review run -m model -f sim/field.geojson --out run-review",
    ),
    (
        "season",
        review.season_command,
        "agrilog season runs -m model -f field.geojson --out season",
    ),
    ("demo", demo.demo_command, "agrilog demo --out demo-out --columns 512"),
]

for _name, _function, _example in COMMANDS:
    app.command(_name, cls=AgrilogCommand, epilog=f"Example:\n\n  {_example}")(_function)


def main() -> None:
    """Console-script entry point."""
    app()
