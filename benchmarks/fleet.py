"""Fleet scaling: 8 simulated logs ingested and labelled serially, on 2 processes, on Dask.

    python benchmarks/fleet.py [--out bench-out] [--logs 8]

Each log is a short narrow-vineyard run (2 rows of 20 m, OS1-16 at 1024 columns, about 90 s and
900 clouds). The same logs go through `ingest_each` and `label_runs` three ways: serially, with
`workers=2` (local processes), and on a 2-worker dask.distributed LocalCluster (started here,
outside the timing); outputs are checked equal, and times are printed as ratios to serial.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np

from agrilog.datasets.dataset import load_dataset
from agrilog.labels.label import label_runs
from agrilog.runs.ingest import ingest_each
from agrilog.simulation.simulate import SimulationConfig, simulate


def simulate_logs(out: Path, count: int) -> list:
    sims = []
    for seed in range(count):
        target = out / f"log-{seed:02d}"
        if not (target / "run.mcap").exists():
            config = SimulationConfig(rows=2, row_length=(20.0, 20.0), seed=seed, layout="compact")
            simulate(config, target, force=True)
        sims.append(target)
    return sims


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    t0 = time.perf_counter()
    value = fn(*args, **kwargs)
    return time.perf_counter() - t0, value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--logs", type=int, default=8)
    args = parser.parse_args()
    root = args.out / "fleet"
    sims = simulate_logs(root / "logs", args.logs)
    logs = [s / "run.mcap" for s in sims]
    fields = [s / "field.geojson" for s in sims]

    from distributed import LocalCluster

    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    ways = {
        "serial": {},
        "workers=2": {"workers": 2},
        "dask 2 workers": {"scheduler": cluster.scheduler_address},
    }
    times: dict[str, dict[str, float]] = {}
    datasets = {}
    for way, options in ways.items():
        runs_dir, ds_dir = root / f"runs-{way}", root / f"ds-{way}"
        for path in (runs_dir, ds_dir):
            shutil.rmtree(path, ignore_errors=True)
        t_ingest, outcomes = timed(ingest_each, logs, runs_dir, **options)
        assert all(o.ok for o in outcomes), [o.error for o in outcomes]
        runs = [o.value.run_dir for o in outcomes]
        t_label, _ = timed(label_runs, runs, fields, ds_dir, **options)
        times[way] = {"ingest": t_ingest, "label": t_label}
        kept = sum(o.value.counts.kept for o in outcomes)
        datasets[way] = load_dataset(ds_dir)
    cluster.close()
    base = datasets["serial"]
    for data in datasets.values():
        np.testing.assert_array_equal(data.images, base.images)
    print(f"{args.logs} logs, {kept} clouds, {len(base.samples)} samples; outputs identical\n")
    print("| stage | serial | workers=2 | dask LocalCluster, 2 workers |")
    print("|---|---:|---:|---:|")
    for stage in ("ingest", "label"):
        s = times["serial"][stage]
        cells = [f"{s:.1f} s"] + [
            f"{times[w][stage]:.1f} s ({s / times[w][stage]:.2f}x)"
            for w in ("workers=2", "dask 2 workers")
        ]
        print(f"| {stage} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
