"""Ingest throughput and memory, against the raw MCAP read rate of the same file.

    python benchmarks/ingest.py [--out bench-out] [--minutes 10] [--repeat 3]

Simulates a 1-minute and an N-minute narrow-vineyard run (OS1-16, 1024 columns, ouster-ros point
layout, zstd MCAP; kept in --out for later runs), then measures, each in a fresh process:
- the raw read rate: every cloud message read with the mcap reader (no decoding),
- `agrilog ingest`: clouds per second, and peak resident memory for both runs.
`--flags` times instead the in-row flag lookup of a batch late in a long log (10 minutes to
8 hours of 10 Hz flags): the flags near the batch, against every flag so far (the lookup before).
Raw read and ingest alternate `--repeat` times, so that each ratio compares neighbours in time on
a shared machine; CPU seconds (all threads, imports included) are printed beside the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from agrilog.simulation.simulate import SimulationConfig, simulate

PROBE = r"""
import json, resource, sys, time
from pathlib import Path
mode, log, out = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
def cpu():
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime
t0, c0 = time.perf_counter(), cpu()
if mode == "raw":
    from mcap.reader import make_reader
    n = 0
    with log.open("rb") as f:
        for _ in make_reader(f).iter_messages(topics=["/ouster/points"]):
            n += 1
else:
    from agrilog.runs.ingest import ingest
    n = ingest([log], out, force=True).counts["clouds_seen"]
dt, dc = time.perf_counter() - t0, cpu() - c0
print(json.dumps({"clouds": n, "seconds": dt, "cpu_s": dc, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


HERE = Path(__file__).resolve().parents[1]


def run_probe(mode: str, log: Path, out: Path, tree: Path | None = None) -> dict:
    """One measurement in a fresh process; `tree` runs another checkout's agrilog instead.

    `-P` and PYTHONPATH pick the tree: neither the working directory (which `-c` would put
    first on sys.path) nor the venv's editable install can shadow it.
    """
    env = {**os.environ, "PYTHONPATH": str((tree or HERE).resolve())}
    done = subprocess.run(
        [sys.executable, "-P", "-c", PROBE, mode, str(log), str(out)],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def simulated(out: Path, minutes: float) -> Path:
    target = out / f"sim-{minutes:g}min"
    if not (target / "run.mcap").exists():
        config = SimulationConfig(
            rows=12, row_length=(70.0, 70.0), seed=7, max_duration_s=60.0 * minutes
        )
        t0 = time.perf_counter()
        result = simulate(config, target, force=True)
        print(
            f"simulated {minutes:g} min: {result.clouds} clouds in {time.perf_counter() - t0:.1f} s "
            f"({(target / 'run.mcap').stat().st_size / 1e9:.2f} GB)"
        )
    return target / "run.mcap"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument(
        "--baseline",
        type=Path,
        help="another checkout's source tree (e.g. `git archive` of an older commit): its "
        "ingest is measured beside this one in every round",
    )
    parser.add_argument(
        "--flags", action="store_true", help="time the in-row flag lookup on long logs instead"
    )
    args = parser.parse_args()
    if args.flags:
        flag_lookup()
        return
    short, long = simulated(args.out, 1.0), simulated(args.out, args.minutes)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    ratios, rates = [], []
    for _ in range(args.repeat):
        raw = run_probe("raw", long, args.out / "unused")
        if args.baseline is not None:
            old = run_probe("ingest", long, args.out / "run-long", args.baseline)
            old_rate = old["clouds"] / old["seconds"]
            print(
                f"baseline ingest {old['clouds']:6d} clouds {old['seconds']:7.2f} s {old_rate:8.0f} clouds/s"
                f"  (CPU {old['cpu_s']:.2f} s; peak {old['peak_mb']:.0f} MB)"
            )
        big = run_probe("ingest", long, args.out / "run-long")
        raw_rate = raw["clouds"] / raw["seconds"]
        rate = big["clouds"] / big["seconds"]
        ratios.append(rate / raw_rate)
        rates.append(rate)
        print(
            f"raw mcap read   {raw['clouds']:6d} clouds {raw['seconds']:7.2f} s {raw_rate:8.0f} clouds/s"
            f"  (CPU {raw['cpu_s']:.2f} s)"
        )
        print(
            f"agrilog ingest  {big['clouds']:6d} clouds {big['seconds']:7.2f} s {rate:8.0f} clouds/s"
            f"  (CPU {big['cpu_s']:.2f} s; {rate / raw_rate:.2f}x the raw read rate,"
            f" {rate * 60 * args.minutes / big['clouds']:.0f}x real time)"
        )
    if args.repeat > 1:
        print(
            f"ingest/raw ratio over {args.repeat} pairs: {min(ratios):.2f}-{max(ratios):.2f}"
            f" (median {sorted(ratios)[len(ratios) // 2]:.2f}); ingest {min(rates):.0f}-{max(rates):.0f} clouds/s"
        )
    small = run_probe("ingest", short, args.out / "run-short")
    print(
        f"agrilog ingest  {small['clouds']:6d} clouds {small['seconds']:7.2f} s"
        f" {small['clouds'] / small['seconds']:8.0f} clouds/s  (1-minute run, CPU {small['cpu_s']:.2f} s)"
    )
    print(
        f"peak memory     1 min {small['peak_mb']:.0f} MB, {args.minutes:g} min {big['peak_mb']:.0f} MB"
        f"  (ratio {big['peak_mb'] / small['peak_mb']:.2f})"
    )
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


def flag_lookup() -> None:
    """A batch of 128 stamps looked up late in logs of 10 Hz flags, windowed and over all."""
    import numpy as np

    from agrilog.runs.align import BATCH, _FlagLookup

    for hours in (1 / 6, 1.0, 8.0):
        n = int(hours * 3600 * 10)
        flags = _FlagLookup(0.5e9)
        for i in range(n):
            flags.add(i * 100_000_000, i % 7 < 3)
        stamps = np.arange(n - 4 * BATCH, n, dtype=np.int64) * 100_000_000 + 3
        timings = {}
        for mode, in_order in (("near", True), ("all", False)):
            flags.in_order = in_order  # False: the path that sorts every flag (the old lookup)
            t0 = time.perf_counter()
            for _ in range(10):
                got = flags.at(stamps)
            timings[mode] = (time.perf_counter() - t0) / 10
            timings[mode + "_out"] = got
        assert (timings["near_out"] == timings["all_out"]).all()
        batches = n / (4 * BATCH)
        print(
            f"{hours:5.2f} h ({n:6d} flags): a batch {timings['near'] * 1e3:6.2f} ms near it, "
            f"{timings['all'] * 1e3:6.2f} ms over all ({timings['all'] / timings['near']:.0f}x); "
            f"the whole log about {batches * timings['near']:.1f} s against "
            f"{batches * timings['all'] / 2:.1f} s"
        )


if __name__ == "__main__":
    main()
