"""Sensor-health statistics of one cloud, taken before the region-of-interest crop.

The Hough image the model sees is built from a crop of the canopy, so it hides much of what
shows a faulty sensor: returns that are missing, returns from dust or spray right in front of
the window, a blocked sector, a sensor knocked out of its mount. These few numbers per cloud
keep that evidence in `frames.parquet`, where a second, cheap detector (`agrilog.model.health`)
compares them with the training run's normal frames. Each is larger when the sensor is worse:

- `health_missing`: share of the revolution's points that hold no return (NaN or zero). An
  organized cloud carries every point; an unorganized one drops the no-returns, and its room
  is estimated from its `ring` field as beams x firings (`agrilog.logs.pointcloud`). Without a
  ring field it reads 0: the detector then learns a constant.
- `health_near`: share of the returns within `NEAR_M` of the sensor (dust, spray, a leaf).
- `health_gap_deg`: the widest azimuth sector, in `SECTOR_DEG` steps, without any return.
- `health_holes`: on the beam with the most returns, the share of its returns that come just
  after a hole one firing wide (`agrilog.logs.pointcloud.one_point_holes`). Rain, spray or a
  wet window scatter such holes over the ground too, which a clean sensor sees every firing;
  the sky, the canopy's gaps and a blocked sector leave runs instead. Where the missing share
  grows with the field (a wide lane, open sky), this does not. NaN where the cloud does not
  tell its beams and firings (an unorganized cloud without a ring field).
- `health_pitch_deg`, `health_roll_deg`: slopes of the ground plane in base_link axes, along
  and across the robot (a sensor knocked askew), fitted to the lowest return of each ground cell
  around the robot. They are kept apart because inside a row only the lane's strip of ground is
  seen, which fixes the pitch well and the roll poorly.
- `health_lane_blocked_m`, `health_lane_strips`: width of the robot's lane ahead that holds
  something standing above that ground plane (a person, a bin, a vehicle in the row), and which
  of the lane's strips hold it (a bit mask): `agrilog.runs.lane`.

The tallies come from the compiled pass over the points that also crops the cloud and keeps the
lane's corridor (`agrilog.runs.cloud_pass`); the ground fit is a least-squares plane on a few
hundred cells, and the lane's strips are counted over the corridor once the plane is known.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from agrilog.runs.lane import LANE_HALF_WIDTH_M, NO_LANE, lane_manifest, lane_statistics

NEAR_M = 1.5  # a return this close to the window is not the field's structure
SECTOR_DEG = 2.0  # azimuth resolution of the empty-sector search (coarser than any LiDAR's)
GROUND_CELL_M = 1.0
GROUND_RANGE_M = (2.0, 12.0)  # horizontal ranges of the ground cells the plane is fitted to
MIN_GROUND_CELLS = 12
# The ground can show in as few as a ninth of the cells: a sensor 2.3 m above a narrow
# vineyard (VLP-16/narrow) sees it in about 20 of 177 cells, canopy tops in the rest. A share of
# 0.3 then ran the plane through the canopy (pitch 4.7 deg median on clean frames). With fewer
# ground cells than the share, it still does.
GROUND_SHARE = 0.1  # share of cells taken as ground in each pass of the trimmed fit
GROUND_PASSES = 4
GROUND_INLIER_M = 0.2  # then the cells this close to it: the ground's roughness, not canopy
INLIER_PASSES = 2
HEALTH_COLUMNS = (
    "health_missing",
    "health_near",
    "health_gap_deg",
    "health_holes",
    "health_pitch_deg",
    "health_roll_deg",
    "health_lane_blocked_m",
    "health_lane_strips",
)
NO_HEALTH = dict.fromkeys(HEALTH_COLUMNS, float("nan"))


def health_manifest(lane_half_width_m: float = LANE_HALF_WIDTH_M) -> dict[str, Any]:
    """What run.json records of how the statistics were taken (schemas/run.schema.json)."""
    return {
        "columns": list(HEALTH_COLUMNS),
        "near_m": NEAR_M,
        "sector_deg": SECTOR_DEG,
        "ground_cell_m": GROUND_CELL_M,
        "ground_range_m": list(GROUND_RANGE_M),
        "ground_fit": {
            "share": GROUND_SHARE,
            "passes": GROUND_PASSES,
            "inlier_m": GROUND_INLIER_M,
            "inlier_passes": INLIER_PASSES,
        },
        "lane": lane_manifest(lane_half_width_m),
    }


def missing_share(n_valid: Any, room: Any) -> Any:
    """`health_missing`: the share of the revolution's room (points or slots) without a return."""
    return 1.0 - n_valid / room


def health_statistics(
    n_total: int,
    n_valid: int,
    near: int,
    gap_sectors: int,
    plane: tuple[float, float, float] | None,
    *,
    lane_xyz: np.ndarray | None,
    lane_half_width_m: float = LANE_HALF_WIDTH_M,
    holes: float = float("nan"),
) -> dict[str, float]:
    """The statistics from one cloud's tallies (`agrilog.runs.cloud_pass` counts them).

    `plane` is the ground's (a, b, c) of z = a x + b y + c, or None; `lane_xyz` the (N, 3)
    returns of the lane's corridor, in base_link axes, or None where the lane is tallied later
    (ingest, once the driven path is known); `holes` the decode's `health_holes`.
    """
    if n_total <= 0:
        return dict(NO_HEALTH)
    if plane is None:
        pitch = roll = float("nan")
    else:
        pitch, roll = (float(v) for v in np.degrees(np.arctan(np.abs(np.asarray(plane[:2])))))
    return {
        "health_missing": float(missing_share(n_valid, n_total)),
        "health_near": float(near / n_valid) if n_valid else 1.0,
        "health_gap_deg": float(gap_sectors) * SECTOR_DEG,
        "health_holes": float(holes),
        "health_pitch_deg": pitch,
        "health_roll_deg": roll,
        **(
            lane_statistics(lane_xyz, plane, lane_half_width_m) if lane_xyz is not None else NO_LANE
        ),
    }


@numba.njit(cache=True, nogil=True)
def trimmed_plane(x, y, z, share, passes):
    """(fitted, a, b, c) of z = a x + b y + c through the ground's cells (fitted False: degenerate).

    Least squares on the lowest `share` of the cells, `passes` times (the lowest in height, then
    the lowest against the plane of the pass before): the ground is the lower part of what the
    cells hold, however little of it shows. Then, `INLIER_PASSES` times, on every cell within
    `GROUND_INLIER_M` of that plane: the lowest cells alone lay it on the low side of the
    ground's roughness (5-7 cm under it in clean VLP-16 frames of a wide vineyard), and the
    lane's heights are taken above it.
    """
    k = min(max(int(share * z.size), MIN_GROUND_CELLS // 2), z.size)
    lowest = np.sort(z)
    keep = z <= lowest[k - 1]  # the lowest cells first, then the lowest against the plane
    fitted, a, b, c = _least_squares_plane(x, y, z, keep)
    while not fitted and k < z.size:  # the lowest cells in a line: take more of them
        k = min(2 * k, z.size)
        keep = z <= lowest[k - 1]
        fitted, a, b, c = _least_squares_plane(x, y, z, keep)
    if not fitted:
        return False, 0.0, 0.0, 0.0
    for _ in range(passes - 1):
        residual = z - (a * x + b * y + c)
        keep = residual <= np.sort(residual)[k - 1]
        fitted, a, b, c = _least_squares_plane(x, y, z, keep)
        if not fitted:
            return False, 0.0, 0.0, 0.0
    for _ in range(INLIER_PASSES):
        keep = np.abs(z - (a * x + b * y + c)) <= GROUND_INLIER_M
        if keep.sum() < MIN_GROUND_CELLS:
            break
        fitted, na, nb, nc = _least_squares_plane(x, y, z, keep)
        if not fitted:
            break
        a, b, c = na, nb, nc
    return True, a, b, c


@numba.njit(cache=True, nogil=True)
def _least_squares_plane(x, y, z, keep):
    """(fitted, a, b, c) of the least-squares plane through the kept cells.

    Normal equations by Cramer's rule (3x3), so no BLAS call (and no thread pool) for a few
    hundred cells.
    """
    sxx = sxy = sx = syy = sy = s1 = sxz = syz = sz = 0.0
    for i in range(z.size):
        if keep[i]:
            sxx += x[i] * x[i]
            sxy += x[i] * y[i]
            sx += x[i]
            syy += y[i] * y[i]
            sy += y[i]
            s1 += 1.0
            sxz += x[i] * z[i]
            syz += y[i] * z[i]
            sz += z[i]
    det = sxx * (syy * s1 - sy * sy) - sxy * (sxy * s1 - sy * sx) + sx * (sxy * sy - syy * sx)
    if abs(det) < 1e-12:
        return False, 0.0, 0.0, 0.0
    a = (sxz * (syy * s1 - sy * sy) - sxy * (syz * s1 - sy * sz) + sx * (syz * sy - syy * sz)) / det
    b = (sxx * (syz * s1 - sz * sy) - sxz * (sxy * s1 - sy * sx) + sx * (sxy * sz - syz * sx)) / det
    c = (
        sxx * (syy * sz - sy * syz) - sxy * (sxy * sz - syz * sx) + sxz * (sxy * sy - syy * sx)
    ) / det
    return True, a, b, c
