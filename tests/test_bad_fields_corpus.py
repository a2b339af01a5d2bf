"""The field and truth corpus in tests/bad_inputs/fields/: each gives exactly its one line."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.navigation.replay import replay

CORPUS = Path(__file__).parent / "bad_inputs" / "fields"
EXPECTED = json.loads((CORPUS / "fields.json").read_text())
runner = CliRunner()


def test_every_corpus_file_has_an_expectation():
    files = {p.name for p in CORPUS.iterdir() if p.name not in ("fields.json", "make_fields.py")}
    assert files == set(EXPECTED)


@pytest.fixture(scope="module")
def model_dir(small_trained):
    _, result = small_trained
    return result.out_dir


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_broken_field_or_truth_gives_its_exact_line(name, field_run, request, tmp_path):
    case = EXPECTED[name]
    path = CORPUS / name
    sim, run_dir = field_run
    out = tmp_path / "out"
    if case["command"] == "label":
        args = ["label", str(run_dir), "--field", str(path), "--out", str(out), "-q"]
    else:
        model = request.getfixturevalue("model_dir")
        field = ["--field", str(sim.field), "--truth", str(path)]
        args = ["fuse", str(run_dir), "--model", str(model), *field, "--out", str(out), "-q"]
    result = runner.invoke(app, args)
    assert result.exit_code == 1, result.output
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit)
    time = json.loads((run_dir / "run.json").read_text())["time"]
    expected = case["error"].format(
        input=path, run=run_dir, start_ns=time["start_ns"], end_ns=time["end_ns"]
    )
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines == [f"error: {expected}"]
    assert not out.exists() and not list(tmp_path.glob(".out.*"))


def test_a_folder_given_as_truth_is_named_a_folder(field_run, model_dir, tmp_path):
    # A folder named like a table (a partitioned parquet dataset) was "truth file not found".
    sim, run_dir = field_run
    folder = tmp_path / "truth.parquet"
    folder.mkdir()
    out = tmp_path / "out"
    field = ["--field", str(sim.field), "--truth", str(folder)]
    args = ["fuse", str(run_dir), "--model", str(model_dir), *field, "--out", str(out), "-q"]
    result = runner.invoke(app, args)
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines == [f"error: {folder}: a directory; a truth is one .csv or .parquet file"]
    assert not out.exists()


def test_csv_truth_gives_the_numbers_of_the_parquet_truth(field_run, small_trained, tmp_path):
    sim, run_dir = field_run
    _, model = small_trained
    csv_truth = tmp_path / "truth.csv"
    pd.read_parquet(sim.truth).to_csv(csv_truth, index=False)
    common = {"rows": ["r04"], "force": True}
    from_parquet = replay(
        run_dir, model.out_dir, sim.field, out_dir=tmp_path / "a", truth_path=sim.truth, **common
    )
    from_csv = replay(
        run_dir, model.out_dir, sim.field, out_dir=tmp_path / "b", truth_path=csv_truth, **common
    )
    a, b = from_parquet.report["passes"], from_csv.report["passes"]
    assert a == b and any(p["errors"] for p in a)  # numbers against a truth, and the same ones
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "a" / "fusion.parquet"),
        pd.read_parquet(tmp_path / "b" / "fusion.parquet"),
    )
