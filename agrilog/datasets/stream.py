"""Reading a dataset's samples in batches, checked as they come, with memory that stays bounded.

`open_samples` reads the manifest and every sample's metadata (a few hundred bytes a sample),
refusing a split or label outside the schema and counts that disagree with dataset.json.
`SampleReader.image_batches` then streams the images (parquet in record batches of a row group
at most, npz through the zip member, which `np.load` would read whole), refusing any value
outside [0, 1] or NaN. Each batch comes with the samples' positions in `sample` order, the
order `load_dataset` restores, whatever order the files hold them in.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from agrilog.errors import SchemaValidationError
from agrilog.hough.transform import HoughParams
from agrilog.manifest import read_input_manifest

DATASET_MANIFEST = "dataset.json"
SAMPLE_FILES = {"parquet": "samples", "npz": "samples.npz"}
SPLITS = ("train", "val", "test", "unused")
# The label vocabulary of a sample; labels/ assigns them, the dataset only admits them.
NORMAL, TRANSITION, ANOMALOUS = "normal", "transition", "anomalous"
LABELS = (NORMAL, TRANSITION, ANOMALOUS)
IMAGE_BATCH = 256
# Run names are strings even when they look like numbers.
RUN_PARTITIONING = ds.partitioning(pa.schema([("run", pa.string())]), flavor="hive")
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
class SampleFile:
    """One file of samples: where it is, its run partition key, and its rows' sample positions."""

    path: Path
    run: str | None
    positions: np.ndarray  # position in `sample` order of each of its rows, in file order
    samples: np.ndarray  # the `sample` value of each of its rows, for messages


@dataclass(frozen=True)
class SampleReader:
    """A dataset opened for streaming: manifest, checked metadata, and its sample files."""

    path: Path
    manifest: dict[str, Any]
    samples: pd.DataFrame  # one row per sample, in `sample` order, META_COLUMNS
    files: list[SampleFile]

    @property
    def hough(self) -> HoughParams:
        """The Hough parameters every image was made with."""
        return HoughParams.from_dict(self.manifest["hough"])

    @property
    def shape(self) -> tuple[int, int]:
        """(n_rho, n_theta) of every image."""
        return int(self.manifest["hough"]["n_rho"]), int(self.manifest["hough"]["n_theta"])

    @property
    def sample_path(self) -> Path:
        """The samples directory (parquet) or file (npz)."""
        return self.path / SAMPLE_FILES[self.manifest["format"]]

    def image_batches(self, rows: int = IMAGE_BATCH) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(positions, float32 images) of every sample, `rows` at a time, each batch checked."""
        for file in self.files:
            done = 0
            for images in _file_images(file.path, self.manifest["format"], self.shape, rows):
                count = len(images)
                if done + count > len(file.positions):
                    break
                _check_range(file, images, done)
                yield file.positions[done : done + count], images
                done += count
            if done != len(file.positions):
                raise SchemaValidationError(
                    f"{file.path}: {len(file.positions)} samples but {done} images"
                )


def open_samples(path: Path) -> SampleReader:
    """Open a dataset directory (parquet or npz): manifest, then every sample's metadata."""
    path = Path(path)
    manifest = read_input_manifest(path, "dataset")
    fmt = manifest["format"]
    where = path / SAMPLE_FILES[fmt]
    if not where.exists():  # pyarrow's words for it were the path alone
        raise SchemaValidationError(
            f"{where}: missing: the dataset's {fmt} samples are not there (moved or deleted?)"
        )
    try:
        tables, files = _parquet_meta(where) if fmt == "parquet" else _npz_meta(where)
    except (OSError, KeyError, ValueError, pa.ArrowException) as err:
        raise SchemaValidationError(f"{where}: unreadable dataset samples ({err})") from err
    for table, file in zip(tables, files, strict=True):
        _check_values(file.path, table)
    samples, files = _in_sample_order(tables, files)
    _check_counts(path / DATASET_MANIFEST, manifest, samples)
    return SampleReader(path=path, manifest=manifest, samples=samples, files=files)


def _parquet_meta(samples_dir: Path) -> tuple[list[pd.DataFrame], list[SampleFile]]:
    dataset = ds.dataset(samples_dir, format="parquet", partitioning=RUN_PARTITIONING)
    tables, files = [], []
    for fragment in sorted(dataset.get_fragments(), key=lambda f: f.path):
        file = Path(fragment.path)
        names = [n for n in pq.read_schema(file).names if n != "image"]
        table = pq.read_table(file, columns=names, partitioning=None).to_pandas()
        run = ds.get_partition_keys(fragment.partition_expression).get("run")
        if "run" not in table:
            if run is None:
                raise KeyError(f"{file} has no run column and no run=<name> directory")
            table["run"] = run
        table["run"] = table["run"].astype(str)
        missing = [n for n in ("sample", *META_COLUMNS) if n not in table]
        if missing:
            raise KeyError(f"{file} lacks column(s) {', '.join(missing)}")
        sample = table["sample"].to_numpy(np.int64)
        tables.append(table)
        files.append(SampleFile(file, run, np.zeros(0, np.int64), sample))
    return tables, files


def _npz_meta(file: Path) -> tuple[list[pd.DataFrame], list[SampleFile]]:
    with np.load(file, allow_pickle=False) as npz:
        table = pd.DataFrame({name: npz[name] for name in META_COLUMNS})
    table["in_row_flag"] = table["in_row_flag"].astype("Int8").replace(-1, pd.NA)
    sample = np.arange(len(table), dtype=np.int64)
    table.insert(0, "sample", sample)
    return [table], [SampleFile(file, None, np.zeros(0, np.int64), sample)]


def _in_sample_order(
    tables: list[pd.DataFrame], files: list[SampleFile]
) -> tuple[pd.DataFrame, list[SampleFile]]:
    """All metadata sorted by `sample`, and each file's rows' positions in that order."""
    if not tables:
        empty = pd.DataFrame({n: pd.Series(dtype=_pandas_type(k)) for n, k in META_COLUMNS.items()})
        return empty, []
    every = pd.concat(tables, ignore_index=True)
    order = np.argsort(every["sample"].to_numpy(np.int64), kind="stable")
    position = np.empty(len(order), np.int64)
    position[order] = np.arange(len(order))
    samples = every.iloc[order].reset_index(drop=True)[list(META_COLUMNS)]
    placed, start = [], 0
    for table, file in zip(tables, files, strict=True):
        rows = position[start : start + len(table)]
        placed.append(SampleFile(file.path, file.run, rows, file.samples))
        start += len(table)
    return samples, placed


def _pandas_type(kind: str) -> str:
    return {"string": "string", "int64": "int64", "float64": "float64", "Int8": "Int8"}[kind]


def _fits(kind: str, value: Any) -> bool:
    """Whether one metadata value is of its column's schema type (None: a missing one)."""
    if isinstance(value, bool | np.bool_):
        return kind == "Int8"
    if kind == "int64":
        return isinstance(value, int | np.integer)
    if kind == "float64":
        return isinstance(value, int | float | np.integer | np.floating)
    # in_row_flag: 1, 0 or missing (a parquet int8 column with nulls reads as floats)
    return value is None or (isinstance(value, int | float | np.number) and value in (0, 1))


def _check_types(file: Path, table: pd.DataFrame) -> None:
    """The numeric metadata columns hold numbers of their schema's type.

    A stamp_ns in float seconds, a frame or position written as text by another tool would
    otherwise pass into scores, the time order of the rule and every table written from them.
    """
    for column, kind in META_COLUMNS.items():
        if kind == "string":
            continue
        values = table[column]
        dtype = values.dtype
        if kind == "int64" and pd.api.types.is_integer_dtype(dtype):
            continue
        numeric = pd.api.types.is_numeric_dtype(dtype) and not pd.api.types.is_bool_dtype(dtype)
        if kind == "float64" and numeric:
            continue
        if kind == "Int8" and (
            pd.api.types.is_bool_dtype(dtype) or pd.api.types.is_integer_dtype(dtype)
        ):
            continue
        plain = values.astype(object).where(values.notna(), None).tolist()
        bad = next((k for k, v in enumerate(plain) if not _fits(kind, v)), None)
        if bad is None:
            continue
        expected = {
            "int64": "integers" + (" (nanoseconds)" if column == "stamp_ns" else ""),
            "float64": "numbers",
            "Int8": "1, 0 or null",
        }[kind]
        sample = table["sample"].iloc[bad] if "sample" in table else bad
        raise SchemaValidationError(
            f"{file}: {column} holds {dtype} (sample {sample}: {plain[bad]!r}), not {expected}"
        )


def _check_values(file: Path, table: pd.DataFrame) -> None:
    """Every split and label must be one the schema names, every number of its type."""
    _check_types(file, table)
    for column, allowed in (("split", SPLITS), ("label", LABELS)):
        values = table[column]
        bad = ~values.isin(allowed).to_numpy(bool)
        if bad.any():
            value = values[bad].iloc[0]
            shown = "null" if pd.isna(value) else repr(str(value))
            raise SchemaValidationError(
                f"{file}: {column} {shown} is not one of {', '.join(allowed)}"
            )


def _check_counts(where: Path, manifest: dict[str, Any], samples: pd.DataFrame) -> None:
    """dataset.json's counts and total must be those of the samples (model.json copies them)."""
    if int(manifest["samples"]) != len(samples):
        raise SchemaValidationError(
            f"{where}: samples is {manifest['samples']}, but the samples hold {len(samples)}"
        )
    held = samples.groupby(["split", "label"], observed=True).size().to_dict()
    counts = manifest["counts"]
    named = {(s, lab) for s in counts for lab in counts[s]}
    for split, label in sorted(named | set(held)):
        said = int(counts.get(split, {}).get(label, 0))
        if said != int(held.get((split, label), 0)):
            raise SchemaValidationError(
                f"{where}: counts.{split}.{label} is {said}, but the samples hold "
                f"{int(held.get((split, label), 0))}"
            )


def _check_range(file: SampleFile, images: np.ndarray, done: int) -> None:
    """Images are normalised votes: every value in [0, 1], none NaN."""
    flat = images.reshape(len(images), -1)
    bad = ~((flat >= 0) & (flat <= 1))  # NaN fails both comparisons
    if bad.any():
        row, cell = np.argwhere(bad)[0]
        raise SchemaValidationError(
            f"{file.path}: image of sample {int(file.samples[done + row])} holds "
            f"{float(flat[row, cell]):g}, not within [0, 1]"
        )


def _file_images(path: Path, fmt: str, shape: tuple[int, int], rows: int) -> Iterator[np.ndarray]:
    """The images of one file, `rows` at a time, as float32 (n, n_rho, n_theta)."""
    try:
        if fmt == "parquet":
            yield from _parquet_images(path, shape, rows)
        else:
            yield from _npz_images(path, shape, rows)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, pa.ArrowException) as err:
        raise SchemaValidationError(f"{path}: unreadable dataset samples ({err})") from err


LIST_TYPES = (pa.types.is_list, pa.types.is_large_list, pa.types.is_fixed_size_list)


def _parquet_images(path: Path, shape: tuple[int, int], rows: int) -> Iterator[np.ndarray]:
    size = shape[0] * shape[1]
    reader = pq.ParquetFile(path)
    for batch in reader.iter_batches(batch_size=rows, columns=["image"]):
        column = batch.column(0)
        if not any(is_list(column.type) for is_list in LIST_TYPES):
            raise ValueError(
                f"its image column is {column.type}, not a list of {size} float32 values "
                "(one per Hough cell)"
            )
        if column.null_count:
            raise ValueError("an image is null")
        lengths = pc.list_value_length(column).to_numpy(zero_copy_only=False)
        if (lengths != size).any():
            raise ValueError(
                f"an image holds {int(lengths[lengths != size][0])} values, not {size}"
            )
        values = column.flatten().to_numpy(zero_copy_only=False)
        yield values.astype(np.float32, copy=False).reshape(-1, *shape)


def _npz_images(path: Path, shape: tuple[int, int], rows: int) -> Iterator[np.ndarray]:
    # np.savez stores members uncompressed, savez_compressed deflated: zipfile reads either as a
    # stream, so only `rows` images are ever held.
    with zipfile.ZipFile(path) as archive, archive.open("images.npy") as stream:
        version = np.lib.format.read_magic(stream)
        read_header = (
            np.lib.format.read_array_header_1_0
            if version == (1, 0)
            else np.lib.format.read_array_header_2_0
        )
        count_shape, fortran, dtype = read_header(stream)
        if dtype.hasobject or dtype.kind not in "fiu":
            raise ValueError(f"images are {dtype}, expected float32")
        if fortran and len(count_shape) > 1 and count_shape[0] > 1:
            raise ValueError("images are stored in Fortran order; write them in C order")
        if tuple(count_shape[1:]) != shape:
            raise ValueError(f"images of shape {tuple(count_shape)}, the manifest says {shape}")
        row_bytes = dtype.itemsize * shape[0] * shape[1]
        left = int(count_shape[0])
        while left:
            take = min(rows, left)
            data = stream.read(take * row_bytes)
            if len(data) != take * row_bytes:
                raise ValueError("images.npy is truncated")
            yield np.frombuffer(data, dtype).astype(np.float32).reshape(take, *shape)
            left -= take
