"""A Hough-image dataset: `dataset.json` beside `samples.parquet` or `samples.npz`.

parquet: one row per sample, its metadata columns and `image`, a fixed-size list of
n_rho * n_theta float32 (row-major, rho rows, theta columns); pandas, polars and DuckDB read it.

npz: `images` as an (N, n_rho, n_theta) float32 array, and one array per metadata column
(strings as fixed-width unicode), so `np.load(path, allow_pickle=False)` opens it.

Both load through `load_dataset`. Another program can write a dataset agrilog trains on by
following `schemas/dataset.schema.json` and these two layouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from agrilog.errors import SchemaValidationError
from agrilog.hough.transform import HoughParams
from agrilog.manifest import read_manifest

DATASET_MANIFEST = "dataset.json"
FORMATS = ("parquet", "npz")
SAMPLE_FILES = {"parquet": "samples.parquet", "npz": "samples.npz"}
# Metadata columns every dataset carries (more may follow).
META_COLUMNS = {
    "run": "string",
    "frame": "int64",
    "stamp_ns": "int64",
    "x": "float64",
    "y": "float64",
    "yaw": "float64",
    "label": "string",
    "row_id": "string",
    "split": "string",
    "along_m": "float64",
    "in_row_flag": "Int8",  # 1, 0, or missing
}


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


class SampleWriter:
    """Writes samples as they come: parquet in row groups, npz at the end."""

    def __init__(self, path: Path, fmt: str, shape: tuple[int, int]) -> None:
        self.path, self.fmt, self.shape = path, fmt, shape
        self._meta: list[pd.DataFrame] = []
        self._images: list[np.ndarray] = []
        self._writer: pq.ParquetWriter | None = None
        self.count = 0

    def _schema(self) -> pa.Schema:
        fields = [pa.field(name, _arrow_type(kind)) for name, kind in META_COLUMNS.items()]
        return pa.schema(
            [*fields, pa.field("image", pa.list_(pa.float32(), self.shape[0] * self.shape[1]))]
        )

    def add(self, meta: pd.DataFrame, images: np.ndarray) -> None:
        """Append a batch: metadata rows (META_COLUMNS) and their (n, n_rho, n_theta) images."""
        self.count += len(meta)
        if self.fmt == "npz":
            self._meta.append(meta)
            self._images.append(images)
            return
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.path, self._schema(), compression="zstd")
        flat = pa.FixedSizeListArray.from_arrays(
            pa.array(images.reshape(-1), pa.float32()), self.shape[0] * self.shape[1]
        )
        columns = [
            pa.Array.from_pandas(meta[name].astype(_pandas_type(kind)))
            for name, kind in META_COLUMNS.items()
        ]
        self._writer.write_table(pa.Table.from_arrays([*columns, flat], schema=self._schema()))

    def close(self) -> None:
        """Finish the file."""
        if self.fmt == "parquet":
            if self._writer is None:
                self._writer = pq.ParquetWriter(self.path, self._schema(), compression="zstd")
            self._writer.close()
            return
        meta = pd.concat(self._meta, ignore_index=True) if self._meta else _empty_meta()
        images = (
            np.concatenate(self._images) if self._images else np.zeros((0, *self.shape), np.float32)
        )
        arrays = {"images": images.astype(np.float32)}
        for name, kind in META_COLUMNS.items():
            column = meta[name]
            if kind == "string":
                arrays[name] = column.fillna("").astype(str).to_numpy(dtype=str)
            elif kind == "Int8":
                arrays[name] = column.astype("Int8").fillna(-1).to_numpy(np.int8)
            else:
                arrays[name] = column.to_numpy(kind)
        np.savez(self.path, **arrays)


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
    """Open a dataset directory (parquet or npz), checking its manifest first."""
    path = Path(path)
    if not path.is_dir():
        raise SchemaValidationError(f"{path}: not a dataset directory (run `agrilog label` first)")
    manifest = read_manifest(path / DATASET_MANIFEST, "dataset")
    fmt = manifest["format"]
    file = path / SAMPLE_FILES[fmt]
    hough = manifest["hough"]
    shape = (int(hough["n_rho"]), int(hough["n_theta"]))
    try:
        if fmt == "parquet":
            table = pq.read_table(file)
            samples = table.drop(["image"]).to_pandas()
            images = table.column("image").combine_chunks().flatten().to_numpy(zero_copy_only=False)
            images = images.astype(np.float32, copy=False).reshape(-1, *shape)
        else:
            with np.load(file, allow_pickle=False) as npz:
                images = npz["images"].astype(np.float32, copy=False)
                samples = pd.DataFrame({name: npz[name] for name in META_COLUMNS})
            samples["in_row_flag"] = samples["in_row_flag"].astype("Int8").replace(-1, pd.NA)
    except (OSError, KeyError, ValueError, pa.ArrowException) as err:
        raise SchemaValidationError(f"{file}: unreadable dataset samples ({err})") from err
    if len(samples) != len(images) or images.shape[1:] != shape:
        raise SchemaValidationError(
            f"{file}: {len(samples)} samples but images of shape {images.shape}"
        )
    return Dataset(path=path, manifest=manifest, samples=samples, images=images)
