"""One compiled pass over a cloud: valid points, mount rotation, health tallies and the ROI crop.

It also keeps the returns of the robot's lane ahead (`agrilog.runs.lane`), whatever the region
of interest: the lane's strips are counted against the ground plane, which is known only at
the end of the pass.

Ingest spent most of its main thread here as separate steps: the decode packed the valid points,
the health statistics and the crop each rotated them with a BLAS matmul (slow for 3 columns) and
ran their own loop. Now each point is read once from the message's field views and goes through
all of it while it is in registers; only the kept region of interest is written out.

The results are the separate steps' bit for bit. The rotation is the chain of fused
multiply-adds that OpenBLAS's FMA kernels compute for a k = 3 product
(`fma(z, r2, fma(y, r1, x * r0))`; a BLAS without FMA would round differently, by an ulp),
and every comparison keeps its float32 operands; tests/test_roi.py and tests/test_cloud_pass.py
hold it to numpy's matmul.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from agrilog.logs.pointcloud import CloudFields, is_return
from agrilog.runs.health import (
    GROUND_CELL_M,
    GROUND_PASSES,
    GROUND_RANGE_M,
    GROUND_SHARE,
    MIN_GROUND_CELLS,
    NEAR_M,
    NO_HEALTH,
    SECTOR_DEG,
    health_statistics,
    trimmed_plane,
)
from agrilog.runs.lane import (
    LANE_AHEAD_M,
    LANE_HALF_WIDTH_M,
    LANE_PATH_MARGIN_M,
    LANE_STRIP_M,
    lane_strip_count,
)

# atan2f errs by an ulp or two (about 5e-7 rad near +-pi): a point this far (rad) inside a
# sector's edges lies in that sector whatever the rounding of the arctangent.
SECTOR_MARGIN = 1e-5
# The health statistics' constants, as the kernel reads them (numba freezes globals, so a
# division by a one-metre cell costs nothing).
_N_SECTORS = round(360.0 / SECTOR_DEG)
_HALF = GROUND_RANGE_M[1]
_N_CELLS = int(np.ceil(2 * _HALF / GROUND_CELL_M))
_EDGES = -np.pi + np.arange(_N_SECTORS + 1) * (2 * np.pi / _N_SECTORS)
_EDGE_COS, _EDGE_SIN = np.cos(_EDGES), np.sin(_EDGES)


@dataclass(frozen=True)
class CloudPass:
    """What the pass gives: the cropped points and the tallies the health statistics come from."""

    roi: np.ndarray  # (M, 4) float32 x, y, z, intensity in base_link axes, sensor origin;
    # a view of its (4, M) transpose, whose rows the cloud writer copies
    n_valid: int
    near: int  # valid returns within NEAR_M
    gap_sectors: int  # the widest run of SECTOR_DEG sectors without a return
    plane: tuple[float, float, float] | None  # ground z = a x + b y + c; None: too few cells
    lane: np.ndarray  # (K, 3) float32 x, y, z of the returns in the lane's corridor
    holes: float  # `health_holes`: counted here along an organized cloud's rows, or the decode's

    def health(
        self, n_total: int, lane_half_width_m: float, *, lane: bool = True
    ) -> dict[str, float]:
        """The health statistics of the cloud (`agrilog.runs.health`); `lane` False: NaN there."""
        return health_statistics(
            n_total, self.n_valid, self.near, self.gap_sectors, self.plane,
            lane_xyz=self.lane if lane else None, lane_half_width_m=lane_half_width_m,
            holes=self.holes,
        )  # fmt: skip


def cloud_pass(
    fields: CloudFields,
    rotation: np.ndarray,
    range_m: float,
    z_range: tuple[float, float],
    lane_half_width_m: float = LANE_HALF_WIDTH_M,
) -> CloudPass:
    """Run the pass over a cloud's fields; `rotation` turns the sensor's axes into base_link's."""
    cell_x, cell_y, in_range = _ground_cells(_N_CELLS, _HALF, GROUND_CELL_M)
    has_intensity = fields.intensity is not None
    z0, z1 = z_range
    # The corridor's half-width as lane.py counts it, and as far again as the driven path may
    # take it sideways, widened by a float32 step: this pass keeps a superset of the returns
    # that `lane_statistics` counts.
    lane_half = lane_strip_count(lane_half_width_m) * LANE_STRIP_M / 2 + LANE_PATH_MARGIN_M
    lane_half = np.nextafter(np.float32(lane_half), np.float32(np.inf))
    # Plain arrays and scalars only: numba types a tuple of arrays in Python (about 1 ms).
    roi, lane, n_valid, near, gap, fitted, a, b, c, holes = _pass(
        fields.x,
        fields.y,
        fields.z,
        fields.intensity if has_intensity else fields.x,
        has_intensity,
        fields.checked,
        fields.rows,
        np.ascontiguousarray(rotation.T, dtype=np.float32),
        cell_x,
        cell_y,
        in_range,
        np.float32(range_m),
        np.float32(z0),
        np.float32(z1),
        np.float32(LANE_AHEAD_M[0]),
        np.float32(LANE_AHEAD_M[1]),
        lane_half,
    )
    plane = (a, b, c) if fitted else None
    holes = holes if fields.rows > 0 else fields.holes
    return CloudPass(roi.T, n_valid, near, gap, plane, lane.T, float(holes))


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
    everything = (float("inf"), (float("-inf"), float("inf")))
    fields = CloudFields.of_points(points, n_total)
    tally = cloud_pass(fields, rotation, *everything, lane_half_width_m)
    return tally.health(n_total, lane_half_width_m)


def roi_points(
    points: np.ndarray, rotation: np.ndarray, range_m: float, z_range: tuple[float, float]
) -> np.ndarray:
    """Rotate (N, 4) x, y, z, intensity into base_link axes; keep |x|, |y| <= range and z in range.

    Bounds compare in float32, as numpy compares a float32 array with a Python float. The
    result is a view into an array with room for every input point.
    """
    return cloud_pass(CloudFields.of_points(points), rotation, range_m, z_range).roi


@lru_cache(maxsize=4)
def _ground_cells(n_cells: int, half: float, cell: float) -> tuple[np.ndarray, ...]:
    """Centres of the ground cells (x, y, float64) and whether each lies within GROUND_RANGE_M."""
    centres = -half + (np.arange(n_cells) + 0.5) * cell
    gx, gy = np.meshgrid(centres, centres, indexing="ij")
    r = np.hypot(gx, gy)
    use = (r >= GROUND_RANGE_M[0]) & (r <= GROUND_RANGE_M[1])
    return gx, gy, use


@intrinsic
def _fma32(typingctx, a, b, c):
    """Fused multiply-add a * b + c, rounded once (LLVM's fma: one instruction where the CPU has it)."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):
        f32 = ir.FloatType()
        fma = builder.module.declare_intrinsic(
            "llvm.fma", [f32], ir.FunctionType(f32, [f32, f32, f32])
        )
        return builder.call(fma, args)

    return sig, codegen


@numba.njit(cache=True, nogil=True)
def _pass(
    x, y, z, intensity, has_intensity, checked, rows, rt, cell_x, cell_y, in_range, r, z0, z1,
    lane_x0, lane_x1, lane_half,
):  # fmt: skip
    n_sectors, n_cells = _N_SECTORS, _N_CELLS
    half, cell, near_m = np.float32(_HALF), np.float32(GROUND_CELL_M), np.float32(NEAR_M)
    edge_cos, edge_sin = _EDGE_COS, _EDGE_SIN
    roi = np.empty((4, x.size), np.float32)  # by column: the cloud writer copies rows of it
    lane = np.empty((3, x.size), np.float32)
    occupied = np.zeros(n_sectors, np.bool_)
    ground = np.full((n_cells, n_cells), np.inf, np.float32)
    near2 = near_m * near_m
    n_valid = near = j = k_lane = 0
    last = -1  # the sector of the last point that took the arctangent
    # One-point holes along each row of an organized cloud (`one_point_holes`, whose count
    # this is): its returns, and those that follow a single no-return after a return.
    # The last three firings of the row, one bit each (1: returned): 0b101 is such a hole.
    width = x.size // rows if rows > 0 else 0
    best_returns = best_holes = returns = holes = history = column = 0
    for i in range(x.size):
        xi, yi, zi = x[i], y[i], z[i]
        returned = checked or is_return(xi, yi, zi)  # the decode's test
        if width > 0:
            history = ((history << 1) | returned) & 7
            returns += returned
            holes += history == 5
            column += 1
            if column == width:
                if returns > best_returns:
                    best_returns, best_holes = returns, holes
                returns = holes = history = column = 0
        if not returned:
            continue
        n_valid += 1
        px, py, pz = np.float32(xi), np.float32(yi), np.float32(zi)
        bx = _fma32(pz, rt[2, 0], _fma32(py, rt[1, 0], px * rt[0, 0]))
        by = _fma32(pz, rt[2, 1], _fma32(py, rt[1, 1], px * rt[0, 1]))
        bz = _fma32(pz, rt[2, 2], _fma32(py, rt[1, 2], px * rt[0, 2]))
        # Health: near returns, occupied azimuth sectors, the lowest return of each ground cell.
        if bx * bx + by * by + bz * bz < near2:
            near += 1
        # A point well inside the sector of the point before adds nothing, and one well inside
        # the next sector along the sweep marks that one; only the others take the arctangent.
        # Neighbours in a scan share a sector or step to the next, so few points need it.
        sector = -1
        if last >= 0:
            ex, ey = np.float64(bx), np.float64(by)
            margin = SECTOR_MARGIN * SECTOR_MARGIN * (ex * ex + ey * ey)
            lo = ey * edge_cos[last] - ex * edge_sin[last]  # r sin(angle - sector start)
            hi = ex * edge_sin[last + 1] - ey * edge_cos[last + 1]  # r sin(sector end - angle)
            if lo > 0 and hi > 0 and lo * lo > margin and hi * hi > margin:
                sector = last
            else:
                k = (last + (1 if hi <= 0 else -1)) % n_sectors  # past the end, or the start
                lo = ey * edge_cos[k] - ex * edge_sin[k]
                hi = ex * edge_sin[k + 1] - ey * edge_cos[k + 1]
                if lo > 0 and hi > 0 and lo * lo > margin and hi * hi > margin:
                    sector = last = k
                    occupied[k] = True
        if sector < 0:  # NaN and inf from an overflowing rotation land here too
            a = np.arctan2(by, bx)
            k = int((a + np.pi) / (2 * np.pi) * n_sectors)
            last = min(max(k, 0), n_sectors - 1)
            occupied[last] = True
        if -half <= bx < half and -half <= by < half:
            cx, cy = int((bx + half) / cell), int((by + half) / cell)
            if cx < n_cells and cy < n_cells:  # a store whatever bz: no branch to mispredict
                ground[cx, cy] = min(ground[cx, cy], bz)
        # The region of interest.
        if abs(bx) <= r and abs(by) <= r and z0 <= bz <= z1:
            roi[0, j] = bx
            roi[1, j] = by
            roi[2, j] = bz
            roi[3, j] = np.float32(intensity[i]) if has_intensity else np.float32(0.0)
            j += 1
        # The lane's corridor, at every height: its strips are counted above the ground plane.
        if lane_x0 <= bx < lane_x1 and -lane_half < by < lane_half:
            lane[0, k_lane] = bx
            lane[1, k_lane] = by
            lane[2, k_lane] = bz
            k_lane += 1
    fitted, a, b, c = _ground_plane(ground, cell_x, cell_y, in_range)
    gap = _widest_gap(occupied)
    holes = best_holes / best_returns if best_returns else np.nan
    return roi[:, :j], lane[:, :k_lane], n_valid, near, gap, fitted, a, b, c, holes


@numba.njit(cache=True, nogil=True)
def _widest_gap(occupied):
    """Longest circular run of empty sectors (all of them when the cloud is empty)."""
    n = occupied.size
    start = -1
    for i in range(n):
        if occupied[i]:
            start = i
            break
    if start < 0:
        return n
    widest = run = 0
    for step in range(1, n + 1):  # once round, from the first occupied sector back to it
        if occupied[(start + step) % n]:
            widest = max(widest, run)
            run = 0
        else:
            run += 1
    return widest


@numba.njit(cache=True, nogil=True)
def _ground_plane(ground, cell_x, cell_y, in_range):
    """The trimmed ground plane through the filled cells in range, in the cells' C order."""
    n = 0
    for i in range(ground.shape[0]):
        for j in range(ground.shape[1]):
            if in_range[i, j] and np.isfinite(ground[i, j]):
                n += 1
    gx, gy, gz = np.empty(n), np.empty(n), np.empty(n)
    m = 0
    for i in range(ground.shape[0]):
        for j in range(ground.shape[1]):
            if in_range[i, j] and np.isfinite(ground[i, j]):
                gx[m], gy[m], gz[m] = cell_x[i, j], cell_y[i, j], np.float64(ground[i, j])
                m += 1
    if n < MIN_GROUND_CELLS:
        return False, 0.0, 0.0, 0.0
    return trimmed_plane(gx, gy, gz, GROUND_SHARE, GROUND_PASSES)
