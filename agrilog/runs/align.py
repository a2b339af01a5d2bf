"""The streaming aligner: clouds wait in a short queue until their poses arrive, then are placed.

Fixes, headings, the in-row flag and /tf_static accumulate as they come; each cloud waits until
the fixes and headings that bracket its stamp have arrived (or its stream has gone quiet), then
is placed in batches on the pose track, decoded, cropped and written. Memory stays bounded by
that queue, whatever the length of the run. `agrilog.runs.ingest` drives it over the logs.

A cloud's lane statistic waits longer, in a second queue of its lane's few returns: until the
poses of the clouds after it tell the path the robot drove (`agrilog.runs.lane`).
"""

from __future__ import annotations

import bisect
import itertools
import logging
import zlib
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from agrilog.errors import ConfigError, MessageDecodeError
from agrilog.geo.projection import Projection, utm_projection
from agrilog.logs.messages import header_stamp_ns, heading_body_frame, heading_yaw
from agrilog.logs.pointcloud import cloud_fields
from agrilog.logs.sources import LogSet
from agrilog.logs.topics import TopicSelection
from agrilog.progress import ProgressFn
from agrilog.runs.cloud_pass import cloud_pass
from agrilog.runs.config import DEFAULT_BASE_FRAME
from agrilog.runs.health import HEALTH_COLUMNS, NO_HEALTH, missing_share
from agrilog.runs.lane import LANE_WAIT_FRAMES, lane_path, lane_statistics
from agrilog.runs.poses import (
    REASON_DUPLICATE,
    REASON_EMPTY_ROI,
    REASON_NO_POSE,
    REASON_STAMP_ORDER,
    REASON_UNDECODABLE,
    ZONE_VOTES,
    FixRow,
    FixTrack,
    PoseConfig,
    PoseTrack,
    StampOrder,
    fix_row,
    has_position,
    settled_zone,
)
from agrilog.runs.run import CLOUDS_FILE, CloudWriter
from agrilog.runs.transforms import RigidTransform, TransformTree, clean_frame

if TYPE_CHECKING:
    from agrilog.runs.config import IngestConfig

log = logging.getLogger(__name__)
BATCH = 32
RECENT_CLOUDS = 64  # (stamp, size, fingerprint) of the clouds just read: a repeat is a duplicate
SAMPLE_BYTES = 4096  # of a cloud's start, middle and end: what tells two messages apart


def cloud_fingerprint(data: Any) -> int:
    """A checksum of three samples of a message's bytes: the same message twice gives the same.

    Two clouds of one stamp and size are one message written twice only if their bytes agree:
    a sensor that stamps every cloud 0 (a clock that lost its time) sends other points each
    time. Sampling keeps it to microseconds on an 800 kB cloud.
    """
    view = memoryview(data).cast("B")
    middle = len(view) // 2
    crc = zlib.crc32(view[:SAMPLE_BYTES])
    crc = zlib.crc32(view[middle : middle + SAMPLE_BYTES], crc)
    return zlib.crc32(view[-SAMPLE_BYTES:], crc)


LEVER_TOLERANCE_M = 0.01  # an option this close to the log's transform repeats it
SAME_FIX_M = 0.01  # two fixes of one stamp this close are one fix sent twice (another rounding)


def _mounts(
    tree: TransformTree,
    config: IngestConfig,
    cloud_frame: str,
    fix_frame: str | None,
    warnings: list[str],
    *,
    tf_source: str = "tf_static",
) -> tuple[RigidTransform, str, np.ndarray, str]:
    """LiDAR mount (base <- cloud frame) and antenna lever arm, from options or the tf topic.

    `tf_source` names where the tree's transforms came from: "tf_static", or "tf" (a log
    that repeats its static transforms on /tf).
    """
    base = config.base_frame
    in_log = tree.lookup(base, cloud_frame)
    if config.lidar_mount is not None:
        x, y, z, yaw = config.lidar_mount
        lidar, lidar_src = RigidTransform.from_xyz_yaw((x, y, z), np.radians(yaw)), "options"
        if in_log is not None and not in_log.close_to(lidar, metres=LEVER_TOLERANCE_M):
            warnings.append(overridden("--lidar-mount", tf_source, base, cloud_frame))
    elif in_log is not None:
        lidar, lidar_src = in_log, tf_source
    else:
        lidar, lidar_src = RigidTransform.identity(), "assumed"
        broken = tree.broken_link(base, cloud_frame)
        warnings.append(
            f"{broken if broken else f'no transform {base} <- {cloud_frame!r}'}: the LiDAR is "
            "assumed at base_link, axes aligned (give --lidar-mount)"
        )
    antenna_in_log = tree.lookup(base, fix_frame) if fix_frame else None
    if config.antenna_lever is not None:
        antenna, antenna_src = np.asarray(config.antenna_lever, float), "options"
        if antenna_in_log is not None and not np.allclose(
            antenna_in_log.translation, antenna, atol=LEVER_TOLERANCE_M
        ):
            warnings.append(overridden("--antenna-lever", tf_source, base, fix_frame))
    elif antenna_in_log is not None:
        antenna, antenna_src = antenna_in_log.translation, tf_source
    else:
        antenna, antenna_src = np.zeros(3), "assumed"
        if fix_frame is not None:  # else no fix came yet: said once the frame is known
            warnings.append(antenna_assumed(base, fix_frame))
    return lidar, lidar_src, antenna, antenna_src


def overridden(option: str, tf_source: str, base: str, frame: str) -> str:
    """The warning for an option that replaces a transform the log holds, and differs from it."""
    return (
        f"{option} replaces /{tf_source}'s {base} <- {frame!r}, which differs from it: the "
        "option is used"
    )


def antenna_assumed(base_frame: str, fix_frame: str) -> str:
    """The warning for an antenna placed at base_link for want of its transform."""
    missing = (
        f"no transform {base_frame} <- {fix_frame!r}"
        if fix_frame
        else "the fixes name no frame (an empty header.frame_id), so no transform places them"
    )
    return f"{missing}: the GNSS antenna is assumed at base_link (give --antenna-lever)"


class _FlagLookup:
    """The in-row flag nearest in time to a stamp (flags have no header: log time).

    Flags come in log-time order, so a batch of stamps looks only at the flags near it: not
    at every flag so far, which would grow with the run (quadratic over a day's log).
    """

    def __init__(self, max_gap_ns: float) -> None:
        self.t: list[int] = []
        self.v: list[bool] = []
        self.max_gap = max_gap_ns
        self.in_order = True

    def add(self, log_time_ns: int, value: bool) -> None:
        self.in_order = self.in_order and (not self.t or log_time_ns >= self.t[-1])
        self.t.append(log_time_ns)
        self.v.append(value)

    def at(self, stamps: np.ndarray) -> pd.array:
        out = pd.array([pd.NA] * stamps.size, dtype="boolean")
        if not self.t:
            return out
        if self.in_order:  # the flags within reach of the batch, and one beyond each end
            lo = max(bisect.bisect_left(self.t, int(stamps.min()) - self.max_gap) - 1, 0)
            hi = bisect.bisect_right(self.t, int(stamps.max()) + self.max_gap) + 1
            t, v = np.asarray(self.t[lo:hi], np.int64), np.asarray(self.v[lo:hi], bool)
        else:
            t, v = np.asarray(self.t, np.int64), np.asarray(self.v, bool)
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        hi = np.clip(np.searchsorted(t, stamps), 0, t.size - 1)
        lo = np.clip(hi - 1, 0, t.size - 1)
        pick = np.where(np.abs(stamps - t[lo]) <= np.abs(t[hi] - stamps), lo, hi)
        close = np.abs(t[pick] - stamps) <= self.max_gap
        out[close] = v[pick][close]
        return out


@dataclass
class _Pending:
    """A cloud waiting for the poses around its stamp."""

    stamp: int
    log_time: int
    source: str
    msg: Any  # None when the message does not deserialize
    duplicate: bool = False  # the stamp and size of a cloud just before it
    early: bool = False  # stamped before a cloud read before it


@dataclass
class _PendingLane:
    """A placed cloud's lane returns, waiting for the path the robot drove after it."""

    row: int
    lane: np.ndarray  # (K, 3) float32, the cloud pass's corridor (a copy: it is small)
    plane: tuple[float, float, float] | None


class StreamAligner:
    """The state of one streaming pass: pose streams so far, the cloud queue, the output."""

    def __init__(
        self,
        logs: LogSet,
        selection: TopicSelection,
        config: IngestConfig,
        staging: Path,
        progress: ProgressFn | None,
        *,
        known: tuple[TransformTree, str | None] | None = None,
        zone: tuple[Projection, tuple[float, float]] | None = None,
    ) -> None:
        """A pass over the logs; a second one is given what the first found.

        `known`: the transform tree and fix frame (`mounts_came_late`); `zone`: the projection
        and its reference (lon, lat) the first fixes settled on (`zone_came_late`).
        """
        self.logs, self.selection, self.config = logs, selection, config
        self.progress = progress
        self.total = logs.topics()[selection.cloud.topic].count
        self.gap_ns = int(config.max_pose_gap_s * 1e9)
        # A cloud is placed once fixes and headings reach this far past its stamp.
        self.wait_ns = self.gap_ns + (int(0.5e9) if self._heading_from_track else 0)
        self.fixes: list[FixRow] = []
        self.fix_t: list[int] = []
        self.headings: list[tuple[int, float]] = []
        self.heading_t: list[int] = []
        self.flags = _FlagLookup(2 * self.gap_ns)
        self.tree = known[0] if known else TransformTree()
        self.tf_seen = selection.tf.topic is None or known is not None
        self.projection, self.reference_lonlat = zone if zone else (None, (0.0, 0.0))
        self.zone_votes: list[tuple[float, float]] = []  # the first fixes' lat, lon
        self.pose_config = PoseConfig(
            config.max_pose_gap_s, config.min_fix_status, config.max_fix_sigma_m
        )
        self.fix_frame: str | None = known[1] if known else None  # None: no fix read yet
        self.mount: RigidTransform | None = None
        self.antenna = np.zeros(3)
        self.mount_info: dict[str, Any] = {
            "lidar": {**RigidTransform.identity().as_dict(), "source": "assumed"},
            "antenna": {"translation": [0.0, 0.0, 0.0], "source": "assumed"},
        }
        self.cloud_frame = ""
        self.cloud_frames: dict[str, tuple[int, int]] = {}  # frame: (clouds, first stamp)
        self.antenna_frame_unknown = False
        self.warnings: list[str] = []
        self.queue: deque[_Pending] = deque()
        self.recent_clouds: deque[tuple[int, int]] = deque(maxlen=RECENT_CLOUDS)
        self.undecodable: Counter[str] = Counter()  # messages per topic that do not decode
        self.first_undecodable: dict[str, str] = {}  # and why the first did not
        self.ready_known = 0  # clouds at the head of the queue already found ready
        self.ready_bounds = (-1, -(2**63))  # the horizon and stale time they were found with
        self.rows: list[dict[str, Any]] = []
        self.track = np.full((1024, 3), np.nan)  # each row's x, y, yaw (NaN: no pose), grown
        self.lanes: deque[_PendingLane] = deque()
        self.lanes_untaken = 0  # clouds whose lane is left NaN: the heading is the GNSS course
        self.writer = CloudWriter(staging / CLOUDS_FILE)
        self.first_log_time: int | None = None
        self.cloud_order = StampOrder(selection.cloud.topic or "")
        self.fix_order = StampOrder(selection.fix.topic or "")
        self.last_fix_stamp: int | None = None
        self.fix_restamped = 0  # fixes with the stamp of the one before, at another position
        self.first_fix_restamped = ""
        self.fix_last_by_source: dict[int, int] = {}  # each log's latest fix stamp so far
        self.alt_t: list[int] = []  # the fixes with an altitude (NavSatFix allows NaN): stamps
        self.alt_v: list[float] = []  # and their altitudes
        self.first_decode_error = ""
        self.first_decode_stamp = 0
        self.heading_source = "track" if self._heading_from_track else "topic"
        self.headings_refused = 0
        self.heading_frame: str | None = None  # the heading messages' frame, once one is read
        self.heading_mount_yaw: float | None = None  # its yaw in base_link, fixed when first used
        self.fix_lags: list[int] = []  # log time - header stamp of the first fixes (clocks)
        self.heading_lags: list[int] = []  # the same of the first headings

    @property
    def _heading_from_track(self) -> bool:
        return self.config.heading_from_track or self.selection.heading.topic is None

    def _time(self, msg: Any, log_time: int) -> int:
        return header_stamp_ns(msg) if self.config.time_source == "header" else log_time

    def run(self) -> None:
        """Read every message of the selected topics and place every cloud."""
        sel = self.selection
        heading_topic = None if self._heading_from_track else sel.heading.topic
        for raw in self.logs.prefetched(sel.topics()):
            if self.first_log_time is None:
                self.first_log_time = raw.log_time_ns
            try:
                msg = self.logs.deserialize(raw)
            except MessageDecodeError as err:
                msg = None
                self.undecodable[raw.topic] += 1
                self.first_undecodable.setdefault(raw.topic, str(err))
            if raw.topic == sel.cloud.topic:
                self._queue_cloud(raw, msg)
            elif msg is None:
                continue  # a garbled message on a small stream is skipped, and counted
            elif raw.topic == sel.fix.topic:
                if len(self.fix_lags) < CLOCK_SAMPLE:
                    self.fix_lags.append(raw.log_time_ns - header_stamp_ns(msg))
                self._add_fix(self._time(msg, raw.log_time_ns), msg, raw.source, raw.log_time_ns)
            elif raw.topic == heading_topic:
                if self.heading_frame is None:
                    self.heading_frame = heading_body_frame(msg)
                if len(self.heading_lags) < CLOCK_SAMPLE:
                    self.heading_lags.append(raw.log_time_ns - header_stamp_ns(msg))
                self._add_heading(self._time(msg, raw.log_time_ns), heading_yaw(msg))
            elif raw.topic == sel.flag.topic:
                self.flags.add(raw.log_time_ns, bool(msg.data))
            elif raw.topic == sel.tf.topic:
                self.tree.add_message(msg)
                self.tf_seen = True
            self._place_ready(raw.log_time_ns)
        self._place(len(self.queue))
        self._tally_lanes(final=True)
        self.writer.close()
        self._check_one_mount()
        base = self.config.base_frame
        frames = self.tree.frames
        if base != DEFAULT_BASE_FRAME and frames and clean_frame(base) not in frames:
            raise ConfigError(
                f"--base-frame {base}: no such frame in {self.selection.tf.topic} "
                f"(its frames: {', '.join(sorted(frames))})"
            )
        if (
            self.antenna_frame_unknown
            and self.fix_frame is not None
            and self.config.antenna_lever is None
            and (not self.fix_frame or self.tree.lookup(base, self.fix_frame) is None)
        ):
            self.warnings.append(antenna_assumed(base, self.fix_frame))

    def _note_frame(self, frame_id: str, stamp: int) -> None:
        frame = clean_frame(str(frame_id))
        n, first = self.cloud_frames.get(frame, (0, stamp))
        self.cloud_frames[frame] = (n + 1, first)

    def _check_one_mount(self) -> None:
        """Refuse clouds of one topic in frames that /tf_static mounts apart.

        Every cloud is placed with the mount of the first one's frame: a topic that switches
        frame (a mux between two LiDARs, a driver restarted with another frame_id) would have
        the other sensor's clouds turned and shifted by the difference, without a word.
        """
        if len(self.cloud_frames) < 2 or self.config.lidar_mount is not None:
            return
        base = self.config.base_frame
        first, *others = self.cloud_frames
        mount = self.tree.lookup(base, first)
        for frame in others:
            other = self.tree.lookup(base, frame)
            if mount is None and other is None:
                continue  # both assumed at base_link: placed alike, as the warning says
            if mount is not None and other is not None and mount.close_to(other):
                continue
            n, stamp = self.cloud_frames[frame]
            raise ConfigError(
                f"{self.selection.cloud.topic}: {n} clouds in frame {frame!r} (the first stamped "
                f"{stamp / 1e9:.3f} s) beside those in {first!r}, which "
                f"{self.selection.tf.topic or '/tf_static'} mounts elsewhere on {base}: one "
                "topic's clouds are placed with one mount; record each LiDAR on its own topic, "
                "or give --lidar-mount to place them all with one"
            )

    def zone_came_late(self) -> tuple[Projection, tuple[float, float]] | None:
        """The zone the first fixes settled on, where the first fix alone picked another.

        Ingest then reads the log again in the settled zone (`settled_zone`).
        """
        if self.projection is None:
            return None
        settled = settled_zone(self.zone_votes, self.projection)
        return settled if settled is not None and settled[0].epsg != self.projection.epsg else None

    def mounts_came_late(self) -> bool:
        """True when the mounts were assumed but the log holds them, read after the first clouds.

        A recorder started before the transform publisher or the GNSS driver: the first clouds
        were placed before /tf_static or the first fix (which names the antenna's frame) came.
        Ingest then reads the log again with what this pass found.
        """
        base = self.config.base_frame
        lidar = (
            self.config.lidar_mount is None
            and self.mount_info["lidar"]["source"] == "assumed"
            and bool(self.cloud_frame)
            and self.tree.lookup(base, self.cloud_frame) is not None
        )
        antenna = (
            self.config.antenna_lever is None
            and self.mount_info["antenna"]["source"] == "assumed"
            and bool(self.fix_frame)
            and self.tree.lookup(base, self.fix_frame) is not None
        )
        late_yaw = self._mount_yaw_in_tree()
        heading = (
            self.heading_mount_yaw == 0.0
            and late_yaw is not None
            and abs(late_yaw) > HEADING_MOUNT_SAID_RAD
        )
        return lidar or antenna or heading

    def _add_heading(self, stamp: int, yaw: float) -> None:
        if np.isnan(yaw):  # a quaternion that is no orientation: not a heading
            self.headings_refused += 1
            return
        if self.heading_t and stamp < self.heading_t[-1]:  # rare: keep the lists sorted
            at = bisect.bisect_right(self.heading_t, stamp)
            self.heading_t.insert(at, stamp)
            self.headings.insert(at, (stamp, yaw))
        else:
            self.heading_t.append(stamp)
            self.headings.append((stamp, yaw))

    def _add_fix(self, stamp: int, msg: Any, source: int, log_time: int) -> None:
        row = fix_row(stamp, msg)
        last_before = self.fix_last_by_source.get(source)
        if self._repeats_another_log(row, source):
            return  # the same fix in two split files that overlap: kept once
        number = len(self.fixes) + self.fix_order.early + 1
        if self.config.time_source == "header" and self.fix_order.is_early(stamp, number, log_time):
            if self.fix_order.latest is not None and stamp > self.fix_order.latest:
                # A leapt stamp is not where this log's fixes are: the next split file's
                # fixes would overlap it and be taken for another recording's.
                if last_before is None:
                    del self.fix_last_by_source[source]
                else:
                    self.fix_last_by_source[source] = last_before
            return  # a fix stamped before the last one: skipped, and counted
        if self.fix_order.returned:  # back from a few leapt stamps: the fixes they gave go
            self.fix_order.returned = False
            cut = bisect.bisect_right(self.fix_t, stamp)
            self.fix_order.early += len(self.fix_t) - cut
            del self.fixes[cut:], self.fix_t[cut:]
            alt = bisect.bisect_right(self.alt_t, stamp)
            del self.alt_t[alt:], self.alt_v[alt:]
            for k, last in self.fix_last_by_source.items():  # nor are those of the leap
                self.fix_last_by_source[k] = min(last, stamp)
        if self._restamps_the_last(row):
            return
        self.last_fix_stamp = stamp
        if self.fix_frame is None:
            self.fix_frame = msg.header.frame_id
        self.fixes.append(row)
        self.fix_t.append(stamp)
        if np.isfinite(row[3]):
            self.alt_t.append(stamp)
            self.alt_v.append(row[3])
        if len(self.zone_votes) < ZONE_VOTES and has_position(row):
            self.zone_votes.append((row[1], row[2]))
            if self.projection is None:  # for now: the median of the first fixes settles it
                self.projection = utm_projection(row[1], row[2])
                self.reference_lonlat = (row[2], row[1])

    def _restamps_the_last(self, row: FixRow) -> bool:
        """True for a fix with the stamp of the one before it but another position: counted.

        Two receivers publishing on one topic (or a driver that sends two solutions an epoch)
        give two positions for one time: the course over ground would be read from one to the
        other, metres sideways, and turn every cloud. The first fix of each stamp is read.
        """
        if not self.fixes or row[0] != self.fixes[-1][0]:
            return False
        last = self.fixes[-1]
        if not (has_position(row) and has_position(last)) or self.projection is None:
            return False
        x, y = self.projection.to_xy(np.array([last[2], row[2]]), np.array([last[1], row[1]]))
        apart = float(np.hypot(np.diff(x), np.diff(y))[0])
        if apart < SAME_FIX_M:  # one fix given twice, at another rounding: read as before
            return False
        self.fix_restamped += 1
        if not self.first_fix_restamped:
            self.first_fix_restamped = f"{row[0] / 1e9:.6f} s, {apart:.2f} m from the fix before"
        return True

    def restamped_fixes_warning(self) -> str | None:
        """The line for the fixes `_restamps_the_last` skipped, or None."""
        if not self.fix_restamped:
            return None
        return (
            f"{self.selection.fix.topic}: {self.fix_restamped} fixes carry the stamp of the fix "
            f"before them at another position (first: {self.first_fix_restamped}): skipped, the "
            "first fix of each stamp is read (two receivers publishing on one topic?)"
        )

    def _repeats_another_log(self, row: FixRow, source: int) -> bool:
        """True for a fix another log already gave; refuse two logs whose fixes overlap in time.

        Split files that overlap repeat the same messages there. Two recordings of one time
        (two robots, or a day's logs named together) hold different fixes, whose positions
        merged into one run would jump between the two.
        """
        stamp = row[0]
        self.fix_last_by_source[source] = max(stamp, self.fix_last_by_source.get(source, stamp))
        overlapped = [
            k for k, last in self.fix_last_by_source.items() if k != source and last >= stamp
        ]
        if not overlapped:
            return False
        at = bisect.bisect_left(self.fix_t, stamp)
        while at < len(self.fix_t) and self.fix_t[at] == stamp:
            if self.fixes[at][1:3] == row[1:3]:
                return True
            at += 1
        other, mine = (self.logs.sources[k].path for k in (overlapped[0], source))
        raise ConfigError(
            f"{other} and {mine} both hold {self.selection.fix.topic} fixes around "
            f"{stamp / 1e9:.3f} s, and not the same ones: two recordings, not the split files "
            "of one; ingest them with --each, one run per log"
        )

    def _queue_cloud(self, raw: Any, msg: Any) -> None:
        stamp = raw.log_time_ns if msg is None else self._time(msg, raw.log_time_ns)
        source = self.logs.sources[raw.source].path.name
        # The same message twice (a log given twice, split files that overlap, a recorder that
        # wrote it twice) comes within a few clouds in log-time order: dropped, and counted.
        # A cloud of a recent one's stamp and size but other bytes is a new cloud stamped
        # wrongly: stamped before the latest (a sensor clock that lost its time stamps 0),
        # it is early; stamped with the latest, which of the two is right is not known, and it
        # is dropped as a duplicate as well.
        size, fingerprint = len(raw.data), cloud_fingerprint(raw.data)
        same_stamp = [fp for s, n, fp in self.recent_clouds if s == stamp and n == size]
        self.recent_clouds.append((stamp, size, fingerprint))
        number = len(self.rows) + len(self.queue) + 1
        early = (
            msg is not None
            and fingerprint not in same_stamp
            and self.config.time_source == "header"
            and self.cloud_order.is_early(stamp, number, raw.log_time_ns)
        )
        duplicate = bool(same_stamp) and not early
        if self.cloud_order.returned:  # back from a few leapt stamps: the clouds they gave go
            self.cloud_order.returned = False
            for waiting in self.queue:
                if waiting.stamp > stamp and not (waiting.early or waiting.duplicate):
                    waiting.early = True
                    self.cloud_order.early += 1
        self.queue.append(_Pending(stamp, raw.log_time_ns, source, msg, duplicate, early))

    def _place_ready(self, now_log_time: int) -> None:
        """Place the queued clouds whose surrounding poses have all arrived."""
        if not self.queue:
            return
        # A stream that stops must not hold clouds forever: 2 s of log time is the longest wait.
        stale = now_log_time - 2_000_000_000
        if (
            not self.tf_seen
            and now_log_time - (self.first_log_time or now_log_time) < 1_000_000_000
        ):
            return
        horizon = self.last_fix_stamp if self.last_fix_stamp is not None else -1
        if not self._heading_from_track:
            horizon = min(horizon, self.headings[-1][0] if self.headings else -1)
        # Readiness only grows while the horizon and the stale time do, so the clouds at the
        # head known ready need no second look (not a scan of the whole queue per message).
        ready = self.ready_known
        if horizon < self.ready_bounds[0] or stale < self.ready_bounds[1]:
            ready = 0
        self.ready_bounds = (horizon, stale)
        for pending in itertools.islice(self.queue, ready, None):
            if pending.stamp + self.wait_ns <= horizon or pending.log_time <= stale:
                ready += 1
            else:
                break
        self.ready_known = ready
        if ready >= BATCH:
            self._place(ready)

    def _track(self, lo: int, hi: int) -> PoseTrack | None:
        """The pose track over the fixes and headings near [lo, hi] (ns)."""
        if self.projection is None:
            return None
        margin = self.wait_ns + 1_000_000_000
        a = bisect.bisect_left(self.fix_t, lo - margin)
        b = bisect.bisect_right(self.fix_t, hi + margin)
        window = self.fixes[a:b]
        if not window:
            return None
        if any(not np.isfinite(r[3]) for r in window):
            # NavSatFix allows no altitude: from those known either side, over any outage.
            window = [
                r if np.isfinite(r[3]) else (*r[:3], self._altitude_at(r[0]), *r[4:])
                for r in window
            ]
        heading = None  # None: the course over ground; a list (maybe empty): the topic's
        if not self._heading_from_track:
            c = bisect.bisect_left(self.heading_t, lo - margin)
            d = bisect.bisect_right(self.heading_t, hi + margin)
            heading = self.headings[c:d]
        return PoseTrack(
            FixTrack.from_rows(window),
            self.projection,
            heading_ns=None if heading is None else np.array([t for t, _ in heading], np.int64),
            heading_enu_yaw=None
            if heading is None
            else np.array([y for _, y in heading]) - self._heading_mount(),
            config=self.pose_config,
            reference_lonlat=self.reference_lonlat,
        )

    def _heading_mount(self) -> float:
        """The yaw of the heading messages' frame in base_link (0 where no transform has it).

        An Imu reports the orientation of its own frame (REP-145): one mounted turned on the
        robot reads the robot's heading plus its mount's yaw, which /tf_static holds. Fixed
        when first used; a transform that came later makes ingest read the log again.
        """
        if self.heading_mount_yaw is None and self.heading_frame is not None:
            self.heading_mount_yaw = self._mount_yaw_in_tree() or 0.0
            if abs(self.heading_mount_yaw) > HEADING_MOUNT_SAID_RAD:
                self.warnings.append(
                    f"{self.selection.heading.topic}: its frame {self.heading_frame!r} is turned "
                    f"{np.degrees(self.heading_mount_yaw):.1f} degrees in base_link "
                    f"({self.selection.tf.topic or '/tf_static'}): the robot's heading is its "
                    "orientation less that turn, as REP-145 reads an Imu"
                )
        return self.heading_mount_yaw or 0.0

    def _mount_yaw_in_tree(self) -> float | None:
        """The heading frame's yaw in base_link from the transforms read so far, or None."""
        if not self.heading_frame:
            return None
        mount = self.tree.lookup(self.config.base_frame, self.heading_frame)
        return None if mount is None else mount.yaw

    def _altitude_at(self, stamp: int) -> float:
        """The altitude at `stamp`, between the known ones around it.

        The nearest at the ends; 0 while none is known.
        """
        if not self.alt_t:
            return 0.0
        k = bisect.bisect_left(self.alt_t, stamp)
        if k == 0 or k == len(self.alt_t):
            return self.alt_v[min(k, len(self.alt_t) - 1)]
        t0, t1 = self.alt_t[k - 1], self.alt_t[k]
        w = (stamp - t0) / (t1 - t0)
        return self.alt_v[k - 1] * (1 - w) + self.alt_v[k] * w

    def _set_mount(self, msg: Any) -> None:
        self.cloud_frame = msg.header.frame_id
        self.antenna_frame_unknown = self.fix_frame is None  # the first cloud came before any fix
        tf = self.selection.tf.topic or "tf_static"
        mount, lidar_src, antenna, antenna_src = _mounts(
            self.tree,
            self.config,
            msg.header.frame_id,
            self.fix_frame,
            self.warnings,
            tf_source="tf_static" if tf.rstrip("/").endswith("tf_static") else "tf",
        )
        self.mount, self.antenna = mount, antenna
        log.debug(
            "mounts: LiDAR %s (%s), antenna at %s m (%s)",
            mount.as_dict(),
            lidar_src,
            [round(float(v), 3) for v in antenna],
            antenna_src,
        )
        self.mount_info = {
            "lidar": {**mount.as_dict(), "source": lidar_src},
            "antenna": {
                "translation": [round(float(v), 6) for v in antenna],
                "source": antenna_src,
            },
        }

    def _place(self, count: int) -> None:
        """Place, decode, crop and write the first `count` queued clouds."""
        while count > 0:
            batch = [self.queue.popleft() for _ in range(min(count, 4 * BATCH))]
            count -= len(batch)
            self.ready_known = max(0, self.ready_known - len(batch))
            if self.mount is None:
                first = next((p.msg for p in batch if p.msg is not None), None)
                if first is not None:
                    self._set_mount(first)
            self._place_batch(batch)

    def _place_batch(self, batch: list[_Pending]) -> None:
        stamps = np.array([p.stamp for p in batch], np.int64)
        mount = self.mount or RigidTransform.identity()
        track = self._track(int(stamps.min()), int(stamps.max()))
        if track is None:
            poses = None
        else:
            poses = track.sample(stamps, self.antenna)
            self.heading_source = track.heading_source
        # A flag has no header: it is matched on the clock it has, the log's, as the clouds' own
        # log times are (header stamps in GPS time sit 18 s from it and would find none).
        in_row = self.flags.at(np.array([p.log_time for p in batch], np.int64))
        t = mount.translation
        roi_range, roi_z = self.config.roi_range_m, self.config.roi_z_m
        lane_half_width = self.config.lane_half_width_m
        for i, pending in enumerate(batch):
            reason = str(poses.reason[i]) if poses is not None else REASON_NO_POSE
            n_total = n_valid = n_roi = beams = firings = second = 0
            health = NO_HEALTH
            if pending.msg is not None:
                self._note_frame(pending.msg.header.frame_id, pending.stamp)
            if pending.duplicate:
                reason = REASON_DUPLICATE
            elif pending.early:
                reason = REASON_STAMP_ORDER
            elif pending.msg is None:
                reason = REASON_UNDECODABLE
            elif not reason:
                try:
                    fields = cloud_fields(pending.msg)
                except MessageDecodeError as err:
                    reason = REASON_UNDECODABLE
                    if not self.first_decode_error:  # the others: one line, in ingest
                        self.first_decode_error = str(err)
                        self.first_decode_stamp = pending.stamp
                else:
                    # Health (of the whole cloud) and the crop into base_link axes, one pass.
                    done = cloud_pass(fields, mount.rotation, roi_range, roi_z, lane_half_width)
                    # Its room (points_slots) is set in _every_beams_room: its points, or for
                    # a cloud that drops its no-returns, the run's beams x firings.
                    n_total, beams, firings = fields.n_total, fields.beams, fields.firings
                    second = fields.second_returns
                    n_valid, n_roi = done.n_valid, len(done.roi)
                    health = done.health(n_total, lane_half_width, lane=False)
                    # Its lane waits for the driven path; without a ground plane it has no
                    # evidence, NaN as health() left it, nor along the GNSS course (ingest).
                    if done.plane is not None and self.heading_source == "track":
                        self.lanes_untaken += 1
                    elif done.plane is not None:
                        lane = np.ascontiguousarray(done.lane)
                        self.lanes.append(_PendingLane(len(self.rows), lane, done.plane))
                    if n_roi < self.config.min_roi_points:
                        reason = REASON_EMPTY_ROI
                    else:
                        self.writer.add(len(self.rows), done.roi)
            row = {
                "frame": len(self.rows),
                "source": pending.source,
                "stamp_ns": pending.stamp,
                "log_time_ns": pending.log_time,
                "status": "dropped" if reason else "kept",
                "reason": reason,
                "points_total": n_total,
                "points_valid": n_valid,
                "points_roi": n_roi,
                "in_row_flag": in_row[i],
                **health,
                "beams": beams,
                "firings": firings,
                "second_returns": second,
            }
            if len(self.rows) == len(self.track):
                self.track = np.concatenate([self.track, np.full_like(self.track, np.nan)])
            if poses is not None:
                self.track[len(self.rows)] = poses.x[i], poses.y[i], poses.yaw[i]
                c, s = np.cos(poses.yaw[i]), np.sin(poses.yaw[i])
                row.update(
                    x=poses.x[i],
                    y=poses.y[i],
                    z=poses.z[i],
                    yaw=poses.yaw[i],
                    sensor_x=poses.x[i] + c * t[0] - s * t[1],
                    sensor_y=poses.y[i] + s * t[0] + c * t[1],
                    sensor_z=poses.z[i] + t[2],
                    fix_status=int(poses.fix_status[i]),
                    fix_sigma_m=poses.fix_sigma_m[i],
                    dt_fix_s=poses.dt_fix_s[i],
                )
            self.rows.append(row)
        if log.isEnabledFor(logging.DEBUG):
            placed = self.rows[-len(batch) :]
            dropped = Counter(r["reason"] for r in placed if r["reason"])
            log.debug(
                "clouds %d-%d (%.3f-%.3f s): %d kept%s",
                placed[0]["frame"],
                placed[-1]["frame"],
                stamps.min() / 1e9,
                stamps.max() / 1e9,
                len(placed) - sum(dropped.values()),
                "".join(f", {n} {reason}" for reason, n in sorted(dropped.items())),
            )
        self._tally_lanes(final=False)
        if self.progress is not None:
            self.progress(len(self.rows), self.total)

    def _tally_lanes(self, *, final: bool) -> None:
        """The lane statistics of the clouds whose driven path is known (all of them: `final`)."""
        half = self.config.lane_half_width_m
        while self.lanes:
            pending = self.lanes[0]
            path, known = self._driven_path(pending.row)
            waited = len(self.rows) - 1 - pending.row >= LANE_WAIT_FRAMES
            if not (known or waited or final):
                return
            self.lanes.popleft()
            self.rows[pending.row].update(lane_statistics(pending.lane, pending.plane, half, path))

    def _driven_path(self, row: int) -> tuple[tuple[np.ndarray, np.ndarray], bool]:
        """`lane_path` of the poses after `row`, in its cloud's axes with the sensor at the origin."""
        x0, y0, yaw = self.track[row]
        later = self.track[row + 1 : min(row + 1 + LANE_WAIT_FRAMES, len(self.rows))]
        later = later[np.isfinite(later[:, 0])]
        dx, dy = later[:, 0] - x0, later[:, 1] - y0
        c, s = np.cos(yaw), np.sin(yaw)
        t = (self.mount or RigidTransform.identity()).translation
        forward = np.concatenate([[0.0], c * dx + s * dy]) - t[0]
        sideways = np.concatenate([[0.0], c * dy - s * dx]) - t[1]
        return lane_path(forward, sideways)

    def frames(self) -> pd.DataFrame:
        """frames.parquet's table, with every column even where no pose was ever found."""
        frames = pd.DataFrame(self.rows)
        for column in FRAME_POSE_COLUMNS:
            if column not in frames:
                frames[column] = np.nan
        frames["fix_status"] = frames["fix_status"].fillna(-2).astype(np.int8)
        return _every_beams_room(frames)[FRAME_COLUMNS]


STRAY_SHARE = 0.01  # a beam count seen in fewer of a run's clouds is a stray ring value


def _every_beams_room(frames: pd.DataFrame) -> pd.DataFrame:
    """points_slots of every cloud, and health_missing of those that drop no-returns.

    Beams and firings are the sensor's, not the revolution's: a revolution whose top beam saw
    nothing (open sky in a headland) shows a ring fewer, and one that lost most of its returns
    (heavy rain, a blinded window) gives too few firings, or none, and so would read healthier
    the worse it is. The run's clouds tell the constants: the most beams seen in at least
    STRAY_SHARE of them, and their median firings. A dual-return cloud's second returns fill
    no slot of their own (`CloudFields.slots`).
    """
    beams, firings = frames["beams"].to_numpy(), frames["firings"].to_numpy()
    total = frames["points_total"].to_numpy()
    frames["points_slots"] = total  # an organized cloud's room: a point for every slot
    estimated = beams > 0
    if not (estimated & (firings > 0)).any():
        return frames
    counts = pd.Series(beams[estimated]).value_counts(normalize=True)
    sensor_beams = int(counts[counts >= STRAY_SHARE].index.max())
    sensor_firings = int(np.median(firings[estimated & (firings > 0)]))
    second = frames["second_returns"].to_numpy()
    firsts = np.maximum(total - second, sensor_beams * sensor_firings)
    room = np.where(estimated, firsts, total)
    frames["points_slots"] = room
    returned = frames["points_valid"].to_numpy() - np.where(estimated, second, 0)
    share = missing_share(returned, np.maximum(room, 1))
    frames["health_missing"] = np.where(estimated, share, frames["health_missing"].to_numpy())
    return frames


HEADING_MOUNT_SAID_RAD = np.radians(1.0)  # a heading frame turned less is taken as aligned
CLOCK_SAMPLE = 200  # messages whose log time - stamp tells a stream's clock from the recorder's
CLOCKS_APART_S = 0.5  # beyond transport latency: the clouds' and the fixes' clocks disagree
CLOCKS_REFUSED_S = 2.0  # no recorder lags this long: refused unless --time-source header is given
# Clouds stamped after the recorder logged them come from a clock ahead of it, which no
# latency explains: then a smaller gap to the fixes' clock is said too.
STAMPED_AHEAD_S = 0.05
CLOCKS_APART_AHEAD_S = 0.2


def clocks_apart(frames: pd.DataFrame, fix_lags: list[int]) -> float | None:
    """How far the clouds' stamps sit from the fixes' (s) when that is past latency, else None.

    Clouds and fixes are paired by their header stamps; a LiDAR stamped in GPS time (18 s
    ahead of UTC) or by an unsynchronised clock gets every cloud the pose of another moment,
    which no later check sees. The log time, one recorder's clock for both, shows it: each
    stream's median lag (log time - stamp) is latency on one clock, more or less on two.
    """
    if not fix_lags or frames.empty:
        return None
    clouds = frames.head(CLOCK_SAMPLE)
    cloud_lag = float(np.median(clouds["log_time_ns"] - clouds["stamp_ns"])) / 1e9
    apart = cloud_lag - float(np.median(fix_lags)) / 1e9
    past = CLOCKS_APART_AHEAD_S if cloud_lag < -STAMPED_AHEAD_S else CLOCKS_APART_S
    return apart if abs(apart) > past else None


def stream_clocks_apart(lags: list[int], fix_lags: list[int]) -> float | None:
    """How far another stream's stamps sit from the fixes' (s), past latency, else None.

    `clocks_apart` for a stream read beside the fixes (the heading): its median lag (log time -
    stamp) against theirs. A heading 2 s off turns each cloud by the robot's turn in 2 s.
    """
    if not lags or not fix_lags:
        return None
    apart = (float(np.median(lags)) - float(np.median(fix_lags))) / 1e9
    return apart if abs(apart) > CLOCKS_APART_S else None


FRAME_POSE_COLUMNS = (
    "x",
    "y",
    "z",
    "yaw",
    "sensor_x",
    "sensor_y",
    "sensor_z",
    "fix_status",
    "fix_sigma_m",
    "dt_fix_s",
)
FRAME_COLUMNS = [
    "frame",
    "source",
    "stamp_ns",
    "log_time_ns",
    "status",
    "reason",
    "points_total",
    "points_slots",
    "points_valid",
    "points_roi",
    *FRAME_POSE_COLUMNS,
    "in_row_flag",
    *HEALTH_COLUMNS,
]
