"""The corpus in tests/bad_inputs/: each broken file gives exactly its error, and nothing else."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app

CORPUS = Path(__file__).parent / "bad_inputs"
EXPECTED = json.loads((CORPUS / "expected.json").read_text())
runner = CliRunner()


def test_every_corpus_file_has_an_expectation():
    files = {
        p.name
        for p in CORPUS.iterdir()
        if p.suffix in (".mcap", ".bag", ".db3", ".geojson", ".csv") or p.is_dir()
    }
    files.discard("__pycache__")
    files.discard("fields")  # the field and truth cases, with their own fields.json
    assert files == {case.get("file", name) for name, case in EXPECTED.items()}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_broken_input_gives_its_exact_error(name, field_run, tmp_path):
    case = EXPECTED[name]
    path = CORPUS / case.get("file", name)
    out = tmp_path / "out"
    if case["command"] == "ingest":
        args = ["ingest", str(path), "--out", str(out), "-q", *case.get("args", [])]
    else:
        _, run_dir = field_run
        args = ["label", str(run_dir), "--field", str(path), "--out", str(out), "-q"]
    result = runner.invoke(app, args)
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert lines == ["error: " + case["error"].replace("{input}", str(path))]
    assert not out.exists()
