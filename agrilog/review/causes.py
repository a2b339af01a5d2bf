"""Likely causes of a low-confidence episode, each from a quantity the run measured.

Every test compares the episode with the run itself, never with a constant learnt on the
simulator: clouds are compared with the *reference*, the run's own confident in-row frames.

- **fix degraded**: a cloud of the episode (kept, or dropped after its fix was looked up) had a
  fix worse than ingest's `--min-fix-status`, a horizontal sigma above its `--max-fix-sigma`, or
  no fix within `FIX_STALE_S`.
- **clouds dropped**: clouds in the episode were dropped by ingest (the reasons are named).
- **returns missing in a sector**: around the sensor, a sector of `360 / SECTORS` degrees holds
  fewer than `SECTOR_MISSING_SHARE` of the reference's points there (only sectors where the
  reference holds at least `SECTOR_MIN_POINTS`).
- **near returns (dust or an obstacle)**: more points within `NEAR_RANGE_M` of the sensor and
  `NEAR_MIN_HEIGHT_M` above the ground than `NEAR_FACTOR` times the reference (plus
  `NEAR_MIN_POINTS`).
- **gap in the canopy**: fewer points in the model's Hough region than `CANOPY_GAP_SHARE` of
  the reference.
- **something in the lane ahead (an obstacle)**: the robot's lane ahead (ingest's
  `health_lane_strips`, `agrilog.runs.lane`) is blocked over at least `LANE_BLOCKED_M` in
  strips that the reference's frames keep free (those the row itself blocks are learnt from
  them, as the model's health detector learns them from its training frames), in the frames
  whose lane ends short of the row's far end (nearer, it reads the headland).
- **scattered drop-outs (rain, spray or a wet window)**: the one-point holes of the best
  returned beam (ingest's `health_holes`, `agrilog.runs.health`) exceed the reference's by
  `HOLES_MARGIN` of that beam's returns.
- **sensor tilted off its mount**: the ground plane ingest fits under the sensor
  (`health_pitch_deg`, `health_roll_deg`, in base_link axes, so a slope the robot stands on
  tilts nothing) leans more than the reference's by `TILT_RESOLUTIONS` times the statistic's
  resolution (`agrilog.model.health.RESOLUTION`): a knock, a loose bracket.
- **row end in view**: when the episode ends, the sensor is closer to the row's far end (in the
  direction of travel) than the model's Hough region reaches, so the region already holds
  headland: delta falling there is the expected early warning, not a fault. An episode without
  a kept cloud (a dropout) showed the model nothing, so it is never this, and neither is one
  that a confident frame of the core ended (the caller passes no `end_ahead_m`): the model
  trusted the tracking again with the end as near, so the end did not keep delta low.

Cloud quantities are medians over the episode's kept frames, so one odd cloud decides nothing.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from agrilog.hough.transform import GROUND_PERCENTILE, GROUND_RADIUS, HoughParams, region_points
from agrilog.model.health import LANE_STRIPS, RESOLUTION, unusual_width, usual_strips
from agrilog.runs.poses import REASON_DUPLICATE, REASON_STAMP_ORDER, REASON_UNDECODABLE
from agrilog.runs.run import CLOUDS_FILE, Run, unreadable_table

FIX_STALE_S = 0.5
SECTORS = 8
SECTOR_MISSING_SHARE = 0.2
SECTOR_MIN_POINTS = 50
NEAR_RANGE_M = 1.0
NEAR_MIN_HEIGHT_M = 0.3
NEAR_FACTOR = 3.0
NEAR_MIN_POINTS = 20
CANOPY_GAP_SHARE = 0.5
LANE_BLOCKED_M = 0.2  # two strips of the lane: wider than one stray return
HOLES_MARGIN = 0.03  # three holes in a hundred returns: three times the statistic's resolution
TILT_RESOLUTIONS = 3  # as the holes' margin: three times the statistic's resolution
TILT = ("health_pitch_deg", "health_roll_deg")
REFERENCE_FRAMES = 100
"""At most this many confident in-row frames, evenly spread, make the reference."""

FIX_DEGRADED = "fix degraded"
CLOUDS_DROPPED = "clouds dropped"
SECTOR_MISSING = "returns missing in a sector"
NEAR_RETURNS = "near returns (dust or an obstacle)"
CANOPY_GAP = "gap in the canopy"
ROW_END_IN_VIEW = "row end in view"
LANE_BLOCKED = "something in the lane ahead (an obstacle)"
SCATTERED_HOLES = "scattered drop-outs (rain, spray or a wet window)"
SENSOR_TILTED = "sensor tilted off its mount"
HOLES = "health_holes"
NO_FIX_LOOKED_UP = (REASON_DUPLICATE, REASON_STAMP_ORDER, REASON_UNDECODABLE)
"""Drop reasons decided before (or instead of) a fix lookup: their empty fix says nothing."""


@dataclass(frozen=True)
class CloudStats:
    """What the cause tests read off one cloud."""

    region: int  # points in the model's Hough region and height band
    near: int  # points close to the sensor, above the ground
    sectors: tuple[int, ...]  # points per azimuth sector, counter-clockwise from straight ahead


def cloud_stats(points: np.ndarray, hough: HoughParams) -> CloudStats:
    """Count the points of one cloud (sensor frame, base_link axes) the tests need."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    r2 = x * x + y * y
    near_ground = r2 < GROUND_RADIUS**2
    ground = (
        float(np.percentile(z[near_ground], GROUND_PERCENTILE))
        if near_ground.sum() >= 20
        else float(np.min(z, initial=0.0))
    )
    near = int(((r2 < NEAR_RANGE_M**2) & (z - ground >= NEAR_MIN_HEIGHT_M)).sum())
    azimuth = np.mod(np.arctan2(y, x) + np.pi / SECTORS, 2 * np.pi)
    sector = np.minimum((azimuth / (2 * np.pi / SECTORS)).astype(int), SECTORS - 1)
    counts = np.bincount(sector, minlength=SECTORS)
    return CloudStats(len(region_points(points, hough)), near, tuple(int(c) for c in counts))


def read_clouds(run: Run, frames: Iterable[int]) -> dict[int, np.ndarray]:
    """The (N, 4) points of the given kept frames (row groups are skipped by their statistics)."""
    wanted = sorted({int(f) for f in frames})
    if not wanted:
        return {}
    try:
        table = pq.read_table(run.path / CLOUDS_FILE, filters=[("frame", "in", wanted)])
    except (OSError, pa.ArrowException) as err:
        raise unreadable_table(run.path / CLOUDS_FILE, err) from err
    frame = table.column("frame").to_numpy()
    pts = np.column_stack([table.column(c).to_numpy() for c in ("x", "y", "z", "intensity")])
    order = np.argsort(frame, kind="stable")
    frame, pts = frame[order], pts[order]
    cuts = np.flatnonzero(np.diff(frame)) + 1
    return {
        int(part_frames[0]): part
        for part_frames, part in zip(np.split(frame, cuts), np.split(pts, cuts), strict=True)
        if part_frames.size
    }


@dataclass(frozen=True)
class Reference:
    """The run's typical confident in-row cloud, as medians (None without such frames)."""

    region: float | None
    near: float | None
    sectors: tuple[float, ...] | None

    @classmethod
    def of(cls, stats: list[CloudStats]) -> Reference:
        """Medians of the reference frames' counts."""
        if not stats:
            return cls(None, None, None)
        return cls(
            float(np.median([s.region for s in stats])),
            float(np.median([s.near for s in stats])),
            tuple(float(v) for v in np.median([s.sectors for s in stats], axis=0)),
        )


def lane_usual_strips(frames: pd.DataFrame) -> int | None:
    """The lane strips the reference frames (frames.parquet rows) keep blocked, None unknown."""
    if LANE_STRIPS not in frames:
        return None
    masks = frames[LANE_STRIPS].to_numpy(float)
    return usual_strips(masks) if np.isfinite(masks).any() else None


def usual_holes(frames: pd.DataFrame) -> float | None:
    """The median `health_holes` of the reference frames (frames.parquet rows), None unknown."""
    if HOLES not in frames:
        return None
    holes = frames[HOLES].to_numpy(float)
    return float(np.nanmedian(holes)) if np.isfinite(holes).any() else None


def usual_tilt(frames: pd.DataFrame) -> dict[str, float]:
    """The median pitch and roll of the reference frames (frames.parquet rows), where known."""
    out = {}
    for name in TILT:
        if name in frames:
            values = frames[name].to_numpy(float)
            if np.isfinite(values).any():
                out[name] = float(np.nanmedian(values))
    return out


def reference_frames(frames: pd.DataFrame, limit: int = REFERENCE_FRAMES) -> list[int]:
    """Up to `limit` frame numbers spread evenly over the given frames."""
    if frames.empty:
        return []
    picks = np.unique(np.linspace(0, len(frames) - 1, min(limit, len(frames))).astype(int))
    return [int(f) for f in frames["frame"].to_numpy()[picks]]


@dataclass(frozen=True)
class FixLimits:
    """Ingest's idea of a usable fix, from run.json."""

    min_status: int
    max_sigma_m: float

    @classmethod
    def of(cls, run: Run) -> FixLimits:
        """The limits the run was ingested with."""
        config = run.manifest.get("config", {})
        return cls(int(config.get("min_fix_status", 2)), float(config.get("max_fix_sigma_m", 0.10)))


def likely_causes(
    window: pd.DataFrame,
    stats: list[CloudStats],
    reference: Reference,
    limits: FixLimits,
    *,
    end_ahead_m: float | None = None,
    reach_m: float | None = None,
    lane_usual: int | None = None,
    lane_frames: pd.DataFrame | None = None,
    holes_usual: float | None = None,
    tilt_usual: dict[str, float] | None = None,
) -> tuple[list[str], dict[str, object]]:
    """The causes the data supports for one episode, and the numbers behind them.

    `window` holds every cloud of the run (frames.parquet rows, kept or dropped) stamped within
    the episode; `stats` the counts of its kept clouds; `end_ahead_m` the sensor's distance to
    the row's far end at the episode's end, `reach_m` how far ahead the Hough region reaches,
    `lane_usual` the lane strips the reference keeps blocked (`lane_usual_strips`), read on
    `lane_frames` (default: the window's kept frames; a caller leaves out those whose lane
    reaches past the row end), `holes_usual` the reference's one-point holes (`usual_holes`),
    `tilt_usual` its pitch and roll (`usual_tilt`).
    """
    causes: list[str] = []
    evidence: dict[str, object] = {}
    kept = window[window["status"] == "kept"]
    # An episode without a kept cloud showed the model nothing: no row end was in its view.
    in_view = end_ahead_m is not None and reach_m is not None and end_ahead_m < reach_m
    if in_view and len(kept):
        causes.append(ROW_END_IN_VIEW)
        evidence["row_end_ahead_m"] = float(end_ahead_m)
    looked_up = ~window["reason"].isin(NO_FIX_LOOKED_UP).to_numpy()
    status = window["fix_status"].to_numpy(float)
    sigma = window["fix_sigma_m"].to_numpy(float)
    stale = window["dt_fix_s"].to_numpy(float)
    bad_fix = looked_up & (
        ~(status >= limits.min_status)
        | (sigma > limits.max_sigma_m)
        | ~(np.nan_to_num(stale, nan=np.inf) <= FIX_STALE_S)
    )
    if bad_fix.any():
        causes.append(FIX_DEGRADED)
        evidence["clouds_with_degraded_fix"] = int(bad_fix.sum())
        if np.isfinite(status).any():
            evidence["worst_fix_status"] = int(np.nanmin(status))
    dropped = window[window["status"] != "kept"]
    if len(dropped):
        causes.append(CLOUDS_DROPPED)
        evidence["clouds_dropped"] = {
            str(k): int(v) for k, v in dropped["reason"].value_counts().sort_index().items()
        }
    lane = kept if lane_frames is None else lane_frames
    if lane_usual is not None and LANE_STRIPS in lane:
        blocked = unusual_width(lane[LANE_STRIPS].to_numpy(float), lane_usual)
        if np.isfinite(blocked).any() and np.nanmedian(blocked) >= LANE_BLOCKED_M:
            causes.append(LANE_BLOCKED)
            evidence["lane_blocked_m"] = float(np.nanmedian(blocked))
    if holes_usual is not None and HOLES in kept:
        holes = kept[HOLES].to_numpy(float)
        if np.isfinite(holes).any() and np.nanmedian(holes) >= holes_usual + HOLES_MARGIN:
            causes.append(SCATTERED_HOLES)
            evidence["holes_share"] = float(np.nanmedian(holes))
            evidence["reference_holes_share"] = holes_usual
    tilted = {}
    for name, usual in (tilt_usual or {}).items():
        values = kept[name].to_numpy(float) if name in kept else np.array([])
        if np.isfinite(values).any():
            median = float(np.nanmedian(values))
            if median >= usual + TILT_RESOLUTIONS * RESOLUTION[name]:
                tilted[name.removeprefix("health_")] = median
                tilted[f"reference_{name.removeprefix('health_')}"] = usual
    if tilted:
        causes.append(SENSOR_TILTED)
        evidence.update(tilted)
    if not stats:
        return causes, evidence
    region = float(np.median([s.region for s in stats]))
    near = float(np.median([s.near for s in stats]))
    sectors = np.median([s.sectors for s in stats], axis=0)
    evidence.update(region_points=region, near_points=near)
    if reference.sectors is not None:
        ref = np.asarray(reference.sectors)
        missing = (ref >= SECTOR_MIN_POINTS) & (sectors < SECTOR_MISSING_SHARE * ref)
        if missing.any():
            causes.append(SECTOR_MISSING)
            width = 360 / SECTORS
            evidence["missing_sectors_deg"] = [
                [float(k * width - width / 2), float(k * width + width / 2)]
                for k in np.flatnonzero(missing)
            ]
    if reference.near is not None and near > NEAR_FACTOR * reference.near + NEAR_MIN_POINTS:
        causes.append(NEAR_RETURNS)
        evidence["reference_near_points"] = reference.near
    if reference.region is not None and region < CANOPY_GAP_SHARE * reference.region:
        causes.append(CANOPY_GAP)
        evidence["reference_region_points"] = reference.region
    return causes, evidence
