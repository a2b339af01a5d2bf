"""Seconds a log holds twice: a clock that stepped back while it was recording.

When the robot's clock steps back (NTP or chrony correcting it, a GNSS time source taking
over), the recorder and the drivers stamp the next messages with times the log already holds.
Read in time order, the two passes through those seconds interleave: each cloud falls between
fixes of both passes, metres apart, and its pose is a blend of the two places that no check
of one stream sees (the stamps still rise, no fix leaps far). What shows it is the count: a
sensor's messages come twice as densely as anywhere else in the log. `doubled_spans` finds
such stretches in one stream's sorted stamps.

A stream can come densely for other reasons: a sensor or recorder that ran at half its rate
for minutes (dropped messages, a driver's lower mode) makes the rest of the log look doubled.
What a stepped clock alone does is put the fixes of two places on one stretch of stamps: in
stamp order they jump between the two passes' tracks, each a leap from the fix before while
the fix two before lies near (`zigzags`). Ingest drops the clouds of a dense stretch where the
fixes zigzag, or where too few fixes fall in it to tell, with a reason.
"""

from __future__ import annotations

import numpy as np

WINDOW_PERIODS = 10  # the window the density is counted over, in the stream's median periods
DENSE_RATIO = 1.6  # this many times the usual count in a window: two passes through it
MIN_STAMPS = 4 * WINDOW_PERIODS  # a shorter stream tells no usual rate
ZIGZAG_RATIO = 2.0  # the step from the fix before, against the step from the one two before
MIN_FIXES_TO_TELL = 4
TRACKS_APART_M = 1.0  # a smaller leap between the fixes of a whole stream is position noise


def doubled_spans(stamps_ns: np.ndarray) -> np.ndarray:
    """(K, 2) int64 start and end stamps of the stretches one stream covers twice.

    The stream's median period sets a window of WINDOW_PERIODS periods; every window that
    holds DENSE_RATIO times its usual count is inside a doubled stretch, and overlapping
    windows merge. A driver's jitter or a dropped message moves a window's count by one or
    two, never by half.
    """
    t = np.sort(np.asarray(stamps_ns, np.int64))
    if t.size < MIN_STAMPS:
        return np.zeros((0, 2), np.int64)
    period = float(np.median(np.diff(t)))
    if period <= 0:
        return np.zeros((0, 2), np.int64)
    window = int(WINDOW_PERIODS * period)
    counts = np.searchsorted(t, t + window, side="left") - np.arange(t.size)
    dense = np.flatnonzero(counts >= DENSE_RATIO * WINDOW_PERIODS)
    if not dense.size:
        return np.zeros((0, 2), np.int64)
    return merged(np.column_stack([t[dense], t[dense] + window]))


def zigzags(x: np.ndarray, y: np.ndarray) -> bool | None:
    """Whether fixes in stamp order jump between two tracks; None with too few to tell.

    On one track a fix lies about twice as far from the one two before as from the one before
    (or, standing still, as far: the noise); on two interleaved tracks it lies next to the one
    two before and a leap from the one before.
    """
    if len(x) < MIN_FIXES_TO_TELL:
        return None
    step = np.hypot(np.diff(x), np.diff(y))
    skip = np.hypot(x[2:] - x[:-2], y[2:] - y[:-2])
    return bool(np.median(step) > ZIGZAG_RATIO * np.median(skip))


def interleaved_gap_m(x: np.ndarray, y: np.ndarray) -> float | None:
    """The median leap between two tracks a whole stream of fixes zigzags between, or None.

    Two receivers publishing on one topic put two tracks, metres apart, on every stretch of
    stamps: unlike a stepped clock's, the stream is no denser anywhere than its own median,
    so `doubled_spans` sees nothing, and every cloud's pose would blend the two. A robot
    standing still zigzags too, on the receiver's grid (1e-7 degrees, a centimetre): a fix
    steps one grid line away and back while the one two before lies on it. Such leaps, within
    TRACKS_APART_M, are no second track and blend nothing: None.
    """
    if not zigzags(x, y):
        return None
    gap = float(np.median(np.hypot(np.diff(x), np.diff(y))))
    return gap if gap > TRACKS_APART_M else None


def dense_spans(cloud_stamps_ns: np.ndarray, fix_stamps_ns: np.ndarray) -> np.ndarray:
    """The stretches either stream covers twice (`doubled_spans`), merged, in time order."""
    return merged(np.concatenate([doubled_spans(cloud_stamps_ns), doubled_spans(fix_stamps_ns)]))


def stepped_spans(
    dense: np.ndarray, fix_stamps_ns: np.ndarray, fix_x: np.ndarray, fix_y: np.ndarray
) -> np.ndarray:
    """The dense stretches (`dense_spans`) that a stepped clock explains.

    Those whose fixes, in stamp order (`fix_stamps_ns` sorted, with their positions), zigzag,
    or that hold too few fixes to tell.
    """
    kept = [
        (start, end)
        for start, end in dense
        if zigzags(*_between(fix_stamps_ns, fix_x, fix_y, start, end)) is not False
    ]
    return np.array(kept, np.int64).reshape(-1, 2)


def _between(t: np.ndarray, x: np.ndarray, y: np.ndarray, start: int, end: int):
    a, b = np.searchsorted(t, start, side="left"), np.searchsorted(t, end, side="right")
    return x[a:b], y[a:b]


def merged(spans: np.ndarray) -> np.ndarray:
    """The (K, 2) spans with those that overlap made one, in time order."""
    if not len(spans):
        return np.zeros((0, 2), np.int64)
    spans = spans[np.argsort(spans[:, 0], kind="stable")]
    starts, ends = spans[:, 0], spans[:, 1]
    # A new stretch starts where a span begins past the end of every span before it.
    first = np.flatnonzero(np.r_[True, starts[1:] > np.maximum.accumulate(ends)[:-1]])
    return np.column_stack([starts[first], np.maximum.reduceat(ends, first)]).astype(np.int64)


def within(stamps_ns: np.ndarray, spans: np.ndarray, margin_ns: int = 0) -> np.ndarray:
    """Whether each stamp lies inside one of `spans`, widened by `margin_ns` either side."""
    at = np.asarray(stamps_ns, np.int64)
    inside = np.zeros(at.size, bool)
    for start, end in spans:
        inside |= (at >= start - margin_ns) & (at <= end + margin_ns)
    return inside


def twice_held_s(stamps_ns: np.ndarray, spans: np.ndarray) -> float:
    """How many seconds the spans hold twice: their stamps beyond one stream's usual count."""
    t = np.sort(np.asarray(stamps_ns, np.int64))
    if t.size < 2 or not len(spans):
        return 0.0
    period = float(np.median(np.diff(t)))
    extra = 0.0
    for start, end in spans:
        held = int(np.searchsorted(t, end, side="right") - np.searchsorted(t, start))
        extra += max(held - (end - start) / period, 0.0)
    return extra * period / 1e9
