"""Options shared by several commands are declared once, checked at parsing, and decided once."""

from __future__ import annotations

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
