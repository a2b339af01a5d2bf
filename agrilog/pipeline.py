"""The whole flow in one call, for `agrilog demo`.

Simulate a narrow and a wide vineyard, ingest, label, train, review every test row, replay the
hybrid navigation over it, and review each whole run (`agrilog review`).
"""

from __future__ import annotations

import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from agrilog.evaluation.evaluate import EvaluateResult, evaluate
from agrilog.geo.field import ALL_TEST
from agrilog.labels.label import LabelResult, label_runs
from agrilog.manifest import fresh_output_dir
from agrilog.model.train import TrainConfig, TrainResult, quick, train_model
from agrilog.navigation.replay import FusionResult, replay
from agrilog.progress import ProgressFn, staged
from agrilog.review.review import ReviewResult, review_runs
from agrilog.runs.ingest import IngestResult, ingest
from agrilog.simulation.simulate import SimulationConfig, SimulationResult, simulate


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo: small enough for a laptop, large enough to mean something."""

    rows: int = 4
    row_length_m: float = 40.0
    seed: int = 0
    columns: int = 1024
    layout: str = "compact"
    paper: bool = False  # the paper's training settings instead of --quick
    epochs: int | None = None  # None: those settings' own (12 quick, 100 the paper's)
    bend_m: float = 0.15  # rows bend a little ...
    survey_error_m: float = 0.2  # ... and their surveyed end points are off: why LiDAR matters
    smooth_tau_s: float = 1.0  # delta's causal smoothing for the review and the fusion


@dataclass(frozen=True)
class DemoResult:
    """Where the demo put things."""

    out_dir: Path
    simulations: list[SimulationResult]
    runs: list[IngestResult]
    dataset: LabelResult
    model: TrainResult
    reviews: list[EvaluateResult]
    fusions: list[FusionResult]
    run_reviews: list[ReviewResult]


DEMO_MANIFEST = "demo.json"  # marks the demo's folder, which --force may then replace
VINEYARDS = ("narrow", "wide")


def simulation_configs(config: DemoConfig) -> list[SimulationConfig]:
    """The demo's two simulations, a narrow and a wide vineyard, each with its own seed."""
    return [
        SimulationConfig(
            vineyard=kind,  # type: ignore[arg-type]
            rows=config.rows,
            row_length=(config.row_length_m, config.row_length_m),
            seed=config.seed + offset,
            columns=config.columns,
            layout=config.layout,
            bend_m=config.bend_m,
            survey_error_m=config.survey_error_m,
        )
        for offset, kind in enumerate(VINEYARDS)
    ]


def check_demo(config: DemoConfig) -> None:
    """Refuse sizes the simulator refuses, before the demo's folder is made.

    Its refusals name `simulate`'s options, which the demo shares (--rows, --row-length,
    --columns), so that the CLI says them as the usage errors `simulate` says.
    """
    for sim_cfg in simulation_configs(config):
        sim_cfg.check()


def run_demo(
    config: DemoConfig, out_dir: Path, *, force: bool = False, progress: ProgressFn | None = None
) -> DemoResult:
    """Simulate, ingest, label, train, evaluate and replay the test rows, review each run."""
    check_demo(config)
    fresh_output_dir(out_dir, force=force, manifest=DEMO_MANIFEST, config=asdict(config))
    try:
        return _demo_stages(config, out_dir, progress)
    except BaseException:
        if [p.name for p in out_dir.iterdir()] == [DEMO_MANIFEST]:  # no stage finished
            shutil.rmtree(out_dir, ignore_errors=True)
        raise


def _demo_stages(config: DemoConfig, out_dir: Path, progress: ProgressFn | None) -> DemoResult:
    sims, runs = [], []
    for kind, sim_cfg in zip(VINEYARDS, simulation_configs(config), strict=True):
        sims.append(
            simulate(
                sim_cfg, out_dir / f"sim-{kind}", progress=staged(progress, f"simulate {kind}")
            )
        )
        runs.append(
            ingest(
                [sims[-1].log], out_dir / f"run-{kind}", progress=staged(progress, f"ingest {kind}")
            )
        )
    dataset = label_runs(
        [r.run_dir for r in runs],
        [s.field for s in sims],
        out_dir / "dataset",
        preview=True,
        progress=staged(progress, "label"),
    )
    train_config = TrainConfig(seed=config.seed)
    train_config = train_config if config.paper else quick(train_config)
    if config.epochs is not None:
        train_config = replace(train_config, epochs=config.epochs)
    model = train_model(
        dataset.out_dir, out_dir / "model", config=train_config, progress=staged(progress, "train")
    )
    reviews = [
        evaluate(
            run.run_dir,
            model.out_dir,
            sim.field,
            [ALL_TEST],
            out_dir / f"report-{kind}",
            smooth_tau=config.smooth_tau_s,
            progress=staged(progress, f"evaluate {kind}"),
        )
        for kind, sim, run in zip(("narrow", "wide"), sims, runs, strict=True)
    ]
    fusions = [
        replay(
            run.run_dir,
            model.out_dir,
            sim.field,
            [ALL_TEST],
            out_dir / f"fusion-{kind}",
            smooth_tau=config.smooth_tau_s,
            progress=staged(progress, f"fuse {kind}"),
        )
        for kind, sim, run in zip(("narrow", "wide"), sims, runs, strict=True)
    ]
    run_reviews = [
        review_runs(
            [run.run_dir],
            [model.out_dir],
            sim.field,
            out_dir / f"review-{kind}",
            progress=staged(progress, f"review {kind}"),
        )
        for kind, sim, run in zip(("narrow", "wide"), sims, runs, strict=True)
    ]
    return DemoResult(
        out_dir=out_dir,
        simulations=sims,
        runs=runs,
        dataset=dataset,
        model=model,
        reviews=reviews,
        fusions=fusions,
        run_reviews=run_reviews,
    )
