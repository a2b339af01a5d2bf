"""Options shared by several commands are declared once, checked at parsing, and decided once."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.errors import ConfigError
from agrilog.fleet import in_fleet

runner = CliRunner()
CLI = Path(__file__).resolve().parents[1] / "cli"
SHARED = ('"--force"', '"--quiet"', '"--workers"', '"--shift"', '"--allow-label-mismatch"')


@pytest.mark.parametrize(
    "args",
    [
        ["ingest", "x.mcap", "-o", "r"],
        ["ingest", "x.mcap", "--each", "-o", "r"],
        ["label", "r", "-f", "f.geojson", "-o", "d"],
        ["score", "r", "-m", "m"],
        ["season", "r", "-m", "m", "-f", "f.geojson", "-o", "s"],
    ],
)
def test_workers_below_one_is_a_usage_error(args):
    result = runner.invoke(app, [*args, "--workers", "0"])
    assert result.exit_code == 2, result.output
    assert "--workers" in result.output


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["train", "d", "-o", "m", "--lr", "nan"], "--lr"),
        (["ingest", "x.mcap", "-o", "r", "--max-pose-gap", "inf"], "--max-pose-gap"),
        (["evaluate", "r", "-m", "m", "-f", "f", "--row", "r1", "-o", "e", "--smooth", "nan"],
         "--smooth"),
        (["fuse", "r", "-m", "m", "-f", "f", "-o", "u", "--smooth", "-inf"], "--smooth"),
        (["simulate", "s", "--row-length", "nan"], "--row-length 'nan'"),
        (["ingest", "x.mcap", "-o", "r", "--lidar-mount", "0,0,inf,0"], "--lidar-mount '0,0,inf,0'"),
    ],
)  # fmt: skip
def test_a_value_that_is_not_finite_is_a_usage_error(args, option):
    # A range check in the library lets nan through (every comparison with it is false), and
    # inf means nothing in any option: both are refused while parsing, before anything is read
    # or written (by an option's own range where it declares one).
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and option in result.output, result.output
    said = " ".join(result.output.split())
    assert "finite" in said and "greater than" not in said, said
    assert "Traceback" not in result.output


@pytest.mark.parametrize("length", ["-3", "-60-100"])
def test_a_negative_row_length_is_named_negative(length):
    # '-3' was told "expected a finite length": -3 is finite; it is negative.
    result = runner.invoke(app, ["simulate", "s", "--row-length", length])
    assert result.exit_code == 2, result.output
    said = " ".join(result.output.split())
    assert f"--row-length '{length}': a length is positive (m)" in said, said


def test_one_place_decides_serial_or_fleet():
    assert not in_fleet(1, None)
    assert in_fleet(2, None) and in_fleet(1, "tcp://host:8786") and in_fleet(1, None, many=True)
    with pytest.raises(ConfigError, match="--workers 0"):
        in_fleet(0, None, many=True)


def test_shared_options_are_declared_only_in_options():
    """A command module names the alias; only cli/options.py spells the shared options."""
    for path in sorted(CLI.glob("*.py")):
        if path.name in ("options.py", "_common.py"):
            continue
        text = path.read_text()
        for flag in SHARED:
            assert f"typer.Option({flag}" not in text, f"{path.name} declares {flag} itself"


@pytest.mark.parametrize("command", ["evaluate", "fuse", "export", "review", "season"])
def test_every_review_takes_the_models_shift_by_default(command):
    words = " ".join(runner.invoke(app, [command, "-h"]).output.replace("│", " ").split())
    assert "Default: the shift the model's dataset was labelled with" in words, words
    assert "--allow-label-mismatch" in words


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["--rows", "100000"], "--rows: 100000: expected 1 to 200 rows"),
        (["--row-length", "1e9"], "to 5000 m long"),
        (["--gnss-rate", "50"], "--gnss-rate: 50.0: expected 1 to 20 Hz"),
        (["--slope", "90"], "--slope: 90.0: expected -20 to 20 degrees"),
    ],
)
def test_a_simulation_too_large_to_hold_is_refused_before_it_starts(tmp_path, args, said):
    # 100 000 rows of 1e9 m grew to 22 GB before the kernel killed it.
    result = runner.invoke(app, ["simulate", str(tmp_path / "sim"), *args])
    assert result.exit_code == 2 and said in result.output, result.output  # a usage error
    assert not (tmp_path / "sim").exists()


@pytest.mark.parametrize(
    "command", [["ingest", "{name}", "-o", "r"], ["label", "r", "-f", "f", "-o", "{name}"]]
)
def test_a_path_that_is_not_utf8_is_a_usage_error(command):
    # A byte the shell passed through (Latin-1 "ü") arrives as a lone surrogate.
    name = "r" + b"\xfc".decode("utf-8", "surrogateescape") + "n.mcap"
    result = runner.invoke(app, [a.format(name=name) for a in command])
    assert result.exit_code == 2 and "is not valid UTF-8" in result.output, result.output
    assert "r\\xfcn.mcap is not" in result.output  # the byte, as `ls -b` shows it


def test_a_log_found_in_a_folder_whose_name_is_not_utf8_is_named(tmp_path, sim_mcap):
    folder = tmp_path / "logs"
    folder.mkdir()
    (folder / os.fsdecode(b"r\xfcn.mcap")).symlink_to(sim_mcap.log)
    for each in ([], ["--each"]):
        result = runner.invoke(app, ["ingest", str(folder), "--out", str(tmp_path / "r"), *each])
        assert result.exit_code == 1, result.output
        assert "r\\xfcn.mcap: the name is not valid UTF-8; rename it to UTF-8" in result.output
        assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["ingest", "x.mcap", "-o", "r", "--bogus"], "--bogus"),  # the command's own parsing
        (["ingest", "x.mcap"], "--out"),  # a required option left out
        (["train", "d", "-o", "m", "--lr", "0"], "--lr"),  # a value out of its range
        (["bogus"], "bogus"),  # the root's: no such command
        (["--bogus", "ingest"], "--bogus"),  # the root's own options
    ],
)
def test_a_usage_error_is_one_line_that_names_it(args, named):
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert named in lines[0] and "-h'" in lines[0], lines


def test_a_bare_command_still_shows_its_help():
    result = runner.invoke(app, [])
    assert "Usage: agrilog" in result.output and "error:" not in result.output
