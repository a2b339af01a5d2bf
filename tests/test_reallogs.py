"""Every third-party log in ../shared/reallogs: inspect it, and ingest it or refuse it clearly."""

import pytest

from agrilog.errors import AgrilogError, LogReadError, StampError, TopicNotFoundError
from agrilog.logs.inspect import inspect_logs
from agrilog.runs.ingest import IngestConfig, ingest

from .conftest import REALLOGS

# What each log holds decides what ingest must say: a refusal that names what is missing, or
# one that names the clocks apart, after which `--time-source log` accounts for every cloud.
CLOCKS_APART = "each cloud would get the heading of another moment"
EXPECTED = {
    "MichaelGrupp__evo/test__data__nav2_turtlebot.mcap": "PointCloud2",
    "cra-ros-pkg__robot_localization/test__test1.bag": "PointCloud2",
    "cruise-automation__rosbag.js/fixtures__example-bz2.bag": "PointCloud2",
    "cruise-automation__rosbag.js/fixtures__example-lz4.bag": "PointCloud2",
    "cruise-automation__rosbag.js/fixtures__example-unsorted-chunks.bag": "PointCloud2",
    "cruise-automation__rosbag.js/fixtures__example.bag": "PointCloud2",
    "cruise-automation__rosbag.js/fixtures__no-messages.bag": "PointCloud2",
    "cruise-automation__webviz/packages__webviz-core__public__fixtures__bag-with-empty-message-definition.bag": "PointCloud2",
    "embarktrucks__embag/test__test.bag": "NavSatFix",
    "eric-wieser__ros_numpy/test__test.bag": "NavSatFix",
    "geocamxyz__rosbags-rs/tests__test_bags__test_bag_mcap": CLOCKS_APART,
    "geocamxyz__rosbags-rs/tests__test_bags__test_bag_sqlite3": CLOCKS_APART,
    "ouster-lidar__ouster-sdk/tests__bags__512x10_raw.bag": "lidar_packets carries ouster_ros/msg/PacketMsg, the LiDAR driver's own packets",
    "ros2__rosbag2/rosbag2_py__test__resources__mcap__reindex_test_bags__multiple_files": "PointCloud2",
    "ros2__rosbag2/rosbag2_tests__resources__mcap__bag_with_topics_and_service_events": "PointCloud2",
    "ros2__rosbag2/rosbag2_tests__resources__mcap__cdr_test": "PointCloud2",
    "ros2__rosbag2/rosbag2_tests__resources__sqlite3__cdr_test": "PointCloud2",
    "tier4__nebula/src__nebula_velodyne__nebula_velodyne__test_resources__decoder_ground_truth__vlp16__1673400471837873222": "velodyne_msgs/msg/VelodyneScan, the LiDAR driver's own packets",
}

pytestmark = pytest.mark.skipif(not REALLOGS.is_dir(), reason="../shared/reallogs is absent")


def test_every_real_log_is_listed():
    present = {str(p.relative_to(REALLOGS)) for p in REALLOGS.glob("*/*")}
    assert present == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_inspect_and_ingest(name, tmp_path):
    path = REALLOGS / name
    report = inspect_logs([path])
    assert report.logs and all(log.format in ("mcap", "ros1", "rosbag2") for log in report.logs)
    infos = {t.topic: t for t in report.topics}
    for topic in infos.values():
        assert topic.count >= 0
    with pytest.raises(AgrilogError, match=EXPECTED[name]) as refusal:
        ingest([path], tmp_path / "run")
    assert isinstance(refusal.value, (TopicNotFoundError, LogReadError, StampError))
    assert not (tmp_path / "run").exists()
    if EXPECTED[name] == CLOCKS_APART:
        # Synthetic values: 2 clouds of 3 points, fixes of status FIX with a 1 m sigma, and a
        # heading stamped 3.3 s off the fixes. On the recorder's clock no fix brackets either.
        result = ingest([path], tmp_path / "run", IngestConfig(time_source="log"))
        assert result.counts["clouds_seen"] == 2
        assert result.counts["dropped"]["no_pose"] == 2


def test_unknown_types_are_skipped_not_fatal():
    report = inspect_logs(
        [
            REALLOGS
            / "ros2__rosbag2/rosbag2_tests__resources__mcap__bag_with_topics_and_service_events"
        ]
    )
    by_topic = {t.topic: t for t in report.topics}
    assert not by_topic["/test_service1/_service_event"].decodable
    assert by_topic["/test_topic1"].decodable and by_topic["/test_topic1"].count == 1


def test_real_fixes_pick_topics_and_rates():
    report = inspect_logs([REALLOGS / "cra-ros-pkg__robot_localization/test__test1.bag"])
    picks = {c.role: c.topic for c in report.selection}
    assert picks["fix"] == "/fix" and picks["heading"] == "/imu/data" and picks["cloud"] is None
    fix = next(t for t in report.topics if t.topic == "/fix")
    assert fix.count == 989 and 1.0 < fix.rate_hz < 5.0


def test_real_pointcloud_decodes():
    from agrilog.logs.pointcloud import cloud_points
    from agrilog.logs.sources import open_logs

    with open_logs([REALLOGS / "embarktrucks__embag/test__test.bag"]) as logs:
        msgs = [logs.deserialize(m) for m in logs.messages(["/luminar_pointcloud"])]
    points, total = cloud_points(msgs[0])
    assert total == msgs[0].width * msgs[0].height and len(points) > 30000


def test_rates_count_messages_as_rostopic_hz_does():
    # /tf comes in bursts: 2688 messages in 21.7 s, whose median interval read 7096 Hz.
    report = inspect_logs([REALLOGS / "cruise-automation__rosbag.js/fixtures__example-lz4.bag"])
    rates = {t.topic: t.rate_hz for t in report.topics}
    assert 80 < rates["/tf"] < 200 and rates["/rosout"] < 10 and 15 < rates["/turtle1/cmd_vel"] < 40
    picks = {c.topic: c.reason for c in report.selection}
    assert picks["/tf_static"] == "the static transforms: the mounts"


def test_inspect_warns_of_clocks_on_the_topics_ingest_reads_alone():
    embag = inspect_logs([REALLOGS / "embarktrucks__embag/test__test.bag"])
    (clock,) = [w for w in embag.warnings if "/luminar_pointcloud" in w]
    assert "238 days" in clock and "--time-source log" in clock, clock  # not "latency"
    bag = inspect_logs([REALLOGS / "geocamxyz__rosbags-rs/tests__test_bags__test_bag_mcap"])
    read = {c.topic for c in bag.selection if c.topic}
    assert all(w.split(":")[0] in read for w in bag.warnings if "header stamps" in w), bag.warnings
