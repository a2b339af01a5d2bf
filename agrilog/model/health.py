"""A second, cheap detector: the sensor-health statistics against the training frames' envelope.

The network sees only the canopy's Hough image, and dust in front of the window or a sensor
knocked askew can leave that image looking like a row. The per-cloud statistics of
`agrilog.runs.health` keep that evidence; this detector learns, for each of them, how far it
goes on the normal frames of the train and val splits and turns an excess into a confidence:

    delta_f = clip(1 - (x_f - high_f) / (2 k scale_f), 0, 1),   delta_health = min over f of delta_f

high_f is the 99.5th percentile of the statistic on those frames, scale_f the distance from
its median to that percentile (what the field itself does to it), never below the statistic's
resolution `RESOLUTION` (so a statistic that was constant in training does not fire on
noise). delta_health is 1 inside the envelope and 0.5 k scales beyond it (`half_at_scales`).
k is 1.5, a trade measured on 12 sensor x field cells (docs/benchmarks.md, "The health band"):
clean in-row frames of test rows went up to 1.4-1.8 scales past the envelope (the near share
of a bent row whose canopy comes closer, say), most faults 2.4 or more, but rain in the wide
fields only 1.1-1.6 in the missing share (it stands far out in `health_holes` since).
Models fitted before k was stored read 1. Each statistic but the lane's (held along the
path, below) passes through a play of a quarter scale before (`PLAY_SCALES`, as the steady
rule's log score does): a statistic that hovers at the band's middle, as the missing share
does where the sky opens at a row's end, moved delta_health across 0.5 and back two frames
running; noise under half a scale now never moves it, while a fault's rise passes through
less a quarter scale. Models fitted before the play was stored read none. The near returns
are read as a share of the revolution's room (`near_of_room`), not of the returns left, which
rise where the far returns go at a row's end; models fitted before read `health_near`. The
score combines it with the network's delta as delta = min(delta_svdd, delta_health): either
detector can withdraw the confidence. Every statistic is "larger is worse", so the envelope is
one-sided.

The lane statistic (`health_lane_blocked_m`, an obstacle in the robot's lane) is one of them:
its envelope is the width the row itself keeps in the lane in normal frames (nothing for a
robot between two rows, the vine row for a straddler), so an obstacle counts only for what it
blocks beyond that. Scoring holds that width over the next metre the robot drives
(`held_along_path`): whatever blocked the lane stood at least the corridor's near end ahead,
and a sparse sensor's beams cross a low obstacle only in some frames as it comes closer. A
width counts from its second sighting within that metre (`LANE_CONFIRM_M`): one frame's
reading alone is grass at the height cut more often than an obstacle, which stays in view.
The envelope is fitted frame by frame. A model fitted before the statistic existed has no
entry for it and reads it as no evidence; a run ingested before it has no column, or NaN
where the ground could not be fitted, and is read the same way.

`health_missing` of a cloud that drops its no-returns (Velodyne, Hesai) is a share of the
revolution's estimated room (`points_slots`) since that column exists; before, it read 0. A
model fitted on runs without the column (`missing_of` "points") reads such a cloud's share as
no evidence, instead of a fault on every frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.errors import SchemaValidationError
from agrilog.manifest import read_manifest
from agrilog.model.steady import played
from agrilog.runs.health import HEALTH_COLUMNS
from agrilog.runs.lane import LANE_AHEAD_M, LANE_STRIP_M
from agrilog.runs.run import FRAMES_FILE, RUN_MANIFEST, in_run_order

MISSING, SLOTS = "health_missing", "points_slots"
NEAR = "health_near"
# The near returns as a share of the revolution's room, not of its returns (`near_of_room`).
NEAR_OF_ROOM = "health_near_of_room"
# Every frames column `HealthEnvelope.delta` reads: a caller that hands it frames carries these.
ENVELOPE_INPUTS = (*HEALTH_COLUMNS, SLOTS, "points_total")
LANE_STRIPS = "health_lane_strips"  # a bit mask per frame, read through the usual strips
LANE_UNUSUAL = "health_lane_unusual_m"  # the width blocked in strips the row leaves free
USUAL_SHARE = 0.05  # a strip blocked in this share of the normal frames is the row's own
# What blocked the lane stood at least the corridor's near end ahead, so the robot has not
# reached it before it has driven that far: the unusual width seen holds until then.
LANE_HOLD_M = LANE_AHEAD_M[0]
# ...and counts from its second sighting within as much driving: an obstacle stays in the
# corridor for its whole reach and is seen again, while grass at the height cut or a swaying
# cane shows in one frame alone.
LANE_CONFIRM_M = LANE_HOLD_M

ENVELOPE_QUANTILE = 0.995
HALF_AT_SCALES = 1.5  # delta_health is 0.5 this many scales past the envelope
PLAY_SCALES = 0.25  # the play's half-width on each statistic, in its scales
UNSTORED_HALF_AT_SCALES = 1.0  # the band of a model.json written before it was stored
# The smallest change of each statistic that counts, in its own units.
RESOLUTION = {
    # Share of the points. The sky a gap in the canopy opens moves it by 0.05 from one field to
    # another of the same kind (docs/benchmarks.md, the generality matrix: "the missing share's
    # resolution"); what it alone must catch moves it further (a dropout: to 1; a 45-degree
    # sector: by 0.12), and rain and a blocked sector stand out in health_holes and
    # health_gap_deg besides.
    "health_missing": 0.05,
    # Share of the room. One field's rows differ by more than their frames do: a VLP-16's test
    # row of a wide vineyard read 0.49 against its training rows' median 0.45 and envelope high
    # 0.465 (docs/benchmarks.md, the generality matrix: "the near returns of the room"), while
    # dust turning a sixth of the rays into near returns adds 0.08 or more.
    NEAR_OF_ROOM: 0.02,
    "health_gap_deg": 6.0,  # degrees of azimuth
    "health_holes": 0.01,  # share of a beam's returns
    "health_pitch_deg": 0.5,  # degrees
    "health_roll_deg": 1.0,  # inside a row only the lane's strip of ground is seen: about 1 degree
    "health_lane_blocked_m": LANE_STRIP_M,  # one strip of the lane
    LANE_UNUSUAL: LANE_STRIP_M,
}
MIN_FRAMES = 20
FIT_SPLITS = ("train", "val")


@dataclass(frozen=True)
class HealthEnvelope:
    """Per statistic: median, envelope high and scale, fitted on the train and val normal frames."""

    median: dict[str, float]
    high: dict[str, float]
    scale: dict[str, float]
    fitted_on: dict[str, Any] = field(default_factory=dict)
    lane_usual: int | None = None  # the strips the row itself blocks (bit mask); None: no lane
    missing_of: str = "points"  # "slots": health_missing was a share of points_slots
    half_at_scales: float = HALF_AT_SCALES
    lane_hold_m: float = LANE_HOLD_M  # driving over which an unusual lane width holds
    lane_confirm_m: float = LANE_CONFIRM_M  # driving within which it must be seen twice
    play_scales: float = PLAY_SCALES  # a statistic's play (half-width), in its scales

    def applies(self, frames: pd.DataFrame) -> bool:
        """True when the frames carry the statistics (runs ingested before them do not)."""
        return any(_column(name) in frames for name in self.high)

    def delta(self, frames: pd.DataFrame) -> np.ndarray:
        """delta_health per frame; a missing or NaN statistic is no evidence (1)."""
        out = np.ones(len(frames))
        runs = in_run_order(frames)  # once, for every statistic
        for name, high in self.high.items():
            x = _values(self, frames, name)
            if x is None:
                continue
            if name == LANE_UNUSUAL:
                x = held_along_path(frames, x, self.lane_hold_m, self.lane_confirm_m, runs=runs)
            else:
                x = played_in_runs(runs, x, self.play_scales * self.scale[name])
            excess = (x - high) / self.scale[name]
            d = np.clip(1.0 - excess / (2.0 * self.half_at_scales), 0.0, 1.0)
            out = np.minimum(out, np.where(np.isfinite(d), d, 1.0))
        return out

    def as_dict(self) -> dict[str, Any]:
        """model.json's `health` (schemas/model.schema.json)."""
        out: dict[str, Any] = {
            "method": f"quantile envelope, q{ENVELOPE_QUANTILE:g}",
            "statistics": {
                name: {
                    "median": self.median[name],
                    "high": self.high[name],
                    "scale": self.scale[name],
                }
                for name in self.high
            },
            "fitted_on": self.fitted_on,
            "missing_of": self.missing_of,
            "half_at_scales": self.half_at_scales,
            "play_scales": self.play_scales,
        }
        if self.lane_usual is not None:
            out["lane"] = {
                "usual_strips": self.lane_usual,
                "strip_m": LANE_STRIP_M,
                "usual_share": USUAL_SHARE,
                "hold_m": self.lane_hold_m,
                "confirm_m": self.lane_confirm_m,
            }
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HealthEnvelope:
        """Inverse of `as_dict`; what an older model lacks reads as it was scored.

        That is: no lane mask, health_missing a share of points, delta_health 0.5 one scale
        past the envelope, a lane width read frame by frame (no hold), and no play.
        """
        stats = data["statistics"]
        lane = data.get("lane")
        return cls(
            median={k: float(v["median"]) for k, v in stats.items()},
            high={k: float(v["high"]) for k, v in stats.items()},
            scale={k: float(v["scale"]) for k, v in stats.items()},
            fitted_on=dict(data.get("fitted_on", {})),
            lane_usual=int(lane["usual_strips"]) if lane else None,
            missing_of=str(data.get("missing_of", "points")),
            half_at_scales=float(data.get("half_at_scales", UNSTORED_HALF_AT_SCALES)),
            lane_hold_m=float(lane.get("hold_m", 0.0)) if lane else 0.0,
            lane_confirm_m=float(lane.get("confirm_m", 0.0)) if lane else 0.0,
            play_scales=float(data.get("play_scales", 0.0)),
        )


def _column(name: str) -> str:
    """The frames column a statistic is read from."""
    return {LANE_UNUSUAL: LANE_STRIPS, NEAR_OF_ROOM: NEAR}.get(name, name)


def near_of_room(frames: pd.DataFrame) -> np.ndarray:
    """The share of the revolution's room that returned within `NEAR_M`, per frame.

    frames.parquet's `health_near` is a share of the returns, so it rises wherever the far
    returns go: at a row's end the rows ahead give way to open headland while the last vines
    still pass beside the sensor (os1-16/bent: 1.9 scales past the envelope, two extra
    crossings in docs/benchmarks.md). Dust or spray adds returns near the window whatever lies
    beyond. `health_missing` is the share of the room without a return (of `points_slots`
    where a driver drops its no-returns), so near x (1 - missing) is near / room.
    """
    near = pd.to_numeric(frames[NEAR], errors="coerce").to_numpy(np.float64)
    if MISSING not in frames:
        return near
    missing = pd.to_numeric(frames[MISSING], errors="coerce").to_numpy(np.float64)
    return near * (1.0 - np.clip(missing, 0.0, 1.0))


def _values(envelope: HealthEnvelope, frames: pd.DataFrame, name: str) -> np.ndarray | None:
    """A statistic per frame (NaN where unknown), or None when the frames lack its column."""
    column = _column(name)
    if column not in frames:
        return None
    if name == NEAR_OF_ROOM:
        return near_of_room(frames)
    x = pd.to_numeric(frames[column], errors="coerce").to_numpy(np.float64)
    if name == MISSING and envelope.missing_of != "slots" and SLOTS in frames:
        estimated = frames[SLOTS].to_numpy(np.float64) > frames["points_total"].to_numpy(np.float64)
        return np.where(estimated, np.nan, x)
    if name != LANE_UNUSUAL:
        return x
    if envelope.lane_usual is None:
        return None
    return unusual_width(x, envelope.lane_usual)


def unusual_width(masks: np.ndarray, usual: int) -> np.ndarray:
    """Width (m) blocked in strips outside `usual`, per frame mask (NaN stays NaN)."""
    known = np.isfinite(masks)
    bits = np.where(known, masks, 0).astype(np.int64) & ~np.int64(usual)
    return np.where(known, np.bitwise_count(bits) * LANE_STRIP_M, np.nan)


def played_in_runs(
    runs: tuple[np.ndarray, np.ndarray], x: np.ndarray, half_width: float
) -> np.ndarray:
    """The statistic through a play of `half_width` (`steady.played`), run by run in time order.

    `runs` is the frames' `in_run_order`: their order, and where each run starts in it.
    """
    if half_width <= 0:
        return x
    order, new_run = runs
    starts = np.flatnonzero(new_run)
    out = np.empty(len(x))
    for start, end in zip(starts, [*starts[1:], len(x)], strict=True):
        picked = order[start:end]
        out[picked] = played(x[picked], half_width)
    return out


def held_along_path(
    frames: pd.DataFrame,
    width: np.ndarray,
    hold_m: float,
    confirm_m: float = 0.0,
    *,
    runs: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Each frame's width, or the widest seen in its run over the last `hold_m` of driving.

    A sparse sensor's beams cross a low obstacle only now and then as the robot comes closer
    (one frame blocked, the next free, in docs/benchmarks.md's obstacle table), while the
    obstacle itself stays where it is. With `confirm_m`, a width counts only where some width
    was also seen within the last `confirm_m` of driving: one lone frame's reading (grass at
    the lane's height cut) is not held. The path is base_link's (`x`, `y`) in time order; a
    frame without a position ends every hold, and frames without positions hold nothing.
    `runs`: the frames' `in_run_order`, where the caller has it.
    """
    if (hold_m <= 0 and confirm_m <= 0) or not {"x", "y"} <= set(frames.columns):
        return width
    order, new_run = in_run_order(frames) if runs is None else runs
    xy = frames[["x", "y"]].to_numpy(np.float64)[order]
    step = np.r_[np.inf, np.hypot(*np.diff(xy, axis=0).T)]
    step[new_run | ~np.isfinite(step)] = np.inf  # a new run, or a frame without a position
    path = np.cumsum(np.where(np.isinf(step), 0.0, step))
    segment = np.cumsum(np.isinf(step))  # a hold never crosses into another segment
    w = width[order]
    seen = np.flatnonzero(w > 0)  # few frames: the lane is free in almost every one
    if confirm_m > 0:
        earlier = np.searchsorted(path[seen], path[seen] - confirm_m, side="left")
        before = np.r_[-1, seen[:-1]]  # the sighting before each one
        lone = (earlier == np.arange(seen.size)) | (segment[before] != segment[seen])
        w = w.copy()
        w[seen[lone]] = 0.0
        seen = seen[~lone]
    held = w.copy()
    for k in seen if hold_m > 0 else ():
        end = np.searchsorted(path, path[k] + hold_m, side="left")
        later = slice(k + 1, end)
        same = segment[later] == segment[k]
        held[later] = np.where(same, np.fmax(held[later], w[k]), held[later])
    out = np.empty_like(width)
    out[order] = held
    return out


def usual_strips(masks: np.ndarray) -> int:
    """The strips blocked in at least USUAL_SHARE of the frames (the row's own canopy, posts)."""
    m = masks[np.isfinite(masks)].astype(np.int64)
    bits = (m[:, None] >> np.arange(63, dtype=np.int64)) & 1
    return int(np.sum((bits.mean(axis=0) >= USUAL_SHARE).astype(np.int64) << np.arange(63)))


def fit_envelope(values: pd.DataFrame, fitted_on: dict[str, Any]) -> HealthEnvelope | None:
    """The envelope of each statistic present with enough finite values; None if none is."""
    median, high, scale = {}, {}, {}
    lane_usual = None
    columns: dict[str, np.ndarray] = {}
    for name in HEALTH_COLUMNS:
        if name in values:
            columns[name] = pd.to_numeric(values[name], errors="coerce").to_numpy(np.float64)
    if NEAR in columns:
        columns[NEAR_OF_ROOM] = near_of_room(values)
        del columns[NEAR]
    masks = columns.pop(LANE_STRIPS, None)
    if masks is not None and np.isfinite(masks).sum() >= MIN_FRAMES:
        lane_usual = usual_strips(masks)
        columns[LANE_UNUSUAL] = unusual_width(masks, lane_usual)
    for name, raw in columns.items():
        x = raw[np.isfinite(raw)]
        if x.size < MIN_FRAMES:
            continue
        mid, top = np.quantile(x, [0.5, ENVELOPE_QUANTILE])
        median[name], high[name] = float(mid), float(top)
        scale[name] = float(max(top - mid, RESOLUTION[name]))
    if not high:
        return None
    if LANE_UNUSUAL not in high:
        lane_usual = None
    slots = SLOTS in values and bool(values[SLOTS].notna().all())
    return HealthEnvelope(
        median,
        high,
        scale,
        {**fitted_on, "statistics": sorted(high)},
        lane_usual,
        missing_of="slots" if slots else "points",
    )


def fit_health(
    dataset_manifest: dict[str, Any], samples: pd.DataFrame, warnings: list[str]
) -> HealthEnvelope | None:
    """The envelope of the train and val normal frames, read from their runs' frames tables.

    A run that has moved, or was ingested before the statistics existed, is left out with a
    warning; without any, the model has no health detector (as models of older versions).
    """
    # Both splits the model was made with: the validation rows show how much a statistic moves
    # from one row to the next (a row at the block's edge sees a lopsided ground, say).
    train = samples[samples["split"].isin(FIT_SPLITS) & (samples["label"] == "normal")]
    parts, used, passes = [], [], []
    for entry in dataset_manifest.get("inputs", {}).get("runs", []):
        run_dir = Path(entry["path"])
        frames_file = run_dir / FRAMES_FILE
        mine = train[train["run"] == run_dir.name]
        if mine.empty:
            continue
        if not frames_file.is_file():
            warnings.append(f"{frames_file}: not found, its frames are left out of the health fit")
            continue
        names = _columns_of(frames_file)
        columns = [c for c in HEALTH_COLUMNS if c in names]
        if not columns:
            continue
        columns += [SLOTS] if SLOTS in names else []
        frames = pd.read_parquet(frames_file, columns=["frame", *columns])
        parts.append(frames[frames["frame"].isin(mine["frame"])])
        used.append(str(run_dir))
        passes.append(health_pass(_run_manifest(run_dir)))
    if not parts:
        warnings.append(
            "no training run carries health statistics: the model has no health detector"
        )
        return None
    values = pd.concat(parts, ignore_index=True)
    if SLOTS in values and values[SLOTS].isna().any():
        warnings.append(
            "some training runs were ingested before points_slots: their health_missing of "
            "clouds that drop no-returns reads 0; ingest them again for a sound health fit"
        )
    other = next((p for p in passes if p != passes[0]), None)
    if other is not None:
        warnings.append(
            "the training runs' health statistics were taken by different versions of ingest "
            f"({', '.join(pass_differences(passes[0], other))}): ingest them again with this "
            "version for a sound health fit"
        )
    fitted_on = {"frames": len(values), "runs": used, "taken_with": passes[0]}
    if SLOTS in values and values[SLOTS].notna().any():
        fitted_on["points_slots_median"] = float(values[SLOTS].median())
    envelope = fit_envelope(values, fitted_on)
    if envelope is None:
        warnings.append("too few training frames with health statistics: no health detector")
    return envelope


def health_pass(run_manifest: dict[str, Any]) -> dict[str, Any]:
    """How a run's statistics were taken (run.json's `health`, without its column list)."""
    taken = dict(run_manifest.get("health") or {})
    taken.pop("columns", None)
    return taken


def pass_differences(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """The dotted keys whose values differ between two health passes (absent counts)."""
    out = []
    for key in sorted(set(a) | set(b)):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out += pass_differences(x, y, f"{prefix}{key}.")
        elif x != y:
            out.append(f"{prefix}{key}")
    return out


def health_pass_warning(
    run_path: Path, run_manifest: dict[str, Any], health: HealthEnvelope | None, model_path: Path
) -> str | None:
    """A line when the run's statistics were taken unlike those `health` was fitted on.

    The envelope compares a run's statistics with its training runs' values: taken by another
    version of ingest (another ground fit, another lane rule) or another lane width, they are
    not comparable. A run without statistics is not scored by the envelope: nothing to say.
    """
    if health is None or "health" not in run_manifest:
        return None
    taken = health.fitted_on.get("taken_with")
    if taken is None:
        return (
            f"model {model_path} does not record how its training runs' health statistics "
            f"were taken (a model of an earlier version): {run_path} may have been ingested "
            "with another ground fit or lane rule; train the model again, or refit it on this "
            "field with `agrilog calibrate`"
        )
    run_pass = health_pass(run_manifest)
    differ = pass_differences(taken, run_pass)
    if not differ:
        return None
    if differ == ["lane.half_width_m"]:
        theirs, ours = taken["lane"]["half_width_m"], run_pass["lane"]["half_width_m"]
        return (
            f"{run_path}: ingested with --lane-half-width {ours:g}, the training runs of model "
            f"{model_path} with {theirs:g}: ingest it again with --lane-half-width {theirs:g} "
            "for a sound lane statistic"
        )
    return (
        f"{run_path}: its health statistics were taken unlike the training runs of model "
        f"{model_path} ({', '.join(differ)}): ingest it again with this version for a sound "
        "health detector"
    )


SAME_SENSOR_RATIO = 1.25  # clouds this much larger or smaller than training's: another sensor


def other_sensor_warning(
    run_path: Path, frames: pd.DataFrame, health: HealthEnvelope | None, model_path: Path
) -> str | None:
    """A line when the run's clouds hold another number of points a revolution than training's.

    The room of a revolution (`points_slots`: beams x firings) is a LiDAR's and its mode's
    signature; a model trained on one and scored on another sees other Hough images, and its
    rule and envelope were not fitted on them, whatever the scores then say.
    """
    trained = health.fitted_on.get("points_slots_median") if health else None
    if not trained or SLOTS not in frames or not frames[SLOTS].notna().any():
        return None
    here = float(frames[SLOTS].median())
    if 1 / SAME_SENSOR_RATIO <= here / trained <= SAME_SENSOR_RATIO:
        return None
    return (
        f"{run_path}: its clouds hold about {here:.0f} points a revolution, the training runs' "
        f"of model {model_path} about {trained:.0f}: another LiDAR or another mode, whose images "
        "the model never saw; refit it on this run with `agrilog calibrate`, or train on such "
        "runs"
    )


def scored_run_warnings(
    run_path: Path,
    run_manifest: dict[str, Any],
    frames: pd.DataFrame,
    health: HealthEnvelope | None,
    model_path: Path,
) -> list[str]:
    """What a scored run should be told of the model: statistics taken otherwise, a LiDAR."""
    lines = (
        health_pass_warning(run_path, run_manifest, health, model_path),
        other_sensor_warning(run_path, frames, health, model_path),
    )
    return [line for line in lines if line]


def _run_manifest(run_dir: Path) -> dict[str, Any]:
    """The run's run.json, or nothing where it cannot be read (its pass is then unknown)."""
    try:
        return read_manifest(run_dir / RUN_MANIFEST, "run")
    except SchemaValidationError:
        return {}


def _columns_of(path: Path) -> list[str]:
    import pyarrow.parquet as pq

    return list(pq.read_schema(path).names)
