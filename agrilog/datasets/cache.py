"""The images training reads over and over, in an exact compact code in one temporary file.

A seeded shuffle needs random access, which parquet row groups and zip members do not give.
So the images of the splits training uses are streamed once (`SampleReader.image_batches`)
into an anonymous temporary file (unlinked at creation: a kill leaves nothing behind), and
each batch is read back with `os.preadv`. The file is read, not memory-mapped, so the pages
stay in the kernel's page cache and never count as the process's memory: peak memory is a
few batches whatever the dataset's size.

The code is exact. Images that agrilog wrote are normalised integer votes, which take at most
ceil(count_scale) + 1 distinct values; those are stored as one byte (two when count_scale
exceeds 255) indexing a table computed with `normalise`, 4x (2x) smaller than float32, and every
value is checked to decode to the very float32 it was. Data that does not fit the table (other
software, another numpy's rounding) is stored as float32 instead. Decoded batches are thus
bit-identical to the in-memory images, and so are training and its metrics.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Protocol

import numpy as np

from agrilog.datasets.stream import SampleReader
from agrilog.errors import AgrilogError
from agrilog.hough.transform import HoughParams, normalise

MAX_CODES = 1 << 16


class Images(Protocol):
    """What training reads: a sized set of images, by rows or in order."""

    def __len__(self) -> int: ...

    def take(self, rows: np.ndarray) -> np.ndarray:
        """float32 (len(rows), n_rho, n_theta) images of these rows, in this order."""
        ...

    def batches(self, size: int) -> Iterator[np.ndarray]:
        """Every image in order, `size` at a time."""
        ...


@dataclass(frozen=True)
class ArrayImages:
    """Images held in memory (small datasets, tests, the benchmark's baseline)."""

    images: np.ndarray

    def __len__(self) -> int:
        return len(self.images)

    def take(self, rows: np.ndarray) -> np.ndarray:
        """See `Images.take`."""
        return self.images[rows]

    def batches(self, size: int) -> Iterator[np.ndarray]:
        """See `Images.batches`."""
        for start in range(0, len(self.images), size):
            yield self.images[start : start + size]


def vote_table(hough: HoughParams) -> np.ndarray | None:
    """Every value `normalise` gives for integer votes, sorted; None when there are too many."""
    if hough.count_scale is None or np.ceil(hough.count_scale) + 2 > MAX_CODES:
        return None
    votes = np.arange(int(np.ceil(hough.count_scale)) + 2, dtype=np.int32)
    return np.unique(normalise(votes, hough.count_scale, hough.scaling))


class _InexactError(Exception):
    """A value the table does not hold exactly."""


class ImageCache:
    """An anonymous temporary file of coded images, and regions of it that act as `Images`."""

    def __init__(self, file: IO[bytes], table: np.ndarray | None, shape: tuple[int, int]) -> None:
        self.file, self.table, self.shape = file, table, shape
        if table is None:
            self.dtype = np.dtype(np.float32)
        else:
            self.dtype = np.dtype(np.uint8 if len(table) <= 256 else np.uint16)
        self.row_values = shape[0] * shape[1]
        self.row_bytes = self.row_values * self.dtype.itemsize

    def encode(self, images: np.ndarray) -> np.ndarray:
        """(n, n_rho * n_theta) codes of float32 images, exact or `_InexactError`."""
        flat = images.reshape(len(images), -1)
        if self.table is None:
            return np.ascontiguousarray(flat, np.float32)
        codes = np.minimum(np.searchsorted(self.table, flat), len(self.table) - 1)
        if not np.array_equal(self.table[codes], flat):
            raise _InexactError
        return codes.astype(self.dtype)

    def decode(self, codes: np.ndarray) -> np.ndarray:
        """float32 (n, n_rho, n_theta) images of their codes."""
        images = codes if self.table is None else self.table[codes]
        return images.reshape(len(codes), *self.shape)

    def write(self, rows: np.ndarray, images: np.ndarray) -> None:
        """Store images at these rows of the file (rows ascending within runs)."""
        codes = self.encode(images)
        fd = self.file.fileno()
        breaks = np.flatnonzero(np.diff(rows) != 1) + 1
        for start, stop in zip(np.r_[0, breaks], np.r_[breaks, len(rows)], strict=True):
            os.pwrite(fd, codes[start:stop].tobytes(), int(rows[start]) * self.row_bytes)

    def read(self, rows: np.ndarray) -> np.ndarray:
        """Decoded images of these rows (any order), one `preadv` each."""
        codes = np.empty((len(rows), self.row_values), self.dtype)
        fd = self.file.fileno()
        for k, row in enumerate(rows):
            got = os.preadv(fd, [memoryview(codes[k]).cast("B")], int(row) * self.row_bytes)
            if got != self.row_bytes:
                raise OSError(f"image cache: row {row} is short ({got} bytes)")
        return self.decode(codes)

    def read_range(self, start: int, count: int) -> np.ndarray:
        """Decoded images of `count` consecutive rows from `start`."""
        codes = np.empty((count, self.row_values), self.dtype)
        got = os.preadv(self.file.fileno(), [memoryview(codes).cast("B")], start * self.row_bytes)
        if got != codes.nbytes:
            raise OSError(f"image cache: rows {start}..{start + count} are short")
        return self.decode(codes)

    def close(self) -> None:
        """Close, and so delete, the file."""
        self.file.close()


@dataclass(frozen=True)
class CachedImages:
    """Consecutive rows of an `ImageCache`: one split's images."""

    cache: ImageCache
    start: int
    count: int

    def __len__(self) -> int:
        return self.count

    def take(self, rows: np.ndarray) -> np.ndarray:
        """See `Images.take`."""
        return self.cache.read(np.asarray(rows, np.int64) + self.start)

    def batches(self, size: int) -> Iterator[np.ndarray]:
        """See `Images.batches`."""
        for first in range(0, self.count, size):
            yield self.cache.read_range(self.start + first, min(size, self.count - first))


def cache_images(
    reader: SampleReader, groups: dict[str, np.ndarray], directory: Path
) -> tuple[ImageCache, dict[str, CachedImages]]:
    """Stream the images of each group of sample positions (ascending) into one cache file."""
    table = vote_table(reader.hough)
    while True:
        # The cache owns the file and closes it (`ImageCache.close`).
        try:
            file = tempfile.TemporaryFile(dir=directory)  # noqa: SIM115
        except OSError as err:
            raise AgrilogError(
                f"{directory}: cannot hold the training's image cache ({err.strerror})"
            ) from err
        cache = ImageCache(file, table, reader.shape)
        try:
            return cache, _fill(cache, reader, groups)
        except _InexactError:
            cache.close()
            table = None  # not normalised votes: keep float32
        except BaseException:
            cache.close()
            raise


def _fill(
    cache: ImageCache, reader: SampleReader, groups: dict[str, np.ndarray]
) -> dict[str, CachedImages]:
    row_of = np.full(len(reader.samples), -1, np.int64)
    regions, start = {}, 0
    for name, positions in groups.items():
        row_of[positions] = start + np.arange(len(positions))
        regions[name] = CachedImages(cache, start, len(positions))
        start += len(positions)
    for positions, images in reader.image_batches():
        rows = row_of[positions]
        wanted = rows >= 0
        if wanted.any():
            order = np.argsort(rows[wanted], kind="stable")
            cache.write(rows[wanted][order], images[wanted][order])
    return regions
