"""`--json` prints one object on stdout that validates against schemas/cli-<command>.schema.json;
piped tables are not cut; `score --out` writes the format its extension names, or refuses."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.manifest import schema_registry

runner = CliRunner()


REGISTRY = schema_registry()  # every bundled schema, so cli-demo refers to cli-ingest


def run_json(command: str, *args) -> dict:
    """Run `agrilog COMMAND ARGS --json`; stdout must be exactly one valid JSON object."""
    result = runner.invoke(app, [command, *(str(a) for a in args), "--json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)  # nothing but the object on stdout
    schema = REGISTRY.contents(f"https://agrilog.dev/schemas/cli-{command}.schema.json")
    jsonschema.Draft202012Validator(schema, registry=REGISTRY).validate(document)
    return document


def test_simulate_inspect_ingest_json(tmp_path, field_run):
    sim, _ = field_run
    made = run_json(
        "simulate", tmp_path / "sim", "--rows", "2", "--row-length", "15", "--columns", "512",
        "--layout", "compact", "--duration", "8", "-q",
    )  # fmt: skip
    assert made["clouds"] > 0 and made["log"].endswith("run.mcap")
    report = run_json("inspect", sim.log)
    assert {c["role"]: c["topic"] for c in report["selection"]}["cloud"] == "/ouster/points"
    one = run_json("ingest", sim.log, "--out", tmp_path / "run")
    assert one["counts"]["kept"] > 0 and one["run_dir"] == str(tmp_path / "run")
    each = run_json("ingest", sim.log, "--each", "--out", tmp_path / "runs")
    assert each["failed"] == 0 and each["runs"][0]["counts"] == one["counts"]


def test_label_train_score_export_json(tmp_path, field_run, small_trained):
    sim, run_dir = field_run
    dataset = run_json(
        "label", run_dir, "--field", sim.field, "--out", tmp_path / "ds", "--hough-size", "32"
    )
    assert dataset["samples"] > 0 and dataset["counts"]["train"]["normal"] > 0
    written = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert dataset["sight_transitions"] == written["sight_transitions"] > 0
    model = run_json("train", tmp_path / "ds", "--out", tmp_path / "m", "--quick", "--epochs", "1")
    assert model["method"] == "svdd" and model["epochs_run"] == 1
    # the rule scoring applies by default is named, with the score where its delta is 0.5
    written = json.loads((tmp_path / "m" / "model.json").read_text())["rule"]
    assert model["rule"]["kind"] == written["kind"] == "steady"
    centre = model["rule"]["steady_centre_score"]
    assert centre == pytest.approx(float(np.exp(written["steady"]["centre"])))
    model_dir = small_trained[1].out_dir
    scores = run_json("score", run_dir, "--model", model_dir)
    assert scores["frames"] > 0 and scores["out"] is None
    fleet = run_json("score", run_dir, tmp_path / "ds", "--model", tmp_path / "m")  # 32 x 32
    assert [i["summary"]["frames"] > 0 for i in fleet["inputs"]] == [True, True]
    exported = run_json("export-model", model_dir, "--out", tmp_path / "scorer.pt")
    assert exported["scorer"] == str(tmp_path / "scorer.pt")
    assert [w for w in exported["warnings"] if "follows the paper's rule" in w]
    review = run_json("export", run_dir, "-m", model_dir, "--out", tmp_path / "review.mcap")
    assert review["frames"] == scores["frames"]


def test_review_season_json(tmp_path, field_run, small_trained):
    sim, run_dir = field_run
    model_dir = small_trained[1].out_dir
    base = ["-m", model_dir, "-f", sim.field]
    review = run_json("review", run_dir, *base, "--out", tmp_path / "review", "--format", "csv")
    assert review["runs"] == [run_dir.name] and review["rows"]
    assert (tmp_path / "review" / "events.csv").is_file()
    season = run_json("season", run_dir, *base, "--out", tmp_path / "season")
    assert season["runs"] == [run_dir.name] and season["failed"] == []


def test_evaluate_fuse_json(tmp_path, field_run, small_trained):
    sim, run_dir = field_run
    model_dir = small_trained[1].out_dir
    base = [run_dir, "-m", model_dir, "-f", sim.field, "--row", "all-test"]
    review = run_json("evaluate", *base, "--out", tmp_path / "review")
    assert review["report"]["passes"] and review["html"].endswith("report.html")
    fusion = run_json("fuse", *base, "--out", tmp_path / "fusion")
    assert fusion["report"]["passes"]


def said(result) -> str:
    """What -v wrote on stderr, with the console's line wrapping undone."""
    return " ".join(result.stderr.split())


def test_verbose_says_what_label_score_and_evaluate_did(tmp_path, field_run, small_trained):
    sim, run_dir = field_run
    model_dir = small_trained[1].out_dir
    label = ["label", str(run_dir), "--field", str(sim.field), "--hough-size", "32"]
    result = runner.invoke(app, ["-v", *label, "--out", str(tmp_path / "ds"), "-q"])
    assert result.exit_code == 0, result.output
    assert "row roles (seed 0): " in said(result) and f"run {run_dir.name}: " in said(result)
    assert "DEBUG" not in result.stderr
    # -vv: each row's labels too, and ingest's mounts and clouds batch by batch.
    result = runner.invoke(app, ["-vv", *label, "--out", str(tmp_path / "ds2"), "-q"])
    assert f"run {run_dir.name}, row r01 (" in said(result), said(result)
    ingest = ["-vv", "ingest", str(sim.log), "--out", str(tmp_path / "r"), "-q"]
    result = runner.invoke(app, ingest)
    assert result.exit_code == 0, result.output
    assert "mounts: LiDAR" in said(result) and "clouds 0-" in said(result)
    score = ["score", str(run_dir), "-m", str(model_dir), "--out", str(tmp_path / "s.csv")]
    result = runner.invoke(app, ["-v", *score, "-q"])
    assert result.exit_code == 0, result.output
    assert f"model {model_dir}: svdd on 32 x 32 Hough images" in said(result)
    assert "frames scored, delta >= 0.5 on" in said(result) and "(csv)" in said(result)
    evaluate = ["evaluate", str(run_dir), "-m", str(model_dir), "-f", str(sim.field)]
    result = runner.invoke(
        app, ["-v", *evaluate, "--row", "all-test", "--out", str(tmp_path / "e")]
    )
    assert result.exit_code == 0, result.output
    assert "passes over 4 rows of" in said(result)


def test_piped_tables_keep_their_cells(field_run):
    sim, _ = field_run
    result = runner.invoke(app, ["inspect", str(sim.log)])  # stdout is not a terminal here
    assert result.exit_code == 0, result.output
    assert "sensor_msgs/msg/PointCloud2" in result.stdout and "…" not in result.stdout


@pytest.mark.parametrize("name", ["scores.csv", "scores.parquet"])
def test_score_writes_the_format_its_extension_names(tmp_path, field_run, small_trained, name):
    _, run_dir = field_run
    out = tmp_path / name
    result = runner.invoke(
        app,
        ["score", str(run_dir), "--model", str(small_trained[1].out_dir), "--out", str(out), "-q"],
    )
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out) if name.endswith(".csv") else pd.read_parquet(out)
    assert {"score", "s", "delta"} <= set(table.columns) and len(table) > 0


def test_score_refuses_another_extension(tmp_path, field_run, small_trained):
    _, run_dir = field_run
    out = tmp_path / "scores.txt"
    result = runner.invoke(
        app,
        ["score", str(run_dir), "--model", str(small_trained[1].out_dir), "--out", str(out), "-q"],
    )
    assert result.exit_code == 1
    assert result.output.strip() == f"error: --out {out}: expected a .parquet or .csv file name"
    assert list(tmp_path.iterdir()) == []


def test_verbose_and_log_file(tmp_path, field_run):
    sim, _ = field_run
    log_file = tmp_path / "agrilog.log"
    args = ["-v", "--log-file", str(log_file), "ingest", str(sim.log), "--out", str(tmp_path / "r")]
    result = runner.invoke(app, [*args, "-q"])
    assert result.exit_code == 0, result.output
    assert "cloud topic: /ouster/points" in result.stderr and "clouds kept" in result.stderr
    text = log_file.read_text()
    assert "agrilog.runs.ingest: cloud topic: /ouster/points" in text and "ingest" in text
    result = runner.invoke(
        app,
        [
            "--log-file",
            str(log_file),
            "ingest",
            str(tmp_path / "none.mcap"),
            "-o",
            str(tmp_path / "x"),
        ],
    )
    assert result.exit_code == 1
    assert "ERROR" in log_file.read_text().splitlines()[-1]


def test_json_warnings_are_said_on_stderr_too(tmp_path, field_run, small_trained):
    # With --json the warnings went only into the object, though the README says stderr.
    sim, run_dir = field_run
    args = [run_dir, "-m", small_trained[1].out_dir, "-f", sim.field, "--row", "r01"]
    result = runner.invoke(app, ["evaluate", *map(str, args), "--out", str(tmp_path / "e")])
    plain = said(result)
    result = runner.invoke(
        app, ["evaluate", *map(str, args), "--out", str(tmp_path / "j"), "--json"]
    )
    assert result.exit_code == 0, result.output
    warnings = json.loads(result.stdout)["report"]["warnings"]
    assert warnings and all(" ".join(w.split()) in said(result) for w in warnings)
    assert said(result).count("warning:") == plain.count("warning:")


@pytest.mark.parametrize("command", ["review", "season"])
def test_review_season_json_keep_their_warnings(tmp_path, field_run, small_trained, command):
    # review and season --json left their warnings out of the object, so they were said
    # nowhere: the model trained on this run's rows was reviewed without a word (here, rows a
    # field file edited to all-test presents as held out).
    sim, run_dir = field_run
    geojson = json.loads(sim.field.read_text())
    for feature in geojson["features"]:
        feature["properties"]["role"] = "test"
    edited = tmp_path / "all-test.geojson"
    edited.write_text(json.dumps(geojson))
    args = [str(run_dir), "-m", str(small_trained[1].out_dir), "-f", str(edited)]
    plain = runner.invoke(app, [command, *args, "--out", str(tmp_path / "plain")])
    assert plain.exit_code == 0, plain.output
    assert "trained or validated on these very frames" in said(plain)
    document = run_json(command, *args, "--out", tmp_path / "json")
    assert [w for w in document["warnings"] if "trained or validated on these very" in w]
    result = runner.invoke(app, [command, *args, "--out", str(tmp_path / "j2"), "--json"])
    assert said(result).count("warning:") == said(plain).count("warning:")
