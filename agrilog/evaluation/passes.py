"""Row passes and the numbers a reviewer reads off them (the paper's Fig. 10, quantified).

A *pass* over a row is the stretch of the run from the middle of the headland before the row to
the middle of the headland after it: the robot's centre (base_link) enters the row's corridor at
the start of a stay in it and leaves it at the end; the pass reaches back and forward to halfway
(in time) to the neighbouring stays in other rows, or to the ends of the run. So each U-turn is
shared by the two passes that surround it, and the approach to the row is included.

Leads: delta's rise is its first upward crossing of 0.5 in the pass and its fall the last
downward one; each is compared with the flag's first rise and last fall, positive when delta
came first. Every other crossing of 0.5 is an extra one (flicker).

Time without any cloud counts against the tracking: a frame stands for the time until the next
one, but at most one frame period where no cloud came for longer than `GAP_FACTOR` periods (a
GNSS outage drops its clouds, a recorder paused). The rest of such a gap is *unseen*; the part
of it the robot spent in the core (by its distance along the row) adds to the core's time and
never to its confident time, so an outage over a row's core is not read as trusted tracking.

The in-row flag is the log's flag topic when it has one, else derived: true while the robot's
centre is inside the row's corridor between its end points. Zones, from the robot's centre:
*in-row core* (flag true and more than `shift` metres from both end points), *transition*
(within `shift` metres of an end point, inside or outside the row), and *U-turn* (the rest).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd
import shapely
from sklearn.metrics import roc_auc_score

from agrilog.geo.field import Field, Row
from agrilog.labels.zones import along_row, row_zones

CORE, TRANSITION, UTURN = "in_row_core", "transition", "uturn"
GAP_FACTOR = 3.0
"""A step between frames longer than this many frame periods is time without any cloud."""


@dataclass(frozen=True)
class RowPass:
    """One pass over a row: positions into the scored frames and how it was bounded."""

    row_id: str
    index: int  # 0, 1, ... for repeated passes over the same row
    frames: pd.DataFrame  # the scored frames of the pass, with t_s, flag, zone, along_m, path_m,
    # covered_s (the time each frame stands for) and unseen_core_s (the core time of the gap
    # without any cloud after it)
    flag_source: str  # log or derived


def _stays(inside: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of each run of True values."""
    edges = np.diff(np.r_[0, inside.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def row_passes(
    scored: pd.DataFrame, field: Field, row: Row, *, shift: float, min_frames: int = 5
) -> list[RowPass]:
    """Every pass over `row` in a run's scored frames (sorted by time)."""
    if scored.empty:
        return []
    frames = scored.sort_values("stamp_ns").reset_index(drop=True)
    x, y = frames["x"].to_numpy(), frames["y"].to_numpy()
    corridors = {zone.row.row_id: zone.corridor for zone in row_zones(field, shift)}
    in_row = shapely.contains_xy(corridors[row.row_id], x, y)
    in_any = np.zeros(len(frames), bool)
    for corridor in corridors.values():
        in_any |= shapely.contains_xy(corridor, x, y)
    others = in_any & ~in_row
    t = (frames["stamp_ns"].to_numpy() - frames["stamp_ns"].iloc[0]) / 1e9
    flag_known = frames["in_row_flag"].notna().any()
    passes = []
    for k, (first, last) in enumerate(s for s in _stays(in_row) if s[1] - s[0] + 1 >= min_frames):
        before = np.flatnonzero(others[:first])
        after = np.flatnonzero(others[last + 1 :]) + last + 1
        start = _halfway(t, before[-1], first) if before.size else 0
        end = _halfway(t, last, after[0]) if after.size else len(frames) - 1
        part = frames.iloc[start : end + 1].copy()
        part["t_s"] = t[start : end + 1]
        if flag_known:
            part["flag"] = part["in_row_flag"].fillna(False).astype(bool).to_numpy()
        else:
            part["flag"] = in_row[start : end + 1]
        along = along_row(part["x"].to_numpy(), part["y"].to_numpy(), row)
        part["along_m"] = along
        steps = np.hypot(np.diff(part["x"].to_numpy()), np.diff(part["y"].to_numpy()))
        part["path_m"] = np.r_[0.0, np.cumsum(steps)]
        near_end = (np.abs(along) <= shift) | (np.abs(along - row.length) <= shift)
        zone = np.where(near_end, TRANSITION, UTURN).astype(object)
        zone[part["flag"].to_numpy() & ~near_end & (along > 0) & (along < row.length)] = CORE
        part["zone"] = zone
        part["covered_s"], part["unseen_core_s"] = _times(part, row, shift)
        passes.append(
            RowPass(row.row_id, k, part.reset_index(drop=True), "log" if flag_known else "derived")
        )
    return passes


def frame_period(t: np.ndarray) -> float:
    """The median step between frames (s); 0 for fewer than two."""
    steps = np.diff(t)
    return float(np.median(steps)) if steps.size else 0.0


def cloudless_after(t: np.ndarray) -> np.ndarray:
    """Per step between frames (t in seconds): whether no cloud came for over GAP_FACTOR periods."""
    t = np.asarray(t, float)
    period = frame_period(t)
    return np.diff(t) > GAP_FACTOR * period if period > 0 else np.zeros(max(t.size - 1, 0), bool)


def broken_at_gaps(t: np.ndarray, *series: np.ndarray) -> tuple[np.ndarray, ...]:
    """The times and each series with a NaN one frame period after every time without clouds.

    A line drawn through them stops where the clouds stopped instead of joining the frames on
    either side of an outage as if the tracking had gone on between them.
    """
    t = np.asarray(t, float)
    gaps = np.flatnonzero(cloudless_after(t))
    period = frame_period(t)
    at = gaps + 1
    broken = (np.insert(np.asarray(s, float), at, np.nan) for s in series)
    return np.insert(t, at, t[gaps] + period), *broken


def _times(part: pd.DataFrame, row: Row, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """(covered_s, unseen_core_s) of each frame of a pass: see the module's docstring.

    A gap's core time is its share of the distance along the row between the frames on either
    side that lies in the core; where the robot hardly moved, the whole gap where either side
    is in the core.
    """
    t = part["t_s"].to_numpy(float)
    period = frame_period(t) or 0.1
    steps = np.diff(t, append=t[-1] + period)
    unseen = np.where(steps > GAP_FACTOR * period, steps - period, 0.0)  # as `fill_gaps` finds
    covered = steps - unseen
    core = (part["zone"] == CORE).to_numpy()
    flag = part["flag"].to_numpy(bool)
    along = part["along_m"].to_numpy(float)
    a, b = along, np.r_[along[1:], along[-1:]]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    overlap = np.clip(np.minimum(hi, row.length - shift) - np.maximum(lo, shift), 0.0, None)
    nxt_core, nxt_flag = np.r_[core[1:], False], np.r_[flag[1:], False]
    moved = hi - lo > 0.1
    share = np.where(
        moved, overlap / np.where(moved, hi - lo, 1.0), (core | nxt_core).astype(float)
    )
    share = np.where(flag | nxt_flag, share, 0.0)
    return covered, unseen * share


def _halfway(t: np.ndarray, a: int, b: int) -> int:
    """Index of the frame nearest the time halfway between frames a and b."""
    middle = 0.5 * (t[a] + t[b])
    return int(a + np.argmin(np.abs(t[a : b + 1] - middle)))


def crossings(values: np.ndarray, level: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Indices where a series goes up through `level` (>= from <) and down (< from >=)."""
    above = np.asarray(values) >= level
    change = np.flatnonzero(above[1:] != above[:-1]) + 1
    return change[above[change]], change[~above[change]]


def causal_smooth(values: np.ndarray, t_s: np.ndarray, tau: float) -> np.ndarray:
    """First-order low-pass filter with time constant `tau` seconds (uses the past only)."""
    out = np.empty(len(values))
    if not len(values):
        return out
    out[0] = values[0]
    for i in range(1, len(values)):
        alpha = 1.0 - np.exp(-(t_s[i] - t_s[i - 1]) / tau)
        out[i] = out[i - 1] + alpha * (values[i] - out[i - 1])
    return out


@dataclass(frozen=True)
class PassMetrics:
    """The numbers of one pass (report.json), for one delta series."""

    rise_lead_s: float | None  # > 0: delta reached 0.5 before the flag rose
    rise_lead_m: float | None
    fall_lead_s: float | None  # > 0: delta fell below 0.5 before the flag fell
    fall_lead_m: float | None
    in_row_confident: float | None  # share of in-row core time with delta >= 0.5
    uturn_unconfident: float | None  # share of U-turn time with delta < 0.5
    extra_crossings: int  # crossings of 0.5 beyond one rise and one fall
    soft_share: float | None  # share of pass time with 0.1 < delta < 0.9: the soft band in use
    auc: float | None  # ROC-AUC of the raw score against the flag (U-turn positive)
    mean_score: dict[str, float]  # per zone

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return asdict(self)


def _lead(
    t: np.ndarray, path: np.ndarray, flag_index: int | None, delta_index: int | None
) -> tuple[float | None, float | None]:
    """Time and distance by which delta's crossing preceded the flag's change (> 0: before)."""
    if flag_index is None or delta_index is None:
        return None, None
    lead_s = float(t[flag_index] - t[delta_index])
    return lead_s, float(np.sign(lead_s) * abs(path[flag_index] - path[delta_index]))


def _share(
    mask: np.ndarray, condition: np.ndarray, weights: np.ndarray, *, unseen: float = 0.0
) -> float | None:
    """Weighted share of `mask` where `condition` holds; `unseen` s of it hold no frame."""
    if not mask.any() and not unseen:
        return None
    return float(weights[mask & condition].sum() / (weights[mask].sum() + unseen))


def pass_metrics(frames: pd.DataFrame, delta: np.ndarray) -> PassMetrics:
    """Metrics of a pass for a delta series aligned with its frames."""
    t, path = frames["t_s"].to_numpy(), frames["path_m"].to_numpy()
    flag, zone = frames["flag"].to_numpy(bool), frames["zone"].to_numpy()
    # Each frame stands for the time until the next one, or one period before a gap without
    # any cloud (time-weighted shares); the gap's core time counts as not confident.
    dt = frames["covered_s"].to_numpy(float)
    unseen_core = float(frames["unseen_core_s"].sum())
    flag_up, flag_down = crossings(flag.astype(float))
    delta_up, delta_down = crossings(delta)
    # delta's rise is its first upward crossing in the pass, its fall the last downward one;
    # the crossings in between count as flicker.
    rise_s, rise_m = _lead(
        t,
        path,
        int(flag_up[0]) if flag_up.size else None,
        int(delta_up[0]) if delta_up.size else None,
    )
    fall_s, fall_m = _lead(
        t,
        path,
        int(flag_down[-1]) if flag_down.size else None,
        int(delta_down[-1]) if delta_down.size else None,
    )
    expected = int(flag_up.size > 0) + int(flag_down.size > 0)
    extra = max(0, int(delta_up.size + delta_down.size) - expected)
    scores = frames["score"].to_numpy()
    auc = float(roc_auc_score(~flag, scores)) if 0 < flag.sum() < flag.size else None
    means = {
        z: float(scores[zone == z].mean()) for z in (CORE, TRANSITION, UTURN) if (zone == z).any()
    }
    return PassMetrics(
        rise_lead_s=rise_s,
        rise_lead_m=rise_m,
        fall_lead_s=fall_s,
        fall_lead_m=fall_m,
        in_row_confident=_share(zone == CORE, delta >= 0.5, dt, unseen=unseen_core),
        uturn_unconfident=_share(zone == UTURN, delta < 0.5, dt),
        extra_crossings=extra,
        soft_share=_share(np.ones(len(t), bool), (delta > 0.1) & (delta < 0.9), dt),
        auc=auc,
        mean_score=means,
    )


@dataclass(frozen=True)
class PassReport:
    """One evaluated pass: its frames (with delta) and metrics."""

    row_id: str
    index: int
    frames: pd.DataFrame
    flag_source: str
    metrics: PassMetrics
    smoothed: PassMetrics | None
    smooth_tau: float | None
    rule_upper: float
    shifted_end_times: list[float]
    by_rule: dict[str, PassMetrics] | None = None  # raw delta of every rule the model holds
