"""Background model: speed against the 10 Hz frame budget, and quality with the paper's settings.

    python benchmarks/model.py speed   [--out bench-out]
    python benchmarks/model.py quality [--out bench-out] [--epochs 100]

speed: training samples/s; scoring frames/s batched from a dataset, and from a run (Hough
included); single-frame latency (Hough + model + rule) on one thread. The baseline is the
100 ms budget of a 10 Hz LiDAR.

quality: a narrow and a wide vineyard simulated (about 14k normal training samples and a
balanced validation split, as in the paper), Deep SVDD with the paper's settings (Adam, lr 1e-5,
100 epochs), then OneClassSVM and IsolationForest on the same split, side by side.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from agrilog.datasets.dataset import load_dataset
from agrilog.hough.transform import hough_image
from agrilog.labels.label import label_runs
from agrilog.model.score import score_run
from agrilog.model.store import load_model
from agrilog.model.train import TrainConfig, train_model
from agrilog.runs.ingest import ingest
from agrilog.runs.run import load_run
from agrilog.simulation.simulate import SimulationConfig, simulate

FRAME_BUDGET_S = 0.1


def make_data(out: Path, name: str, vineyards: dict[str, int], row_length: float) -> Path:
    """Simulate, ingest and label one run per vineyard kind; returns the dataset directory."""
    runs, fields = [], []
    for offset, (kind, rows) in enumerate(vineyards.items()):
        sim_dir, run_dir = out / f"{name}-sim-{kind}", out / f"{name}-run-{kind}"
        if not (sim_dir / "simulation.json").exists():
            t0 = time.perf_counter()
            simulate(
                SimulationConfig(
                    vineyard=kind,  # type: ignore[arg-type]
                    rows=rows,
                    row_length=(row_length, row_length),
                    seed=11 + offset,
                    layout="compact",
                ),
                sim_dir,
                force=True,
            )
            print(f"  simulated {kind}: {time.perf_counter() - t0:.0f} s")
        if not (run_dir / "run.json").exists():
            ingest([sim_dir / "run.mcap"], run_dir, force=True)
        runs.append(run_dir)
        fields.append(sim_dir / "field.geojson")
    dataset = out / f"{name}-dataset"
    if not (dataset / "dataset.json").exists():
        label_runs(runs, fields, dataset, force=True)
    return dataset


def speed(out: Path) -> None:
    dataset = make_data(out, "speed", {"narrow": 4}, 40.0)
    data = load_dataset(dataset)
    config = TrainConfig(epochs=2, lr=1e-4)
    t0 = time.perf_counter()
    result = train_model(dataset, out / "speed-model", config=config, force=True)
    train_s = sum(h.seconds for h in result.history)
    n_train = result.manifest["training"]["samples"]
    model = load_model(result.out_dir)
    print(
        f"training: {n_train * config.epochs / train_s:.0f} samples/s "
        f"({time.perf_counter() - t0:.1f} s with calibration)"
    )

    images = data.images
    model.score(images[:256])
    t0 = time.perf_counter()
    model.score(images)
    batched = len(images) / (time.perf_counter() - t0)

    run = load_run(out / "speed-run-narrow")
    t0 = time.perf_counter()
    scored = score_run(run, model)
    from_run = len(scored) / (time.perf_counter() - t0)

    torch.set_num_threads(1)
    clouds = [points for _, (_, points) in zip(range(200), run.iter_clouds(), strict=False)]
    for points in clouds[:10]:
        model.rule.delta(model.score(hough_image(points, model.hough)[None]))
    latencies = []
    for points in clouds:
        t0 = time.perf_counter()
        model.rule.delta(model.score(hough_image(points, model.hough)[None]))
        latencies.append(time.perf_counter() - t0)
    single = float(np.median(latencies))
    p99 = float(np.percentile(latencies, 99))
    print(f"scoring a dataset, batched (model + rule): {batched:8.0f} frames/s")
    print(
        f"scoring a run (Hough + model + rule)     : {from_run:8.0f} frames/s "
        f"({from_run * FRAME_BUDGET_S:.0f}x real time at 10 Hz)"
    )
    print(
        f"single frame, one thread (Hough + model + rule): median {single * 1e3:.2f} ms, "
        f"p99 {p99 * 1e3:.2f} ms = {single / FRAME_BUDGET_S:.1%} of the 100 ms budget"
    )


def quality(out: Path, epochs: int) -> None:
    dataset = make_data(out, "quality", {"narrow": 12, "wide": 10}, 90.0)
    counts = load_dataset(dataset).manifest["counts"]
    print(
        f"dataset: {counts['train']['normal']} normal training samples, "
        f"validation {counts['val']['normal']} + {counts['val']['anomalous']}"
    )
    rows = []
    paper = TrainConfig(epochs=epochs)
    for method in ("svdd", "ocsvm", "iforest"):
        target = out / f"quality-{method}"
        if not (target / "model.json").exists():  # models already trained are reused
            train_model(dataset, target, config=replace(paper, method=method), force=True)
        manifest = json.loads((target / "model.json").read_text())
        rows.append(
            {
                "method": method,
                "val_auc": manifest["validation"]["auc"],
                "seconds": manifest["training"]["seconds"],
            }
        )
        print(
            f"  {method:8s} validation ROC-AUC {rows[-1]['val_auc']:.4f}  "
            f"({rows[-1]['seconds']:.0f} s)",
            flush=True,
        )
    (out / "quality.json").write_text(json.dumps(rows, indent=2))
    review(out)


def review(out: Path) -> None:
    """The test rows of both vineyards, reviewed with the paper-trained Deep SVDD model."""
    from agrilog.evaluation.evaluate import evaluate
    from agrilog.geo.field import ALL_TEST

    print(
        "test rows (paper-trained svdd): in-row core delta>=0.5, U-turn delta<0.5, "
        "extra crossings, rise/fall lead of delta over the flag"
    )
    for kind in ("narrow", "wide"):
        result = evaluate(
            out / f"quality-run-{kind}",
            out / "quality-svdd",
            out / f"quality-sim-{kind}" / "field.geojson",
            [ALL_TEST],
            out / f"quality-review-{kind}",
            smooth_tau=1.0,
            force=True,
        )
        for p in result.report["passes"]:
            for name, m in (("raw", p["metrics"]), ("tau 1 s", p["smoothed"])):
                print(
                    f"  {kind:6s} {p['row']} pass {p['index'] + 1} {name:7s}: "
                    f"{m['in_row_confident']:.1%}, {m['uturn_unconfident']:.1%}, "
                    f"{m['extra_crossings']}, rise {m['rise_lead_s']:+.1f} s / "
                    f"{m['rise_lead_m']:+.1f} m, fall {m['fall_lead_s']:+.1f} s, AUC {m['auc']:.3f}"
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mode", choices=["speed", "quality"])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--epochs", type=int, default=100)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.mode == "speed":
        speed(args.out)
    else:
        quality(args.out, args.epochs)


if __name__ == "__main__":
    main()
