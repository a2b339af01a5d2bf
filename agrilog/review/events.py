"""Low-confidence episodes: stretches of in-row time where delta stays below 0.5.

A frame stands for the time until the next frame, so an episode runs from its first low frame to
the frame after its last one (the end of the series: one median frame period). A frame whose
delta is unknown (NaN) counts as low: a tracking that cannot be scored cannot be trusted.
Episodes are looked for only where `eligible` holds (the in-row core); a frame outside it ends
the episode, so a stay in one row never merges with the next.

Time without any cloud is time without tracking: `fill_gaps` puts an unscored (NaN) entry one
frame period after each frame followed by more than `GAP_FACTOR` periods of silence, so
dropped clouds inside a row make an event even when delta is high on both sides. A gap with
an eligible frame on either side is eligible whole (the robot crossed into the core unseen),
and so is one the caller marks (`gap_eligible`: an outage over the whole core, whose frames on
either side lie near the row's ends; for a pass, any gap with the robot in the row, by its
in-row flag, on both sides: a dropout in a row's end zone is time without tracking too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrilog.evaluation.passes import CORE, RowPass, cloudless_after, frame_period

CONFIDENT = 0.5
"""delta >= CONFIDENT: the LiDAR row tracking can be trusted (the paper's rule)."""
MIN_EVENT_S = 0.5
"""Default shortest episode reported (seconds): shorter dips are a frame or two of flicker."""


@dataclass(frozen=True)
class Filled:
    """A series with its gaps filled: the real frames and one NaN entry per gap."""

    t_s: np.ndarray
    delta: np.ndarray
    eligible: np.ndarray
    origin: np.ndarray  # index of the real frame, or of the frame before the gap
    filler: np.ndarray  # True for the entries standing for a gap

    def span_ns(self, episode: Episode, stamps_ns: np.ndarray) -> tuple[int, int]:
        """The episode's start and end stamps: the real frames' `stamps_ns`, a gap's past them."""

        def entry_ns(i: int) -> int:
            gap = round((self.t_s[i] - self.t_s[i - 1]) * 1e9) if self.filler[i] else 0
            return int(stamps_ns[self.origin[i]]) + gap

        period_ns = round((self.t_s[1] - self.t_s[0]) * 1e9) if self.t_s.size > 1 else 0
        last = episode.last
        end = entry_ns(last + 1) if last + 1 < self.t_s.size else entry_ns(last) + period_ns
        return entry_ns(episode.first), end


def fill_gaps(
    t_s: np.ndarray,
    delta: np.ndarray,
    eligible: np.ndarray,
    gap_eligible: np.ndarray | None = None,
) -> Filled:
    """Insert a NaN entry after every frame followed by time without clouds (`cloudless_after`).

    `gap_eligible`, per frame: the gap after it is eligible whatever its neighbours are.
    """
    t, delta = np.asarray(t_s, float), np.asarray(delta, float)
    eligible = np.asarray(eligible, bool)
    period = frame_period(t)
    gaps = np.flatnonzero(cloudless_after(t))
    at = gaps + 1
    marked = np.zeros(gaps.size, bool) if gap_eligible is None else np.asarray(gap_eligible)[gaps]
    return Filled(
        t_s=np.insert(t, at, t[gaps] + period),
        delta=np.insert(delta, at, np.nan),
        eligible=np.insert(eligible, at, eligible[gaps] | eligible[gaps + 1] | marked),
        origin=np.insert(np.arange(t.size), at, gaps),
        filler=np.insert(np.zeros(t.size, bool), at, True),
    )


@dataclass(frozen=True)
class Episode:
    """Indices into the series of the first and last low frame, and the times it spans."""

    first: int
    last: int
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        """How long the tracking could not be trusted."""
        return self.end_s - self.start_s


def low_episodes(
    t_s: np.ndarray,
    delta: np.ndarray,
    eligible: np.ndarray | None = None,
    *,
    min_duration_s: float = MIN_EVENT_S,
) -> list[Episode]:
    """Every run of eligible frames with delta < 0.5 (or NaN) lasting at least `min_duration_s`."""
    t = np.asarray(t_s, float)
    delta = np.asarray(delta, float)
    ok = np.ones(t.size, bool) if eligible is None else np.asarray(eligible, bool)
    low = ok & ~(delta >= CONFIDENT)  # NaN compares False: low
    edges = np.diff(np.r_[0, low.astype(np.int8), 0])
    firsts, lasts = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    period = frame_period(t)
    out = []
    for first, last in zip(firsts, lasts, strict=True):
        end = t[last + 1] if last + 1 < t.size else t[last] + period
        episode = Episode(int(first), int(last), float(t[first]), float(end))
        if episode.duration_s >= min_duration_s - 1e-9:
            out.append(episode)
    return out


def disagreements(
    t_s: np.ndarray,
    delta_a: np.ndarray,
    delta_b: np.ndarray,
    eligible: np.ndarray | None = None,
    *,
    min_duration_s: float = MIN_EVENT_S,
) -> list[tuple[Episode, str]]:
    """Episodes where one model trusts the tracking (delta >= 0.5) and the other does not.

    Each comes with the model that trusted it: "a" or "b".
    """
    a = np.asarray(delta_a, float) >= CONFIDENT
    b = np.asarray(delta_b, float) >= CONFIDENT
    ok = np.ones(a.size, bool) if eligible is None else np.asarray(eligible, bool)
    out = []
    for trusted, other in (("a", a & ~b), ("b", b & ~a)):
        # An episode of "not (this disagreement)" is a low episode of a 0/1 series.
        marker = np.where(other, 0.0, 1.0)
        out += [(e, trusted) for e in low_episodes(t_s, marker, ok, min_duration_s=min_duration_s)]
    return sorted(out, key=lambda item: item[0].start_s)


def pass_episodes(p: RowPass, *, min_duration_s: float) -> tuple[Filled, list[Episode]]:
    """A pass's series with its gaps filled, and its episodes: low in the core, cloudless in the row.

    What `agrilog review` lists as events and `agrilog export` writes: one finding for both.
    """
    f = p.frames
    # Time without clouds is an event wherever the robot was in the row on both sides of it,
    # its ends' transition zones too: no delta there is expected to be low, the tracking is gone.
    flag = f["flag"].to_numpy(bool)
    in_row_gap = flag & np.r_[flag[1:], False]
    filled = fill_gaps(
        f["t_s"].to_numpy(),
        f["delta"].to_numpy(float),
        (f["zone"] == CORE).to_numpy(),
        (f["unseen_core_s"] > 0).to_numpy() | in_row_gap,
    )
    found = low_episodes(filled.t_s, filled.delta, filled.eligible, min_duration_s=min_duration_s)
    return filled, found
