"""Which topics a stage reads: picked by message type, or named by the user.

Nothing here relies on topic names of one robot: a cloud is whatever topic carries
sensor_msgs/PointCloud2, a fix whatever carries NavSatFix. Only the in-row flag, a plain
std_msgs/Bool, needs a name that says what it is (or `--flag-topic`), since a Bool could be
anything.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from itertools import islice
from typing import Any, Literal

from agrilog.errors import AgrilogError, ConfigError, TopicNotFoundError
from agrilog.logs.backend import TopicInfo
from agrilog.logs.messages import NO_ORIENTATION, holds_no_heading

Role = Literal["cloud", "fix", "heading", "flag", "tf"]
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "cloud": ("sensor_msgs/msg/PointCloud2",),
    "fix": ("sensor_msgs/msg/NavSatFix",),
    "heading": ("geometry_msgs/msg/QuaternionStamped", "sensor_msgs/msg/Imu"),
    "flag": ("std_msgs/msg/Bool",),
    "tf": ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"),
}
# Types read only from a topic named on the command line: a robot's odometry or pose holds a
# true-north ENU heading only where its world frame is one (robot_localization's map frame fed
# by navsat_transform, a dual-antenna receiver's ENU pose), so none is ever taken unasked.
NAMED_ONLY_TYPES: dict[str, tuple[str, ...]] = {
    "heading": (
        "nav_msgs/msg/Odometry",
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
    )
}
ROLE_OPTIONS = {
    "cloud": "--cloud-topic",
    "fix": "--fix-topic",
    "heading": "--heading-topic",
    "flag": "--flag-topic",
}
OLD_CLOUD_TYPE = "sensor_msgs/msg/PointCloud"  # ROS's first cloud type, before PointCloud2
NAMED = "named on the command line"  # the reason of a topic the user chose
# The ROS packages of LiDAR drivers: a message of theirs that is not a PointCloud2 is the
# sensor's raw packets (ouster_ros/PacketMsg, velodyne_msgs/VelodyneScan) or its own format.
LIDAR_DRIVER_PACKAGES = (
    "velodyne", "ouster", "hesai", "pandar", "nebula", "livox", "rslidar", "robosense", "lslidar",
)  # fmt: skip
_FLAG_WORDS = ("row",)
_HEADING_WORDS = ("heading", "attitude", "orientation", "yaw")


@dataclass(frozen=True)
class TopicChoice:
    """The topic picked for a role (or None) and why, in words for `inspect`."""

    role: str
    topic: str | None
    reason: str
    ambiguous: bool = False  # several candidates nothing told apart: the first by name was taken


@dataclass(frozen=True)
class TopicSelection:
    """The topics ingest reads."""

    cloud: TopicChoice
    fix: TopicChoice
    heading: TopicChoice
    flag: TopicChoice
    tf: TopicChoice
    others: list[str] = field(default_factory=list)

    def choices(self) -> list[TopicChoice]:
        """All roles in a fixed order."""
        return [self.cloud, self.fix, self.heading, self.flag, self.tf]

    def topics(self) -> list[str]:
        """The picked topic names."""
        return [c.topic for c in self.choices() if c.topic]


FIX_SAMPLE = 50  # fixes read of each NavSatFix topic when there are several to choose from
RTK_STATUS = 2  # NavSatStatus.STATUS_GBAS_FIX: what RTK receivers report


def _sampled(
    logs: Any, topics: dict[str, TopicInfo], role: str, n: int, holds: Callable[[Any], bool]
) -> dict[str, tuple[int, int]]:
    """Per topic of a role: (messages decoded, those `holds` is true of) of its first `n`.

    Only where the role has several topics: one alone has nothing to be ranked against.
    """
    candidates = [
        t.topic
        for t in topics.values()
        if t.msgtype in ROLE_TYPES[role] and t.decodable and t.count
    ]
    if len(candidates) < 2:
        return {}
    out = {}
    for topic in candidates:
        read = true = 0
        for raw in islice(logs.messages([topic]), n):
            try:
                true += bool(holds(logs.deserialize(raw)))
            except (AgrilogError, AttributeError, TypeError, ValueError):
                continue
            read += 1
        out[topic] = (read, true)
    return out


def _is_rtk(msg: Any) -> bool:
    return int(msg.status.status) >= RTK_STATUS and math.isfinite(msg.latitude)


def rtk_shares(logs: Any, topics: dict[str, TopicInfo]) -> dict[str, float]:
    """The share of RTK fixes among the first FIX_SAMPLE of each NavSatFix topic, where several.

    A robot may log an SBAS receiver beside its RTK one, or the same fix twice: the topic with
    the most messages is not the one to trust.
    """
    sampled = _sampled(logs, topics, "fix", FIX_SAMPLE, _is_rtk)
    return {topic: rtk / read if read else 0.0 for topic, (read, rtk) in sampled.items()}


HEADING_SAMPLE = 50  # messages read of each heading topic when there are several


def headings_unset(logs: Any, topics: dict[str, TopicInfo]) -> dict[str, str]:
    """The heading topics, where several, whose first HEADING_SAMPLE messages hold no heading.

    Each with why, in words; `holds_no_heading` tells such a message. A LiDAR's own IMU would
    win by its count over the GNSS heading and turn every cloud.
    """
    sampled = _sampled(logs, topics, "heading", HEADING_SAMPLE, holds_no_heading)
    return {
        topic: (
            f"{topic} holds no heading in its first {read} messages ({NO_ORIENTATION}, or "
            "the identity a driver leaves unset: an IMU without an orientation estimate)"
        )
        for topic, (read, empty) in sampled.items()
        if read and empty == read
    }


def _ranked(role: str, candidates: list[TopicInfo], rtk: dict[str, float]) -> TopicChoice:
    """The best of several candidates, and why in words: RTK share, then count, then name."""
    share = {t.topic: rtk.get(t.topic, 0.0) for t in candidates} if rtk else {}
    candidates.sort(key=lambda t: (-share.get(t.topic, 0.0), -t.count, t.topic))
    best, second = candidates[0], candidates[1]

    def said(t: TopicInfo) -> str:
        return f"{t.topic} ({share[t.topic]:.0%} RTK)" if share else t.topic

    rest = ", ".join(said(t) for t in candidates[1:])
    n = len(candidates)
    if share and share[best.topic] > share[second.topic]:
        why = f"the most RTK fixes ({share[best.topic]:.0%} of its first {FIX_SAMPLE}) of {n}"
    elif best.count > second.count:
        why = f"most messages of {n}"
    else:  # nothing tells them apart: say so, and how to choose
        option = ROLE_OPTIONS.get(role)
        hint = f"; name one with {option}" if option else ""
        return TopicChoice(
            role,
            best.topic,
            f"the first by name of {n} candidates alike (also: {rest}){hint}",
            ambiguous=True,
        )
    return TopicChoice(role, best.topic, f"{why} candidates (also: {rest})")


def _pick(
    role: str,
    topics: dict[str, TopicInfo],
    named: str | None,
    rtk: dict[str, float],
    unset: dict[str, str],
) -> TopicChoice:
    types = ROLE_TYPES[role]
    if named:
        types += NAMED_ONLY_TYPES.get(role, ())
        info = topics.get(named)
        if info is None:
            same = sorted(t.topic for t in topics.values() if t.msgtype in types)
            has = (
                f"its {' or '.join(types)} topics: {', '.join(same)}"
                if same
                else "none of its topics carries " + " or ".join(types)
            )
            raise TopicNotFoundError(
                f"{ROLE_OPTIONS.get(role, role)} {named}: no such topic in the log ({has})"
            )
        if info.msgtype not in types:
            raise TopicNotFoundError(
                f"{ROLE_OPTIONS.get(role, role)} {named}: carries {info.msgtype}, expected {' or '.join(types)}"
            )
        if not info.decodable:
            raise TopicNotFoundError(f"{named}: {info.problem}")
        return TopicChoice(role, named, NAMED)
    candidates = [t for t in topics.values() if t.msgtype in types and t.decodable and t.count > 0]
    broken = [t for t in topics.values() if t.msgtype in types and not t.decodable]
    if role == "tf":
        static = [t for t in candidates if t.topic.rstrip("/").endswith("tf_static")]
        # ROS 1's static_transform_publisher repeats its transforms on /tf: read them there.
        dynamic = [t for t in candidates if t.topic.rstrip("/").split("/")[-1] == "tf"]
        if not static and dynamic:
            dynamic.sort(key=lambda t: (-t.count, t.topic))
            return TopicChoice(
                role,
                dynamic[0].topic,
                "no /tf_static: the mounts are read from the latest transforms on "
                f"{dynamic[0].topic} (a static_transform_publisher's)",
            )
        candidates = static
        if not candidates:
            return TopicChoice(
                role, None, "no /tf_static: lever arms come from the options (or zero)"
            )
        if len(candidates) == 1:
            return TopicChoice(role, candidates[0].topic, "the static transforms: the mounts")
    if role == "flag":
        candidates = [t for t in candidates if any(w in t.topic.lower() for w in _FLAG_WORDS)]
        if not candidates:
            bools = [t.topic for t in topics.values() if t.msgtype in types]
            why = (
                f"std_msgs/Bool topics {', '.join(bools)} are not named like an in-row flag; name one with --flag-topic"
                if bools
                else "no std_msgs/Bool topic named like an in-row flag"
            )
            return TopicChoice(role, None, why)
    if role == "heading":
        usable = [t for t in candidates if t.topic not in unset]
        if usable and len(usable) < len(candidates):
            choice = _pick(role, {t.topic: t for t in usable}, None, rtk, {})
            skipped = "; ".join(unset.values())
            return replace(choice, reason=f"{choice.reason}; passed over: {skipped}")
        worded = [t for t in candidates if any(w in t.topic.lower() for w in _HEADING_WORDS)]
        quats = [t for t in candidates if t.msgtype == types[0]]
        candidates = worded or quats or candidates
        if not candidates:
            poses = sorted(
                (t.topic, t.msgtype.rsplit("/", 1)[-1])
                for t in topics.values()
                if t.msgtype in NAMED_ONLY_TYPES["heading"]
            )
            return TopicChoice(
                role,
                None,
                "no heading topic: heading from the GNSS track (course over ground)"
                + (
                    f"; {poses[0][0]} ({poses[0][1]}) is read if named with --heading-topic, "
                    "where its world frame is ENU"
                    if poses
                    else ""
                ),
            )
    if not candidates:
        empty = sorted(t.topic for t in topics.values() if t.msgtype in types and t.decodable)
        if empty and not broken:  # declared by the recorder, but nothing came on them
            listed = ", ".join(empty)
            verb = "is" if len(empty) == 1 else "are"
            return TopicChoice(
                role,
                None,
                f"{listed} ({' or '.join(types)}) {verb} in the log but "
                f"hold{'s' if len(empty) == 1 else ''} no message",
            )
        detail = f" ({broken[0].topic}: {broken[0].problem})" if broken else ""
        old = [t.topic for t in topics.values() if t.msgtype == OLD_CLOUD_TYPE]
        raw = sorted(  # the busiest: a sensor's LiDAR packets outnumber its IMU's
            (t for t in topics.values() if t.msgtype.startswith(LIDAR_DRIVER_PACKAGES)),
            key=lambda t: (-t.count, t.topic),
        )
        if role == "cloud" and old and not broken:
            detail = (
                f" ({', '.join(old)} carries the older sensor_msgs/PointCloud, which agrilog does "
                "not read: convert it to PointCloud2, e.g. with point_cloud_converter)"
            )
        elif role == "cloud" and raw and not broken:
            detail = (
                f" ({raw[0].topic} carries {raw[0].msgtype}, the LiDAR driver's own packets: "
                "play the log through the driver to record its PointCloud2 clouds)"
            )
        return TopicChoice(role, None, f"no topic of type {' or '.join(types)}{detail}")
    if len(candidates) == 1:
        return TopicChoice(role, candidates[0].topic, f"the only {candidates[0].msgtype} topic")
    return _ranked(role, candidates, rtk if role == "fix" else {})


def select_topics(
    topics: dict[str, TopicInfo],
    named: dict[str, str | None] | None = None,
    rtk: dict[str, float] | None = None,
    unset: dict[str, str] | None = None,
) -> TopicSelection:
    """Pick a topic per role; named topics must exist and carry the right type.

    `rtk`: the share of RTK fixes of each NavSatFix topic (`rtk_shares`), which ranks them;
    `unset`: the heading topics that hold no heading (`headings_unset`), passed over.
    """
    named = named or {}
    choices = {
        role: _pick(role, topics, named.get(role), rtk or {}, unset or {}) for role in ROLE_TYPES
    }
    if choices["fix"].topic is None and choices["heading"].topic is None:
        choices["heading"] = TopicChoice(
            "heading", None, "no heading topic, and no NavSatFix for a GNSS course either"
        )
    used = {c.topic for c in choices.values()}
    return TopicSelection(**choices, others=sorted(t for t in topics if t not in used))


def unread_clouds(selection: TopicSelection, topics: dict[str, TopicInfo]) -> str | None:
    """A line naming the other cloud topics' clouds, which the run leaves out, or None.

    A robot with two LiDARs (or a LiDAR and a filtered copy of its clouds) records several
    PointCloud2 topics; the busiest is read, and the clouds of the others are in no run. Where
    the topic was named, or nothing told the candidates apart (its own warning), None.
    """
    cloud = selection.cloud
    if cloud.topic is None or cloud.reason == NAMED or cloud.ambiguous:
        return None
    others = sorted(
        (
            t
            for t in topics.values()
            if t.msgtype in ROLE_TYPES["cloud"] and t.count and t.topic != cloud.topic
        ),
        key=lambda t: t.topic,
    )
    if not others:
        return None
    said = ", ".join(f"{t.topic} ({t.count})" for t in others)
    return (
        f"{cloud.topic} is read, the busiest PointCloud2 topic ({topics[cloud.topic].count} "
        f"clouds); those of {said} are in no run: name the one to read with --cloud-topic"
    )


def require_topics(selection: TopicSelection, log_names: str) -> None:
    """Ingest needs a cloud and a fix topic; say which is missing and what the log has."""
    for choice in (selection.cloud, selection.fix):
        if choice.topic is None:
            raise TopicNotFoundError(f"{log_names}: {choice.reason}; ingest needs one")


def check_one_sensor(sources: Sequence[Any], cloud: TopicChoice) -> list[str]:
    """Refuse a log of the set that holds no clouds of the run's topic, only another's.

    Split files of one recording share their topics; a log whose clouds all come on another
    topic is another sensor's (or another robot's) recording, whose clouds would be left out
    without a word. Named with --cloud-topic, only its fixes are read, and a warning says so.
    """
    if len(sources) < 2 or cloud.topic is None:
        return []
    counts = [(s, s.topics()) for s in sources]
    holding = [s.path for s, topics in counts if _count(topics, cloud.topic)]
    warnings = []
    for source, topics in counts:
        if _count(topics, cloud.topic):
            continue
        others = sorted(
            t.topic for t in topics.values() if t.msgtype in ROLE_TYPES["cloud"] and t.count
        )
        if not others:
            continue  # a split file between clouds, or a GNSS-only log: nothing left out
        line = (
            f"{source.path} holds no {cloud.topic} clouds, only {', '.join(others)}: another "
            f"sensor's recording, not a split file of {holding[0]}"
        )
        if cloud.reason != NAMED:
            raise ConfigError(
                f"{line}; ingest each log on its own (--each), or name the clouds to read with "
                "--cloud-topic"
            )
        warnings.append(f"{line}: only its other topics are read")
    return warnings


def _count(topics: dict[str, TopicInfo], topic: str) -> int:
    info = topics.get(topic)
    return info.count if info is not None else 0
