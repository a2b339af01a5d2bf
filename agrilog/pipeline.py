"""The whole flow in one call, for `agrilog demo`: simulate both vineyards, then ingest them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agrilog.manifest import atomic_output_dir
from agrilog.runs.ingest import IngestResult, ingest
from agrilog.simulation.simulate import SimulationConfig, SimulationResult, simulate

ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo: small enough for a laptop, large enough to mean something."""

    rows: int = 4
    row_length_m: float = 40.0
    seed: int = 0
    columns: int = 1024
    layout: str = "compact"


@dataclass(frozen=True)
class DemoResult:
    """Where the demo put things."""

    out_dir: Path
    simulations: list[SimulationResult]
    runs: list[IngestResult]


def run_demo(
    config: DemoConfig, out_dir: Path, *, force: bool = False, progress: ProgressFn | None = None
) -> DemoResult:
    """Simulate a narrow and a wide vineyard and ingest each into a run."""
    sims, runs = [], []
    with atomic_output_dir(out_dir, force=force) as staging:
        for offset, kind in enumerate(("narrow", "wide")):
            sim_cfg = SimulationConfig(
                vineyard=kind,  # type: ignore[arg-type]
                rows=config.rows,
                row_length=(config.row_length_m, config.row_length_m),
                seed=config.seed + offset,
                columns=config.columns,
                layout=config.layout,
            )
            sim = simulate(sim_cfg, staging / f"sim-{kind}", progress=progress)
            run = ingest([sim.log], staging / f"run-{kind}", progress=progress)
            sims.append(sim)
            runs.append(run)
    # Report the final locations, not the staging ones.
    return DemoResult(
        out_dir=out_dir,
        simulations=sims,
        runs=[IngestResult(out_dir / r.run_dir.name, r.manifest, r.frames) for r in runs],
    )
