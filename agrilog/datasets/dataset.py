"""A Hough-image dataset: `dataset.json` beside `samples/` (parquet) or `samples.npz`.

parquet: hive-partitioned by run, `samples/run=<run>/part-0.parquet`, one row per sample: its
metadata columns (`run` is the partition key), `sample` (its index in the dataset, the order
`load_dataset` restores) and `image`, a fixed-size list of n_rho * n_theta float32 (row-major,
rho rows, theta columns). DuckDB (`read_parquet('samples/*/*.parquet', hive_partitioning=true)`),
Spark, pandas and polars read the directory as it is; each run's part is written on its own,
so runs can be labelled in parallel.

npz: `images` as an (N, n_rho, n_theta) float32 array, and one array per metadata column
(strings as fixed-width unicode), so `np.load(path, allow_pickle=False)` opens it.

Both load through `load_dataset`. Another program can write a dataset agrilog trains on by
following `schemas/dataset.schema.json` and these two layouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from agrilog.datasets.npz import IMAGE_DTYPE, finish_spill, spill_path
from agrilog.datasets.stream import (
    DATASET_MANIFEST,
    META_COLUMNS,
    RUN_PARTITIONING,
    SAMPLE_FILES,
    open_samples,
)
from agrilog.hough.transform import HoughParams

__all__ = [
    "DATASET_MANIFEST",
    "FORMATS",
    "META_COLUMNS",
    "PART_FILE",
    "RUN_PARTITIONING",
    "SAMPLE_FILES",
    "Dataset",
    "SampleWriter",
    "load_dataset",
    "partition_file",
]

FORMATS = ("parquet", "npz")
PART_FILE = "part-0.parquet"


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset: its manifest, one metadata row per sample, and the images."""

    path: Path
    manifest: dict[str, Any]
    samples: pd.DataFrame
    images: np.ndarray  # (N, n_rho, n_theta) float32

    @property
    def hough(self) -> HoughParams:
        """The Hough parameters every image was made with."""
        return HoughParams.from_dict(self.manifest["hough"])

    def split(self, name: str) -> tuple[pd.DataFrame, np.ndarray]:
        """Samples and images of one split."""
        mask = (self.samples["split"] == name).to_numpy()
        return self.samples[mask].reset_index(drop=True), self.images[mask]


def partition_file(samples_dir: Path, run: str) -> Path:
    """The parquet part of one run in a dataset's hive-partitioned samples directory."""
    return samples_dir / f"run={run}" / PART_FILE


class SampleWriter:
    """Writes samples as they come: parquet in row groups (one run's part), npz at the end.

    For npz only the metadata waits in memory; the images go to a spill file until `close`.
    """

    def __init__(self, path: Path, fmt: str, shape: tuple[int, int]) -> None:
        self.path, self.fmt, self.shape = path, fmt, shape
        self._meta: list[pd.DataFrame] = []
        self._spill: BinaryIO | None = None
        self._writer: pq.ParquetWriter | None = None
        self.count = 0

    def _open(self) -> None:
        self._writer = _open_parquet(self.path, self._schema())

    def _schema(self) -> pa.Schema:
        # `run` is the partition key: it lives in the directory name, not in the file.
        fields = [
            pa.field(name, _arrow_type(kind))
            for name, kind in META_COLUMNS.items()
            if name != "run"
        ]
        return pa.schema(
            [
                pa.field("sample", pa.int64()),
                *fields,
                pa.field("image", pa.list_(pa.float32(), self.shape[0] * self.shape[1])),
            ]
        )

    def add(self, meta: pd.DataFrame, images: np.ndarray) -> None:
        """Append a batch: metadata rows (META_COLUMNS, and `sample` for parquet) and images."""
        self.count += len(meta)
        if self.fmt == "npz":
            self._meta.append(meta)
            if self._spill is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._spill = spill_path(self.path).open("wb")
            self._spill.write(np.ascontiguousarray(images, IMAGE_DTYPE).data)
            return
        if self._writer is None:
            self._open()
        flat = pa.FixedSizeListArray.from_arrays(
            pa.array(images.reshape(-1), pa.float32()), self.shape[0] * self.shape[1]
        )
        columns = [pa.array(meta["sample"].to_numpy(np.int64))] + [
            pa.Array.from_pandas(meta[name].astype(_pandas_type(kind)))
            for name, kind in META_COLUMNS.items()
            if name != "run"
        ]
        self._writer.write_table(pa.Table.from_arrays([*columns, flat], schema=self._schema()))

    def close(self) -> None:
        """Finish the file."""
        if self.fmt == "parquet":
            if self._writer is None:
                self._open()
            self._writer.close()
            return
        meta = pd.concat(self._meta, ignore_index=True) if self._meta else _empty_meta()
        images: np.ndarray = np.zeros((0, *self.shape), IMAGE_DTYPE)
        if self._spill is not None:
            self._spill.close()
            if self.count:
                images = np.memmap(
                    spill_path(self.path), IMAGE_DTYPE, "r", shape=(self.count, *self.shape)
                )
        finish_spill(self.path, meta, images)


def _open_parquet(path: Path, schema: pa.Schema) -> pq.ParquetWriter:
    path.parent.mkdir(parents=True, exist_ok=True)
    return pq.ParquetWriter(path, schema, compression="zstd")


def _arrow_type(kind: str) -> pa.DataType:
    return {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "Int8": pa.int8()}[
        kind
    ]


def _pandas_type(kind: str) -> str:
    return {"string": "string", "int64": "int64", "float64": "float64", "Int8": "Int8"}[kind]


def _empty_meta() -> pd.DataFrame:
    return pd.DataFrame(
        {name: pd.Series(dtype=_pandas_type(kind)) for name, kind in META_COLUMNS.items()}
    )


def load_dataset(path: Path) -> Dataset:
    """Open a dataset directory (parquet or npz) whole, checked as `open_samples` checks it.

    Every image is held in memory as float32; training and scoring stream instead
    (`agrilog.datasets.stream`, `agrilog.datasets.cache`).
    """
    reader = open_samples(path)
    images = np.empty((len(reader.samples), *reader.shape), np.float32)
    for positions, batch in reader.image_batches():
        images[positions] = batch
    return Dataset(
        path=reader.path, manifest=reader.manifest, samples=reader.samples, images=images
    )
