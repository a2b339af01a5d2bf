import json
import subprocess
import sys

from typer.testing import CliRunner

from agrilog import __version__
from agrilog.cli.main import app
from agrilog.datasets.dataset import load_dataset

runner = CliRunner()


def test_python_m_agrilog_help():
    out = subprocess.run(
        [sys.executable, "-m", "agrilog", "--help"], capture_output=True, text=True, check=True
    )
    for command in ("simulate", "inspect", "ingest", "demo"):
        assert command in out.stdout


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"agrilog {__version__}"


def test_simulate_inspect_ingest_from_the_cli(tmp_path):
    sim = tmp_path / "sim"
    result = runner.invoke(
        app,
        [
            "simulate",
            str(sim),
            "--rows",
            "2",
            "--row-length",
            "15",
            "--columns",
            "512",
            "--layout",
            "compact",
            "--format",
            "ros1",
            "--duration",
            "20",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.output
    assert (
        (sim / "run.bag").exists()
        and (sim / "field.geojson").exists()
        and (sim / "truth.parquet").exists()
    )

    result = runner.invoke(app, ["inspect", str(sim / "run.bag"), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    picks = {c["role"]: c["topic"] for c in report["selection"]}
    assert picks == {
        "cloud": "/ouster/points",
        "fix": "/gnss/fix",
        "heading": "/gnss/heading",
        "flag": "/localization/in_row",
        "tf": "/tf_static",
    }
    counts = {t["topic"]: t["count"] for t in report["topics"]}
    clouds = counts["/ouster/points"]
    assert 190 <= clouds <= 200 and abs(report["topics"][0]["rate_hz"] - 10) < 0.5

    result = runner.invoke(
        app, ["ingest", str(sim / "run.bag"), "--out", str(tmp_path / "run"), "-q"]
    )
    assert result.exit_code == 0, result.output
    assert "kept" in result.output and str(clouds) in result.output


def test_bad_simulate_option_is_one_line(tmp_path):
    result = runner.invoke(app, ["simulate", str(tmp_path / "s"), "--vineyard", "meadow"])
    assert result.exit_code == 2  # click's usage error, with the values it takes
    words = " ".join(result.output.replace("│", " ").split())
    assert "--vineyard': 'meadow' is not one of 'narrow', 'wide', 'orchard'" in words
    assert "Traceback" not in result.output and not (tmp_path / "s").exists()


def test_demo_reduced(tmp_path):
    result = runner.invoke(
        app,
        [
            "demo",
            "--out",
            str(tmp_path / "demo"),
            "--rows",
            "3",
            "--row-length",
            "15",
            "--columns",
            "512",
            "--epochs",
            "4",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "demo" / "run-narrow" / "run.json").exists()
    assert (tmp_path / "demo" / "run-wide" / "run.json").exists()
    dataset = json.loads((tmp_path / "demo" / "dataset" / "dataset.json").read_text())
    assert dataset["counts"]["train"]["normal"] > 0 and len(dataset["rows"]) == 6
    model = json.loads((tmp_path / "demo" / "model" / "model.json").read_text())
    assert model["validation"]["auc"] > 0.8 and model["config"]["epochs"] == 4
    demo = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert demo["config"]["rows"] == 3 and demo["config"]["columns"] == 512  # what it ran with
    for kind in ("narrow", "wide"):
        report = json.loads((tmp_path / "demo" / f"report-{kind}" / "report.json").read_text())
        assert report["passes"] and report["passes"][0]["row"] == "r03"
        assert f"report-{kind}" in result.output
        fusion = json.loads((tmp_path / "demo" / f"fusion-{kind}" / "report.json").read_text())
        assert fusion["passes"][0]["row"] == "r03" and "truth" in fusion["inputs"]
        assert f"fusion-{kind}" in result.output
        review = json.loads((tmp_path / "demo" / f"review-{kind}" / "report.json").read_text())
        assert [r["row"] for r in review["rows"]] == ["r01", "r02", "r03"]
        assert f"review-{kind}" in result.output


def test_train_score_export_from_the_cli(tmp_path, small_dataset):
    model = tmp_path / "model"
    result = runner.invoke(
        app, ["train", str(small_dataset), "--out", str(model), "--quick", "--epochs", "2", "-q"]
    )
    assert result.exit_code == 0, result.output
    assert "validation ROC-AUC" in result.output
    manifest = json.loads((model / "model.json").read_text())
    assert manifest["config"]["epochs"] == 2 and manifest["config"]["lr"] == 1e-4
    history = (model / "history.csv").read_text().splitlines()
    assert history[0] == "epoch,loss,val_auc,seconds" and len(history) == 3
    scores = tmp_path / "scores.parquet"
    result = runner.invoke(
        app, ["score", str(small_dataset), "--model", str(model), "--out", str(scores), "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    import pandas as pd

    assert summary["frames"] == len(load_dataset(small_dataset).samples)
    # A dataset's delta is the network's alone where the model also checks sensor health.
    has_health = manifest.get("health") is not None
    said = [w for w in summary["warnings"] if "carry no sensor health" in w]
    assert len(said) == int(has_health), (has_health, summary["warnings"])

    table = pd.read_parquet(scores)
    assert {"score", "s", "delta", "label"} <= set(table.columns)
    assert table["score"].nunique() > 10
    result = runner.invoke(app, ["export-model", str(model), "--format", "torchscript"])
    assert result.exit_code == 0 and (model / "scorer.pt").is_file()
    again = runner.invoke(app, ["export-model", str(model), "--format", "torchscript"])
    assert again.exit_code == 1 and "--force" in again.output, again.output  # as any output
    forced = runner.invoke(app, ["export-model", str(model), "--format", "torchscript", "--force"])
    assert forced.exit_code == 0, forced.output
    # The model's default is the steady rule; the graph's delta is the paper's: said.
    assert "the exported delta follows the paper's rule, not the steady rule" in result.stderr


def test_an_error_is_one_line_from_the_real_command(tmp_path):
    """The installed command, not CliRunner: the error line is printed once, never twice."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "agrilog", "ingest", str(tmp_path / "missing.mcap"), "--out",
         str(tmp_path / "run")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 1
    assert lines == [f"error: {tmp_path / 'missing.mcap'}: no such file or directory"]


def test_label_says_how_many_frames_the_sight_share_made_transition(tmp_path, field_run):
    sim, run_dir = field_run
    base = ["label", str(run_dir), "--field", str(sim.field), "--hough-size", "32", "-q"]
    result = runner.invoke(app, [*base, "--out", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    count = json.loads((tmp_path / "ds" / "dataset.json").read_text())["sight_transitions"]
    words = " ".join(result.output.split())
    assert count > 0
    assert (
        f"row ends: {count} frames past a row end still see the rows (--sight-share 0.5)" in words
    )
    paper = runner.invoke(app, [*base, "--sight-share", "0", "--out", str(tmp_path / "paper")])
    assert paper.exit_code == 0, paper.output
    assert "row ends:" not in paper.output
    assert json.loads((tmp_path / "paper" / "dataset.json").read_text())["sight_transitions"] == 0
