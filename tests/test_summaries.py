"""The typed summaries carry what the manifests on disk say, they pickle (fleet outcomes travel
between processes), and the CLI reads them rather than the manifests' dicts."""

from __future__ import annotations

import ast
import json
import pickle
from pathlib import Path

from agrilog.labels.summary import DatasetSummary
from agrilog.model.summary import TrainSummary
from agrilog.runs.summary import RunSummary

CLI = Path(__file__).resolve().parents[1] / "cli"


def _read(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def test_run_summary_is_run_json(field_run):
    _, run_dir = field_run
    manifest = _read(run_dir / "run.json")
    run = RunSummary.from_manifest(run_dir, manifest)
    counts = manifest["counts"]
    assert run.run_dir == run_dir and run.crs == manifest["crs"]["name"]
    assert run.heading_source == manifest["heading"]["source"]
    assert (run.counts.seen, run.counts.kept) == (counts["clouds_seen"], counts["kept"])
    assert run.counts.dropped == counts["dropped"] and run.counts.as_dict() == counts
    assert run.counts.kept + run.counts.dropped_total == run.counts.seen > 0
    assert {r: (t.topic, t.reason) for r, t in run.topics.items()} == {
        r: (c["topic"], c["reason"]) for r, c in manifest["topics"].items()
    }
    assert list(run.warnings) == manifest["warnings"]
    assert pickle.loads(pickle.dumps(run)) == run  # what a worker process hands back


def test_dataset_summary_is_dataset_json(labelled):
    _, result = labelled
    manifest = _read(result.out_dir / "dataset.json")
    data = result.summary
    assert data == DatasetSummary.from_manifest(result.out_dir, manifest)
    assert (data.samples, data.format) == (manifest["samples"], manifest["format"])
    assert {s: c.as_dict() for s, c in data.counts.items()} == manifest["counts"]
    assert data.balance.kept_each == manifest["balance"]["val_each"] > 0
    assert data.balance.normal_before == manifest["balance"]["val_normal_before"]
    assert data.balance.anomalous_before == manifest["balance"]["val_anomalous_before"]
    assert [(r.id, r.role) for r in data.rows] == [(r["id"], r["role"]) for r in manifest["rows"]]
    assert list(data.warnings) == manifest["warnings"] and data.failures == ()


def test_train_summary_is_model_json(small_trained):
    _, result = small_trained
    manifest = _read(result.out_dir / "model.json")
    model = result.summary
    assert model == TrainSummary.from_manifest(result.out_dir, manifest)
    assert model.method == manifest["method"] == "svdd"
    assert model.samples == manifest["training"]["samples"] > 0
    assert model.epochs_run == manifest["training"]["epochs_run"] == 3
    assert model.chosen_epoch == manifest["training"]["chosen_epoch"]
    assert model.validation_auc == manifest["validation"]["auc"]
    rule = manifest["rule"]
    assert (model.rule.threshold, model.rule.sigma_normal, model.rule.sigma_anomalous) == (
        rule["threshold"],
        rule["sigma_normal"],
        rule["sigma_anomalous"],
    )
    assert model.rule.lower < model.rule.threshold < model.rule.upper


def _dict_digs(tree: ast.AST) -> list[str]:
    """`x.manifest` anywhere, and `x.value[...]` / `x.report[...]` subscripts."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "manifest":
            found.append(f"line {node.lineno}: .manifest")
        if (
            isinstance(node, ast.Subscript)
            and isinstance(node.value, ast.Attribute)
            and node.value.attr in ("value", "report")
        ):
            found.append(f"line {node.lineno}: .{node.value.attr}[...]")
    return found


def test_the_cli_reads_typed_summaries_not_manifest_dicts():
    assert _dict_digs(ast.parse('print(r.manifest["counts"], o.value["run_dir"])')) != []
    modules = sorted(CLI.glob("*.py"))
    assert len(modules) > 10
    digs = {p.name: d for p in modules if (d := _dict_digs(ast.parse(p.read_text("utf-8"))))}
    assert digs == {}, f"the CLI digs into a manifest, report or outcome dict: {digs}"


def test_a_staged_progress_names_its_stage_before_the_stages_own_note():
    from agrilog.progress import staged

    told = []
    report = staged(lambda done, total, note=None: told.append((done, total, note)), "train")
    report(1, 12)
    report(2, 12, "epoch 2/12")
    assert told == [(1, 12, "train"), (2, 12, "train: epoch 2/12")]
    assert staged(None, "train") is None
