"""LiDAR row tracking: the robot's deviation from the row it follows, seen in one cloud.

The rows of a block are parallel lines, so in the Hough accumulator of the canopy points they
are peaks that share one theta. The tracker takes the theta whose column is the most peaked (the
sum of squared votes is largest when every row collapses into few rho bins), reads the row
lines off that column's peaks, and refines them with a total-least-squares fit of parallel
lines through their points (one common direction, one offset each).

The line the robot follows is either a row it straddles (narrow vineyards, over-the-row robots)
or the middle between two neighbouring rows (wide vineyards). Both are candidates; the tracker
takes the one closest to the robot, and reports the frame lost when none lies within a quarter
of the row spacing, when too few points back the fit, or when no row is in sight.

Conventions (shared with GNSS tracking): the row's direction is taken the way the robot faces;
`lateral_m` is the signed distance of base_link from the line, positive when the robot is to
the line's left; `heading_rad` is the robot's yaw minus the line's direction.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import find_peaks

from agrilog.hough.transform import HoughParams, hough_votes, region_points

LOST = "lost"
ON_ROW = "on_row"
BETWEEN_ROWS = "between_rows"


_DEFAULT_REGION = HoughParams()


@dataclass(frozen=True)
class TrackerParams:
    """Region and resolution of the row tracker; `fuse` takes the region from the model.

    The defaults are HoughParams' default region; `for_region` gives the tracker the region a
    model's images were made from, so a dataset labelled with `--roi-ahead 12` is tracked over
    12 m too.
    """

    x_range: tuple[float, float] = _DEFAULT_REGION.x_range
    y_half_width: float = _DEFAULT_REGION.y_half_width
    z_band: tuple[float, float] = _DEFAULT_REGION.z_band
    max_angle_deg: float = 30.0  # rows are sought within this angle of the robot's heading
    rho_step_m: float = 0.05
    band_m: float = 0.3  # half width of a row's band of points around its line
    min_points: int = 40  # points a row line needs to count
    min_peak: float = 0.25  # a row peak holds at least this share of the strongest one

    def for_region(self, region: HoughParams) -> TrackerParams:
        """These settings over the region (x range, half width, height band) of `region`."""
        return replace(
            self,
            x_range=tuple(region.x_range),
            y_half_width=region.y_half_width,
            z_band=tuple(region.z_band),
        )

    def hough(self) -> HoughParams:
        """The Hough parameters of the tracker's accumulator (1 degree, rho_step_m)."""
        base = HoughParams(x_range=self.x_range, y_half_width=self.y_half_width, z_band=self.z_band)
        n_rho = int(np.ceil(2 * base.rho_limit / self.rho_step_m))
        return HoughParams(
            n_theta=180,
            n_rho=n_rho,
            x_range=self.x_range,
            y_half_width=self.y_half_width,
            z_band=self.z_band,
        )


@dataclass(frozen=True)
class RowTrack:
    """What the LiDAR says of the robot's place relative to the row it follows, in one frame."""

    lateral_m: float  # NaN when lost
    heading_rad: float  # NaN when lost
    mode: str  # on_row, between_rows or lost
    lines: int  # row lines found
    points: int  # points on those lines
    reason: str = ""  # why the frame is lost

    @property
    def lost(self) -> bool:
        """True when the tracker gave no deviation for this frame."""
        return self.mode == LOST


def _lost(reason: str, lines: int = 0, points: int = 0) -> RowTrack:
    return RowTrack(float("nan"), float("nan"), LOST, lines, points, reason)


def _parallel_fit(
    xy: np.ndarray, normal: np.ndarray, offsets: np.ndarray, band: float, min_points: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One total-least-squares pass: a shared normal and an offset per line, from its band."""
    rho = xy @ normal
    nearest = np.argmin(np.abs(rho[:, None] - offsets[None, :]), axis=1)
    inside = np.abs(rho - offsets[nearest]) <= band
    keep = [
        k for k in range(offsets.size) if np.count_nonzero(inside & (nearest == k)) >= min_points
    ]
    if not keep:
        return normal, np.zeros(0), np.zeros(0, int)
    scatter = np.zeros((2, 2))
    counts = []
    for k in keep:
        pts = xy[inside & (nearest == k)]
        centred = pts - pts.mean(axis=0)
        scatter += centred.T @ centred
        counts.append(len(pts))
    _, vectors = np.linalg.eigh(scatter)
    fitted = vectors[:, 0]  # the direction of least spread is the lines' common normal
    if fitted @ normal < 0:
        fitted = -fitted
    new_offsets = np.array([float(np.mean(xy[inside & (nearest == k)] @ fitted)) for k in keep])
    return fitted, new_offsets, np.array(counts)


def _follow_line(offsets: np.ndarray, spacing: float, base_rho: float) -> tuple[float, str]:
    """The line the robot follows: a row, or the middle between two rows; nearest to it.

    Best is interpolation between two rows on either side of the robot that lie a whole number
    of spacings apart (the fewer, the better): the rows' comb between them puts a line every
    half spacing, and each row's points, seen from the robot's side, sit a little towards it,
    biases that cancel across the robot. Without such a pair, the nearest row itself, then the
    comb stepped from the nearest row that has a neighbour one spacing away.
    """
    best: tuple[int, float, str] | None = None
    for i in np.flatnonzero(offsets < base_rho):
        for j in np.flatnonzero(offsets >= base_rho):
            gap = offsets[j] - offsets[i]
            m = int(np.round(gap / spacing))
            if m < 1 or abs(gap / spacing - m) > 0.25 or (best is not None and m >= best[0]):
                continue
            k = int(np.clip(np.round((base_rho - offsets[i]) / (gap / (2 * m))), 1, 2 * m - 1))
            line = float(offsets[i] + k * gap / (2 * m))
            if abs(line - base_rho) <= spacing / 4:
                best = (m, line, ON_ROW if k % 2 == 0 else BETWEEN_ROWS)
    if best is not None:
        return best[1], best[2]
    nearest = float(offsets[np.argmin(np.abs(offsets - base_rho))])
    if abs(nearest - base_rho) <= spacing / 4:
        return nearest, ON_ROW
    paired = [o for o in offsets if np.any(np.abs(np.abs(offsets - o) - spacing) <= 0.25 * spacing)]
    if not paired:
        return nearest, ON_ROW
    start = min(paired, key=lambda o: abs(o - base_rho))
    steps = int(np.clip(np.round((base_rho - start) / (spacing / 2)), -2, 2))
    return float(start + steps * spacing / 2), ON_ROW if steps % 2 == 0 else BETWEEN_ROWS


def track_rows(
    points: np.ndarray,
    spacing_m: float,
    base_xy: tuple[float, float],
    params: TrackerParams = TrackerParams(),
) -> RowTrack:
    """Track the row in one cloud: points (N, >=3) at the sensor, base_link axes.

    `base_xy` is base_link's origin in those coordinates (minus the LiDAR's lever arm).
    """
    hough = params.hough()
    xy = region_points(points, hough)
    if len(xy) < params.min_points:
        return _lost(f"{len(xy)} canopy points in the region")
    votes = hough_votes(xy[:, 0], xy[:, 1], hough).astype(np.float64)
    thetas = hough.thetas()
    near = np.abs(thetas - np.pi / 2) <= np.radians(params.max_angle_deg)
    columns = np.flatnonzero(near)
    best = int(columns[np.argmax((votes[:, columns] ** 2).sum(axis=0))])
    profile = np.convolve(votes[:, best], np.ones(3) / 3, mode="same")
    peaks, _ = find_peaks(
        profile,
        height=params.min_peak * profile.max(),
        distance=max(1, int(0.6 * spacing_m / params.rho_step_m)),
    )
    if peaks.size == 0:
        return _lost("no row line in sight")
    offsets = -hough.rho_limit + (peaks + 0.5) * (2 * hough.rho_limit / hough.n_rho)
    normal = np.array([np.cos(thetas[best]), np.sin(thetas[best])])
    band = min(params.band_m, 0.4 * spacing_m)
    for _ in range(2):
        normal, offsets, counts = _parallel_fit(xy, normal, offsets, band, params.min_points)
        if offsets.size == 0:
            return _lost("too few points on any row line")
    order = np.argsort(offsets)
    offsets, counts = offsets[order], counts[order]
    lines, support = int(offsets.size), int(counts.sum())
    if lines < 2:
        # One band of points fixes no direction: a post, a trunk or a headland object does too.
        return _lost("fewer than two row lines in sight", lines, support)
    # normal is the lines' left normal; their direction, taken forward, is normal turned -90 deg.
    heading = -float(np.arctan2(-normal[0], normal[1]))
    if abs(heading) > np.radians(params.max_angle_deg):
        return _lost(f"rows at {np.degrees(heading):+.0f} deg to the robot", lines, support)
    base_rho = float(np.asarray(base_xy) @ normal)
    line, mode = _follow_line(offsets, spacing_m, base_rho)
    lateral = base_rho - line
    if abs(lateral) > spacing_m / 4:
        return _lost(f"no row line within {spacing_m / 4:.2f} m of the robot", lines, support)
    return RowTrack(float(lateral), heading, mode, lines, support)
