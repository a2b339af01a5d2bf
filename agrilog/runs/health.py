"""Sensor-health statistics of one cloud, taken before the region-of-interest crop.

The Hough image the model sees is built from a crop of the canopy, so it hides much of what
shows a faulty sensor: returns that are missing, returns from dust or spray right in front of
the window, a blocked sector, a sensor knocked out of its mount. These few numbers per cloud
keep that evidence in `frames.parquet`, where a second, cheap detector (`agrilog.model.health`)
compares them with the training run's normal frames. Each is larger when the sensor is worse:

- `health_missing`: share of the cloud's points that hold no return (NaN or zero). An
  unorganised cloud drops those points, so it reads 0: the detector then learns a constant.
- `health_near`: share of the returns within `NEAR_M` of the sensor (dust, spray, a leaf).
- `health_gap_deg`: the widest azimuth sector, in `SECTOR_DEG` steps, without any return.
- `health_pitch_deg`, `health_roll_deg`: slopes of the ground plane in base_link axes, along
  and across the robot (a sensor knocked askew), fitted to the lowest return of each ground cell
  around the robot. They are kept apart because inside a row only the lane's strip of ground is
  seen, which fixes the pitch well and the roll poorly.
- `health_lane_blocked_m`, `health_lane_strips`: width of the robot's lane ahead that holds
  something standing above that ground plane (a person, a bin, a vehicle in the row), and which
  of the lane's strips hold it (a bit mask): `agrilog.runs.lane`.

Everything is one compiled pass over the points, a least-squares fit on a few hundred cells,
and one compiled pass over the points for the lane (it needs the fitted ground).
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from agrilog.runs.lane import LANE_HALF_WIDTH_M, lane_manifest, lane_statistics

NEAR_M = 1.5  # a return this close to the window is not the field's structure
SECTOR_DEG = 2.0  # azimuth resolution of the empty-sector search (coarser than any LiDAR's)
GROUND_CELL_M = 1.0
GROUND_RANGE_M = (2.0, 12.0)  # horizontal ranges of the ground cells the plane is fitted to
MIN_GROUND_CELLS = 12
GROUND_SHARE = 0.3  # share of cells taken as ground in each pass of the fit
GROUND_PASSES = 4
HEALTH_COLUMNS = (
    "health_missing",
    "health_near",
    "health_gap_deg",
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
        "lane": lane_manifest(lane_half_width_m),
    }


def cloud_health(
    points: np.ndarray,
    n_total: int,
    rotation: np.ndarray,
    lane_half_width_m: float = LANE_HALF_WIDTH_M,
) -> dict[str, float]:
    """The health statistics of one decoded cloud: (N, >=3) valid points in the sensor frame.

    `rotation` turns the sensor's axes into base_link's (the LiDAR mount), for the tilt;
    `lane_half_width_m` is half the width the robot sweeps (`agrilog.runs.lane`).
    """
    if n_total <= 0:
        return dict(NO_HEALTH)
    xyz = np.ascontiguousarray(points[:, :3], dtype=np.float32) @ rotation.T.astype(np.float32)
    n_sectors = round(360.0 / SECTOR_DEG)
    half = GROUND_RANGE_M[1]
    n_cells = int(np.ceil(2 * half / GROUND_CELL_M))
    grid = (np.float32(half), np.float32(GROUND_CELL_M), n_cells)
    near, occupied, ground = _one_pass(xyz, np.float32(NEAR_M), n_sectors, grid)
    plane = _ground_plane(ground, half, GROUND_CELL_M)
    n_valid = len(xyz)
    return {
        "health_missing": float(1.0 - n_valid / n_total),
        "health_near": float(near / n_valid) if n_valid else 1.0,
        "health_gap_deg": _widest_gap(occupied) * SECTOR_DEG,
        **_ground_slopes_deg(plane),
        **lane_statistics(xyz, plane, lane_half_width_m),
    }


@numba.njit(cache=True, nogil=True)
def _one_pass(xyz, near_m, n_sectors, grid):
    half, cell, n_cells = grid
    near = 0
    occupied = np.zeros(n_sectors, np.bool_)
    ground = np.full((n_cells, n_cells), np.inf, np.float32)
    near2 = near_m * near_m
    for i in range(xyz.shape[0]):
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        if x * x + y * y + z * z < near2:
            near += 1
        a = np.arctan2(y, x)
        k = int((a + np.pi) / (2 * np.pi) * n_sectors)
        occupied[min(max(k, 0), n_sectors - 1)] = True
        if -half <= x < half and -half <= y < half:
            cx, cy = int((x + half) / cell), int((y + half) / cell)
            if cx < n_cells and cy < n_cells and z < ground[cx, cy]:
                ground[cx, cy] = z
    return near, occupied, ground


def _widest_gap(occupied: np.ndarray) -> float:
    """Longest circular run of empty sectors (all of them when the cloud is empty)."""
    if not occupied.any():
        return float(occupied.size)
    # Rolled to start on an occupied sector, runs of empties lie between occupied ones.
    seen = np.flatnonzero(np.roll(occupied, -int(np.argmax(occupied))))
    return float(np.max(np.diff(np.r_[seen, occupied.size])) - 1)


def _ground_plane(ground: np.ndarray, half: float, cell: float) -> tuple[float, ...] | None:
    """(a, b, c) of z = a x + b y + c through the lowest cells (canopy trimmed away), or None."""
    x, y, z = _ground_cells(ground, half, cell)
    if z.size < MIN_GROUND_CELLS:
        return None
    return _trimmed_plane(x, y, z, GROUND_SHARE, GROUND_PASSES)


def _ground_slopes_deg(plane: tuple[float, ...] | None) -> dict[str, float]:
    """|Pitch| and |roll| of the ground plane, in degrees."""
    if plane is None:
        return {"health_pitch_deg": float("nan"), "health_roll_deg": float("nan")}
    pitch, roll = np.degrees(np.arctan(np.abs(np.asarray(plane[:2]))))
    return {"health_pitch_deg": float(pitch), "health_roll_deg": float(roll)}


@numba.njit(cache=True, nogil=True)
def _trimmed_plane(x, y, z, share, passes):
    # Least squares z = a x + b y + c on the lowest `share` of the cells, `passes` times: the
    # ground is the lower part of what the cells hold. Normal equations by Cramer's rule (3x3),
    # so no BLAS call (and no thread pool) for a few hundred cells.
    n = z.size
    keep = np.ones(n, np.bool_)
    k = max(int(share * n), 3)
    a = b = c = 0.0
    for _ in range(passes):
        sxx = sxy = sx = syy = sy = s1 = sxz = syz = sz = 0.0
        for i in range(n):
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
            return None
        a = (
            sxz * (syy * s1 - sy * sy) - sxy * (syz * s1 - sy * sz) + sx * (syz * sy - syy * sz)
        ) / det
        b = (
            sxx * (syz * s1 - sz * sy) - sxz * (sxy * s1 - sy * sx) + sx * (sxy * sz - syz * sx)
        ) / det
        c = (
            sxx * (syy * sz - sy * syz) - sxy * (sxy * sz - syz * sx) + sxz * (sxy * sy - syy * sx)
        ) / det
        residual = z - (a * x + b * y + c)
        cut = np.sort(residual)[k - 1]
        keep = residual <= cut
    return a, b, c


def _ground_cells(ground: np.ndarray, half: float, cell: float) -> tuple[np.ndarray, ...]:
    """Centres and lowest z of the filled cells within GROUND_RANGE_M of the sensor."""
    centres = -half + (np.arange(ground.shape[0]) + 0.5) * cell
    gx, gy = np.meshgrid(centres, centres, indexing="ij")
    r = np.hypot(gx, gy)
    use = np.isfinite(ground) & (r >= GROUND_RANGE_M[0]) & (r <= GROUND_RANGE_M[1])
    return gx[use], gy[use], ground[use].astype(np.float64)
