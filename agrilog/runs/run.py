"""A run on disk: `run.json`, `frames.parquet` (one row per cloud of the log) and `clouds.parquet`.

`clouds.parquet` holds the region-of-interest points of the kept frames, one row per point
(`frame`, `x`, `y`, `z`, `intensity`, float32), in the *sensor frame with base_link axes*:
origin at the LiDAR, x forward, y left, z up of the robot. Row groups follow frame order, so a
reader can stream it frame by frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from agrilog.errors import SchemaValidationError
from agrilog.geo.projection import Projection
from agrilog.manifest import read_input_manifest, require_columns

RUN_MANIFEST = "run.json"
FRAME_KEYS = ("frame", "stamp_ns", "status", "reason", "x", "y", "yaw", "sensor_x", "sensor_y")
"""What every later stage reads of frames.parquet: a file without them is not a run's."""
FRAMES_FILE = "frames.parquet"
CLOUDS_FILE = "clouds.parquet"
# Never null: a required column carries no definition levels, which parquet would otherwise
# encode for every point (a quarter of the writer's CPU).
CLOUD_SCHEMA = pa.schema(
    [
        pa.field("frame", pa.uint32(), nullable=False),
        pa.field("x", pa.float32(), nullable=False),
        pa.field("y", pa.float32(), nullable=False),
        pa.field("z", pa.float32(), nullable=False),
        pa.field("intensity", pa.float32(), nullable=False),
    ]
)


def in_run_order(frames: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The frames' positions run by run in time order, and where each run starts among them.

    What a statistic carried from frame to frame needs (the steady rule, the lane's hold),
    whatever order a table holds its frames in (`run` and `stamp_ns` where it has them).
    """
    keys = [c for c in ("run", "stamp_ns") if c in frames]
    order = (
        np.lexsort([frames[c].to_numpy() for c in reversed(keys)])
        if keys
        else np.arange(len(frames))
    )
    runs = frames["run"].to_numpy()[order] if "run" in frames else np.zeros(len(frames))
    return order, np.r_[True, runs[1:] != runs[:-1]][: len(frames)]


def _clouds_writer(path: Path) -> pq.ParquetWriter:
    """clouds.parquet's writer: no codec, and a dictionary for the frame column only.

    Coordinates are noise to dictionaries and codecs (lz4 made a 10-minute run's file 0.4 %
    larger).
    """
    return pq.ParquetWriter(
        path, CLOUD_SCHEMA, compression="none", use_dictionary=["frame"],
        write_statistics=["frame"],
    )  # fmt: skip


class CloudWriter:
    """Streams frames' points into clouds.parquet, a row group per batch of frames.

    Row groups are packed, encoded and written on a background thread (numpy copies and pyarrow
    release the GIL), so the next frames decode meanwhile; at most one group is in flight and
    one filling, which bounds memory.
    """

    def __init__(self, path: Path, frames_per_group: int = 64) -> None:
        self._writer = _clouds_writer(path)
        self._pending: list[tuple[int, np.ndarray]] = []
        self._per_group = frames_per_group
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="clouds-parquet")
        self._inflight: Future | None = None
        self.points = 0

    def add(self, frame: int, points: np.ndarray) -> None:
        """Queue one frame's (N, 4) float32 points."""
        self._pending.append((frame, points))
        self.points += len(points)
        if len(self._pending) >= self._per_group:
            self.flush()

    def flush(self) -> None:
        """Write the queued frames as one row group."""
        if not self._pending:
            return
        group, self._pending = self._pending, []
        self._wait()
        self._inflight = self._thread.submit(self._write_group, group)

    def _write_group(self, group: list[tuple[int, np.ndarray]]) -> None:
        """On the writer thread: pack the frames column by column (one copy) and write them."""
        counts = [len(p) for _, p in group]
        frames = np.repeat(np.array([f for f, _ in group], np.uint32), counts)
        columns = np.empty((4, len(frames)), np.float32)
        at = 0
        for (_, points), n in zip(group, counts, strict=True):
            columns[:, at : at + n] = points.T
            at += n
        table = pa.table([pa.array(frames), *map(pa.array, columns)], schema=CLOUD_SCHEMA)
        self._writer.write_table(table)

    def _wait(self) -> None:
        if self._inflight is not None:
            self._inflight.result()  # re-raises a write error here, in the caller's thread
            self._inflight = None

    def close(self) -> None:
        """Flush and finish the file."""
        try:
            self.flush()
            self._wait()
        finally:
            self._thread.shutdown(wait=True)
            self._writer.close()


def drop_clouds(path: Path, frames: set[int]) -> None:
    """Rewrite clouds.parquet without the points of `frames`, row group by row group.

    For the rare frame dropped once its cloud was written (`agrilog.runs.clock_steps`), so the
    file keeps holding the kept frames' points only.
    """
    source = pq.ParquetFile(path)
    kept = path.with_name(path.name + ".kept")
    unwanted = pa.array(sorted(frames), pa.uint32())
    with _clouds_writer(kept) as writer:
        for group in range(source.num_row_groups):
            table = source.read_row_group(group)
            writer.write_table(table.filter(pc.invert(pc.is_in(table["frame"], unwanted))))
    source.close()
    kept.replace(path)


@dataclass(frozen=True)
class Run:
    """An ingested run, opened for reading."""

    path: Path
    manifest: dict[str, Any]
    frames: pd.DataFrame

    @property
    def projection(self) -> Projection:
        """The projected CRS of every x/y in the run."""
        return Projection.from_epsg(int(self.manifest["crs"]["epsg"]))

    @property
    def kept(self) -> pd.DataFrame:
        """The frames with a pose and points."""
        return self.frames[self.frames["status"] == "kept"]

    def iter_clouds(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (frame, (N, 4) float32 points) for every kept frame, streaming."""
        try:
            parquet = pq.ParquetFile(self.path / CLOUDS_FILE)
        except (OSError, pa.ArrowException) as err:
            raise unreadable_table(self.path / CLOUDS_FILE, err) from err
        carry_frame, carry = None, []
        for group in range(parquet.num_row_groups):
            try:
                table = parquet.read_row_group(group)
            except (OSError, pa.ArrowException) as err:
                raise SchemaValidationError(
                    f"{self.path / CLOUDS_FILE}: row group {group} unreadable ({err})"
                ) from err
            frames = table.column("frame").to_numpy()
            pts = np.column_stack(
                [table.column(c).to_numpy() for c in ("x", "y", "z", "intensity")]
            )
            if frames.size == 0:
                continue
            cuts = np.flatnonzero(np.diff(frames)) + 1
            starts = np.concatenate([[0], cuts])
            ends = np.concatenate([cuts, [frames.size]])
            for a, b in zip(starts, ends, strict=True):
                frame = int(frames[a])
                if carry_frame is not None and frame != carry_frame:
                    yield carry_frame, np.concatenate(carry)
                    carry = []
                carry_frame = frame
                carry.append(pts[a:b])
        if carry_frame is not None:
            yield carry_frame, np.concatenate(carry)


def unreadable_table(path: Path, err: Exception) -> SchemaValidationError:
    """The error for a run's parquet table that cannot be read: missing, or what Arrow said."""
    if not path.exists():
        return SchemaValidationError(
            f"{path}: missing from the run directory (copied in part?); ingest the log again"
        )
    return SchemaValidationError(f"{path}: unreadable ({err})")


def load_run(path: Path) -> Run:
    """Open a run directory written by `agrilog ingest`."""
    path = Path(path)
    manifest = read_input_manifest(path, "run")
    try:
        frames = pd.read_parquet(path / FRAMES_FILE)
    except (OSError, pa.ArrowException) as err:
        raise unreadable_table(path / FRAMES_FILE, err) from err
    require_columns(path / FRAMES_FILE, frames.columns, FRAME_KEYS, "a run's frame table")
    return Run(path=path, manifest=manifest, frames=frames)
