"""`agrilog demo`: the whole toolkit on simulated narrow and wide vineyards."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ._common import JsonFlag, console, print_json, progress_bar, reported_errors
from .evaluate import print_review, review_json
from .fuse import fusion_json, print_fusion
from .label import dataset_json, print_dataset_summary
from .logs import print_run_summary, run_json
from .model import model_json, print_model_summary
from .options import Force, Quiet, usage_errors


def demo_command(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Directory for every output of the demo.")
    ] = Path("demo-out"),
    rows: Annotated[
        int,
        typer.Option(min=3, help="Rows per simulated vineyard (train, val and test need three)."),
    ] = 4,
    row_length: Annotated[float, typer.Option(help="Row length (m).")] = 40.0,
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of both simulations and the training.")
    ] = 0,
    columns: Annotated[
        int, typer.Option(help="LiDAR columns per revolution: 512 for a quicker demo.")
    ] = 1024,
    paper: Annotated[
        bool,
        typer.Option("--paper", help="Train with the paper's settings (100 epochs at lr 1e-5)."),
    ] = False,
    epochs: Annotated[
        int | None,
        typer.Option(min=1, help="Training epochs (default: 12, or 100 with --paper)."),
    ] = None,
    force: Force = False,
    quiet: Quiet = False,
    as_json: JsonFlag = False,
) -> None:
    """Simulate a narrow and a wide vineyard, ingest, label, train, review and replay the test rows.

    The rows bend and their surveyed ends are 0.2 m off: the replay shows what fusion gains.
    """
    from agrilog.pipeline import DemoConfig, check_demo, run_demo

    quiet = quiet or as_json
    with reported_errors():
        config = DemoConfig(
            rows=rows,
            row_length_m=row_length,
            seed=seed,
            columns=columns,
            paper=paper,
            epochs=epochs,
        )
        with usage_errors():  # the simulator's checks name simulate's options, the demo's too
            check_demo(config)
        with progress_bar("demo", enabled=not quiet) as progress:
            result = run_demo(config, out, force=force, progress=progress)
    if as_json:
        print_json(
            {
                "out_dir": str(result.out_dir),
                "runs": [run_json(run.summary) for run in result.runs],
                "dataset": dataset_json(result.dataset.summary),
                "model": model_json(result.model.summary),
                "reviews": [review_json(review) for review in result.reviews],
                "fusions": [fusion_json(fusion) for fusion in result.fusions],
            }
        )
        return
    for run in result.runs:
        print_run_summary(run.summary)
    print_dataset_summary(result.dataset.summary)
    print_model_summary(result.model.summary)
    for review in result.reviews:
        print_review(review)
    for fusion in result.fusions:
        print_fusion(fusion)
    console.print(f"[bold green]demo done[/]: outputs in {result.out_dir}; open the reports:")
    for report in [*result.reviews, *result.fusions, *result.run_reviews]:
        console.print(f"  {report.out_dir / 'report.html'}")
