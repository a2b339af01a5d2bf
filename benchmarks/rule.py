"""Decision rules, labels near row ends, and calibrate, on small simulated vineyards.

    python benchmarks/rule.py [--out bench-rule] [--rows 6] [--row-length 30] [--epochs 8]

rules: each vineyard (narrow, wide) simulated with seeds 1 and 2 and a quick Deep SVDD trained on
seed 1; every pass over every row of both runs evaluated with the paper's rule and the steady
rule, on the raw (unsmoothed) delta: extra crossings per pass, in-row core time with delta >= 0.5,
U-turn time with delta < 0.5, share of pass time inside the soft band (0.1 < delta < 0.9).

labels: the seed-1 runs labelled with headland margins 0 (the paper), 1 and 2 m, the same
training seed: validation ROC-AUC of each.

calibrate: the narrow model scores the wide seed-2 run before and after `calibrate` on the wide
seed-1 run, against the wide model trained from scratch on seed 1.
Every step's output is kept under --out and reused when present.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from agrilog.evaluation.evaluate import evaluate
from agrilog.geo.field import load_field
from agrilog.labels.label import LabelConfig, label_runs
from agrilog.model.recalibrate import calibrate_model
from agrilog.model.store import load_model
from agrilog.model.train import QUICK, TrainConfig, train_model
from agrilog.runs.ingest import ingest
from agrilog.runs.run import load_run
from agrilog.simulation.simulate import SimulationConfig, simulate


def run_of(out: Path, vineyard: str, seed: int, rows: int, length: float) -> tuple[Path, Path]:
    """(run dir, field file) of one simulated vineyard, made once."""
    sim_dir, run_dir = out / f"sim-{vineyard}-{seed}", out / f"run-{vineyard}-{seed}"
    if not (sim_dir / "field.geojson").exists():
        config = SimulationConfig(
            vineyard=vineyard, rows=rows, row_length=(length, length), columns=512, seed=seed
        )
        simulate(config, sim_dir)
    if not (run_dir / "run.json").exists():
        ingest([sim_dir / "run.mcap"], run_dir)
    return run_dir, sim_dir / "field.geojson"


def model_of(out: Path, name: str, run: Path, field: Path, *, epochs: int, label: LabelConfig):
    """(model dir, validation AUC) trained quickly on one labelled run, made once."""
    ds, model = out / f"ds-{name}", out / f"model-{name}"
    if not (ds / "dataset.json").exists():
        label_runs([run], field, ds, config=label)
    if not (model / "model.json").exists():
        train_model(ds, model, config=TrainConfig(epochs=epochs, lr=QUICK["lr"], seed=0))
    return model, load_model(model).rule.validation_auc


def review(out: Path, name: str, run: Path, model: Path, field: Path) -> list[dict]:
    """Every pass over every row of the run, metrics per rule."""
    rows = [r.row_id for r in load_field(field, load_run(run).projection).rows]
    result = evaluate(run, model, field, rows, out / f"review-{name}", force=True)
    return [{"row": p["row"], **p["rules"]} for p in result.report["passes"]]


def summary(passes: list[dict], kind: str) -> dict[str, float]:
    """Mean of each metric over passes, for one rule."""

    def mean(key: str) -> float:
        values = [p[kind][key] for p in passes if p[kind][key] is not None]
        return float(np.mean(values)) if values else float("nan")

    return {
        "passes": len(passes),
        "extra_crossings": mean("extra_crossings"),
        "in_row_confident": mean("in_row_confident"),
        "uturn_unconfident": mean("uturn_unconfident"),
        "soft_share": mean("soft_share"),
        "auc": mean("auc"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("bench-rule"))
    parser.add_argument("--rows", type=int, default=6)
    parser.add_argument("--row-length", type=float, default=30.0)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--parts", default="rules,labels,calibrate")
    args = parser.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    parts = args.parts.split(",")
    results: dict = {}
    runs = {
        (v, s): run_of(out, v, s, args.rows, args.row_length)
        for v in ("narrow", "wide")
        for s in (1, 2)
    }
    models = {
        v: model_of(out, v, *runs[(v, 1)], epochs=args.epochs, label=LabelConfig())[0]
        for v in ("narrow", "wide")
    }
    if "rules" in parts:
        for (v, s), (run, field) in runs.items():
            passes = review(out, f"{v}-{s}", run, models[v], field)
            results[f"rules {v} seed {s}"] = {k: summary(passes, k) for k in ("paper", "steady")}
    if "labels" in parts:
        for v in ("narrow", "wide"):
            for margin in (0.0, 1.0, 2.0):
                label = replace(LabelConfig(), headland_margin_m=margin)
                _, auc = model_of(
                    out, f"{v}-margin{margin:g}", *runs[(v, 1)], epochs=args.epochs, label=label
                )
                results[f"labels {v} headland margin {margin:g} m"] = {"validation_auc": auc}
    if "calibrate" in parts:
        run_a, field_a = runs[("wide", 1)]
        run_b, field_b = runs[("wide", 2)]
        tuned = out / "model-narrow-on-wide"
        calibrate_model(models["narrow"], [run_a], field_a, tuned, force=True)
        for name, model in (
            ("narrow model", models["narrow"]),
            ("narrow model + calibrate on wide seed 1", tuned),
            ("wide model from scratch", models["wide"]),
        ):
            passes = review(out, f"cal-{name.replace(' ', '_')}", run_b, model, field_b)
            results[f"calibrate: {name} on wide seed 2"] = {
                k: summary(passes, k) for k in ("paper", "steady")
            }
    text = json.dumps(results, indent=2)
    (out / "rule-results.json").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
