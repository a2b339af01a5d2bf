"""Writing a dataset's samples: each run's Hough images into its parquet partition, then npz.

`agrilog label` decides which frames are samples; this module images them and writes the files.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from agrilog.datasets.dataset import (
    META_COLUMNS,
    RUN_PARTITIONING,
    SAMPLE_FILES,
    SampleWriter,
    partition_file,
)
from agrilog.datasets.npz import finish_spill, open_spill
from agrilog.errors import EmptyResultError
from agrilog.fleet import Outcome, in_fleet, run_tasks
from agrilog.hough.transform import HoughParams, hough_image
from agrilog.progress import ProgressFn
from agrilog.runs.run import Run, load_run

WRITE_BATCH = 256


@dataclass(frozen=True)
class PartitionJob:
    """One run's samples, to be imaged and written as its dataset partition (picklable)."""

    run_path: Path
    samples: pd.DataFrame
    hough: HoughParams
    out_file: Path


def _write_partition(job: PartitionJob, progress: Callable[[int], None] | None = None) -> int:
    """Hough image of every sample of one run, streamed into its parquet part."""
    run = load_run(job.run_path)
    position = {int(f): i for i, f in enumerate(job.samples["frame"])}
    writer = SampleWriter(job.out_file, "parquet", (job.hough.n_rho, job.hough.n_theta))
    rows: list[int] = []
    images: list[np.ndarray] = []

    def flush() -> None:
        if rows:
            writer.add(job.samples.iloc[rows].reset_index(drop=True), np.stack(images))
            if progress is not None:
                progress(len(rows))
            rows.clear()
            images.clear()

    for frame, points in run.iter_clouds():
        row = position.get(frame)
        if row is None:
            continue
        rows.append(row)
        images.append(hough_image(points, job.hough))
        if len(rows) >= WRITE_BATCH:
            flush()
    flush()
    writer.close()
    if writer.count != len(job.samples):
        raise EmptyResultError(
            f"{run.path}: {len(job.samples) - writer.count} labelled frames have no cloud"
        )
    return writer.count


def write_partitions(
    runs: list[Run],
    samples: pd.DataFrame,
    hough: HoughParams,
    samples_dir: Path,
    *,
    workers: int,
    scheduler: str | None,
    progress: ProgressFn | None,
) -> list[Outcome]:
    """Every run's partition, one task a run: serially with frame progress, else in a fleet."""
    jobs = [
        PartitionJob(
            run.path.resolve(),
            samples[samples["run"] == run.path.name].reset_index(drop=True),
            hough,
            partition_file(samples_dir.resolve(), run.path.name),
        )
        for run in runs
    ]
    names = [str(run.path) for run in runs]
    if in_fleet(workers, scheduler):
        return run_tasks(
            _write_partition,
            jobs,
            names,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
        )
    done = 0

    def frames_done(count: int) -> None:
        nonlocal done
        done += count
        if progress is not None:
            progress(done, len(samples))

    return run_tasks(partial(_write_partition, progress=frames_done), jobs, names)


def parquet_to_npz(staging: Path, hough: HoughParams) -> None:
    """The npz layout: the parquet partitions gathered into one file, in sample order.

    Only the metadata is read whole; the images travel a row group at a time into a spill
    file at their sample's rank, which `finish_spill` then copies into the zip.
    """
    parts = staging / SAMPLE_FILES["parquet"]
    columns = ["sample", *(name for name in META_COLUMNS if name != "run")]
    meta = (
        pq.read_table(parts, partitioning=RUN_PARTITIONING, columns=[*columns, "run"])
        .sort_by("sample")
        .to_pandas()
    )
    meta["run"] = meta["run"].astype(str)
    order = meta["sample"].to_numpy(np.int64)
    target = staging / SAMPLE_FILES["npz"]
    images = open_spill(target, len(meta), (hough.n_rho, hough.n_theta))
    for part in sorted(parts.rglob("*.parquet")):
        for batch in pq.ParquetFile(part).iter_batches(columns=["sample", "image"]):
            rank = np.searchsorted(order, batch.column(0).to_numpy())
            flat = batch.column(1).flatten().to_numpy(zero_copy_only=False)
            images[rank] = flat.reshape(-1, hough.n_rho, hough.n_theta)
    finish_spill(target, meta, images)
    shutil.rmtree(parts)
