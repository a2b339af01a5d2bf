"""From GNSS fixes and headings to the robot's pose at each cloud stamp.

Fixes are projected to the run's UTM zone (pyproj); positions and unwrapped grid yaw are
linearly interpolated between the usable samples that bracket each stamp (never extrapolated);
the antenna's lever arm is taken out to get base_link. A stamp without a usable fix near it gets
a reason instead of a pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agrilog.errors import StampError
from agrilog.geo.projection import Projection, utm_projection
from agrilog.logs.timespan import EPOCH_2000_NS

NO_FIX, FIX, SBAS_FIX, GBAS_FIX = -1, 0, 1, 2

# Drop reasons, in the order they are tested.
REASON_DUPLICATE = "duplicate"  # the stamp and size of a cloud just before: the same message again
REASON_STAMP_ORDER = "stamp_order"  # stamped before a cloud read before it (a clock stepped back)
REASON_UNDECODABLE = "undecodable"
REASON_NO_POSE = "no_pose"
REASON_FIX_QUALITY = "fix_quality"
REASON_NO_HEADING = "no_heading"
REASON_EMPTY_ROI = "empty_roi"
MAX_SPEED_M_S = 30.0  # faster than any field vehicle drives: a fix that implies it is a jump
REASONS = (
    REASON_DUPLICATE,
    REASON_STAMP_ORDER,
    REASON_UNDECODABLE,
    REASON_NO_POSE,
    REASON_FIX_QUALITY,
    REASON_NO_HEADING,
    REASON_EMPTY_ROI,
)


FixRow = tuple[int, float, float, float, int, float]  # stamp_ns, lat, lon, alt, status, sigma_h


def fix_row(stamp_ns: int, msg: Any) -> FixRow:
    """The numbers of a NavSatFix that placing clouds needs; sigma is NaN when unknown."""
    if int(msg.position_covariance_type) > 0:
        # The larger of the east and north variances a driver gave: one it left NaN (gpsd's
        # unknown error estimate) is not read, nor made to hide the other.
        en = np.array([msg.position_covariance[0], msg.position_covariance[4]], float)
        known = en[np.isfinite(en)]
        sigma = float(np.sqrt(max(known.max(), 0.0))) if known.size else float("nan")
    else:
        sigma = float("nan")
    return (
        stamp_ns,
        float(msg.latitude),
        float(msg.longitude),
        float(msg.altitude),
        int(msg.status.status),
        sigma,
    )


def placeholder(lat: np.ndarray | float, lon: np.ndarray | float) -> np.ndarray | bool:
    """Latitude 0, longitude 0: what drivers send before they have a position (arrays too)."""
    return (lat == 0) & (lon == 0)


@dataclass(frozen=True)
class FixTrack:
    """NavSatFix values in stamp order."""

    stamp_ns: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    status: np.ndarray
    sigma_h: np.ndarray  # metres, NaN where the covariance is unknown

    @classmethod
    def from_rows(cls, rows: list[FixRow]) -> FixTrack:
        """Build from `fix_row` tuples (already in stamp order)."""
        arr = np.array(rows, float).reshape(-1, 6)
        return cls(
            stamp_ns=np.array([r[0] for r in rows], np.int64),
            lat=arr[:, 1],
            lon=arr[:, 2],
            alt=arr[:, 3],
            status=arr[:, 4].astype(np.int8),
            sigma_h=arr[:, 5],
        )

    def finite(self) -> np.ndarray:
        """Fixes with a real position (not 0, 0: a driver's placeholder before it has one)."""
        return (
            np.isfinite(self.lat)
            & np.isfinite(self.lon)
            & (np.abs(self.lat) <= 90)
            & (np.abs(self.lon) <= 180)
            & (self.status > NO_FIX)
            & ~placeholder(self.lat, self.lon)
        )

    def positioned(self) -> np.ndarray:
        """Fixes with a position (`finite`) that a UTM zone holds (to latitude 84)."""
        return self.finite() & (np.abs(self.lat) <= 84)

    def usable(self, min_status: int, max_sigma: float) -> np.ndarray:
        """Fixes good enough to place a cloud: status and, where known, the covariance."""
        sigma_ok = np.isnan(self.sigma_h) | (self.sigma_h <= max_sigma)
        return self.finite() & (self.status >= min_status) & sigma_ok


def has_position(row: FixRow) -> bool:
    """Whether one fix has a position a UTM zone holds (`FixTrack.positioned`)."""
    return bool(FixTrack.from_rows([row]).positioned()[0])


ZONE_VOTES = 9  # the first fixes with a position whose median picks the UTM zone


def settled_zone(
    positions: list[tuple[float, float]], provisional: Projection
) -> tuple[Projection, tuple[float, float]] | None:
    """The UTM zone of the first fixes' median (lat, lon), and that median as lon, lat.

    None where `provisional` (the first fix's zone) holds the median already. The first fix
    alone would let one stale position from another site (a driver's last known fix) pick a
    zone thousands of kilometres off, in which every real fix then projects with its grid north
    tens of degrees wrong. Longitudes are taken about the first one, so that a run across the
    antimeridian has its median there, not at Greenwich.
    """
    if not positions:
        return None
    lat = np.array([p[0] for p in positions])
    lon = np.array([p[1] for p in positions])
    lon_median = lon[0] + float(np.median((lon - lon[0] + 180.0) % 360.0 - 180.0))
    lon_median = (lon_median + 180.0) % 360.0 - 180.0
    lat_median = float(np.median(lat))
    if provisional.covers(lat_median, lon_median):
        return None  # the usual case: no zone to look up again (a lookup takes 0.1 s)
    return utm_projection(lat_median, lon_median), (lon_median, lat_median)


JUMP_NEIGHBOURS = 4  # fixes either side that vote on whether a fix leapt away
JUMP_SLACK_M = 1.0  # position noise allowed beside MAX_SPEED_M_S between two fixes


def fix_jumps(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fixes that lie farther from most of their neighbours than MAX_SPEED could carry them.

    A receiver's wrong solution (a multipath spike, a wrong RTK ambiguity, one fix or a few in a
    row) would otherwise drag the clouds around it tens of metres off. Each fix is compared with
    up to JUMP_NEIGHBOURS fixes either side: one that more than half of them could not have been
    driven to is a jump. Two wrong fixes in a row, or one at the start or the end of the log, are
    caught too, while a lasting step (a switch of base station) is not: after it, the fixes
    agree with each other.
    """
    jumps = np.zeros(t_ns.size, bool)
    if t_ns.size < 3:
        return jumps
    for _ in range(3):  # again without those found: a run of wrong fixes at the log's start
        rest = np.flatnonzero(~jumps)
        found = rest[_outvoted((t_ns[rest] - t_ns[0]) / 1e9, x[rest], y[rest])]
        if not found.size:
            break
        jumps[found] = True
    return jumps


def _outvoted(t: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Fixes that more than half of their up to 2 * JUMP_NEIGHBOURS neighbours could not reach."""
    n = t.size
    votes, against = np.zeros(n, int), np.zeros(n, int)
    for step in range(1, min(JUMP_NEIGHBOURS, n - 1) + 1):
        reach = MAX_SPEED_M_S * np.abs(t[step:] - t[:-step]) + JUMP_SLACK_M
        far = np.hypot(x[step:] - x[:-step], y[step:] - y[:-step]) > reach
        for side in (slice(step, None), slice(None, -step)):  # the later fix, the earlier one
            votes[side] += 1
            against[side] += far
    return (against * 2 > votes) & (votes >= 2)


def fix_warnings(
    rows: list[FixRow],
    projection: Projection,
    config: PoseConfig,
    topic: str,
    others: Sequence[str] = (),
) -> list[str]:
    """What placing left out or filled in of the usable fixes: jumps, and unknown altitudes.

    `others`: the log's other NavSatFix topics, named where most fixes fall short.
    """
    track = FixTrack.from_rows(rows)
    good = track.usable(config.min_fix_status, config.max_fix_sigma_m)
    t = track.stamp_ns[good]
    x, y = projection.to_xy(track.lon[good], track.lat[good])
    leapt = fix_jumps(t, x, y)
    jumps = np.flatnonzero(leapt)
    out = []
    fixed = track.status > NO_FIX
    zero = int((placeholder(track.lat, track.lon) & fixed).sum())
    if zero:
        out.append(
            f"{topic}: {zero} fixes at latitude 0, longitude 0 (a driver's placeholder before it "
            "has a position) place nothing"
        )
    nowhere = int((fixed & ~track.finite() & ~placeholder(track.lat, track.lon)).sum())
    if nowhere:
        out.append(
            f"{topic}: {nowhere} fixes with a latitude or longitude that is not a number or out "
            "of range place nothing"
        )
    if jumps.size:
        k = int(jumps[0])
        steady = np.flatnonzero(~leapt)
        near = steady[np.argmin(np.abs(steady - k))] if steady.size else k
        off = float(np.hypot(x[k] - x[near], y[k] - y[near]))
        out.append(
            f"{topic}: {jumps.size} fixes leap more than {MAX_SPEED_M_S:.0f} m/s away from the "
            f"fixes around them (first at {t[k] / 1e9:.3f} s, {off:.0f} m off): "
            "left out"
        )
    short = _short_of_quality(track, good, config, topic, others)
    if short:
        out.append(short)
    no_sigma = int(np.isnan(track.sigma_h[good]).sum())
    if no_sigma:
        out.append(
            f"{topic}: {no_sigma} of {int(good.sum())} fixes carry no covariance (type unknown): "
            "--max-fix-sigma could not check them, their status alone let them place clouds"
        )
    unknown = int((~np.isfinite(track.alt[good])).sum())
    if unknown:
        out.append(
            f"{topic}: {unknown} of {int(good.sum())} fixes have no altitude (NaN): z is "
            + (
                "0 plus the mounts' heights"
                if unknown == good.sum()
                else "interpolated from the others"
            )
        )
    return out


def why_no_fix(rows: list[FixRow]) -> str:
    """Why none of these NavSatFix rows has a position, counted by cause."""
    statuses = np.unique([int(r[4]) for r in rows if r[4] <= NO_FIX], return_counts=True)
    nan = sum(1 for r in rows if r[4] > NO_FIX and not (np.isfinite(r[1]) and np.isfinite(r[2])))
    zero = sum(1 for r in rows if r[4] > NO_FIX and placeholder(r[1], r[2]))
    rest = [
        r
        for r in rows
        if r[4] > NO_FIX and np.isfinite(r[1]) and np.isfinite(r[2]) and not placeholder(r[1], r[2])
    ]
    beyond = [r for r in rest if abs(r[1]) > 90 or abs(r[2]) > 180]  # no angle on Earth
    polar = len(rest) - len(beyond)  # what is left: past latitude 84
    causes = [  # ROS 2 Jazzy's NavSatStatus adds -2, STATUS_UNKNOWN
        *(
            f"{n} with status {int(v)} ({STATUS_NAMES.get(int(v), 'unknown')})"
            for v, n in zip(*statuses, strict=True)
        ),
        f"{nan} with a latitude or longitude that is not a number" if nan else "",
        f"{zero} at latitude 0, longitude 0 (a placeholder)" if zero else "",
        f"{polar} beyond latitude 84 (outside UTM)" if polar else "",
        f"{len(beyond)} with a latitude beyond 90 or a longitude beyond 180 degrees (first: "
        f"{beyond[0][1]:.6g}, {beyond[0][2]:.6g}; NMEA's ddmm.mm, not degrees?)"
        if beyond
        else "",
    ]
    return ", ".join(c for c in causes if c)


def check_clock(stamp_ns: int, topic: str, log_time_ns: int | None = None) -> None:
    """Refuse a header stamp near 1970 (a clock never set), naming the topic and the value.

    Where the recording time lies near 1970 too, the whole log is on simulated time (ROS's
    use_sim_time: a simulator's or a bag replay's clock), not one sensor's unset clock.
    """
    if stamp_ns >= EPOCH_2000_NS:
        return
    if log_time_ns is not None and log_time_ns < EPOCH_2000_NS:
        raise StampError(
            f"{topic}: header stamp {stamp_ns / 1e9:.3f} s and recording time "
            f"{log_time_ns / 1e9:.3f} s both lie near 1970: the log was recorded on simulated "
            "time (use_sim_time), not UTC; ingest with --time-source log to align the topics "
            "by that clock (the run's clock times will then not be UTC)"
        )
    raise StampError(
        f"{topic}: header stamp {stamp_ns / 1e9:.3f} s lies near 1970 (a sensor clock never "
        "synchronized); ingest with --time-source log to use the recording time"
    )


LEAP_NS = 10 * 10**9  # a stamp this far past what the log's clock moved: one wrong stamp


def _leap(stamp: int, log_time: int | None, before: int | None, before_log: int | None) -> int:
    """How much further a stamp moved since an earlier message than the log's time did (0: unknown)."""
    if log_time is None or before is None or before_log is None:
        return 0
    return (stamp - before) - (log_time - before_log)


@dataclass
class StampOrder:
    """Messages of one topic stamped before one read before them: left out, and counted.

    One late-stamped message (a driver's jitter) or a clock that stepped back costs only the
    messages stamped before the latest stamp so far; the first is named in the warning. One
    stamp that leaps ahead of the recorder's clock (`LEAP_NS` more than the log time moved
    since the latest), or a zero stamp after set ones, is the glitch itself: it is left out,
    not every message after it; where the next message leaps with it, the clock itself moved
    on, and the stamps are followed from there, until a stamp goes on from where they were
    before the leap: then the leap was a few wrong stamps in a row, and the stamps are followed
    from that message (`returned`: the caller leaves out what it kept of the leap).
    """

    topic: str
    latest: int | None = None
    latest_log_time: int | None = None
    leaper: tuple[int, int] | None = None  # (stamp, log time) of the last message that leapt
    before_leap: tuple[int, int] | None = None  # (stamp, log time) of the latest before a leap
    returned: bool = False  # the last message came back from a leap: those after it left out
    early: int = 0
    first: str = ""

    def is_early(self, stamp: int, number: int, log_time: int | None = None) -> bool:
        """True when the stamp comes before the latest so far, or leaps far past the log's time.

        Message `number` counts from 1; `log_time` is its recording time (None: not known).
        """
        if self.latest is None:
            check_clock(stamp, self.topic, log_time)  # the first stamp tells an unset clock
        if self.latest is None or stamp >= self.latest:
            leap = _leap(stamp, log_time, self.latest, self.latest_log_time)
            with_leaper = (
                self.leaper is not None and _leap(stamp, log_time, *self.leaper) <= LEAP_NS
            )
            self.leaper = None
            if leap <= LEAP_NS or with_leaper:
                if leap > LEAP_NS and self.latest_log_time is not None:
                    self.before_leap = (self.latest, self.latest_log_time)
                self.latest, self.latest_log_time = stamp, log_time
                return False
            self.leaper = (stamp, log_time) if log_time is not None else None
            what = f"stamped {leap / 1e9:.6g} s past the log's time since the message before"
        elif self._back_from_leap(stamp, log_time):
            self.latest, self.latest_log_time = stamp, log_time
            self.before_leap, self.returned = None, True
            return False
        else:
            what = f"stamped {(self.latest - stamp) / 1e6:.3g} ms before the latest so far"
        if not self.early:
            self.first = (
                f"message {number}, {what}, {self.latest / 1e9:.6f} s -> {stamp / 1e9:.6f} s"
            )
        self.early += 1
        return True

    def _back_from_leap(self, stamp: int, log_time: int | None) -> bool:
        """Whether a stamp before the latest goes on from where the stamps were before a leap.

        Then the leap was a few wrong stamps in a row, not a clock that moved on: the stamps
        are followed from here again, and the messages stamped in the leap are the glitch.
        """
        if self.before_leap is None or log_time is None or stamp < self.before_leap[0]:
            return False
        return abs(_leap(stamp, log_time, *self.before_leap)) <= LEAP_NS

    def warning(self, what: str, fate: str) -> str | None:
        """The line for the warnings, or None when every stamp came in order."""
        if not self.early:
            return None
        return (
            f"{self.topic}: {self.early} {what} stamped before one read before them (first: "
            f"{self.first}): {fate}; if the sensor's clock alone stepped back, ingest with "
            "--time-source log to use the recording time"
        )


@dataclass(frozen=True)
class PoseConfig:
    """Tolerances for placing a cloud."""

    max_gap_s: float = 0.25
    min_fix_status: int = GBAS_FIX
    max_fix_sigma_m: float = 0.10


@dataclass(frozen=True)
class PoseSamples:
    """Poses at a batch of stamps; `reason` is '' where the pose is usable."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    yaw: np.ndarray
    fix_status: np.ndarray
    fix_sigma_m: np.ndarray
    dt_fix_s: np.ndarray
    reason: np.ndarray


def _bracket(
    times: np.ndarray, at: np.ndarray, max_gap_ns: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the samples before/after each stamp, and whether interpolation is allowed."""
    if times.size == 0:
        zeros = np.zeros(at.size, np.int64)
        return zeros, zeros, np.zeros(at.size, bool)
    hi = np.clip(np.searchsorted(times, at, side="left"), 0, times.size - 1)
    lo = np.clip(hi - 1, 0, times.size - 1)
    exact = times[hi] == at
    lo = np.where(exact, hi, lo)
    nearest = np.minimum(np.abs(at - times[lo]), np.abs(times[hi] - at))
    inside = (times[lo] <= at) & (at <= times[hi])
    ok = inside & (nearest <= max_gap_ns) & (times[hi] - times[lo] <= 2 * max_gap_ns)
    return lo, hi, ok


def _lerp(
    values: np.ndarray, times: np.ndarray, lo: np.ndarray, hi: np.ndarray, at: np.ndarray
) -> np.ndarray:
    span = (times[hi] - times[lo]).astype(float)
    w = np.where(span > 0, (at - times[lo]) / np.where(span > 0, span, 1.0), 0.0)
    return values[lo] * (1 - w) + values[hi] * w


class PoseTrack:
    """Antenna positions and grid yaw over time, ready to be sampled at cloud stamps."""

    def __init__(
        self,
        fixes: FixTrack,
        projection: Projection,
        *,
        heading_ns: np.ndarray | None,
        heading_enu_yaw: np.ndarray | None,
        config: PoseConfig,
        reference_lonlat: tuple[float, float],
    ) -> None:
        self.config = config
        self.fixes = fixes
        self.projection = projection
        good = fixes.usable(config.min_fix_status, config.max_fix_sigma_m)
        finite = fixes.finite()
        self._all_t = fixes.stamp_ns
        # Fixes with a position, of any quality: a message of NO_FIX status, or without a
        # latitude and longitude, places nothing (an outage), so a cloud between such
        # messages alone has no pose, whatever the fixes' quality would have been.
        self._placed_t = fixes.stamp_ns[finite]
        self._t = fixes.stamp_ns[good]
        x, y = projection.to_xy(fixes.lon[good], fixes.lat[good])
        steady = ~fix_jumps(self._t, x, y)
        self._t, x, y = self._t[steady], x[steady], y[steady]
        self._x, self._y = x, y
        self._z = fixes.alt[good][steady]  # known: the aligner fills in the unknown ones
        self._status, self._sigma = fixes.status, fixes.sigma_h
        if heading_ns is not None and heading_enu_yaw is not None and not heading_ns.size:
            # The heading topic was chosen, and has no message near these clouds: no heading,
            # rather than the course over ground for some clouds and the topic for the others.
            self._yaw_t, self._yaw = heading_ns, np.zeros(0)
            self.heading_source = "topic"
        elif heading_ns is not None and heading_enu_yaw is not None:
            # Convergence at each heading sample, from the nearest fix with a position:
            # worked out once a fix, as headings often come faster than fixes.
            ft = fixes.stamp_ns[finite]
            if ft.size:
                near = np.clip(np.searchsorted(ft, heading_ns), 0, ft.size - 1)
                lon, lat = fixes.lon[finite], fixes.lat[finite]
                to_grid = projection.grid_yaw(np.zeros(lon.size), lon, lat)[near]
            else:  # no position nearby: the convergence of the zone's reference point
                to_grid = projection.grid_yaw(0.0, *reference_lonlat)
            self._yaw_t = heading_ns
            self._yaw = np.unwrap(np.asarray(heading_enu_yaw, float) + to_grid)
            self.heading_source = "topic"
        else:
            self._yaw_t, self._yaw = self._track_heading()
            self.heading_source = "track"

    def _track_heading(self, half_window_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        """Course over ground across about a second of usable fixes; undefined when standing still.

        A one-second baseline keeps centimetre fix noise to under a degree at walking speed.
        Fixes slower than 2 Hz get a fix either side instead (their usual interval, jitter
        allowed), else no fix would have a neighbour within the window.
        """
        if self._t.size < 3:
            return self._t[:0], self._x[:0]
        half = max(int(half_window_s * 1e9), int(1.1 * np.median(np.diff(self._t))))
        before = np.clip(np.searchsorted(self._t, self._t - half), 0, self._t.size - 1)
        after = np.clip(
            np.searchsorted(self._t, self._t + half, side="right") - 1, 0, self._t.size - 1
        )
        dx, dy = self._x[after] - self._x[before], self._y[after] - self._y[before]
        dt = (self._t[after] - self._t[before]) / 1e9
        moving = (dt > 0) & (np.hypot(dx, dy) > 0.1 * np.maximum(dt, 1e-3))  # faster than 0.1 m/s
        if not moving.any():
            return self._t[:0], self._x[:0]
        return self._t[moving], np.unwrap(np.arctan2(dy, dx)[moving])

    def sample(self, stamps_ns: np.ndarray, antenna_lever: np.ndarray) -> PoseSamples:
        """Base_link poses at `stamps_ns`; the antenna lever arm is removed with the yaw."""
        at = np.asarray(stamps_ns, np.int64)
        gap = self.config.max_gap_s * 1e9
        lo, hi, ok = _bracket(self._t, at, gap)
        ylo, yhi, yok = _bracket(self._yaw_t, at, gap)
        alo, ahi, _ = _bracket(self._all_t, at, gap)
        _, _, placeable = _bracket(self._placed_t, at, gap)
        nearest_any = np.where(
            np.abs(at - self._all_t[alo]) <= np.abs(self._all_t[ahi] - at), alo, ahi
        )
        dt_any = np.abs(at - self._all_t[nearest_any]) / 1e9

        if self._t.size:
            ax, ay, az = (_lerp(v, self._t, lo, hi, at) for v in (self._x, self._y, self._z))
        else:
            ax = ay = az = np.full(at.size, np.nan)
        yaw = (
            _lerp(self._yaw, self._yaw_t, ylo, yhi, at)
            if self._yaw_t.size
            else np.full(at.size, np.nan)
        )
        c, s = np.cos(yaw), np.sin(yaw)
        lx, ly, lz = antenna_lever
        x, y, z = ax - (c * lx - s * ly), ay - (s * lx + c * ly), az - lz

        reason = np.full(at.size, "", dtype=object)
        # fix_quality only where fixes of any quality would have placed the cloud: a cloud past
        # the last fix, or in an outage, has no pose whatever the quality of the fixes near it.
        reason[~ok] = REASON_NO_POSE
        reason[~ok & placeable] = REASON_FIX_QUALITY
        reason[ok & ~yok] = REASON_NO_HEADING
        unusable = reason != ""
        for arr in (x, y, z, yaw):
            arr[unusable] = np.nan
        return PoseSamples(
            x=x,
            y=y,
            z=z,
            yaw=np.angle(np.exp(1j * yaw)),
            fix_status=self._status[nearest_any].astype(np.int8),
            fix_sigma_m=self._sigma[nearest_any],
            dt_fix_s=dt_any,
            reason=reason,
        )


STATUS_NAMES = {NO_FIX: "no fix", FIX: "unaugmented", SBAS_FIX: "SBAS", GBAS_FIX: "GBAS/RTK"}
SHORT_OF_QUALITY_SHARE = 0.5  # of the fixes with a position: most of them, worth a line


def _short_of_quality(
    track: FixTrack, good: np.ndarray, config: PoseConfig, topic: str, others: Sequence[str]
) -> str | None:
    """A line when most fixes with a position fall short of the quality asked for, and how.

    The clouds those fixes would place are dropped as `fix_quality`; a receiver without RTK
    (SBAS, status 1) loses the whole run so, and the line names the option that keeps them.
    `others`, the log's other NavSatFix topics, are named too: topics are ranked on their
    first fixes only, where an RTK receiver still converging loses to an SBAS one by its count.
    """
    placed = track.finite() & (track.status > NO_FIX)
    short = placed & ~good
    if not placed.any() or short.sum() < SHORT_OF_QUALITY_SHARE * placed.sum():
        return None
    low = short & (track.status < config.min_fix_status)
    statuses, counts = np.unique(track.status[low], return_counts=True)
    said = [
        f"{n} status {s} ({STATUS_NAMES.get(int(s), 'unknown')})"
        for s, n in zip(statuses, counts, strict=True)
    ]
    loose = short & ~low
    if loose.any():
        said.append(
            f"{int(loose.sum())} with a sigma over --max-fix-sigma {config.max_fix_sigma_m:g} m "
            f"(median {float(np.median(track.sigma_h[loose])):.2f} m)"
        )
    best = int(track.status[placed].max())
    hint = ""
    if best < config.min_fix_status and not loose.any():
        # A receiver without RTK also reports its sigma (an SBAS one, a metre): a lower status
        # alone would keep none of those fixes, so the line names the sigma that keeps them.
        sigma = track.sigma_h[low]
        wide = sigma[np.isfinite(sigma) & (sigma > config.max_fix_sigma_m)]
        needed = f" --max-fix-sigma {np.ceil(float(wide.max()) * 10) / 10:g}" if wide.size else ""
        hint = f"; --min-fix-status {max(best, FIX)}{needed} keeps them, at their lower accuracy"
    if others:
        hint += (
            f"; the log also holds NavSatFix {', '.join(others)}: if that is the RTK receiver, "
            f"ingest with --fix-topic {others[0]}"
        )
    return (
        f"{topic}: {int(short.sum())} of {int(placed.sum())} fixes fall short of "
        f"--min-fix-status {config.min_fix_status} or --max-fix-sigma: {', '.join(said)}; the "
        f"clouds they would place are dropped as fix_quality{hint}"
    )


HEADING_CHECK_DEG = 20.0  # a heading topic further than this from the course warns
HEADING_CHECK_MIN_S = 10.0  # driving needed before the heading topic is judged


def heading_against_course(
    stamps_ns: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    *,
    window_s: float = 1.0,
    min_speed: float = 0.3,
) -> tuple[float, float] | None:
    """(median |yaw - course| in degrees, seconds of driving it rests on); None: too little.

    The course over ground is that of the placed poses across `window_s`, where they move
    faster than `min_speed` (m/s); the yaw is the mean of the window's two ends. A dual-antenna
    heading agrees with it to a degree or two; an IMU without a north reference, one mounted
    turned, or a magnetic heading does not. Reversing reads 180 degrees: the median looks past
    it as long as most of the driving is forward.
    """
    good = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
    t, x, y, yaw = np.asarray(stamps_ns)[good], x[good], y[good], yaw[good]
    if t.size < 2:
        return None
    after = np.searchsorted(t, t + int(window_s * 1e9))
    inside = after < t.size
    i, j = np.flatnonzero(inside), after[inside]
    dt = (t[j] - t[i]) / 1e9
    dx, dy = x[j] - x[i], y[j] - y[i]
    moving = (dt < 2 * window_s) & (np.hypot(dx, dy) >= min_speed * dt)
    driving_s = int(moving.sum()) * float(np.median(np.diff(t))) / 1e9  # a window a frame
    if driving_s < HEADING_CHECK_MIN_S:
        return None
    i, j, dx, dy = i[moving], j[moving], dx[moving], dy[moving]
    heading = np.angle(np.exp(1j * yaw[i]) + np.exp(1j * yaw[j]))
    off = np.abs(np.angle(np.exp(1j * (heading - np.arctan2(dy, dx)))))
    return float(np.degrees(np.median(off))), driving_s
