"""`agrilog review` on a 10-minute simulated run, against scoring the same run alone.

    python benchmarks/review.py [--out bench-review] [--minutes 10] [--model MODEL]

Simulates (once, kept in OUT) a narrow vineyard run of `--minutes` at 1024 columns, ingests it,
trains a quick model on it unless `--model` is given, then times `score_run` (the baseline: the
Hough images and the network, which review cannot avoid) and `review_runs` end to end, in the
same process one after the other, so a busy machine slows both alike. The goal: under a minute
for a 10-minute run on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from agrilog.labels.label import label_runs
from agrilog.model.score import score_run
from agrilog.model.store import load_model
from agrilog.model.train import TrainConfig, quick, train_model
from agrilog.review.review import review_runs
from agrilog.runs.ingest import ingest
from agrilog.runs.run import load_run
from agrilog.simulation.simulate import SimulationConfig, simulate


def prepare(out: Path, minutes: float, model: Path | None) -> tuple[Path, Path, Path]:
    """The run, model and field of the benchmark, made once."""
    sim_dir, run_dir = out / "sim", out / "run"
    if not (sim_dir / "run.mcap").is_file():
        config = SimulationConfig(
            rows=10,
            row_length=(60.0, 60.0),
            columns=1024,
            layout="compact",
            max_duration_s=60.0 * minutes,
            seed=11,
        )
        simulate(config, sim_dir)
    if not (run_dir / "run.json").is_file():
        ingest([sim_dir / "run.mcap"], run_dir)
    field = sim_dir / "field.geojson"
    if model is None:
        model = out / "model"
        if not (model / "model.json").is_file():
            label_runs([run_dir], field, out / "dataset")
            train_model(out / "dataset", model, config=quick(TrainConfig(seed=0)))
    return run_dir, model, field


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-review"))
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--model", type=Path)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    run_dir, model_dir, field = prepare(args.out, args.minutes, args.model)
    run = load_run(run_dir)
    duration = (run.frames["stamp_ns"].max() - run.frames["stamp_ns"].min()) / 1e9
    t0 = time.perf_counter()
    score_run(run, load_model(model_dir))
    scoring = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = review_runs([run_dir], [model_dir], field, args.out / "review", force=True)
    reviewing = time.perf_counter() - t0
    print(f"run: {duration / 60:.1f} min, {len(run.frames)} clouds, {len(result.events)} events")
    print(f"score_run alone : {scoring:6.1f} s")
    print(f"review_runs     : {reviewing:6.1f} s  ({reviewing / scoring:.2f} x scoring)")
    print(
        f"goal (< 60 s for 10 min): {'met' if reviewing * 10 / (duration / 60) < 60 else 'missed'}"
    )


if __name__ == "__main__":
    main()
