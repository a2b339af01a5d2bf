"""The `agrilog` command: a thin Typer layer over the library.

Start-up is kept cheap. The root group lists the commands from the table below and imports a
command's module only when that command runs (`cli/lazy.py`); the command modules import only
typer and rich at the top and the library inside their bodies, so `agrilog --help` loads no
command module and `agrilog ingest` never loads torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from agrilog import __version__

from .conventions import CONTEXT_SETTINGS
from .lazy import CommandEntry, LazyGroup
from .verbosity import configure_logging

_CLI = "agrilog.cli"

# In the order of the flow; each example runs on the output of the one before. The summary is
# the first paragraph of the function's docstring (tests/test_cli_startup.py keeps them equal).
COMMANDS = (
    CommandEntry(
        "simulate",
        f"{_CLI}.simulate:simulate_command",
        "Simulate a vineyard run (spinning LiDAR, RTK GNSS, U-turns) and write it as a real log.",
        "agrilog simulate sim --rows 4 --columns 512",
    ),
    CommandEntry(
        "inspect",
        f"{_CLI}.logs:inspect_command",
        "Show a log's topics, types, counts, rates and stamps, and which topics ingest would read.",
        "agrilog inspect sim/run.mcap",
    ),
    CommandEntry(
        "ingest",
        f"{_CLI}.logs:ingest_command",
        "Align every LiDAR cloud with the RTK pose at its time, and write a run directory.",
        "agrilog ingest sim/run.mcap --out run",
    ),
    CommandEntry(
        "label",
        f"{_CLI}.label:label_command",
        "Label every frame normal / transition / anomalous from the rows' end points and write"
        " Hough images.",
        "agrilog label run --field sim/field.geojson --out dataset",
    ),
    CommandEntry(
        "train",
        f"{_CLI}.model:train_command",
        "Train the background model on the normal training images and calibrate its decision rule.",
        "agrilog train dataset --out model --quick",
    ),
    CommandEntry(
        "score",
        f"{_CLI}.model:score_command",
        "Raw anomaly score, s and delta (confidence in the LiDAR tracking) for every frame.",
        "agrilog score run --model model --out scores.parquet",
    ),
    CommandEntry(
        "export-model",
        f"{_CLI}.model:export_command",
        "Export the scorer with its decision rule (images to score, delta) for the robot.",
        "agrilog export-model model --format onnx",
    ),
    CommandEntry(
        "calibrate",
        f"{_CLI}.calibrate:calibrate_command",
        "Refit th, the spreads and the steady rule on the runs' own labels; the network is kept.",
        "agrilog calibrate model run --field sim/field.geojson --row all-train --out model-here",
    ),
    CommandEntry(
        "evaluate",
        f"{_CLI}.evaluate:evaluate_command",
        "Score the run and review each pass over the rows: report.json, timeline, map,"
        " report.html.",
        "agrilog evaluate run -m model -f sim/field.geojson --row all-test --out review",
    ),
    CommandEntry(
        "fuse",
        f"{_CLI}.fuse:fuse_command",
        "Replay the hybrid navigation: LiDAR row tracking, GNSS tracking, and their fusion by"
        " delta.",
        "agrilog fuse run -m model -f sim/field.geojson --out fusion",
    ),
    CommandEntry(
        "export",
        f"{_CLI}.export:export_command",
        "Clouds, poses, labels, score and delta as MCAP channels (Foxglove) and a parquet"
        " timeline.",
        "agrilog export run -m model --out review.mcap",
    ),
    CommandEntry(
        "review",
        f"{_CLI}.review:review_command",
        "Every pass over every row, the low-confidence events and their likely causes:"
        " report.html.",
        "agrilog review run -m model -f sim/field.geojson --out run-review",
    ),
    CommandEntry(
        "season",
        f"{_CLI}.review:season_command",
        "Rows x runs: confident in-row time, events per row, the rows that got worse: season.html.",
        "agrilog season run -m model -f sim/field.geojson --out season",
    ),
    CommandEntry(
        "demo",
        f"{_CLI}.demo:demo_command",
        "Simulate a narrow and a wide vineyard, ingest, label, train, review and replay the test"
        " rows.",
        "agrilog demo --out demo-out --columns 512",
    ),
)


class AgrilogRoot(LazyGroup):
    """The `agrilog` group over the table above."""

    entries = COMMANDS

    def invoke(self, ctx: Any) -> Any:
        """Run the command; Ctrl-C anywhere in it (imports and printing too) is one line."""
        from ._common import reported_interrupts, reported_system_errors

        with reported_interrupts(), reported_system_errors():
            return super().invoke(ctx)


app = typer.Typer(
    name="agrilog",
    cls=AgrilogRoot,
    help="Review agricultural-robot runs: where could the LiDAR row tracking be trusted?\n\n"
    "Flow: simulate (or bring logs) -> inspect -> ingest -> label -> train -> score -> evaluate"
    " -> fuse; review a whole run, season many; calibrate a model on a new field; export-model for"
    " the robot, export for Foxglove.",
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
    from ._common import reported_errors

    with reported_errors():
        configure_logging(verbose, log_file)


def main() -> None:
    """Console-script entry point."""
    from agrilog.errors import (
        EXIT_INTERRUPTED,
        EXIT_TERMINATED,
        exit_after_interrupt,
        ignore_signals_while_exiting,
        stop_cleanly_on_signals,
    )

    stop_cleanly_on_signals()
    try:
        app()
    except SystemExit as done:
        if done.code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
            exit_after_interrupt(done.code)
        raise
    finally:
        ignore_signals_while_exiting()
