"""Decode sensor_msgs/PointCloud2 with numpy from its own field descriptors.

Any point_step, field offsets and datatypes, either endianness, organized or not (ouster-ros,
velodyne, packed layouts): the message's `fields` become a structured dtype that views the data
buffer without a per-point Python loop. No-return points (NaN, or all-zero coordinates as older
drivers emit) are dropped.

Where the coordinates and intensity are native-endian scalars (every common driver), one
compiled pass over those field views selects and packs the points; otherwise numpy does it with
whole-array operations. Both give the same array, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numba
import numpy as np

from agrilog.errors import MessageDecodeError

# sensor_msgs/PointField datatype codes.
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_DATATYPE_NAMES = {1: "INT8", 2: "UINT8", 3: "INT16", 4: "UINT16", 5: "INT32", 6: "UINT32"}


NO_STRUCTURE = (0, 0, float("nan"), 0)  # beams, firings, holes, second returns: none told


@numba.njit(inline="always")
def is_return(x, y, z):
    """Whether a point is a return, tested in the fields' own precision.

    A NaN or an overflow in the sum, or all-zero coordinates (older drivers' no-returns), is not.
    """
    return np.isfinite(x + y + z) and (x != 0 or y != 0 or z != 0)


@lru_cache(maxsize=64)
def _dtype(
    fields: tuple[tuple[str, int, int, int], ...], point_step: int, bigendian: bool
) -> np.dtype:
    order = ">" if bigendian else "<"
    names, formats, offsets = [], [], []
    for name, offset, datatype, count in fields:
        if datatype not in _DATATYPES:
            raise MessageDecodeError(f"field {name!r} has unknown PointField datatype {datatype}")
        base = np.dtype(order + _DATATYPES[datatype])
        size = base.itemsize * max(count, 1)
        if offset < 0 or offset + size > point_step:
            raise MessageDecodeError(
                f"field {name!r} at offset {offset} does not fit point_step {point_step}"
            )
        if not name or name in names or count > 1:
            continue  # padding fields, duplicates and arrays a point carry nothing we read
        names.append(name)
        formats.append(base)
        offsets.append(offset)
    return np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )


@dataclass(frozen=True)
class CloudFields:
    """A cloud's x, y, z and intensity as 1-D arrays a compiled pass reads without a copy.

    Where the fields are native-endian scalars they view the message's data, every point, and
    `checked` is False (the no-returns are still among them); otherwise they are the columns of
    the numpy decode, whose points are the valid ones already (`checked`).
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    intensity: np.ndarray | None  # None: the cloud has no intensity field
    n_total: int  # points the message carried
    checked: bool
    beams: int = 0  # of an unorganized cloud with a ring field: its highest ring + 1; else 0
    firings: int = 0  # and the firings its revolution holds (`revolution_slots`)
    holes: float = float("nan")  # one-point holes along its best beam (`one_point_holes`);
    # NaN where the cloud pass counts them instead (`CloudPass.holes`)
    rows: int = 0  # of an organized cloud read in place whose rows are beams: the pass counts
    second_returns: int = 0  # of a dual-return cloud: returns of a firing after its first

    @property
    def slots(self) -> int:
        """Points the revolution could have returned: what `health_missing` is a share of.

        An organized cloud carries a point for every beam and firing, returned or not. An
        unorganized one carries only the returns; where it has a `ring` field its room is
        estimated as beams x firings, from this revolution alone (ingest then takes the run's
        constants: a revolution whose top beam saw only sky shows a ring fewer, one that lost
        most of its returns too few firings). A dual-return cloud's second returns take no room:
        a firing that returned twice is one slot.
        """
        return max(self.n_total - self.second_returns, self.beams * self.firings)

    @classmethod
    def of_points(cls, points: np.ndarray, n_total: int | None = None) -> CloudFields:
        """Fields over decoded valid points: (N, 3) x, y, z or (N, >=4) with intensity."""
        pts = np.asarray(points, np.float32)
        intensity = pts[:, 3] if pts.shape[1] > 3 else None
        total = len(pts) if n_total is None else n_total
        return cls(pts[:, 0], pts[:, 1], pts[:, 2], intensity, total, True)


def cloud_fields(msg: Any, *, compiled: bool = True) -> CloudFields:
    """Check a PointCloud2 against its own descriptors and give its fields (see CloudFields).

    `compiled=False` forces the numpy decode (the reference the compiled passes are tested
    against).

    Raises:
        MessageDecodeError: the sizes or fields do not match the data.

    """
    view = _point_view(msg)
    if view is None:
        empty = np.zeros(0, np.float32)
        return CloudFields(empty, empty, empty, None, 0, True)
    has_intensity = "intensity" in view.dtype.names
    height = int(msg.height)
    beams, firings, holes, second = revolution_slots(view) if height == 1 else NO_STRUCTURE
    in_place = compiled and _compilable(view.dtype)
    # The pass that reads every point anyway counts an organized cloud's holes along its rows;
    # here only where it cannot: a row per firing, or the packed points of the numpy decode.
    rows = height if in_place and height > 1 and beams_in_rows(height, int(msg.width)) else 0
    if height > 1 and not rows:
        holes = one_point_holes(view, height)
    if in_place:
        intensity = view["intensity"] if has_intensity else None
        return CloudFields(
            view["x"], view["y"], view["z"], intensity, view.size, False,
            beams, firings, holes, rows, second,
        )  # fmt: skip
    points = _valid_points_numpy(view)
    intensity = points[:, 3] if has_intensity else None
    return CloudFields(
        points[:, 0],
        points[:, 1],
        points[:, 2],
        intensity,
        view.size,
        True,
        beams,
        firings,
        holes,
        second_returns=second,
    )


def one_point_holes(view: np.ndarray, height: int) -> float:
    """`health_holes` of an organized cloud: its rows are the beams, its columns the firings.

    The compiled cloud pass counts the same along the rows it reads (`runs.cloud_pass`); this is
    its reference, and what the numpy decode (fields it cannot compile) uses.

    The share of the best-returned beam's returns that follow a single no-return which itself
    follows a return: a hole one firing wide. Rain, spray on the window or a wet window scatter
    such holes over everything, the ground included, that the sensor otherwise sees every
    firing; the sky and the canopy's gaps leave runs of no-returns, and a blocked sector one
    wide run. The beam with the most returns is the one that sees most of the ground.
    """
    width = view.size // height
    x, y, z = view["x"], view["y"], view["z"]
    if not _compilable(view.dtype):  # big-endian: the same values in native order
        if any(c.dtype.shape for c in (x, y, z)):
            return float("nan")
        x, y, z = (c.astype(c.dtype.newbyteorder("=")) for c in (x, y, z))
    if beams_in_rows(height, width):
        return _beam_holes(x, y, z, height, width, width, 1)
    return _beam_holes(x, y, z, width, height, 1, width)


def beams_in_rows(height: int, width: int) -> bool:
    """Whether an organized cloud's rows are its beams, not its firings.

    ouster-ros lays 16-128 rows of 512-2048 firings; velodyne_pointcloud's organized cloud a row
    per firing and a column per laser. A spinning LiDAR fires more often than it has beams.
    """
    return height <= width


@numba.njit(cache=True, nogil=True)
def _beam_holes(x, y, z, beams, firings, beam_step, firing_step):
    # The cloud pass's count (`runs.cloud_pass._pass`), with strides: the last three firings of
    # the beam, one bit each (1: returned), read 0b101 after a one-point hole.
    best_returns, best_holes = 0, 0
    for beam in range(beams):
        returns = holes = history = 0
        for c in range(firings):
            i = beam * beam_step + c * firing_step
            returned = is_return(x[i], y[i], z[i])
            history = ((history << 1) | returned) & 7
            returns += returned
            holes += history == 5
        if returns > best_returns:
            best_returns, best_holes = returns, holes
    return best_holes / best_returns if best_returns else np.nan


MIN_RING_STEPS = 32  # azimuth steps of one beam needed to trust its firing interval
MAX_RING_STEPS = 1024  # steps enough for the median (the holes are counted over all of them)
MAX_RINGS = 512
# Two returns of a beam this close in azimuth (rad) are one firing's: a dual-return driver
# gives both the same azimuth, up to float32 rounding (1e-7). The finest firing step of the
# sensor profiles is 2 pi / 2048 = 3e-3 rad.
SAME_FIRING_RAD = 1e-4


def revolution_slots(view: np.ndarray) -> tuple[int, int, float, int]:
    """(beams, firings, holes, second returns) of an unorganized cloud with a `ring` field.

    0, 0, NaN, 0 where the cloud tells none of it.

    Drivers such as velodyne_pointcloud and Hesai's drop the no-returns, so the count of points
    says nothing of what went missing (rain, a wet window). The beams are the highest ring + 1;
    the firings a revolution holds are 2 pi over the median azimuth step between successive
    returns of the beam with the most returns. That median is the firing interval as long as
    most successive returns are neighbours, so under half of them missing: ingest therefore
    takes the run's median firings and its most beams for every such cloud (runs/align.py).
    Points in another order than the beam's own (a filtered or shuffled cloud) give a median
    step far too large, and so no more slots than points. Big-endian fields are not read here
    (no driver writes them): such a cloud's room is its points, as before.

    `holes` is `health_holes` (`one_point_holes`) on that beam: the share of its steps that
    span two firings. It is NaN where the firings are not known, or where the beam has more
    than 1.5 returns a firing (points out of the beam's order).

    A dual-return driver (Velodyne's and Hesai's in dual mode) sends a firing's second return
    beside its first, at the same azimuth: such returns, counted over every beam as the last
    value, are not steps, and take no room of their own (`CloudFields.slots`).
    """
    if "ring" not in view.dtype.names or view.size < MIN_RING_STEPS:
        return NO_STRUCTURE
    ring = view["ring"]
    if ring.dtype.kind not in "iu" or ring.shape != view.shape or not ring.dtype.isnative:
        return NO_STRUCTURE
    if not (view["x"].dtype.isnative and view["y"].dtype.isnative):
        return NO_STRUCTURE
    return _ring_slots(view["x"], view["y"], ring)


@numba.njit(cache=True, nogil=True)
def _ring_slots(x, y, ring):
    counts = np.zeros(MAX_RINGS, np.int64)
    last_x, last_y = np.zeros(MAX_RINGS), np.zeros(MAX_RINGS)  # 0, 0: no return yet
    near = np.sin(SAME_FIRING_RAD) ** 2
    top = second = 0
    for i in range(ring.size):
        r = int(ring[i])
        if r < 0 or r >= MAX_RINGS:
            return 0, 0, np.nan, 0
        counts[r] += 1
        top = max(top, r)
        xi, yi = np.float64(x[i]), np.float64(y[i])
        if not (np.isfinite(xi) and np.isfinite(yi)) or (xi == 0 and yi == 0):
            continue
        if _same_azimuth(last_x[r], last_y[r], xi, yi, near):
            second += 1
        last_x[r], last_y[r] = xi, yi
    beam = int(np.argmax(counts))
    steps = np.empty(counts[beam], np.float64)
    k, returns, last = 0, 0, np.nan
    near_x = near_y = 0.0
    for i in range(ring.size):
        if ring[i] != beam:
            continue
        xi, yi = np.float64(x[i]), np.float64(y[i])
        if not (np.isfinite(xi) and np.isfinite(yi)) or (xi == 0 and yi == 0):
            continue  # a no-return the cloud kept: the step to the next return spans it
        if _same_azimuth(near_x, near_y, xi, yi, near):
            continue  # the firing's second return
        near_x, near_y = xi, yi
        returns += 1
        a = np.arctan2(yi, xi)
        d = abs((a - last + np.pi) % (2 * np.pi) - np.pi)  # either spin direction
        if np.isfinite(d):  # NaN: the first return
            steps[k] = d
            k += 1
        last = a
    if k < MIN_RING_STEPS:
        return top + 1, 0, np.nan, second  # too few returns to time the firings: the run's
    firing = np.median(steps[: min(k, MAX_RING_STEPS)])
    firings = round(2 * np.pi / firing)
    if returns > 1.5 * firings:
        return top + 1, firings, np.nan, second  # not in the beam's order
    holes = 0
    for d in steps[:k]:  # the whole revolution's steps, not only those the median read
        if 1.5 * firing < d < 2.5 * firing:
            holes += 1
    return top + 1, firings, holes / k, second


@numba.njit(inline="always")
def _same_azimuth(ax, ay, bx, by, near):
    """Whether b lies in a's direction from the sensor, within SAME_FIRING_RAD (a = 0, 0: no)."""
    cross = ax * by - ay * bx
    dot = ax * bx + ay * by
    return dot > 0 and cross * cross <= near * (ax * ax + ay * ay) * (bx * bx + by * by)


def cloud_points(msg: Any, *, compiled: bool = True) -> tuple[np.ndarray, int]:
    """Return the valid points of a PointCloud2 as an (N, 4) float32 array x, y, z, intensity.

    Also returns the number of points the message carried, so that the caller can report how many
    were no-returns. Intensity is 0 where the cloud has no intensity field. `compiled=False`
    forces the numpy path (the reference the compiled pass is tested against).

    Raises:
        MessageDecodeError: the sizes or fields do not match the data.

    """
    view = _point_view(msg)
    if view is None:
        return np.zeros((0, 4), np.float32), 0
    if compiled and _compilable(view.dtype):
        x, y, z = view["x"], view["y"], view["z"]
        has_intensity = "intensity" in view.dtype.names
        return _pack_valid(
            x, y, z, view["intensity"] if has_intensity else x, has_intensity
        ), view.size
    return _valid_points_numpy(view), view.size


def _point_view(msg: Any) -> np.ndarray | None:
    """The message's points as a 1-D structured view of its data; None when it holds none."""
    height, width, step, row_step = (
        int(msg.height),
        int(msg.width),
        int(msg.point_step),
        int(msg.row_step),
    )
    data = msg.data
    fields = tuple((f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields)
    if step <= 0 or height < 0 or width < 0:
        raise MessageDecodeError(
            f"point_step {step}, height {height}, width {width} describe no points"
        )
    if row_step < width * step:
        raise MessageDecodeError(
            f"row_step {row_step} is smaller than width {width} x point_step {step}"
        )
    need = row_step * (height - 1) + width * step if height else 0
    if len(data) < need:
        raise MessageDecodeError(
            f"data holds {len(data)} bytes but width {width} x height {height} x point_step {step} needs {need}"
        )
    listed = [f[0] for f in fields]
    names = set(listed)
    twice = [n for n in ("x", "y", "z", "intensity") if listed.count(n) > 1]
    if twice:  # which of the two is the point's x? (repeated padding fields are harmless)
        raise MessageDecodeError(f"field(s) {', '.join(map(repr, twice))} listed twice")
    if not {"x", "y", "z"} <= names:
        raise MessageDecodeError(f"PointCloud2 without x, y, z fields (has {sorted(names)})")
    for name, _, datatype, count in fields:
        if name in ("x", "y", "z") and datatype not in (7, 8):
            kind = _DATATYPE_NAMES.get(datatype, f"datatype {datatype}")
            raise MessageDecodeError(
                f"field {name!r} is {kind}; coordinates must be FLOAT32 or FLOAT64"
            )
        if name in ("x", "y", "z") and count > 1:
            raise MessageDecodeError(
                f"field {name!r} holds {count} values a point; a coordinate is one"
            )
    dtype = _dtype(fields, step, bool(msg.is_bigendian))
    if height == 0 or width == 0:
        return None
    buffer = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data
    return np.ndarray(
        (height, width), dtype=dtype, buffer=buffer, strides=(row_step, step)
    ).reshape(-1)


def _compilable(dtype: np.dtype) -> bool:
    """Whether the compiled pass can read the fields: native byte order, one value per point."""
    for name in ("x", "y", "z", "intensity"):
        if name in dtype.names:
            base = dtype.fields[name][0]
            if base.shape or not base.isnative:
                return False
    return True


def _valid_points_numpy(view: np.ndarray) -> np.ndarray:
    x, y, z = view["x"], view["y"], view["z"]
    # NaN anywhere fails x + y + z; all-zero points are the no-returns of older drivers.
    total = x + y + z
    valid = np.isfinite(total) & ((x != 0) | (y != 0) | (z != 0))
    out = np.empty((int(valid.sum()), 4), np.float32)
    out[:, 0] = x[valid]
    out[:, 1] = y[valid]
    out[:, 2] = z[valid]
    out[:, 3] = view["intensity"][valid] if "intensity" in view.dtype.names else 0.0
    return out


@numba.njit(cache=True, nogil=True)
def _pack_valid(x, y, z, intensity, has_intensity):
    """`_valid_points_numpy` in one pass over the strided field views, without temporaries."""
    out = np.empty((x.size, 4), np.float32)
    j = 0
    for i in range(x.size):
        xi, yi, zi = x[i], y[i], z[i]
        if is_return(xi, yi, zi):  # as numpy computes the sum: NaN or overflow fails
            out[j, 0] = xi
            out[j, 1] = yi
            out[j, 2] = zi
            out[j, 3] = 0.0
            if has_intensity:
                out[j, 3] = intensity[i]
            j += 1
    return out[:j].copy()
