"""The npz layout, written member by member so that no step holds every image in memory.

`np.savez` needs every array whole. Here the images wait in a spill file beside the output (a
memory map, filled in sample order or at each sample's rank), and `write_npz` copies them into
the zip's `images.npy` member a slice at a time, behind the header `numpy.lib.format` writes.
The file is the same uncompressed zip of .npy members that `np.load(allow_pickle=False)` opens.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.lib import format as npy

from agrilog.datasets.stream import META_COLUMNS

IMAGE_DTYPE = np.dtype("<f4")
COPY_ROWS = 256  # images copied into the zip member at a time (16 MiB at 128 x 128)


def spill_path(path: Path) -> Path:
    """Where the images of `path` wait until it is written (removed afterwards)."""
    return path.with_name(path.name + ".images")


def open_spill(path: Path, count: int, shape: tuple[int, int]) -> np.memmap:
    """A writable (count, *shape) float32 map in the spill file of `path`."""
    spill = spill_path(path)
    spill.parent.mkdir(parents=True, exist_ok=True)
    if count == 0:
        spill.write_bytes(b"")
        return np.zeros((0, *shape), IMAGE_DTYPE)  # a map cannot be empty
    return np.lib.format.open_memmap(spill, "w+", IMAGE_DTYPE, (count, *shape))


def meta_arrays(meta: pd.DataFrame) -> dict[str, np.ndarray]:
    """One plain array per metadata column: strings as fixed-width unicode, Int8 NA as -1."""
    arrays = {}
    for name, kind in META_COLUMNS.items():
        column = meta[name]
        if kind == "string":
            arrays[name] = column.fillna("").astype(str).to_numpy(dtype=str)
        elif kind == "Int8":
            arrays[name] = column.astype("Int8").fillna(-1).to_numpy(np.int8)
        else:
            arrays[name] = column.to_numpy(kind)
    return arrays


def write_npz(path: Path, meta: pd.DataFrame, images: np.ndarray) -> None:
    """`images` (N, rows, cols) and the metadata columns as an uncompressed npz at `path`.

    The images are copied COPY_ROWS at a time, so a memory-mapped array stays on disk.
    """
    count, *shape = images.shape
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
        with archive.open("images.npy", "w", force_zip64=True) as member:
            header = {"descr": npy.dtype_to_descr(IMAGE_DTYPE), "fortran_order": False}
            npy.write_array_header_1_0(member, {**header, "shape": (count, *shape)})
            for start in range(0, count, COPY_ROWS):
                block = np.ascontiguousarray(images[start : start + COPY_ROWS], IMAGE_DTYPE)
                member.write(block.data)
        for name, array in meta_arrays(meta).items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                npy.write_array(member, array, allow_pickle=False)


def finish_spill(path: Path, meta: pd.DataFrame, images: np.ndarray) -> None:
    """Write the npz from the spilled images, then remove the spill file."""
    try:
        if isinstance(images, np.memmap):
            images.flush()
        write_npz(path, meta, images)
    finally:
        del images
        spill_path(path).unlink(missing_ok=True)
