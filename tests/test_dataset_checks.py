"""Hand-written datasets: each case of tests/bad_inputs/datasets.json refused in its one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app

from . import handwritten

CASES = json.loads((Path(__file__).parent / "bad_inputs" / "datasets.json").read_text())
runner = CliRunner()
TRAIN = ["--epochs", "1", "--batch-size", "8", "--lr", "1e-3", "-q"]


def _build(case: dict, path: Path) -> Path:
    meta = handwritten.samples_table()
    pixels = handwritten.images(meta)
    document = None
    if "set" in case:
        change = case["set"]
        meta[change["column"]] = meta[change["column"]].astype(object)
        meta.loc[change["sample"], change["column"]] = change["value"]
    if "pixel" in case:
        pixels[case["pixel"]["sample"], 5, 7] = float(case["pixel"]["value"])
    if "manifest" in case:
        document = handwritten.manifest(meta, case["format"])
        *parents, last = case["manifest"]["key"].split(".")
        target = document
        for key in parents:
            target = target[key]
        target[last] = case["manifest"]["value"]
    return handwritten.write(path, case["format"], meta, pixels, document)


@pytest.mark.parametrize("fmt", ["parquet", "npz"])
def test_the_hand_written_dataset_trains(tmp_path, fmt):
    data = handwritten.write(tmp_path / "ds", fmt)
    result = runner.invoke(app, ["train", str(data), "--out", str(tmp_path / "m"), *TRAIN])
    assert result.exit_code == 0, result.output
    model = json.loads((tmp_path / "m" / "model.json").read_text())
    assert model["validation"] == {**model["validation"], "normal": 8, "anomalous": 8}
    assert model["training"]["samples"] == 24


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_hand_written_dataset_is_refused_in_one_line(tmp_path, name):
    case = CASES[name]
    data = _build(case, tmp_path / "ds")
    out = tmp_path / "m"
    result = runner.invoke(app, ["train", str(data), "--out", str(out), *TRAIN])
    file = (
        data / "samples" / "run=a" / "part-0.parquet"
        if case["format"] == "parquet"
        else data / "samples.npz"
    )
    expected = case["error"].format(file=file, manifest=data / "dataset.json")
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 1
    assert lines == [f"error: {expected}"]
    assert "Traceback" not in result.output and not out.exists()
    assert not list(tmp_path.glob(".m*"))  # nothing half-written


def test_every_case_changes_the_dataset():
    assert all(("set" in c) + ("pixel" in c) + ("manifest" in c) == 1 for c in CASES.values())


def test_images_stored_as_bytes_are_refused_as_such(tmp_path):
    # Another tool's parquet with each image as a binary blob: Arrow's "no kernel matching
    # input types (binary)" was all the user got.
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = handwritten.write(tmp_path / "ds", "parquet")
    part = data / "samples" / "run=a" / "part-0.parquet"
    table = pq.read_table(part)
    blobs = [np.asarray(v, np.float32).tobytes() for v in table.column("image").to_pylist()]
    index = table.schema.get_field_index("image")
    pq.write_table(table.set_column(index, "image", pa.array(blobs, pa.binary())), part)
    out = tmp_path / "m"
    result = runner.invoke(app, ["train", str(data), "--out", str(out), *TRAIN])
    assert result.exit_code == 1 and not out.exists()
    said = " ".join(result.output.split())
    assert f"{part}: unreadable dataset samples (its image column is binary, not a list" in said


@pytest.mark.parametrize(("fmt", "samples"), [("parquet", "samples"), ("npz", "samples.npz")])
def test_a_dataset_without_its_samples_says_they_are_missing(tmp_path, fmt, samples):
    # A dataset.json copied without samples/ was "unreadable dataset samples (ds/samples)".
    import shutil

    data = handwritten.write(tmp_path / "ds", fmt)
    if fmt == "parquet":
        shutil.rmtree(data / samples)
    else:
        (data / samples).unlink()
    out = tmp_path / "m"
    result = runner.invoke(app, ["train", str(data), "--out", str(out), *TRAIN])
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 1 and not out.exists()
    assert lines == [
        f"error: {data / samples}: missing: the dataset's {fmt} samples are not there "
        "(moved or deleted?)"
    ]
