"""The CLI starts fast, loads only what a command uses, and its help shows what the source says."""

from __future__ import annotations

import inspect
import json
import os
import shlex
import subprocess
import sys
from dataclasses import asdict
from typing import get_args

import click
import pytest
import typer
from typer.testing import CliRunner

import agrilog
from agrilog.cli import choices
from agrilog.cli.conventions import type_label
from agrilog.cli.main import COMMANDS, app

runner = CliRunner()
NAMES = [entry.name for entry in COMMANDS]
HEAVY = ("torch", "numba", "pandas", "pyarrow", "sklearn", "matplotlib", "scipy", "numpy")
COMMAND_MODULES = sorted({entry.target.partition(":")[0] for entry in COMMANDS})

# Runs the console script's code in a fresh interpreter, then says on stderr (last line, JSON)
# which heavy packages, which of typer / rich / click and which command modules were loaded.
PROBE = f"""
import runpy, sys, json
sys.argv = ["agrilog", *sys.argv[1:]]
code = 0
try:
    runpy.run_module("agrilog", run_name="__main__")
except SystemExit as stop:
    code = stop.code
loaded = {{m.split(".")[0] for m in sys.modules}}
print(json.dumps({{
    "exit": code,
    "heavy": sorted(loaded & set({HEAVY!r})),
    "ui": sorted(loaded & {{"typer", "rich", "click"}}),
    "commands": sorted(set(sys.modules) & set({COMMAND_MODULES!r})),
}}), file=sys.stderr)
"""


def probe(*args: str, env: dict[str, str] | None = None) -> tuple[str, dict[str, list[str]]]:
    """stdout of `agrilog ARGS` in a subprocess, and what it loaded."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE, *args],
        capture_output=True,
        text=True,
        check=True,
        env=None if env is None else {**os.environ, **env},
    )
    *said, report = done.stderr.strip().splitlines()
    return done.stdout, {**json.loads(report), "said": said}


def loaded_by(*args: str) -> list[str]:
    """Heavy packages imported by `agrilog ARGS` in a subprocess."""
    return probe(*args)[1]["heavy"]


def test_version_is_answered_before_typer_and_rich_load():
    stdout, loaded = probe("--version")
    assert stdout.strip() == f"agrilog {agrilog.__version__}"
    assert loaded["ui"] == []
    assert runner.invoke(app, ["--version"]).stdout == stdout  # the Typer app says the same


@pytest.mark.parametrize("args", [["--help"], ["-h"], []])
def test_root_help_imports_no_command_module(args):
    stdout, loaded = probe(*args)
    assert "ingest" in stdout and "Simulate a vineyard run" in stdout
    assert loaded["commands"] == [], "the root help lists the commands from COMMANDS alone"


def test_a_command_imports_its_own_module_alone():
    stdout, loaded = probe("ingest", "--help")
    assert "Usage: agrilog ingest [OPTIONS] LOG..." in stdout
    assert loaded["commands"] == ["agrilog.cli.logs"]
    assert probe("train", "--help")[1]["commands"] == ["agrilog.cli.model"]


def test_command_names_complete_without_importing_them():
    env = {"_AGRILOG_COMPLETE": "complete_bash", "COMP_WORDS": "agrilog e", "COMP_CWORD": "1"}
    stdout, loaded = probe(env=env)
    assert stdout.split() == ["export-model", "evaluate", "export"]
    assert loaded["commands"] == []
    env = {**env, "COMP_WORDS": "agrilog ingest --cl", "COMP_CWORD": "2"}
    assert probe(env=env)[0].split() == ["--cloud-topic"]  # a command's own options complete


def test_show_completion_names_the_command():
    # Typer takes the shell from the process's parents (shellingham), so the probe gets a bash
    # parent whatever started pytest; `; exit` keeps bash from exec-ing the probe in its place.
    script = f"{shlex.quote(sys.executable)} -c {shlex.quote(PROBE)} --show-completion; exit $?"
    done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, check=True)
    assert "_AGRILOG_COMPLETE=complete_bash" in done.stdout and "complete" in done.stdout
    assert json.loads(done.stderr.strip().splitlines()[-1])["commands"] == []


def test_the_table_says_what_the_commands_say():
    """The listing's summary is the docstring's first paragraph; each name appears once."""
    assert len(set(NAMES)) == len(NAMES)
    group = typer.main.get_command(app)
    with click.Context(group) as ctx:
        for entry in COMMANDS:
            command = group.get_command(ctx, entry.name)
            assert command.name == entry.name
            assert inspect.getdoc(entry.function()).split("\n\n")[0] == entry.summary
            assert command.help.split("\n\n")[0] == group.commands[entry.name].help
            assert command.params, f"{entry.name} is built, not its stand-in"


def test_unknown_command_is_one_usage_error():
    result = runner.invoke(app, ["evalute", "run"])
    assert result.exit_code == 2
    assert "No such command 'evalute'. Did you mean 'evaluate'?" in result.output


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["-h"]])
def test_root_help_and_version_load_no_library(args):
    assert loaded_by(*args) == []


@pytest.mark.parametrize("name", NAMES)
def test_command_help_loads_no_heavy_library(name):
    assert loaded_by(name, "--help") == []


def test_inspect_ingest_label_never_load_torch(tmp_path, sim_mcap):
    sim, run_dir = sim_mcap, tmp_path / "r"
    assert "torch" not in loaded_by("inspect", str(sim.log))
    assert "torch" not in loaded_by("ingest", str(sim.log), "--out", str(run_dir), "-q")
    out = tmp_path / "ds"
    label = ("label", str(run_dir), "-f", str(sim.field), "-o", str(out), "--hough-size", "32")
    assert "torch" not in loaded_by(*label)
    assert (tmp_path / "r" / "run.json").exists() and (out / "dataset.json").exists()


@pytest.mark.parametrize("command", ["evaluate", "fuse", "review", "season", "calibrate"])
def test_an_existing_output_is_refused_before_torch_loads(tmp_path, command, small_trained):
    model = str(small_trained[1].out_dir)
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("an earlier output")  # an empty folder would be no output
    inputs = [model, str(tmp_path / "r")] if command == "calibrate" else [
        str(tmp_path / "r"), "--model", model
    ]  # fmt: skip
    rows = ["--row", "r1"] if command == "evaluate" else []
    _, loaded = probe(command, *inputs, "--field", "f.geojson", *rows, "--out", str(taken))
    assert loaded["exit"] == 1 and "torch" not in loaded["heavy"]
    assert loaded["said"] == [f"error: {taken}: output exists already; pass --force to replace it"]
    assert [p.name for p in taken.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize(
    "args",
    [
        ["train", "{run}", "--out", "{tmp}/m"],
        ["score", "{run}", "--model", "{run}", "--out", "{tmp}/s.parquet"],
        ["evaluate", "{run}", "-m", "{run}", "-f", "f.geojson", "--row", "r1", "--out", "{tmp}/e"],
        ["review", "{run}", "-m", "{tmp}/m", "-m", "{run}", "-f", "f.geojson", "--out", "{tmp}/v"],
        ["calibrate", "{run}", "{run}", "-f", "f.geojson", "--out", "{tmp}/c"],
        ["export-model", "{run}"],
    ],
    ids=lambda args: args[0],
)
def test_an_input_of_the_wrong_kind_is_refused_before_torch_loads(tmp_path, args, field_run):
    """A run given as the model (or the dataset) is named for what it is, in well under 1 s."""
    run = field_run[1]
    (tmp_path / "m").mkdir()
    _, loaded = probe(*(a.format(run=run, tmp=tmp_path) for a in args))
    assert loaded["exit"] == 1 and "torch" not in loaded["heavy"]
    wanted, command = ("dataset", "label") if args[0] == "train" else ("model", "train")
    where = tmp_path / "m" if args[0] == "review" else run
    held = "" if args[0] == "review" else "; it is a run directory"
    assert loaded["said"] == [
        f"error: {where}: not a {wanted} directory (no {wanted}.json{held}); "
        f"run `agrilog {command}` first"
    ]


def _network_takes(size: int) -> bool:
    from agrilog.errors import ConfigError
    from agrilog.model.network import channel_plan

    try:
        return bool(channel_plan(size))
    except ConfigError:
        return False


def test_cheap_copies_equal_the_library():
    """The CLI spells choices and defaults out to stay cheap; they must equal the library's."""
    from agrilog.datasets.dataset import FORMATS
    from agrilog.hough.transform import SCALINGS, HoughParams
    from agrilog.labels.config import LabelConfig
    from agrilog.logs.layouts import LAYOUT_NAMES
    from agrilog.logs.writer import LOG_FORMATS
    from agrilog.model.export import EXPORT_FORMATS
    from agrilog.model.network import HEADS
    from agrilog.model.steady import RULE_KINDS
    from agrilog.model.store import METHODS
    from agrilog.model.train import QUICK, TrainConfig
    from agrilog.navigation.fusion import FUSIONS
    from agrilog.navigation.replay import DEFAULT_FUSION
    from agrilog.runs.config import IngestConfig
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
    assert tuple(n for n in range(8, 513) if _network_takes(n)) == choices.NETWORK_SIZES
    assert choices.QUICK == QUICK and choices.CHAMPAGNE == CHAMPAGNE
    assert IngestConfig().lane_half_width_m == choices.LANE_HALF_WIDTH_M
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
    assert "Adam learning rate, > 0 [paper: 1e-5]." in help_words("train")
    assert "needs agrilog[distributed] and paths" in help_words("ingest")


@pytest.mark.parametrize("name", NAMES)
def test_help_has_conventional_metavars_and_an_example(name):
    words = help_words(name)
    for typer_style in ("<bool>", "<str>", "<path>", "<int>", "<float>", "<list"):
        assert typer_style not in words
    assert f"Example: agrilog {name}" in words


def metavars(name: str) -> dict[str, str | None]:
    """Each option of a command (by its long name) and the metavar its help shows."""
    group = typer.main.get_command(app)
    with click.Context(group) as ctx:
        command = group.get_command(ctx, name)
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
