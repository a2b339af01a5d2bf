"""The background model: a floor on validation AUC, determinism, resume, safe loading, export."""

import json
import os
import pickle
import shutil
import warnings
from dataclasses import replace

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from safetensors.torch import load_file

from agrilog.datasets.dataset import load_dataset
from agrilog.errors import ModelFileError, ModelMismatchError, TrainingError
from agrilog.manifest import sha256_of
from agrilog.model.network import BackgroundNet, channel_plan
from agrilog.model.rule import DecisionRule, calibrate
from agrilog.model.score import score_path, score_run
from agrilog.model.store import load_model
from agrilog.model.train import replaces_best, train_model
from agrilog.runs.run import load_run

from .conftest import FAST

# --- the decision rule ---------------------------------------------------------------------


RULE = DecisionRule(threshold=10.0, sigma_normal=2.0, sigma_anomalous=8.0)


def test_rule_limits_and_slopes():
    assert RULE.s(np.array([10.0]))[0] == pytest.approx(0.5)
    assert RULE.s(np.array([RULE.lower, RULE.lower - 5]))[:].tolist() == [0.0, 0.0]
    assert RULE.s(np.array([RULE.upper, RULE.upper + 50])).tolist() == [1.0, 1.0]
    assert RULE.lower == 9.0 and RULE.upper == 14.0
    below = np.diff(RULE.s(np.array([9.2, 9.7])))[0] / 0.5
    above = np.diff(RULE.s(np.array([11.0, 13.0])))[0] / 2.0
    assert below == pytest.approx(1 / 2.0) and above == pytest.approx(1 / 8.0)
    np.testing.assert_allclose(RULE.delta(np.array([9.5, 12.0])), 1 - RULE.s(np.array([9.5, 12.0])))


@given(st.lists(st.floats(-100, 100, allow_nan=False), min_size=2, max_size=50))
def test_rule_is_monotone_and_bounded(values):
    scores = np.sort(np.array(values))
    s = RULE.s(scores)
    assert (np.diff(s) >= 0).all() and (s >= 0).all() and (s <= 1).all()


def test_calibration_on_two_distributions():
    rng = np.random.default_rng(0)
    normal, anomalous = rng.normal(5, 1, 2000), rng.normal(12, 3, 2000)
    scores = np.concatenate([normal, anomalous])
    labels = np.r_[np.zeros(2000, bool), np.ones(2000, bool)]
    rule, warnings = calibrate(scores, labels)
    assert not warnings and rule.criterion == "youden"
    assert 6 < rule.threshold < 10
    assert rule.sigma_normal == pytest.approx(np.std(normal))
    assert rule.sigma_anomalous == pytest.approx(np.std(anomalous))
    assert rule.validation_auc > 0.98
    only_normal, warnings = calibrate(normal, np.zeros(2000, bool))
    assert warnings and "no anomalous" in warnings[0]
    assert only_normal.threshold == pytest.approx(np.percentile(normal, 99))


# --- the network ---------------------------------------------------------------------------


@pytest.mark.parametrize("size", [32, 64, 128, 256])
def test_network_maps_to_128_features(size):
    net = BackgroundNet(size=size).eval()
    assert len(channel_plan(size)) == int(np.log2(size))
    out = net(torch.rand(3, 1, size, size))
    assert out.shape == (3, 128)
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == len(channel_plan(size)) and all(c.bias is None for c in convs)
    norms = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert norms and not any(n.affine for n in norms)
    assert not any("bias" in name for name, _ in net.named_parameters())


# --- training ------------------------------------------------------------------------------


def test_svdd_separates_uturns_from_rows(trained):
    _, result = trained
    m = result.manifest
    assert m["validation"]["auc"] >= 0.9  # a broken or collapsed model sits near 0.5
    assert np.unique(np.round(result.val_scores, 6)).size > 50
    assert len(result.history) == 3 and all(h.loss > 0 for h in result.history)
    for name in ("model.json", "weights.safetensors", "history.csv", "training.png", "scores.png"):
        assert (result.out_dir / name).is_file(), name
    assert not (result.out_dir / "checkpoint.pt").exists()
    assert len(m["centre"]) == 128 and min(abs(c) for c in m["centre"]) >= 0.1


def test_the_kept_epoch_is_the_latest_of_the_best_validation_auc(trained):
    assert replaces_best(1.0, 1.0) and replaces_best(0.9, None) and replaces_best(0.95, 0.9)
    assert not replaces_best(0.9, 0.95) and not replaces_best(None, 0.9)
    assert replaces_best(None, None)  # no AUC at all: the latest epoch
    _, result = trained
    aucs = [h.val_auc for h in result.history]
    latest_best = max(h.epoch for h in result.history if h.val_auc == max(aucs))
    assert result.manifest["training"]["chosen_epoch"] == latest_best


def test_same_seed_same_weights_and_scores(small_trained, tmp_path):
    dataset, first = small_trained
    again = train_model(dataset, tmp_path / "again", config=FAST)
    a = load_file(str(first.out_dir / "weights.safetensors"))
    b = load_file(str(again.out_dir / "weights.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    np.testing.assert_array_equal(first.val_scores, again.val_scores)
    other = train_model(dataset, tmp_path / "other", config=replace(FAST, seed=1))
    assert not np.array_equal(first.val_scores, other.val_scores)


def test_a_run_scored_again_is_remembered_until_its_model_changes(
    small_trained, field_run, tmp_path
):
    """Evaluate, fuse, review and export of one run in one process score it once; a model
    rewritten in place (here: its weights touched) is scored afresh, to the same numbers."""
    _, run_dir = field_run
    model_dir = tmp_path / "model"
    shutil.copytree(small_trained[1].out_dir, model_dir)
    run, model = load_run(run_dir), load_model(model_dir)
    calls = []
    first = score_run(run, model, lambda done, total: calls.append(done))
    fresh = len(calls)
    again = score_run(run, model, lambda done, total: calls.append(done))
    assert fresh > 1 and len(calls) == fresh + 1  # the second time: one call, all done
    pd.testing.assert_frame_equal(first, again)
    assert first["score"].nunique() > 10
    weights = model_dir / model.manifest["files"]["weights"]
    os.utime(weights, ns=(weights.stat().st_atime_ns, weights.stat().st_mtime_ns + 10**9))
    calls.clear()
    rescored = score_run(run, load_model(model_dir), lambda done, total: calls.append(done))
    assert len(calls) == fresh
    np.testing.assert_array_equal(rescored["score"], first["score"])


def test_resumed_training_equals_uninterrupted(small_dataset, tmp_path):
    dataset = small_dataset
    config = replace(FAST, epochs=4, keep="last")
    whole = train_model(dataset, tmp_path / "whole", config=config)

    def interrupt(done, total, note):
        if note.startswith("epoch 3/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_model(dataset, tmp_path / "cut", config=config, progress=interrupt)
    assert not (tmp_path / "cut").exists()
    assert len(list(tmp_path.glob(".cut.partial-*/checkpoint.pt"))) == 1
    resumed = train_model(dataset, tmp_path / "cut", config=config, resume=True)
    a = load_file(str(whole.out_dir / "weights.safetensors"))
    b = load_file(str(resumed.out_dir / "weights.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [h.loss for h in whole.history] == [h.loss for h in resumed.history]


class Payload:
    """Unpickling this would create a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_pickled_model_file_is_refused_without_running_it(trained, tmp_path):
    _, result = trained
    evil = tmp_path / "evil"
    shutil.copytree(result.out_dir, evil)
    marker = tmp_path / "pwned"
    (evil / "weights.safetensors").write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(ModelFileError, match="not a safetensors file"):
        load_model(evil)  # read as safetensors (never unpickled), it is named for what it is
    assert not marker.exists()
    manifest = json.loads((evil / "model.json").read_text())
    manifest["files"]["weights_sha256"] = sha256_of(evil / "weights.safetensors")
    (evil / "model.json").write_text(json.dumps(manifest))  # a forged pair: the loader refuses
    with pytest.raises(ModelMismatchError, match="not a safetensors"):
        load_model(evil)
    # The resume checkpoint is read with torch.load(weights_only=True): refused too.
    partial = tmp_path / f".resumed.partial-{os.getpid()}-cut"  # as an interrupted one
    partial.mkdir()
    torch.save({"x": Payload(marker)}, partial / "checkpoint.pt")
    dataset, _ = trained
    with pytest.raises(TrainingError, match="safely"):
        train_model(dataset, tmp_path / "resumed", config=FAST, resume=True)
    assert not marker.exists()


def test_collapse_guard_on_identical_images(small_dataset, tmp_path):
    dataset = small_dataset
    flat = tmp_path / "flat"
    shutil.copytree(dataset, flat)
    data = load_dataset(flat)
    from agrilog.datasets.dataset import SampleWriter, partition_file

    shutil.rmtree(flat / "samples")
    meta = data.samples.assign(sample=np.arange(len(data.samples)))
    for run, part in meta.groupby("run"):
        writer = SampleWriter(
            partition_file(flat / "samples", run), "parquet", data.images.shape[1:]
        )
        writer.add(part, np.full((len(part), *data.images.shape[1:]), 0.25, np.float32))
        writer.close()
    with pytest.raises(TrainingError, match="same features"):
        train_model(flat, tmp_path / "m", config=FAST)


@pytest.mark.parametrize("method", ["ocsvm", "iforest"])
def test_baselines_train_and_reload(trained, tmp_path, method):
    dataset, _ = trained
    result = train_model(dataset, tmp_path / method, config=replace(FAST, method=method))
    assert result.manifest["validation"]["auc"] >= 0.8
    assert np.unique(result.val_scores).size > 50
    model = load_model(result.out_dir)
    data = load_dataset(dataset)
    _, images = data.split("val")
    np.testing.assert_allclose(model.score(images), result.val_scores)


# --- scoring and export --------------------------------------------------------------------


def test_scores_of_run_and_dataset_agree(trained, field_run):
    dataset, result = trained
    _, run_dir = field_run
    model = load_model(result.out_dir)
    by_run = score_path(run_dir, model).frames.set_index("frame")
    by_ds = score_path(dataset, model).frames.set_index("frame")
    common = by_ds.index.intersection(by_run.index)
    assert len(common) == len(by_ds)
    np.testing.assert_allclose(by_run.loc[common, "score"], by_ds.loc[common, "score"], rtol=1e-5)
    assert ((by_ds["delta"] >= 0) & (by_ds["delta"] <= 1)).all()
    normal = by_ds[by_ds["label"] == "normal"]["delta"].mean()
    anomalous = by_ds[by_ds["label"] == "anomalous"]["delta"].mean()
    assert normal > 0.6 and anomalous < 0.4


@pytest.mark.parametrize("fmt", ["parquet", "csv"])
def test_a_dataset_scored_to_a_file_in_slices_is_the_whole_table(
    trained, tmp_path, monkeypatch, fmt
):
    from agrilog.model import score

    dataset, result = trained
    model = load_model(result.out_dir)
    whole = score_path(dataset, model)
    out = tmp_path / f"scores.{fmt}"
    monkeypatch.setattr(score, "WRITE_ROWS", 7)  # many row groups, the last one short
    summary = score.score_to_file(dataset, model, out, fmt)
    written = pd.read_parquet(out) if fmt == "parquet" else pd.read_csv(out)
    assert summary.kind == "dataset" and summary == whole.summary()
    assert summary.frames == len(written) == len(whole.frames) > 7
    expected = whole.frames.reset_index(drop=True)
    for column in ("frame", "score", "delta", "label", "split"):
        assert written[column].astype(str).tolist() == expected[column].astype(str).tolist()
    if fmt == "parquet":
        assert pq.ParquetFile(out).metadata.num_row_groups == -(-len(written) // 7)


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_export_gives_the_library_scores(trained, tmp_path, fmt):
    # Through the command the README shows (its tour leaves the slow ONNX export to this test).
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    dataset, result = trained
    model = load_model(result.out_dir)
    _, images = load_dataset(dataset).split("val")
    images = np.ascontiguousarray(images[:40])
    path = tmp_path / f"scorer.{fmt}"
    args = ["export-model", str(result.out_dir), "--format", fmt, "--out", str(path)]
    exported = CliRunner().invoke(app, args)
    assert exported.exit_code == 0, exported.output
    assert path.is_file() and path.with_name(path.name + ".json").is_file()
    if fmt == "torchscript":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path))
        with torch.no_grad():
            score, delta = (t.numpy() for t in module(torch.from_numpy(images).unsqueeze(1)))
    else:
        import onnxruntime

        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        score, delta = session.run(None, {"images": images[:, None]})
    expected = model.score(images)
    np.testing.assert_allclose(score, expected, rtol=1e-5, atol=1e-5)
    # The graph carries the rule: its delta is the rule of its own score. (Against the library's
    # score, a validation sample that sits on th, as the ROC threshold is one, could flip by
    # the rule's slope times the float32 rounding of the score.)
    np.testing.assert_allclose(delta, model.rule.delta(score.astype(np.float64)), atol=1e-6)
    sidecar = json.loads(path.with_name(path.name + ".json").read_text())
    assert sidecar["hough"] == model.manifest["hough"]


def test_score_of_a_run_without_frames_exits_empty_with_its_output(trained, sim_mcap, tmp_path):
    """No kept frame is no failure to report as a traceback, nor a success: exit 3, output whole."""
    from typer.testing import CliRunner

    from agrilog.cli.main import app
    from agrilog.runs.ingest import IngestConfig, ingest

    _, result = trained
    run = ingest([sim_mcap.log], tmp_path / "run", IngestConfig(max_fix_sigma_m=1e-4)).run_dir
    for extra in ([], ["--json"]):
        out = tmp_path / f"scores{len(extra)}.parquet"
        args = ["score", str(run), "--model", str(result.out_dir), "--out", str(out), *extra]
        scored = CliRunner().invoke(app, args)
        assert isinstance(scored.exception, SystemExit), repr(scored.exception)
        assert scored.exit_code == 3, scored.output
        assert "no frame" in scored.output
        frames = pd.read_parquet(out)
        assert frames.empty and {"frame", "score", "s", "delta"} <= set(frames.columns)
