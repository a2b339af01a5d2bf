from dataclasses import replace

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from agrilog.errors import MessageDecodeError
from agrilog.logs.layouts import LAYOUTS as DRIVER_LAYOUTS
from agrilog.logs.layouts import Revolution, pack_points
from agrilog.logs.pointcloud import cloud_fields, cloud_points
from agrilog.runs.cloud_pass import cloud_pass

STORE = get_typestore(Stores.ROS2_HUMBLE)
PointField = STORE.types["sensor_msgs/msg/PointField"]
PointCloud2 = STORE.types["sensor_msgs/msg/PointCloud2"]
Header = STORE.types["std_msgs/msg/Header"]
Time = STORE.types["builtin_interfaces/msg/Time"]


def make_cloud(points: np.ndarray, fields, height, width, *, big=False, row_step=None, data=None):
    step = points.dtype.itemsize
    raw = points.tobytes() if data is None else data
    return PointCloud2(
        header=Header(stamp=Time(sec=1, nanosec=0), frame_id="lidar"),
        height=height,
        width=width,
        fields=[PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big,
        point_step=step,
        row_step=row_step or step * width,
        data=np.frombuffer(raw, np.uint8),
        is_dense=False,
    )


def test_velodyne_packed_layout():
    # velodyne_pointcloud XYZIRT: x y z intensity f32, ring u16 @16, time f32 @18, point_step 22.
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "intensity", "ring", "time"],
            "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
            "offsets": [0, 4, 8, 12, 16, 18],
            "itemsize": 22,
        }
    )
    pts = np.zeros(5, dtype)
    pts["x"] = [1, 2, 3, 0, np.nan]
    pts["y"] = [0.5, 0.5, 0.5, 0, 1]
    pts["z"] = [0.1, 0.2, 0.3, 0, 1]
    pts["intensity"] = [10, 20, 30, 0, 5]
    fields = [
        ("x", 0, 7),
        ("y", 4, 7),
        ("z", 8, 7),
        ("intensity", 12, 7),
        ("ring", 16, 4),
        ("time", 18, 7),
    ]
    out, total = cloud_points(make_cloud(pts, fields, 1, 5))
    assert total == 5
    np.testing.assert_allclose(
        out, [[1, 0.5, 0.1, 10], [2, 0.5, 0.2, 20], [3, 0.5, 0.3, 30]], rtol=1e-6
    )


def test_big_endian_float64_without_intensity():
    dtype = np.dtype(
        {"names": ["x", "y", "z"], "formats": [">f8"] * 3, "offsets": [0, 8, 16], "itemsize": 24}
    )
    pts = np.zeros(3, dtype)
    pts["x"], pts["y"], pts["z"] = [1.5, -2, 3], [4, 5, 6], [7, 8, 9]
    out, _ = cloud_points(make_cloud(pts, [("x", 0, 8), ("y", 8, 8), ("z", 16, 8)], 1, 3, big=True))
    np.testing.assert_allclose(out[:, :3], [[1.5, 4, 7], [-2, 5, 8], [3, 6, 9]])
    assert (out[:, 3] == 0).all()


def test_organized_rows_with_padding():
    dtype = np.dtype(
        {"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "offsets": [0, 4, 8], "itemsize": 16}
    )
    grid = np.zeros(6, dtype)
    grid["x"] = np.arange(1, 7)
    grid["y"] = 1
    grid["z"] = 2
    rows = grid.reshape(2, 3)
    padded = b"".join(r.tobytes() + b"\xff" * 8 for r in rows)  # row_step 56 = 3 * 16 + 8
    msg = make_cloud(grid, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], 2, 3, row_step=56, data=padded)
    out, total = cloud_points(msg)
    assert total == 6
    np.testing.assert_allclose(out[:, 0], np.arange(1, 7))


def test_size_mismatch_names_the_numbers():
    dtype = np.dtype(
        {"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "offsets": [0, 4, 8], "itemsize": 12}
    )
    pts = np.zeros(10, dtype)
    msg = make_cloud(pts, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], 1, 20, data=pts.tobytes())
    with pytest.raises(
        MessageDecodeError,
        match=r"holds 120 bytes but width 20 x height 1 x point_step 12 needs 240",
    ):
        cloud_points(msg)


def test_missing_xyz_and_bad_offsets():
    dtype = np.dtype({"names": ["a"], "formats": ["<f4"], "offsets": [0], "itemsize": 4})
    pts = np.zeros(2, dtype)
    with pytest.raises(MessageDecodeError, match="without x, y, z"):
        cloud_points(make_cloud(pts, [("a", 0, 7)], 1, 2))
    dtype = np.dtype({"names": ["x"], "formats": ["<f4"], "offsets": [0], "itemsize": 12})
    pts = np.zeros(2, dtype)
    with pytest.raises(MessageDecodeError, match="does not fit point_step 12"):
        cloud_points(make_cloud(pts, [("x", 0, 7), ("y", 4, 7), ("z", 10, 7)], 1, 2))
    dtype = np.dtype({"names": ["x"], "formats": ["<f4"], "offsets": [0], "itemsize": 16})
    pts = np.zeros(2, dtype)
    twice = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("x", 12, 7)]  # which x is the point's?
    with pytest.raises(MessageDecodeError, match="field\\(s\\) 'x' listed twice"):
        cloud_points(make_cloud(pts, twice, 1, 2))
    padded = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("_", 12, 2), ("_", 13, 2)]
    assert len(cloud_points(make_cloud(pts, padded, 1, 2))[0]) == 0  # padding twice: fine


def _layout(fields, step, order="<"):
    """A structured dtype and PointField list for (name, offset, numpy kind) triples."""
    codes = {"f4": 7, "f8": 8, "u1": 2, "u2": 4, "u4": 6, "i2": 3}
    dtype = np.dtype(
        {
            "names": [f[0] for f in fields],
            "formats": [order + f[2] for f in fields],
            "offsets": [f[1] for f in fields],
            "itemsize": step,
        }
    )
    return dtype, [(n, o, codes[k]) for n, o, k in fields]


LAYOUTS = {
    # ouster-ros original layout, point_step 48.
    "ouster": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 16, "f4"),
                ("t", 20, "u4"), ("reflectivity", 24, "u2"), ("ring", 26, "u2"),
                ("ambient", 28, "u2"), ("range", 32, "u4")], 48),
    # velodyne XYZIRT, packed (point_step 22: unaligned floats after the first point).
    "velodyne": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4"),
                  ("ring", 16, "u2"), ("time", 18, "f4")], 22),
    "xyzi": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4")], 16),
    "xyz-f8-u1-intensity": ([("x", 0, "f8"), ("y", 8, "f8"), ("z", 16, "f8"),
                             ("intensity", 24, "u1")], 25),
    "xyz-no-intensity": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")], 12),
    "u2-intensity": ([("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "u2")], 14),
}  # fmt: skip


def _random_points(dtype: np.dtype, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = np.zeros(n, dtype)
    for name in dtype.names:
        kind = dtype.fields[name][0]
        if kind.kind == "f":
            pts[name] = rng.normal(0, 40, n)
        else:
            pts[name] = rng.integers(0, np.iinfo(kind).max, n, endpoint=True)
    # No-returns and edge values: NaN, inf, all zeros, float32 sums that overflow, negative zero.
    specials = [np.nan, np.inf, -np.inf, 0.0, -0.0, 3e38, np.float32(1.1754944e-38)]
    for axis in ("x", "y", "z"):
        at = rng.choice(n, n // 10, replace=False)
        pts[axis][at] = rng.choice(specials, at.size)
    pts[["x", "y", "z"]][rng.choice(n, n // 10, replace=False)] = (0, 0, 0)
    return pts


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("big", [False, True])
def test_compiled_decode_equals_numpy_decode(layout, big):
    # The numpy path warns about the NaN and overflowing sums it is fed on purpose.
    fields, step = LAYOUTS[layout]
    dtype, pointfields = _layout(fields, step, ">" if big else "<")
    pts = _random_points(dtype, 16 * 64, seed=len(layout))
    # Organized 16 x 64 with 8 bytes of row padding, so the row stride is not width * step.
    rows = pts.reshape(16, 64)
    data = b"".join(r.tobytes() + b"\x00" * 8 for r in rows)
    msg = make_cloud(pts, pointfields, 16, 64, big=big, row_step=64 * step + 8, data=data)
    fast, n_fast = cloud_points(msg)
    slow, n_slow = cloud_points(msg, compiled=False)
    assert n_fast == n_slow == 16 * 64
    assert fast.dtype == slow.dtype == np.float32 and fast.shape == slow.shape
    assert 0 < len(slow) < 16 * 64
    assert fast.tobytes() == slow.tobytes()  # bit for bit, NaN-free by construction


def _revolution(beams: int, columns: int, drop: float, rng) -> Revolution:
    """A revolution inside a 6 m cylinder (every ray returns), with a random share dropped."""
    azimuth = -np.linspace(0, 2 * np.pi, columns, endpoint=False)  # clockwise, as Velodyne spins
    elevation = np.radians(np.linspace(15, -15, beams))
    ranges = np.full((beams, columns), 6.0)
    ranges[rng.random(ranges.shape) < drop] = np.nan
    xyz = np.stack(
        [
            ranges * np.cos(elevation)[:, None] * np.cos(azimuth),
            ranges * np.cos(elevation)[:, None] * np.sin(azimuth),
            ranges * np.sin(elevation)[:, None] * np.ones(columns),
        ],
        axis=-1,
    )
    return Revolution(
        xyz=xyz,
        ranges=ranges,
        intensity=np.ones_like(ranges),
        reflectivity=np.ones_like(ranges),
        column_time_ns=np.arange(columns) * 100_000 // columns,
        stamp_s=1.0,
        firing_rows=np.arange(beams),
    )


def _pointfields(kind) -> list[tuple[str, int, int]]:
    """A driver layout's fields as `make_cloud` takes them."""
    return [(name, offset, datatype) for name, offset, datatype in kind.fields]


@pytest.mark.parametrize("layout", ["velodyne", "hesai"])
@pytest.mark.parametrize("drop", [0.0, 0.2, 0.4])
def test_a_cloud_without_its_no_returns_knows_how_many_went_missing(layout, drop):
    """Drivers that drop no-returns: the beams x firings estimate gives the missing share back."""
    rng = np.random.default_rng(7)
    kind = DRIVER_LAYOUTS[layout]
    points, height, width = pack_points(kind, _revolution(16, 900, drop, rng))
    fields = _pointfields(kind)
    cloud = cloud_fields(make_cloud(points, fields, height, width))
    assert cloud.n_total == width < 16 * 900 or drop == 0.0
    assert cloud.slots == 16 * 900
    assert abs((1 - width / cloud.slots) - drop) < 0.02
    # The same points in another order tell nothing: no more room than points.
    rng.shuffle(points)
    assert cloud_fields(make_cloud(points, fields, height, width)).slots == width


@pytest.mark.parametrize("layout", sorted(DRIVER_LAYOUTS))
def test_scattered_drop_outs_read_as_one_point_holes_and_runs_of_misses_do_not(layout):
    """health_holes: rain's scattered misses, not the sky, a blocked sector or a shuffled cloud."""
    kind = DRIVER_LAYOUTS[layout]
    fields = _pointfields(kind)

    def holes(rev: Revolution, shuffle: bool = False) -> float:
        points, height, width = pack_points(kind, rev)
        if shuffle:
            np.random.default_rng(1).shuffle(points)
        cloud = cloud_fields(make_cloud(points, fields, height, width))
        return cloud_pass(cloud, np.eye(3), np.inf, (-np.inf, np.inf)).holes

    rng = np.random.default_rng(3)
    for drop in (0.1, 0.25):  # each firing of the best beam lost with this chance
        assert abs(holes(_revolution(16, 900, drop, rng)) - drop * (1 - drop)) < 0.03
    clean = _revolution(16, 900, 0.0, rng)
    assert holes(clean) == 0.0
    # The top four beams see only sky, and a leaf blocks 60 degrees of every beam.
    ranges = clean.ranges.copy()
    ranges[:4] = np.nan
    azimuth = np.degrees(np.arctan2(clean.xyz[..., 1], clean.xyz[..., 0]))
    ranges[np.abs(azimuth - 90) < 30] = np.nan
    xyz = np.where(np.isfinite(ranges)[..., None], clean.xyz, np.nan)
    assert holes(replace(clean, ranges=ranges, xyz=xyz)) == 0.0
    if not kind.organized:  # points out of the beam's order say nothing of its firings
        assert np.isnan(holes(_revolution(16, 900, 0.1, rng), shuffle=True))


def _turned(points: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """The points turned about z by `angles` (radians), one each."""
    out = points.copy()
    c, s = np.cos(angles), np.sin(angles)
    out["x"] = c * points["x"] - s * points["y"]
    out["y"] = s * points["x"] + c * points["y"]
    return out


def test_holes_count_the_whole_revolution_through_jitter_and_kept_no_returns():
    kind = DRIVER_LAYOUTS["velodyne"]
    fields = _pointfields(kind)
    rng = np.random.default_rng(5)

    def holes(points: np.ndarray) -> float:
        return cloud_fields(make_cloud(points, fields, 1, len(points))).holes

    clean = _revolution(16, 1800, 0.0, rng)
    points, _, _ = pack_points(kind, clean)
    # A beam that returns every firing, its azimuths jittered by 2 % of a firing: no holes, and
    # not "more returns than firings" either.
    jitter = rng.normal(0.0, 0.02 * 2 * np.pi / 1800, len(points))
    assert holes(_turned(points, jitter)) == 0.0
    # Rain on the second half of the revolution only: its holes are counted past the 1024
    # steps the firing interval is timed on.
    ranges = clean.ranges.copy()
    ranges[:, 900:][rng.random((16, 900)) < 0.2] = np.nan
    xyz = np.where(np.isfinite(ranges)[..., None], clean.xyz, np.nan)
    rained, _, _ = pack_points(kind, replace(clean, ranges=ranges, xyz=xyz))
    assert abs(holes(rained) - 0.2 * 0.8 / 2) < 0.02
    # A driver that keeps its no-returns as NaN points in an unorganized cloud.
    kept = points.copy()
    lost = rng.random(len(kept)) < 0.1
    for name in ("x", "y", "z"):
        kept[name][lost] = np.nan
    assert abs(holes(kept) - 0.1 * 0.9) < 0.02


def test_an_organized_cloud_with_a_row_per_firing_counts_its_holes_down_the_columns():
    # velodyne_pointcloud's organized cloud: a row per firing, a column per laser.
    rng = np.random.default_rng(6)
    rev = _revolution(16, 900, 0.2, rng)
    dtype = np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "itemsize": 12})
    points = np.zeros((900, 16), dtype)
    for k, name in enumerate(("x", "y", "z")):
        points[name] = rev.xyz[..., k].T
    fields = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]
    cloud = cloud_fields(make_cloud(points.reshape(-1), fields, 900, 16))
    done = cloud_pass(cloud, np.eye(3), np.inf, (-np.inf, np.inf))
    assert cloud.rows == 0 and abs(done.holes - 0.2 * 0.8) < 0.03


def _dual(beams: int, firings: int, drop: float, single: float, rng) -> Revolution:
    """A dual-return revolution: each firing's first and second return, as two columns in a row.

    A firing is lost whole with chance `drop`; one that returned sends its second return too
    unless it comes back once only (chance `single`, as a driver leaves out a second return
    equal to the first). The second return lies 30 % farther, on the same ray.
    """
    first = _revolution(beams, firings, drop, rng)
    ranges = np.repeat(first.ranges, 2, axis=1)
    ranges[:, 1::2] *= 1.3
    ranges[:, 1::2][rng.random((beams, firings)) < single] = np.nan
    xyz = np.repeat(first.xyz, 2, axis=1)
    xyz[:, 1::2] *= 1.3
    xyz = np.where(np.isfinite(ranges)[..., None], xyz, np.nan)
    return replace(
        first,
        xyz=xyz,
        ranges=ranges,
        intensity=np.ones_like(ranges),
        reflectivity=np.ones_like(ranges),
        column_time_ns=np.repeat(first.column_time_ns, 2),
    )


@pytest.mark.parametrize("layout", ["velodyne", "hesai"])
def test_a_dual_return_cloud_counts_its_firings_not_its_returns(layout):
    """Rain on a dual-return sensor: the missing share and the holes of its firings."""
    rng = np.random.default_rng(11)
    kind = DRIVER_LAYOUTS[layout]
    for drop in (0.0, 0.1, 0.25):
        points, height, width = pack_points(kind, _dual(16, 900, drop, 0.3, rng))
        cloud = cloud_fields(make_cloud(points, _pointfields(kind), height, width))
        assert cloud.n_total == width > 16 * 900 * (1 - drop)  # more points than firings
        assert (cloud.beams, cloud.firings) == (16, 900) and cloud.slots == 16 * 900
        missing = 1 - (cloud.n_total - cloud.second_returns) / cloud.slots
        assert abs(missing - drop) < 0.02
        assert abs(cloud.holes - drop * (1 - drop)) < 0.03
    # A single-return cloud has no second returns to take out.
    points, height, width = pack_points(kind, _revolution(16, 900, 0.1, rng))
    assert cloud_fields(make_cloud(points, _pointfields(kind), height, width)).second_returns == 0


def test_a_field_of_several_values_a_point_is_not_read():
    # intensity written as two values a point: the cloud reads as one without intensity, and a
    # coordinate of three values is refused in words (both once ended the ingest in a traceback).
    dtype = np.dtype(
        {
            "names": ["x", "y", "z", "intensity"],
            "formats": ["<f4", "<f4", "<f4", ("<f4", 2)],
            "offsets": [0, 4, 8, 12],
            "itemsize": 20,
        }
    )
    pts = np.zeros(3, dtype)
    pts["x"], pts["y"], pts["z"] = [1, 2, 3], [4, 5, 6], [7, 8, 9]
    fields = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7)]
    msg = make_cloud(pts, fields, 1, 3)
    msg.fields[3].count = 2
    for compiled in (True, False):
        got = cloud_fields(msg, compiled=compiled)
        assert got.intensity is None
        np.testing.assert_allclose(got.x, [1, 2, 3])
    out, _ = cloud_points(msg)
    np.testing.assert_allclose(out[:, :3], [[1, 4, 7], [2, 5, 8], [3, 6, 9]])
    msg.fields[0].count = 3
    with pytest.raises(MessageDecodeError, match="field 'x' holds 3 values a point"):
        cloud_fields(msg)
