"""The library without the CLI: simulate a bent, badly surveyed field and replay its navigation.

    python examples/review_a_field.py [OUT]

Simulates a wide vineyard (3 rows of 15 m, rows bending by 0.15 m, end points surveyed 0.2 m
off), ingests it, labels it, trains a short model (4 epochs), reviews the test row and replays
the fusion, then prints where the LiDAR sees the rows against the mapped lines. The test suite
runs it as it is.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from agrilog.evaluation.evaluate import evaluate
from agrilog.geo.field import ALL_TEST
from agrilog.labels.label import label_runs
from agrilog.model.train import TrainConfig, quick, train_model
from agrilog.navigation.replay import replay
from agrilog.runs.ingest import ingest
from agrilog.simulation.simulate import SimulationConfig, simulate


def main(out: Path) -> None:
    sim = simulate(
        SimulationConfig(
            vineyard="wide",
            rows=3,
            row_length=(15.0, 15.0),
            columns=512,
            bend_m=0.15,
            survey_error_m=0.2,
        ),
        out / "sim",
        force=True,
    )
    run = ingest([sim.log], out / "run", force=True)
    dataset = label_runs([run.run_dir], sim.field, out / "dataset", force=True)
    # quick(TrainConfig()) trains 12 epochs at lr 1e-4; TrainConfig() the paper's 100 at 1e-5.
    config = replace(quick(TrainConfig()), epochs=4)
    model = train_model(dataset.out_dir, out / "model", config=config, force=True)
    review = evaluate(run.run_dir, model.out_dir, sim.field, [ALL_TEST], out / "review", force=True)
    fusion = replay(
        run.run_dir, model.out_dir, sim.field, [], out / "fusion", smooth_tau=1.0, force=True
    )
    print(f"validation ROC-AUC {model.manifest['validation']['auc']:.3f}")
    for p in review.passes:
        print(f"test row {p.row_id}: {p.metrics.in_row_confident:.0%} of the row trusted")
    for p in fusion.passes:
        inside = p.errors["in_row"].all_rms_lateral_m
        print(
            f"row {p.row_id}: the LiDAR sees it {100 * p.lidar_minus_gnss_m:+.0f} cm from the map; "
            f"in-row lateral error GNSS {100 * inside['gnss']:.1f} cm -> fused {100 * inside['fused']:.1f} cm"
        )
    print(f"open {review.out_dir / 'report.html'} and {fusion.out_dir / 'report.html'}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "example-out"))
