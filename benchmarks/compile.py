"""What `make install`'s kernel compilation saves the first commands after an install.

    python benchmarks/compile.py [--repeat 2]

Each round, in fresh processes, with two empty numba cache directories (NUMBA_CACHE_DIR):
1. the first simulate, ingest and label of a small run (2 rows of 20 m, 512 columns) on the
   first cache: cold;
2. `python -m agrilog.compile_kernels` into a second empty cache, then the same first commands
   against it: what a user gets after `make install`;
3. the same commands once more: warm, the floor.
Prints seconds per stage and the ratios to the warm run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

FIRST_COMMANDS = r"""
import json, sys, tempfile, time
from pathlib import Path
t0 = time.perf_counter()
from agrilog.labels.label import label_runs
from agrilog.runs.ingest import ingest
from agrilog.simulation.simulate import SimulationConfig, simulate
t1 = time.perf_counter()
out = Path(tempfile.mkdtemp())
config = SimulationConfig(rows=2, row_length=(20.0, 20.0), columns=512, layout="compact", seed=3)
sim = simulate(config, out / "sim")
t2 = time.perf_counter()
run = ingest([sim.log], out / "run")
t3 = time.perf_counter()
label_runs([run.run_dir], sim.field, out / "ds")
t4 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "simulate": t2 - t1, "ingest": t3 - t2, "label": t4 - t3}))
"""


def _run(args: list[str], cache: str) -> str:
    """stdout of `python ARGS` with its own numba cache, one math thread; stderr on failure."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, *args], env=env, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        sys.exit(f"{' '.join(args[:2])} failed:\n{done.stderr[-3000:]}")
    return done.stdout


def first_commands(cache: str) -> dict[str, float]:
    return json.loads(_run(["-c", FIRST_COMMANDS], cache).strip().splitlines()[-1])


def compile_into(cache: str) -> float:
    started = time.perf_counter()
    _run(["-m", "agrilog.compile_kernels"], cache)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    print(
        f"{'round':>5} {'case':<26} {'imports':>8} {'simulate':>9} {'ingest':>7} {'label':>6} {'total':>6} {'/warm':>6}"
    )
    for round_ in range(1, args.repeat + 1):
        with tempfile.TemporaryDirectory() as cold, tempfile.TemporaryDirectory() as installed:
            cases = {"cold (no compile step)": first_commands(cold)}
            compiled_s = compile_into(installed)
            cases["after compile_kernels"] = first_commands(installed)
            cases["warm"] = first_commands(installed)
        warm = sum(cases["warm"].values())
        for name, t in cases.items():
            total = sum(t.values())
            print(
                f"{round_:>5} {name:<26} {t['imports']:8.1f} {t['simulate']:9.1f} {t['ingest']:7.1f} "
                f"{t['label']:6.1f} {total:6.1f} {total / warm:5.2f}x"
            )
        print(f"{round_:>5} {'compile_kernels itself':<26} {compiled_s:46.1f}")


if __name__ == "__main__":
    main()
