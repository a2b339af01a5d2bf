"""Where each frame stands: in a row's normal zone, its transition ends, or the headland.

Each row gets a corridor: its line buffered by half its spacing with flat ends, so corridors of
neighbouring rows tile the field. Its *normal* zone is the same corridor with both end points
shifted `shift` metres inwards (the paper's 5 m). A frame is

- **normal** inside a normal zone with its heading along the row (either direction, within the
  heading gate),
- **transition** elsewhere inside a corridor (the last metres before an end point, or heading
  across the row),
- **anomalous** outside every corridor: the headland and its U-turns.

`headland_margin` (default 0, the paper's rule) widens the transition beyond the end points:
frames in the first metres of headland, whose sensor still looks into the rows, then count as
transition instead of anomalous.

`sight_share` (default 0: off, the paper's rule) looks at what the sensor sees rather than where
it stands: a headland frame whose region of interest (the Hough box ahead of the sensor, turned
by the heading) has at least that share of its axis inside the rows' corridors is transition.
It catches the approach to a row and the turn across the row ends, whatever the headland's
width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import shapely
from shapely.geometry import LineString, Polygon
from shapely.ops import substring

from agrilog.datasets.stream import ANOMALOUS, LABELS, NORMAL, TRANSITION
from agrilog.geo.field import Field, Row

__all__ = [
    "ANOMALOUS",
    "LABELS",
    "NORMAL",
    "TRANSITION",
    "RowZones",
    "along_row",
    "label_positions",
    "owning_rows",
    "row_zones",
    "sight_shares",
]


@dataclass(frozen=True)
class RowZones:
    """The labelling geometry of one row."""

    row: Row
    spacing: float
    corridor: Polygon
    reach: Polygon  # the corridor extended by the headland margin at both ends
    normal: Polygon | None  # None when the row is shorter than twice the shift
    shifted_ends: tuple[tuple[float, float], tuple[float, float]] | None


def _extended(line: LineString, margin: float) -> LineString:
    """The line lengthened by `margin` at both ends, straight on along its end segments."""
    coords = np.asarray(line.coords, np.float64)[:, :2]
    first, last = coords[1] - coords[0], coords[-1] - coords[-2]
    start = coords[0] - margin * first / np.hypot(*first)
    end = coords[-1] + margin * last / np.hypot(*last)
    return LineString([start, *coords, end])


def row_zones(field: Field, shift: float, headland_margin: float = 0.0) -> list[RowZones]:
    """Corridors and shifted normal zones of every row."""
    zones = []
    for row in field.rows:
        spacing = field.spacing(row)
        corridor = row.line.buffer(spacing / 2, cap_style="flat")
        reach = (
            _extended(row.line, headland_margin).buffer(spacing / 2, cap_style="flat")
            if headland_margin > 0
            else corridor
        )
        if row.length > 2 * shift:
            inner = substring(row.line, shift, row.length - shift)
            normal = inner.buffer(spacing / 2, cap_style="flat")
            ends = (tuple(inner.coords[0]), tuple(inner.coords[-1]))
        else:
            normal, ends = None, None
        zones.append(RowZones(row, spacing, corridor, reach, normal, ends))
    return zones


def label_positions(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, zones: list[RowZones], heading_gate: float
) -> pd.DataFrame:
    """Label, row and position along the row for each (x, y, yaw); rows by nearest corridor."""
    n = x.size
    label = np.full(n, ANOMALOUS, dtype=object)
    row_index = np.full(n, -1)
    best = np.full(n, np.inf)
    points = shapely.points(x, y)
    for k, zone in enumerate(zones):
        inside = shapely.contains_xy(zone.reach, x, y)
        if not inside.any():
            continue
        dist = np.full(n, np.inf)
        dist[inside] = shapely.distance(zone.row.line, points[inside])
        closer = dist < best
        best[closer] = dist[closer]
        row_index[closer] = k
    for k, zone in enumerate(zones):
        mine = row_index == k
        if not mine.any():
            continue
        label[mine] = TRANSITION
        if zone.normal is not None:
            normal = (
                mine
                & shapely.contains_xy(zone.normal, x, y)
                & (zone.row.heading_off(yaw, x, y) <= heading_gate)
            )
            label[normal] = NORMAL
    return pd.DataFrame({"label": label, "row_index": row_index})


def along_row(x: np.ndarray, y: np.ndarray, row: Row) -> np.ndarray:
    """Signed distance along the row from its start point (negative before it, > length after).

    Measured along the row's line, so that its end point reads `row.length` on a polyline (a
    contour row that curves) too; before the start and past the end, along the end segments
    extended. A two-point row reads the projection on its chord.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    coords = np.asarray(row.line.coords, np.float64)[:, :2]
    (x0, y0), (x1, y1) = coords[0], coords[1]
    first = np.arctan2(y1 - y0, x1 - x0)
    before = (x - x0) * np.cos(first) + (y - y0) * np.sin(first)
    if len(coords) <= 2:
        return before
    (xa, ya), (xb, yb) = coords[-2], coords[-1]
    last = np.arctan2(yb - ya, xb - xa)
    beyond = (x - xb) * np.cos(last) + (y - yb) * np.sin(last)
    at = shapely.line_locate_point(row.line, shapely.points(x, y))
    out = np.where(before < 0, before, at)
    out = np.where(beyond > 0, row.length + beyond, out)
    return np.where(np.isfinite(x) & np.isfinite(y), out, np.nan)


def owning_rows(stamps: np.ndarray, row_index: np.ndarray) -> np.ndarray:
    """The row every frame belongs to: its corridor's, else the row the robot left.

    Frames before the first row (the approach) belong to the first row entered.
    """
    order = np.argsort(stamps, kind="stable")
    owner = np.full(row_index.size, -1)
    current = -1
    for i in order:
        if row_index[i] >= 0:
            current = row_index[i]
        owner[i] = current
    first = next((row_index[i] for i in order if row_index[i] >= 0), -1)
    owner[owner < 0] = first
    return owner


def sight_shares(
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    zones: list[RowZones],
    *,
    x_range: tuple[float, float],
) -> np.ndarray:
    """Share of each sensor pose's region axis (x_range ahead, along the heading) in the rows.

    The axis rather than the region's area: a field narrower than the region could otherwise
    never reach a given share, while the approach to a row looks straight down its axis.
    """
    x, y, yaw = (np.asarray(v, np.float64) for v in (x, y, yaw))
    if not x.size or not zones:
        return np.zeros(x.size)
    corridors = shapely.union_all([zone.corridor for zone in zones])
    c, s = np.cos(yaw), np.sin(yaw)
    ends = np.stack(
        [
            np.stack([x + x_range[0] * c, y + x_range[0] * s], axis=-1),
            np.stack([x + x_range[1] * c, y + x_range[1] * s], axis=-1),
        ],
        axis=1,
    )
    axes = shapely.linestrings(ends)
    return shapely.length(shapely.intersection(axes, corridors)) / (x_range[1] - x_range[0])
