"""The one compiled pass over a cloud gives what the separate steps give, bit for bit."""

import numba
import numpy as np
import pytest

from agrilog.logs.pointcloud import CloudFields, cloud_fields, cloud_points
from agrilog.runs import cloud_pass as cp
from agrilog.runs.transforms import RigidTransform

from .test_pointcloud import LAYOUTS, _layout, _random_points, make_cloud


@numba.njit
def _sectors_by_arctangent(x, y, n_sectors):
    """The sector of every point, each from its own arctangent (what the pass must equal)."""
    occupied = np.zeros(n_sectors, np.bool_)
    for i in range(x.size):
        k = int((np.arctan2(y[i], x[i]) + np.pi) / (2 * np.pi) * n_sectors)
        occupied[min(max(k, 0), n_sectors - 1)] = True
    return occupied


def _widest_gap_numpy(occupied: np.ndarray) -> int:
    if not occupied.any():
        return occupied.size
    seen = np.flatnonzero(np.roll(occupied, -int(np.argmax(occupied))))
    return int(np.max(np.diff(np.r_[seen, occupied.size])) - 1)


def _gaps(points: np.ndarray) -> tuple[int, int]:
    """The widest gap from the pass and from an arctangent per (rotated) point."""
    fields = CloudFields.of_points(points)
    got = cp.cloud_pass(fields, np.eye(3), np.inf, (-np.inf, np.inf)).gap_sectors
    xyz = points[:, :3] @ np.eye(3, dtype=np.float32)  # the rotation turns -0.0 into 0.0
    return got, _widest_gap_numpy(_sectors_by_arctangent(xyz[:, 0], xyz[:, 1], cp._N_SECTORS))


def test_sector_shortcut_equals_an_arctangent_per_point():
    # Sparse clouds, so that every point's sector shows in the widest gap. A point mid-sector,
    # then one a hair inside that sector's edge (where the arctangent may round across it),
    # then the +-pi seam, the origin and signed zeros.
    rng = np.random.default_rng(3)
    n = cp._N_SECTORS
    width = 2 * np.pi / n
    for _ in range(1500):
        k = rng.integers(0, n)
        edge = -np.pi + (k + rng.integers(0, 2)) * width
        hair = rng.uniform(0, 4e-7) * (1 if edge < -np.pi + (k + 0.5) * width else -1)
        angle = np.r_[-np.pi + (k + 0.5) * width, edge + hair, np.pi, -np.pi]
        angle = np.r_[angle, rng.uniform(-np.pi, np.pi, 4)]
        r = rng.uniform(0.5, 40, angle.size)
        xy = np.column_stack([r * np.cos(angle), r * np.sin(angle)]).astype(np.float32)
        xy[rng.random(len(xy)) < 0.05] = (0.0, 0.0)
        xy[rng.random(len(xy)) < 0.05, 1] = -0.0
        points = np.column_stack([xy, np.ones(len(xy)), np.zeros(len(xy))]).astype(np.float32)
        got, want = _gaps(points)
        assert got == want


def test_steps_to_the_next_sector_equal_an_arctangent_per_point():
    # Short sweeps as a scan line makes them: each point in the sector after or before the
    # last one (across the +-pi seam too), some a hair inside that sector's edge, a few jumps.
    rng = np.random.default_rng(5)
    n = cp._N_SECTORS
    width = 2 * np.pi / n
    for _ in range(1500):
        k, sweep = int(rng.integers(0, n)), []
        for _ in range(rng.integers(3, 25)):
            k = (k + int(rng.choice([1, -1, 0, 7], p=[0.45, 0.35, 0.1, 0.1]))) % n
            start = -np.pi + k * width
            if rng.random() < 0.3:  # a hair inside one of the sector's edges
                hair = rng.uniform(0, 4e-7)
                sweep.append(start + hair if rng.random() < 0.5 else start + width - hair)
            else:
                sweep.append(start + rng.uniform(0, width))
        angle = np.asarray(sweep)
        r = rng.uniform(0.5, 40, angle.size)
        xy = np.column_stack([r * np.cos(angle), r * np.sin(angle)]).astype(np.float32)
        points = np.column_stack([xy, np.ones(len(xy)), np.zeros(len(xy))]).astype(np.float32)
        got, want = _gaps(points)
        assert got == want


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("big", [False, True])
def test_pass_over_the_fields_equals_decode_rotate_and_crop(layout, big):
    fields, step = LAYOUTS[layout]
    dtype, pointfields = _layout(fields, step, ">" if big else "<")
    pts = _random_points(dtype, 16 * 64, seed=len(layout) + 7)
    for name in ("x", "y", "z"):  # within float32, so that rotated points stay finite
        pts[name] = np.where(np.abs(pts[name]) > 1e30, 1.0, pts[name])
    msg = make_cloud(pts, pointfields, 16, 64, big=big)
    decoded, total = cloud_points(msg, compiled=False)
    mount = RigidTransform.from_xyz_yaw((0.5, 0.0, 1.2), np.radians(-31.0))
    rotation = mount.rotation @ np.array([[0.98, 0, 0.2], [0, 1, 0], [-0.2, 0, 0.98]])
    done = cp.cloud_pass(cloud_fields(msg), rotation, 30.0, (-20.0, 20.0))
    xyz = decoded[:, :3] @ rotation.T.astype(np.float32)  # the BLAS product ingest used before
    keep = (np.abs(xyz[:, 0]) <= 30) & (np.abs(xyz[:, 1]) <= 30) & (np.abs(xyz[:, 2]) <= 20)
    expected = np.column_stack([xyz[keep], decoded[keep, 3]]).astype(np.float32)
    assert done.n_valid == len(decoded) and total == 16 * 64
    assert 0 < len(done.roi) < len(decoded)
    assert done.roi.tobytes() == expected.tobytes()
    # The health tallies are the same whether the pass reads the fields or decoded points.
    again = cp.cloud_pass(CloudFields.of_points(decoded, total), rotation, 30.0, (-20.0, 20.0))
    assert (again.near, again.gap_sectors, again.plane) == (done.near, done.gap_sectors, done.plane)
    # The one-point holes the pass counts along the rows are its reference's, the numpy decode's
    # (a big-endian cloud takes that reference in both calls, so only its value is checked).
    reference = cloud_fields(msg, compiled=False).holes
    assert 0 < done.holes < 1 and (big or done.holes == reference)
