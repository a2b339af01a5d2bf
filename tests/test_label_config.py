"""The label config travels like the Hough parameters: dataset.json -> model.json -> the reviews.

Training copies the dataset's labelling rule into model.json; evaluate, fuse, export and review
take the model's shift (and its Hough region for the LiDAR tracker) unless told otherwise, and
refuse another shift unless --allow-label-mismatch turns the refusal into a warning.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, replace

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.evaluation.evaluate import evaluate
from agrilog.geo.field import load_field
from agrilog.labels.config import LabelConfig
from agrilog.labels.label import label_frames
from agrilog.model.store import load_model
from agrilog.navigation.replay import replay
from agrilog.review.review_log import LABEL_CODES, export_review
from agrilog.runs.run import load_run

runner = CliRunner()


def _model_variant(model_dir, tmp_path, name, edit):
    """A copy of a trained model whose model.json `edit` changed (weights untouched)."""
    out = tmp_path / name
    shutil.copytree(model_dir, out)
    manifest = json.loads((out / "model.json").read_text())
    edit(manifest)
    (out / "model.json").write_text(json.dumps(manifest))
    return out


def _labels(**changes):
    return lambda m: m["labels"].update(changes)


def test_training_copies_the_dataset_label_config(trained):
    dataset_dir, result = trained
    dataset = json.loads((dataset_dir / "dataset.json").read_text())
    assert result.manifest["labels"] == dataset["config"]
    assert asdict(load_model(result.out_dir).labels) == dataset["config"]


def test_an_old_model_json_loads_with_the_papers_label_config(trained, tmp_path):
    _, result = trained
    old = _model_variant(result.out_dir, tmp_path, "old", lambda m: m.pop("labels"))
    assert load_model(old).labels == LabelConfig(sight_share=0.0)


def test_a_manifest_naming_no_row_end_setting_was_labelled_with_the_papers_rule(trained, tmp_path):
    # The row-end settings came after the first models: one that names neither was made with
    # the paper's rule, not today's default sight share.
    _, result = trained
    assert result.manifest["labels"]["sight_share"] == LabelConfig().sight_share == 0.5

    def drop(m):
        m["labels"].pop("sight_share")
        m["labels"].pop("headland_margin_m")

    older = _model_variant(result.out_dir, tmp_path, "older", drop)
    labels = load_model(older).labels
    assert (labels.sight_share, labels.headland_margin_m) == (0.0, 0.0)
    assert labels.shift_m == result.manifest["labels"]["shift_m"]
    named = LabelConfig.from_dict({"sight_share": 0.25})
    assert (named.sight_share, named.headland_margin_m) == (0.25, 0.0)


def test_a_bad_label_config_is_refused_naming_the_file(trained, tmp_path):
    _, result = trained
    bad = _model_variant(result.out_dir, tmp_path, "bad", _labels(heading_gate_deg=120.0))
    out = runner.invoke(app, ["score", str(bad), "--model", str(bad)])
    assert out.exit_code == 1
    assert "model.json" in out.output and "heading_gate_deg" in out.output, out.output


def test_evaluate_takes_the_models_shift_and_refuses_another(trained, field_run, tmp_path):
    sim, run_dir = field_run
    _, result = trained
    model = _model_variant(result.out_dir, tmp_path, "at4", _labels(shift_m=4.0))
    report = evaluate(run_dir, model, sim.field, ["r04"], tmp_path / "default").report
    assert report["config"]["shift_m"] == 4.0
    assert not any("--shift" in w for w in report["warnings"])

    args = ["evaluate", str(run_dir), "-m", str(model), "-f", str(sim.field), "-r", "r04"]
    refused = runner.invoke(app, [*args, "--shift", "5", "-o", str(tmp_path / "r5"), "-q"])
    assert refused.exit_code == 1
    line = refused.output.strip()
    assert len(line.splitlines()) <= 3 and "Traceback" not in line  # one line, rich may wrap
    assert "--shift 5 differs" in line and "(4 m" in line and "--allow-label-mismatch" in line
    assert not (tmp_path / "r5").exists()

    allowed = evaluate(
        run_dir,
        model,
        sim.field,
        ["r04"],
        tmp_path / "allowed",
        shift=3.0,
        allow_label_mismatch=True,
    ).report
    assert allowed["config"]["shift_m"] == 3.0
    assert any("--shift 3 differs" in w and "(4 m" in w for w in allowed["warnings"])


def test_the_cli_shift_must_not_be_negative(trained, field_run, tmp_path):
    sim, run_dir = field_run
    _, result = trained
    args = ["fuse", str(run_dir), "-m", str(result.out_dir), "-f", str(sim.field)]
    out = runner.invoke(app, [*args, "-o", str(tmp_path / "f"), "--shift", "-1"])
    assert out.exit_code == 2  # a usage error, before any input is read


def test_export_labels_with_every_setting_of_the_model(trained, field_run, tmp_path):
    sim, run_dir = field_run
    _, result = trained
    rule = {"shift_m": 4.0, "headland_margin_m": 3.0, "position": "base"}
    model = _model_variant(result.out_dir, tmp_path, "rule", _labels(**rule))
    written = export_review(run_dir, model, tmp_path / "review.mcap", field_path=sim.field)
    timeline = pd.read_parquet(written.timeline)
    run = load_run(run_dir)
    field = load_field(sim.field, run.projection)

    def codes(config):
        labelled = label_frames(run, field, config).set_index("frame")["label"]
        return np.array([LABEL_CODES[labelled[f]] for f in timeline["frame"]])

    model_rule = replace(LabelConfig(), **rule)
    assert np.array_equal(timeline["label_code"].to_numpy(), codes(model_rule))
    # What the export did before: the shift alone, every other setting at its default.
    assert not np.array_equal(codes(model_rule), codes(LabelConfig(shift_m=4.0)))


def test_the_lidar_tracker_works_over_the_models_region(trained, field_run, tmp_path):
    sim, run_dir = field_run
    _, result = trained

    def region(manifest):
        manifest["hough"]["x_range"] = [0.0, 8.0]
        manifest["hough"]["y_half_width"] = 4.0

    model = _model_variant(result.out_dir, tmp_path, "region", region)
    report = replay(run_dir, model, sim.field, ["r04"], tmp_path / "fusion").report
    tracker = report["config"]["tracker"]
    assert tracker["x_range"] == [0.0, 8.0] and tracker["y_half_width"] == 4.0
    assert tracker["z_band"] == list(load_model(model).hough.z_band)
