"""Hough kernel and `agrilog label` throughput, against the numpy reference of the same run.

    python benchmarks/hough.py [--out bench-out] [--minutes 2]

1. Time per cloud of the compiled kernel and of the naive numpy reference (an N x 128 index
   array and one bincount) for 2k, 8k and 16k points, on one thread, 128 x 128 bins.
2. `agrilog label` end to end on a simulated run (OS1-16, 1024 columns): frames per second,
   beside the rate at which the same clouds are merely read back from the run.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

from agrilog.hough.transform import HoughParams, hough_votes, hough_votes_reference

SIZES = (2_000, 8_000, 16_000)


def per_call(fn, *args, repeat: int) -> float:
    """Best-of-5 mean seconds per call."""
    fn(*args)
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn(*args)
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def kernel_table() -> list[tuple[int, float, float]]:
    params = HoughParams()
    rng = np.random.default_rng(0)
    rows = []
    for n in SIZES:
        x, y = rng.uniform(0, 10, n), rng.uniform(-5, 5, n)
        np.testing.assert_array_equal(
            hough_votes(x, y, params), hough_votes_reference(x, y, params)
        )
        fast = per_call(hough_votes, x, y, params, repeat=200)
        ref = per_call(hough_votes_reference, x, y, params, repeat=10)
        rows.append((n, fast, ref))
    return rows


def label_throughput(out: Path, minutes: float) -> dict[str, float]:
    from agrilog.labels.label import label_runs
    from agrilog.runs.ingest import ingest
    from agrilog.runs.run import load_run
    from agrilog.simulation.simulate import SimulationConfig, simulate

    sim_dir, run_dir = out / f"hough-sim-{minutes:g}min", out / f"hough-run-{minutes:g}min"
    if not (sim_dir / "run.mcap").exists():
        simulate(
            SimulationConfig(rows=6, row_length=(60.0, 60.0), seed=5, max_duration_s=60 * minutes),
            sim_dir,
            force=True,
        )
    if not (run_dir / "run.json").exists():
        ingest([sim_dir / "run.mcap"], run_dir, force=True)
    run = load_run(run_dir)
    t0 = time.perf_counter()
    frames = sum(1 for _ in run.iter_clouds())
    read_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = label_runs([run_dir], sim_dir / "field.geojson", out / "hough-ds", force=True)
    label_s = time.perf_counter() - t0
    return {
        "frames": frames,
        "samples": len(result.samples),
        "read_fps": frames / read_s,
        "label_fps": len(result.samples) / label_s,
        "label_s": label_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--minutes", type=float, default=2.0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    print("Hough kernel, 128 x 128, one thread (identical accumulators checked)")
    print(f"{'points':>8} {'kernel ms':>10} {'reference ms':>13} {'speed-up':>9}")
    for n, fast, ref in kernel_table():
        print(f"{n:>8} {fast * 1e3:>10.3f} {ref * 1e3:>13.2f} {ref / fast:>8.1f}x")

    r = label_throughput(args.out, args.minutes)
    print(f"\nagrilog label, {r['samples']} frames of a {args.minutes:g}-minute simulated run")
    print(f"  read clouds back only : {r['read_fps']:8.0f} frames/s  (baseline)")
    print(
        f"  label end to end      : {r['label_fps']:8.0f} frames/s  "
        f"({r['label_fps'] / r['read_fps']:.2f}x the read rate, {r['label_s']:.1f} s)"
    )


if __name__ == "__main__":
    main()
