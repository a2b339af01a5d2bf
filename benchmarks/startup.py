"""Start-up of the `agrilog` command, whole process, against a bare Python start in the same run.

    python benchmarks/startup.py [--runs 15]

Each line is the median wall time of RUNS fresh processes of this interpreter (`python -m agrilog
...`, which is what the console script runs), after one warm-up run that leaves the bytecode
caches behind as an installed package has them. `import torch` is shown for scale: it is what
every command paid before the command modules imported the library lazily.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

CASES = [
    ("python -c pass", ["-c", "pass"]),
    ("agrilog --help", ["-m", "agrilog", "--help"]),
    ("agrilog --version", ["-m", "agrilog", "--version"]),
    (
        "agrilog --version via the Typer app",  # the path before cli/launch.py answered it
        ["-c", "from agrilog.cli.main import main; main()", "--version"],
    ),
    ("agrilog ingest --help", ["-m", "agrilog", "ingest", "--help"]),
    ("agrilog train --help", ["-m", "agrilog", "train", "--help"]),
    ("python -c 'import torch' (scale)", ["-c", "import torch"]),
]


def median_seconds(args: list[str], runs: int, env: dict[str, str]) -> float:
    """Median wall time of `runs` fresh processes, after one warm-up."""
    command = [sys.executable, *args]
    subprocess.run(command, env=env, capture_output=True, check=True)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(command, env=env, capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    runs = parser.parse_args().runs
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    baseline = None
    print(f"{'command':36s} {'median s':>9s} {'x python -c pass':>17s}")
    for name, args in CASES:
        seconds = median_seconds(args, runs, env)
        baseline = baseline or seconds
        print(f"{name:36s} {seconds:9.3f} {seconds / baseline:16.1f}x")


if __name__ == "__main__":
    main()
