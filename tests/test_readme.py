"""The README is a test: its shell blocks run in order, and so does every example.

Every fenced bash (or sh, shell) block of README.md runs, line by line, in one temporary
directory with this environment's `agrilog` and `python` first on PATH, unless the line right
above the block is the marker `*Not run by the README test: <reason>.*` (see
docs/architecture.md). A plain `agrilog ...` line (no pipe, redirect, variable or unquoted glob)
runs in this process through the Typer app the console script calls, so the tour does not pay
torch's import once per command; every other line runs in bash, and `tests/test_cli_startup.py`
starts the real console script. Each command must exit 0 without a traceback, and write what
it says:

- the `out` parameter of an `agrilog` command (`--out X`, or simulate's `OUT`), read with the
  command's own parser, so any command added to the README later is checked the same way;
- every file the prose names under such an output: `` `review/report.html` ``, and in a bullet
  `` - `run/` holds `run.json`, `frames.parquet` ... `` each file the bullet names.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import click
import pytest
import typer
from typer.testing import CliRunner

from agrilog.cli.main import app

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
EXAMPLES = sorted((REPO / "examples").glob("*.py"))
SHELLS = ("bash", "sh", "shell")
MARKER = re.compile(r"^\*Not run by the README test: (?P<reason>\S.*)\*$")
FENCE = re.compile(r"^```(?P<info>[\w-]*)\s*$")
PATH_TOKEN = re.compile(r"^[\w.-]+(?:/[\w.-]+)*/?$")  # a relative path: no globs, no <name>
HOLDS = re.compile(r"^- `(?P<dir>[\w.-]+)/` holds ")
COMMAND_TIMEOUT_S = 1800  # generous: a shared, loaded CI machine runs ten times slower
SHELL_ONLY = re.compile(r"[|&;<>$`*?(){}]")  # what only bash can carry out


@dataclass(frozen=True)
class Block:
    """A fenced shell block of the README: where it starts, its commands, why it is skipped."""

    line: int
    commands: tuple[str, ...]
    skip_reason: str | None


def shell_blocks(text: str) -> list[Block]:
    """The README's shell blocks in order, each with its marker's reason if it has one."""
    lines = text.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        fence = FENCE.match(lines[i])
        if not fence:
            i += 1
            continue
        start, body = i, []
        i += 1
        while i < len(lines) and not lines[i].startswith("```"):
            body.append(lines[i])
            i += 1
        i += 1
        if fence["info"] not in SHELLS:
            continue
        above = next((s.strip() for s in reversed(lines[:start]) if s.strip()), "")
        marker = MARKER.match(above)
        blocks.append(
            Block(start + 1, tuple(commands_of(body)), marker["reason"] if marker else None)
        )
    return blocks


def commands_of(body: list[str]) -> list[str]:
    """One command per line (joining `\\` continuations), blank and comment lines left out."""
    commands, pending = [], ""
    for raw in body:
        pending += raw.rstrip()
        if pending.endswith("\\"):
            pending = pending[:-1] + " "
            continue
        if pending.strip() and not pending.lstrip().startswith("#"):
            commands.append(pending.strip())
        pending = ""
    return commands


def marker_lines(text: str) -> list[int]:
    return [n for n, line in enumerate(text.splitlines(), 1) if MARKER.match(line.strip())]


def declared_output(command: str) -> str | None:
    """The `out` parameter of an agrilog command, as its own Typer/click parser reads it."""
    args = shlex.split(command, comments=True)
    if len(args) < 2 or Path(args[0]).name != "agrilog":
        return None
    group = typer.main.get_command(app)
    with click.Context(group) as parent:
        sub = group.get_command(parent, args[1])
        if sub is None:
            return None
        ctx = sub.make_context(args[1], args[2:], parent=parent, resilient_parsing=True)
    out = ctx.params.get("out")
    return None if out is None else str(out)


def named_files(text: str) -> list[tuple[str, str]]:
    """(output, path) for every file the README's prose says an output holds."""
    named, prose, holder = [], True, None
    for line in text.splitlines():
        if line.startswith("```"):
            prose = not prose
            continue
        if not prose:
            continue
        if HOLDS.match(line):
            holder = HOLDS.match(line)["dir"]
        elif not line.startswith("  "):  # a bullet's wrapped lines are indented
            holder = None
        for token in re.findall(r"`([^`]+)`", line):
            if not PATH_TOKEN.match(token):
                continue
            if "/" in token.rstrip("/"):
                named.append((token.split("/")[0], token))
            elif holder and token != f"{holder}/" and ("." in token or token.endswith("/")):
                named.append((holder, f"{holder}/{token}"))
    return named


def environment(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.update(MPLBACKEND="Agg", HOME=str(tmp / "home"), COLUMNS="120")
    return env


def agrilog_args(command: str) -> list[str] | None:
    """The arguments of a plain `agrilog` line, which runs in-process; None for a shell line.

    Quoted globs (`'*/run.mcap'`) are agrilog's to expand, as they are when bash runs the line.
    """
    if SHELL_ONLY.search(re.sub(r"'[^']*'|#.*$", "", command)):
        return None
    args = shlex.split(command, comments=True)
    return args[1:] if args and args[0] == "agrilog" else None


def assert_ran(shown: str, code: int, output: str) -> None:
    """A README command must exit 0 and print no traceback."""
    assert code == 0, f"`{shown}` exited {code}:\n{output[-3000:]}"
    assert "Traceback" not in output, f"`{shown}` printed a traceback:\n{output[-3000:]}"


def run_in_process(args: list[str], cwd: Path, env: dict[str, str], monkeypatch) -> float:
    """`agrilog ARGS` through the app in this process, in `cwd` with `env`'s variables."""
    started = time.perf_counter()
    with monkeypatch.context() as patched:
        patched.chdir(cwd)
        for name in ("HOME", "COLUMNS", "MPLBACKEND"):
            patched.setenv(name, env[name])
        done = CliRunner().invoke(app, args, catch_exceptions=True)
    shown = shlex.join(["agrilog", *args])
    if done.exception is not None and not isinstance(done.exception, SystemExit):
        raise AssertionError(f"`{shown}` raised:\n{done.output[-3000:]}") from done.exception
    assert_ran(shown, done.exit_code, done.output)
    return time.perf_counter() - started


def run(command: list[str] | str, cwd: Path, env: dict[str, str]) -> tuple[float, str]:
    started = time.perf_counter()
    done = subprocess.run(
        command,
        shell=isinstance(command, str),
        executable="/bin/bash" if isinstance(command, str) else None,
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=COMMAND_TIMEOUT_S,
        check=False,
    )
    seconds = time.perf_counter() - started
    output = done.stdout + done.stderr
    shown = command if isinstance(command, str) else shlex.join(command)
    assert_ran(shown, done.returncode, output)
    return seconds, output


def test_markers_explain_and_precede_a_shell_block():
    text = README.read_text(encoding="utf-8")
    blocks = shell_blocks(text)
    assert sum(b.skip_reason is None for b in blocks) >= 2  # the tour runs
    lines = text.splitlines()
    for n in marker_lines(text):
        following = next(s for s in lines[n:] if s.strip())
        assert FENCE.match(following) and FENCE.match(following)["info"] in SHELLS, (
            f"README.md:{n}: the marker must be the line right above a shell block"
        )
    assert len(marker_lines(text)) == sum(b.skip_reason is not None for b in blocks)


def test_output_of_a_command_is_read_by_its_own_parser():
    assert declared_output("agrilog simulate sim --rows 4") == "sim"
    assert declared_output("agrilog ingest a.mcap b.mcap -o run  # comment") == "run"
    assert declared_output("agrilog inspect sim/run.mcap") is None
    assert declared_output("python examples/x.py") is None


def test_plain_agrilog_lines_run_in_process_and_the_rest_in_bash():
    assert agrilog_args("agrilog ingest sim/run.mcap --out run  # a comment") == [
        "ingest", "sim/run.mcap", "--out", "run",
    ]  # fmt: skip
    assert agrilog_args("agrilog ingest '*/run.mcap' --each") == ["ingest", "*/run.mcap", "--each"]
    for shell_line in ("agrilog inspect */run.mcap", "agrilog score x | head", "make demo"):
        assert agrilog_args(shell_line) is None


def test_readme_commands_run_and_write_what_they_say(tmp_path, monkeypatch):
    text = README.read_text(encoding="utf-8")
    env = environment(tmp_path)
    outputs, timings = set(), []
    for block in shell_blocks(text):
        if block.skip_reason is not None:
            continue
        for command in block.commands:
            args = agrilog_args(command)
            if args is None:
                seconds, _ = run(command, tmp_path, env)
            else:
                seconds = run_in_process(args, tmp_path, env, monkeypatch)
            timings.append((seconds, command))
            out = declared_output(command)
            if out is not None:
                assert (tmp_path / out).exists(), f"`{command}` did not write {out}"
                outputs.add(Path(out).parts[0])
    missing = [
        path
        for holder, path in named_files(text)
        if holder in outputs and not (tmp_path / path).exists()
    ]
    assert not missing, f"the README names files its commands did not write: {missing}"
    assert {"run", "ds", "model", "review"} <= outputs  # the tour ran
    for seconds, command in sorted(timings, reverse=True):
        print(f"{seconds:6.1f} s  {command}")


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs(script, tmp_path):
    seconds, output = run([sys.executable, str(script)], tmp_path, environment(tmp_path))
    written = [p for p in tmp_path.iterdir() if p.name != "home"]
    assert written, f"{script.name} wrote nothing"
    print(f"{seconds:.1f} s  {script.name}\n{output}")
