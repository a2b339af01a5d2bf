"""The CLI starts fast, loads only what a command uses, and its help shows what the source says."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from typing import get_args

import pytest
import typer
from typer.testing import CliRunner

import agrilog
from agrilog.cli import choices
from agrilog.cli.conventions import type_label
from agrilog.cli.main import COMMANDS, app

runner = CliRunner()
NAMES = [name for name, _, _ in COMMANDS]
HEAVY = ("torch", "numba", "pandas", "pyarrow", "sklearn", "matplotlib", "scipy", "numpy")

# Runs the console script's code in a fresh interpreter, then names the heavy packages loaded.
PROBE = f"""
import runpy, sys, json
sys.argv = ["agrilog", *sys.argv[1:]]
try:
    runpy.run_module("agrilog", run_name="__main__")
except SystemExit:
    pass
loaded = {{m.split(".")[0] for m in sys.modules}}
print(json.dumps(sorted(loaded & set({HEAVY!r}))), file=sys.stderr)
print(json.dumps(sorted(loaded & {{"typer", "rich", "click"}})), file=sys.stderr)
"""


def loaded_by(*args: str) -> list[str]:
    """Heavy packages imported by `agrilog ARGS` in a subprocess."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *args], capture_output=True, text=True, check=True
    )
    return json.loads(done.stderr.strip().splitlines()[-2])


def test_version_is_answered_before_typer_and_rich_load():
    done = subprocess.run(
        [sys.executable, "-c", PROBE, "--version"], capture_output=True, text=True, check=True
    )
    assert done.stdout.strip() == f"agrilog {agrilog.__version__}"
    assert json.loads(done.stderr.strip().splitlines()[-1]) == []
    assert runner.invoke(app, ["--version"]).stdout == done.stdout  # the Typer app says the same


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["-h"]])
def test_root_help_and_version_load_no_library(args):
    assert loaded_by(*args) == []


@pytest.mark.parametrize("name", NAMES)
def test_command_help_loads_no_heavy_library(name):
    assert loaded_by(name, "--help") == []


def test_inspect_ingest_label_never_load_torch(tmp_path, field_run):
    sim, run_dir = field_run
    assert "torch" not in loaded_by("inspect", str(sim.log))
    assert "torch" not in loaded_by("ingest", str(sim.log), "--out", str(tmp_path / "r"), "-q")
    out = tmp_path / "ds"
    label = ("label", str(run_dir), "-f", str(sim.field), "-o", str(out), "--hough-size", "32")
    assert "torch" not in loaded_by(*label)
    assert (tmp_path / "r" / "run.json").exists() and (out / "dataset.json").exists()


def test_cheap_copies_equal_the_library():
    """The CLI spells choices and defaults out to stay cheap; they must equal the library's."""
    from agrilog.datasets.dataset import FORMATS
    from agrilog.hough.transform import SCALINGS, HoughParams
    from agrilog.labels.label import LabelConfig
    from agrilog.logs.layouts import LAYOUT_NAMES
    from agrilog.logs.writer import LOG_FORMATS
    from agrilog.model.export import EXPORT_FORMATS
    from agrilog.model.network import HEADS
    from agrilog.model.steady import RULE_KINDS
    from agrilog.model.store import METHODS
    from agrilog.model.train import QUICK, TrainConfig
    from agrilog.navigation.fusion import FUSIONS
    from agrilog.navigation.replay import DEFAULT_FUSION
    from agrilog.simulation.conditions import CONDITION_ROWS
    from agrilog.simulation.gnss import GNSS_DRIVERS
    from agrilog.simulation.profiles import SENSORS
    from agrilog.simulation.scene import VINEYARD_KINDS
    from agrilog.simulation.simulate import CHAMPAGNE

    assert asdict(TrainConfig()) == choices.TRAIN_DEFAULTS
    assert asdict(LabelConfig()) == choices.LABEL_DEFAULTS
    hough = HoughParams()
    assert hough.n_rho == hough.n_theta == choices.HOUGH_DEFAULTS["size"]
    assert hough.x_range == (0.0, choices.HOUGH_DEFAULTS["roi_ahead_m"])
    assert hough.y_half_width == choices.HOUGH_DEFAULTS["roi_half_width_m"]
    assert hough.scaling == choices.HOUGH_DEFAULTS["scaling"]
    assert choices.QUICK == QUICK and choices.CHAMPAGNE == CHAMPAGNE
    assert get_args(choices.LogFormat) == LOG_FORMATS
    assert get_args(choices.Method) == METHODS and get_args(choices.Head) == HEADS
    assert get_args(choices.Scaling) == SCALINGS and get_args(choices.DatasetFormat) == FORMATS
    assert set(get_args(choices.ExportFormat)) == set(EXPORT_FORMATS)
    assert get_args(choices.Fusion) == FUSIONS and choices.DEFAULT_FUSION == DEFAULT_FUSION
    assert get_args(choices.Sensor) == SENSORS and get_args(choices.Layout) == LAYOUT_NAMES
    assert get_args(choices.RuleKind) == RULE_KINDS
    assert get_args(choices.ConditionRows) == CONDITION_ROWS
    assert get_args(choices.GnssDriver) == GNSS_DRIVERS
    assert get_args(choices.Vineyard) == VINEYARD_KINDS


def help_words(*args: str) -> str:
    """The help screen as one line of words, without the panels' borders."""
    result = runner.invoke(app, [*args, "-h"])
    assert result.exit_code == 0, result.output
    return " ".join(result.output.replace("│", " ").split())


def test_brackets_in_help_are_shown():
    assert "Training epochs [paper: 100]." in help_words("train")
    assert "Adam learning rate [paper: 1e-5]." in help_words("train")
    assert "needs agrilog[distributed] and paths" in help_words("ingest")


@pytest.mark.parametrize("name", NAMES)
def test_help_has_conventional_metavars_and_an_example(name):
    words = help_words(name)
    for typer_style in ("<bool>", "<str>", "<path>", "<int>", "<float>", "<list"):
        assert typer_style not in words
    assert f"Example: agrilog {name}" in words


def metavars(name: str) -> dict[str, str | None]:
    """Each option of a command (by its long name) and the metavar its help shows."""
    command = typer.main.get_command(app).commands[name]
    return {p.opts[0]: type_label(p) for p in command.params if p.opts[0].startswith("--")}


def test_choices_list_their_values():
    assert metavars("train")["--method"] == "[svdd|ocsvm|iforest]"
    simulate = metavars("simulate")
    assert simulate["--vineyard"] == "[narrow|wide|orchard]"
    assert simulate["--format"] == "[mcap|mcap-ros1|ros1|rosbag2]"
    assert metavars("label")["--format"] == "[parquet|npz]"
    assert metavars("export-model")["--format"] == "[torchscript|onnx]"
    assert metavars("ingest")["--force"] is None  # a flag takes no value
    assert "--vineyard [narrow|wide|orchard]" in help_words("simulate")
    assert "Usage: agrilog ingest [OPTIONS] LOG..." in help_words("ingest")
    assert "--out -o PATH" in help_words("ingest") and "--rows N" in help_words("simulate")


def test_root_help_offers_completion_and_verbosity():
    words = help_words()
    assert "--install-completion" in words and "--verbose -v" in words and "--log-file" in words
