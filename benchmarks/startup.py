"""Start-up of the `agrilog` command, whole process, against a bare Python start in the same run.

    python benchmarks/startup.py [--runs 15] [--baseline OTHER_TREE/.venv/bin/python] [--torch]

Each line is the median wall and CPU (user + system) time of RUNS fresh processes (`python -m
agrilog ...`, which is what the console script runs), after one warm-up run that leaves the
bytecode caches behind as an installed package has them. With `--baseline`, the same commands
also run on that interpreter (another checkout's venv, e.g. the code before a change), one
process of each in turn, so that both columns see the same load; on a shared machine the CPU
time is the steadier figure. Every process starts in an empty folder, so that `-m agrilog`
imports each interpreter's own install and not a tree in the working directory. `--torch` adds
`import torch` for scale: what every command paid before the command modules imported the
library lazily. Last, each interpreter's CPU time split in one process: typer with its rich help
renderer, then agrilog's app with one command (`ingest`) built.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

AGRILOG = [
    ("agrilog --help", ["-m", "agrilog", "--help"]),
    ("agrilog --version", ["-m", "agrilog", "--version"]),
    ("agrilog ingest --help", ["-m", "agrilog", "ingest", "--help"]),
    ("agrilog train --help", ["-m", "agrilog", "train", "--help"]),
]
PASS = ("python -c pass", ["-c", "pass"])
TORCH = ("python -c 'import torch' (scale)", ["-c", "import torch"])

# In one fresh process: CPU time of typer with its rich help renderer (what any help costs), then
# of agrilog's own part: its app and the click command of `ingest`, ready to parse.
SPLIT = """
import time
t0 = time.process_time()
import click, typer, typer.rich_utils
t1 = time.process_time()
from agrilog.cli.main import app
group = typer.main.get_command(app)
with click.Context(group) as ctx:
    group.get_command(ctx, "ingest")
t2 = time.process_time()
print(t1 - t0, t2 - t1)
"""


def seconds(python: str, args: list[str], cwd: str, env: dict[str, str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of one fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([python, *args], cwd=cwd, env=env, capture_output=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


def split_seconds(python: str, cwd: str, env: dict[str, str]) -> tuple[float, float]:
    """CPU time of typer with its rich help renderer, and of agrilog's app with one command."""
    done = subprocess.run(
        [python, "-c", SPLIT], cwd=cwd, env=env, capture_output=True, text=True, check=True
    )
    typer_rich, own = (float(x) for x in done.stdout.split())
    return typer_rich, own


def medians(
    pythons: list[str], args: list[str], runs: int, cwd: str, env: dict[str, str]
) -> list[tuple[float, float]]:
    """Median wall and CPU time of `runs` processes per interpreter, in turn, after a warm-up."""
    for python in pythons:
        seconds(python, args, cwd, env)
    times: list[list[tuple[float, float]]] = [[] for _ in pythons]
    for _ in range(runs):
        for column, python in zip(times, pythons, strict=True):
            column.append(seconds(python, args, cwd, env))
    return [
        (statistics.median(w for w, _ in column), statistics.median(c for _, c in column))
        for column in times
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--baseline", help="another tree's python, measured side by side")
    parser.add_argument("--torch", action="store_true", help="add `import torch` for scale")
    options = parser.parse_args()
    pythons = [sys.executable] + ([options.baseline] if options.baseline else [])
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "COLUMNS")}
    cases = [PASS, *AGRILOG] + ([TORCH] if options.torch else [])
    print(f"load average at start: {os.getloadavg()[0]:.2f} (cores: {os.cpu_count()})")
    header = f"{'command':26s} {'wall s':>7s} {'x pass':>7s} {'cpu s':>6s}"
    if options.baseline:
        header += f" | {'baseline wall s':>15s} {'x pass':>7s} {'cpu s':>6s} | {'wall, cpu speed-up':>18s}"
    print(header)
    with tempfile.TemporaryDirectory() as cwd:
        bare = None
        for name, args in cases:
            # python -c pass is the same interpreter start for both: measured once
            row = medians(pythons[:1] if args == PASS[1] else pythons, args, options.runs, cwd, env)
            (wall, cpu), *baseline = row
            bare = bare or wall
            line = f"{name:26s} {wall:7.3f} {wall / bare:6.1f}x {cpu:6.3f}"
            for base_wall, base_cpu in baseline:
                line += f" | {base_wall:15.3f} {base_wall / bare:6.1f}x {base_cpu:6.3f}"
                line += f" | {base_wall / wall:7.2f}x {base_cpu / cpu:9.2f}x"
            print(line, flush=True)
        print(
            f"\nCPU s, median of {options.runs} processes: typer + rich help | agrilog app + ingest"
        )
        for python in pythons:
            splits = [split_seconds(python, cwd, env) for _ in range(options.runs)]
            typer_rich, own = (statistics.median(column) for column in zip(*splits, strict=True))
            print(f"{python:50s} {typer_rich:6.3f} | {own:6.3f}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
