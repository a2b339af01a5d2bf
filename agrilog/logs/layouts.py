"""The PointCloud2 point layouts of the common LiDAR drivers, and packing a revolution into one.

- `ouster`: ouster-ros's "original" point (os_point.h): x, y, z, intensity FLOAT32 at 0, 4, 8,
  16; t UINT32 at 20 (ns after the stamp); reflectivity, ring, ambient UINT16 at 24, 26, 28;
  range UINT32 at 32 (mm); point_step 48. Organized (height = beams, ring 0 the top beam),
  NaN x, y, z where nothing returned.
- `velodyne`: velodyne_pointcloud's XYZIRT, packed: x, y, z, intensity FLOAT32 at 0..12, ring
  UINT16 at 16 (0 = the lowest beam), time FLOAT32 at 18 (s after the stamp); point_step 22.
  Unorganized (height 1), no-returns dropped, points in firing order.
- `hesai`: HesaiLidar_ROS_2.0's cloud, packed by its addPointField: x, y, z, intensity FLOAT32,
  ring UINT16 at 16, timestamp FLOAT64 at 18 (absolute seconds); point_step 26. Unorganized,
  no-returns dropped (unverified: whether the driver keeps zero-range points).
- `compact`: a packed XYZI cloud (x, y, z, intensity FLOAT32, point_step 16), organized with NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# PointField datatype codes (sensor_msgs/PointField).
UINT16, UINT32, FLOAT32, FLOAT64 = 4, 6, 7, 8
NUMPY_OF = {FLOAT32: "<f4", FLOAT64: "<f8", UINT16: "<u2", UINT32: "<u4"}
DATATYPE_OF = {np.dtype(v): k for k, v in NUMPY_OF.items()}


@dataclass(frozen=True)
class PointLayout:
    """A driver's point: (name, offset, datatype) fields, the step, and how the cloud is shaped."""

    name: str
    fields: tuple[tuple[str, int, int], ...]
    point_step: int
    organized: bool  # height = beams with NaN for no return, or height 1 with returns only

    def dtype(self) -> np.dtype:
        """The numpy structured dtype of one point."""
        return np.dtype(
            {
                "names": [f[0] for f in self.fields],
                "formats": [NUMPY_OF[f[2]] for f in self.fields],
                "offsets": [f[1] for f in self.fields],
                "itemsize": self.point_step,
            }
        )


_XYZ = (("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32))
LAYOUTS: dict[str, PointLayout] = {
    "ouster": PointLayout(
        "ouster",
        (
            *_XYZ,
            ("intensity", 16, FLOAT32),
            ("t", 20, UINT32),
            ("reflectivity", 24, UINT16),
            ("ring", 26, UINT16),
            ("ambient", 28, UINT16),
            ("range", 32, UINT32),
        ),
        48,
        organized=True,
    ),
    "velodyne": PointLayout(
        "velodyne",
        (*_XYZ, ("intensity", 12, FLOAT32), ("ring", 16, UINT16), ("time", 18, FLOAT32)),
        22,
        organized=False,
    ),
    "hesai": PointLayout(
        "hesai",
        (*_XYZ, ("intensity", 12, FLOAT32), ("ring", 16, UINT16), ("timestamp", 18, FLOAT64)),
        26,
        organized=False,
    ),
    "compact": PointLayout("compact", (*_XYZ, ("intensity", 12, FLOAT32)), 16, organized=True),
}
LAYOUT_NAMES: tuple[str, ...] = tuple(LAYOUTS)


@dataclass(frozen=True)
class Revolution:
    """One revolution of a spinning LiDAR as an image: rows are beams from the top down.

    `xyz` is in the cloud's own frame, NaN where nothing returned; `column_time_ns` is each
    column's firing time after the stamp; `firing_rows` the order of the rows within a column.
    """

    xyz: np.ndarray  # (beams, columns, 3)
    ranges: np.ndarray  # (beams, columns) m, NaN for no return
    intensity: np.ndarray  # (beams, columns)
    reflectivity: np.ndarray  # (beams, columns)
    column_time_ns: np.ndarray  # (columns,) integer ns
    stamp_s: float
    firing_rows: np.ndarray  # (beams,)


def pack_points(layout: PointLayout, rev: Revolution) -> tuple[np.ndarray, int, int]:
    """The cloud's points as the driver lays them out, with its height and width."""
    beams, columns = rev.ranges.shape
    if layout.organized:
        points = np.zeros(beams * columns, layout.dtype())
        r = rev.ranges.ravel()
        points["x"] = rev.xyz[..., 0].ravel()
        points["y"] = rev.xyz[..., 1].ravel()
        points["z"] = rev.xyz[..., 2].ravel()
        points["intensity"] = rev.intensity.ravel()
        if layout.name == "ouster":
            points["t"] = np.tile(rev.column_time_ns.astype(np.uint32), beams)
            points["reflectivity"] = rev.reflectivity.ravel().astype(np.uint16)
            points["ring"] = np.repeat(np.arange(beams, dtype=np.uint16), columns)
            points["ambient"] = 300
            points["range"] = np.where(np.isfinite(r), np.nan_to_num(r) * 1000.0, 0).astype(
                np.uint32
            )
        return points, beams, columns
    # Column by column, each column's beams in firing order; no-returns left out.
    order = rev.firing_rows
    rows = np.broadcast_to(order[None, :], (columns, beams))
    cols = np.broadcast_to(np.arange(columns)[:, None], (columns, beams))
    keep = np.isfinite(rev.ranges[rows, cols])
    rows, cols = rows[keep], cols[keep]
    points = np.zeros(rows.size, layout.dtype())
    points["x"] = rev.xyz[rows, cols, 0]
    points["y"] = rev.xyz[rows, cols, 1]
    points["z"] = rev.xyz[rows, cols, 2]
    points["intensity"] = rev.intensity[rows, cols]
    if layout.name == "velodyne":
        points["ring"] = (beams - 1 - rows).astype(np.uint16)  # ring 0 is the lowest beam
        points["time"] = (rev.column_time_ns[cols] * 1e-9).astype(np.float32)
    else:
        points["ring"] = rows.astype(np.uint16)
        points["timestamp"] = rev.stamp_s + rev.column_time_ns[cols] * 1e-9
    return points, 1, int(rows.size)
