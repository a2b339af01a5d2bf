"""Decision rules, labels near row ends, and calibrate, on small simulated vineyards.

    python benchmarks/rule.py [--out bench-rule] [--rows 6] [--row-length 30] [--epochs 8]

A narrow vineyard (seed 1) and a wide one (seed 2), 512 columns, simulated and ingested; a quick
Deep SVDD (`train --quick --epochs E`) trained on the narrow one.

rules: every pass over every row of the narrow run (and over its test rows alone), reviewed
with the paper's rule and the steady rule on the raw, unsmoothed delta: extra crossings per
pass, in-row core time with delta >= 0.5, U-turn time with delta < 0.5, and the share of pass
time inside the soft band (0.1 < delta < 0.9).

labels: validation (and test) ROC-AUC of the narrow model's scores under each row-end labelling
(the paper's; headland margin 1 and 2 m; sight share 0.5, the default, and 0.25), same frames,
same seed.
Only anomalous frames change label, and training uses normal frames only, so the network is the
same for every labelling up to the epoch the validation AUC picks.

calibrate: the narrow model reviews the wide run before and after `calibrate` on that run, and
against a wide model trained from scratch on it (its test rows were never trained on).
Every step's output is kept under --out and reused when present.

    python benchmarks/rule.py --matrix bench-generality

labels over the cells of a generality matrix (`benchmarks/generality.py --out DIR`): the same
row-end labellings, with each cell's own model, dataset, clean run and field; nothing is
simulated or trained.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from sklearn.metrics import roc_auc_score

from agrilog.evaluation.evaluate import evaluate
from agrilog.geo.field import load_field
from agrilog.labels.config import LabelConfig
from agrilog.labels.label import label_frames, label_runs
from agrilog.labels.splits import assign_splits
from agrilog.model.recalibrate import calibrate_model
from agrilog.model.score import score_dataset
from agrilog.model.store import load_model
from agrilog.model.train import QUICK, TrainConfig, train_model
from agrilog.runs.ingest import ingest
from agrilog.runs.run import load_run
from agrilog.simulation.simulate import SimulationConfig, simulate

ROW_ENDS = {
    "paper": LabelConfig(sight_share=0.0),
    "headland margin 1 m": LabelConfig(headland_margin_m=1.0, sight_share=0.0),
    "headland margin 2 m": LabelConfig(headland_margin_m=2.0, sight_share=0.0),
    "sight share 0.5": LabelConfig(sight_share=0.5),
    "sight share 0.25": LabelConfig(sight_share=0.25),
}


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


def model_of(out: Path, name: str, run: Path, field: Path, *, epochs: int) -> tuple[Path, Path]:
    """(dataset dir, model dir) labelled and trained quickly on one run, made once."""
    ds, model = out / f"ds-{name}", out / f"model-{name}"
    if not (ds / "dataset.json").exists():
        label_runs([run], field, ds)
    if not (model / "model.json").exists():
        train_model(ds, model, config=TrainConfig(epochs=epochs, lr=QUICK["lr"], seed=0))
    return ds, model


def review(out: Path, name: str, run: Path, model: Path, field: Path, *, test_only=False) -> dict:
    """Mean metrics per rule over every pass (of the test rows, or of every row)."""
    rows = (
        ["all-test"]
        if test_only
        else [r.row_id for r in load_field(field, load_run(run).projection).rows]
    )
    report = evaluate(run, model, field, rows, out / f"review-{name}", force=True).report
    passes = report["passes"]
    summary = {}
    for kind in passes[0]["rules"]:
        means = {}
        for key in ("extra_crossings", "in_row_confident", "uturn_unconfident", "soft_share"):
            values = [p["rules"][kind][key] for p in passes if p["rules"][kind][key] is not None]
            means[key] = round(float(np.mean(values)), 4) if values else None
        summary[kind] = {"passes": len(passes), **means}
    aucs = [p["metrics"]["auc"] for p in passes if p["metrics"]["auc"] is not None]
    summary["pass_auc_mean"] = round(float(np.mean(aucs)), 4) if aucs else None
    return summary


def row_end_aucs(ds: Path, run_dir: Path, field_path: Path, model_path: Path) -> dict:
    """Validation and test AUC of one model's scores under each row-end labelling."""
    model = load_model(model_path)
    scored = score_dataset(ds, model)
    score_of = dict(zip(scored["frame"], scored["score"], strict=True))
    roles = {r["id"]: r["role"] for r in json.loads((ds / "dataset.json").read_text())["rows"]}
    run = load_run(run_dir)
    field = load_field(field_path, run.projection)
    out = {}
    for name, config in ROW_ENDS.items():
        labels = label_frames(run, field, config, model.hough)
        split, _ = assign_splits(labels, roles, config.seed)
        entry = {}
        for part in ("val", "test"):
            chosen = labels[
                (split.to_numpy() == part)
                & labels["label"].isin(["normal", "anomalous"]).to_numpy()
            ]
            truth = (chosen["label"] == "anomalous").to_numpy()
            scores = np.array([score_of[f] for f in chosen["frame"]])
            entry[f"{part}_auc"] = round(float(roc_auc_score(truth, scores)), 4)
            entry[f"{part}_counts"] = [int((~truth).sum()), int(truth.sum())]
        out[name] = entry
    return out


def matrix_row_ends(matrix: Path) -> None:
    """Validation AUC under each row-end labelling, in every cell of a generality matrix."""
    cells = sorted(p.parent.parent for p in matrix.glob("*/model/model.json"))
    results = {}
    for cell in (c for c in cells if (c / "run-clean").is_dir()):
        field = cell / "sim-clean" / "field.geojson"
        results[cell.name] = row_end_aucs(
            cell / "dataset", cell / "run-clean", field, cell / "model"
        )
        print(cell.name, {k: v["val_auc"] for k, v in results[cell.name].items()}, flush=True)
    for name in ROW_ENDS:
        aucs = [r[name]["val_auc"] for r in results.values()]
        print(f"{name}: validation AUC {min(aucs):.4f}-{max(aucs):.4f}, "
              f">= 0.99 in {sum(a >= 0.99 for a in aucs)} of {len(aucs)} cells")  # fmt: skip
    (matrix / "row-ends.json").write_text(json.dumps(results, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("bench-rule"))
    parser.add_argument("--rows", type=int, default=6)
    parser.add_argument("--row-length", type=float, default=30.0)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--scratch-epochs", type=int, default=3)
    parser.add_argument("--parts", default="rules,labels,calibrate")
    parser.add_argument("--matrix", type=Path, help="a generality matrix's --out: labels per cell")
    args = parser.parse_args()
    if args.matrix is not None:
        matrix_row_ends(args.matrix)
        return
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    parts = args.parts.split(",")
    results: dict = {}
    narrow, narrow_field = run_of(out, "narrow", 1, args.rows, args.row_length)
    ds, model = model_of(out, "narrow", narrow, narrow_field, epochs=args.epochs)
    if "rules" in parts:
        results["rules, narrow, every row"] = review(out, "narrow", narrow, model, narrow_field)
        results["rules, narrow, test rows"] = review(
            out, "narrow-test", narrow, model, narrow_field, test_only=True
        )
    if "labels" in parts:
        results["row ends, narrow"] = row_end_aucs(ds, narrow, narrow_field, model)
    if "calibrate" in parts:
        wide, wide_field = run_of(out, "wide", 2, args.rows, args.row_length)
        tuned = out / "model-narrow-calibrated-on-wide"
        calibrate_model(model, [wide], wide_field, tuned, force=True)
        _, scratch = model_of(out, "wide", wide, wide_field, epochs=args.scratch_epochs)
        for name, chosen in (
            ("narrow model", model),
            ("narrow model + calibrate", tuned),
            ("wide model from scratch", scratch),
        ):
            results[f"wide test rows: {name}"] = review(
                out, f"wide-{name.replace(' ', '-')}", wide, chosen, wide_field, test_only=True
            )
    text = json.dumps(results, indent=2)
    (out / "rule-results.json").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
