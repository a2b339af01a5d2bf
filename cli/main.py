"""The `agrilog` command: a thin Typer layer over the library."""

from __future__ import annotations

from typing import Annotated

import typer

from agrilog import __version__

from . import demo, evaluate, export, fuse, label, logs, model, review, simulate

app = typer.Typer(
    name="agrilog",
    help="Review agricultural-robot runs: where could the LiDAR row tracking be trusted?\n\n"
    "Flow: simulate (or bring logs) -> inspect -> ingest -> label -> train -> score -> evaluate -> fuse; export for Foxglove.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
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
) -> None:
    """Agrilog command line."""


app.command("simulate")(simulate.simulate_command)
app.command("inspect")(logs.inspect_command)
app.command("ingest")(logs.ingest_command)
app.command("label")(label.label_command)
app.command("train")(model.train_command)
app.command("score")(model.score_command)
app.command("export-model")(model.export_command)
app.command("evaluate")(evaluate.evaluate_command)
app.command("fuse")(fuse.fuse_command)
app.command("export")(export.export_command)
app.command("review")(review.review_command)
app.command("season")(review.season_command)
app.command("demo")(demo.demo_command)


def main() -> None:
    """Console-script entry point."""
    app()
