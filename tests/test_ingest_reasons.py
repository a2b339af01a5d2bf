"""Ingest's refusals and drop reasons say what is true, with hand-made logs.

Each drop reason of docs/architecture.md ("Drop reasons") gets a log where exactly that reason
is the truth; refusals name the message, file and time range at fault; nothing usable is exit 3.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.logs.messages import CLOUD_TYPE, FIX_TYPE, IMU_TYPE, TF_TYPE
from agrilog.runs.ingest import IngestConfig, ingest

from .logbuilder import T0, cloud, factory, fix, simple_run, write_log, write_mcap

runner = CliRunner()
SECOND = 10**9


def _cli(*args):
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    return result


def _lines(result) -> list[str]:
    return [line for line in result.output.splitlines() if line.strip()]


def _warned(run, text: str) -> bool:
    """Whether one of the run's warnings holds `text`."""
    return any(text in w for w in run.manifest["warnings"])


def _frames(tmp_path, msgs, **config) -> pd.DataFrame:
    log = write_log(tmp_path / "log.mcap", msgs)
    return ingest([log], tmp_path / "run", IngestConfig(**config)).frames


# -- stamps going backwards ----------------------------------------------------------------------


def test_a_cloud_stamped_before_the_one_before_is_dropped_and_named(tmp_path):
    # Clouds 0..9 at T0 + k/10 s; from the 11th (index 10) the clock steps back 0.45 s:
    # clouds 10-13 come before cloud 9's stamp, 14 on after it.
    step = 45 * SECOND // 100
    msgs = simple_run(factory(), cloud_stamp=lambda t: t if t < T0 + SECOND else t - step)
    log = write_log(tmp_path / "back.mcap", msgs)
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 0, result.output
    frames = pd.read_parquet(tmp_path / "run" / "frames.parquet")
    early = frames.loc[frames["reason"] == "stamp_order", "frame"].tolist()
    assert early == [10, 11, 12, 13], early
    assert frames.loc[frames["frame"] >= 14, "status"].eq("kept").all()
    before, after = (T0 + 9 * SECOND // 10) / 1e9, (T0 + SECOND - step) / 1e9
    warning = next(w for w in result.stderr.splitlines() if "/points:" in w)
    back_ms = (before - after) * 1e3
    assert (
        f"/points: 4 clouds are stamped before one read before them (first: message 11, "
        f"stamped {back_ms:.3g} ms before the latest so far, {before:.6f} s -> {after:.6f} s): "
        "dropped as stamp_order" in warning
    ), warning
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["counts"]["dropped"]["stamp_order"] == 4


def test_a_fix_stamped_before_the_one_before_is_skipped_and_named(tmp_path):
    f = factory()
    msgs = simple_run(f)
    fixes = [m for m in msgs if m[1] == FIX_TYPE]
    topic, msgtype, log_time, _ = fixes[20]
    msgs[msgs.index(fixes[20])] = (topic, msgtype, log_time, fix(f, T0 + SECOND))
    log = write_log(tmp_path / "back_fix.mcap", msgs)
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 0, result.output
    warning = next(w for w in result.stderr.splitlines() if "/gps/fix:" in w)
    assert (
        "/gps/fix: 1 fixes are stamped before one read before them (first: message 21, "
        f"stamped 900 ms before the latest so far, {(T0 + 19 * SECOND // 10) / 1e9:.6f} s -> "
        f"{(T0 + SECOND) / 1e9:.6f} s): skipped" in warning
    )
    frames = pd.read_parquet(tmp_path / "run" / "frames.parquet")
    assert (frames["status"] == "kept").sum() >= 27  # its cloud placed between the others


def _moving_run(f, seconds: float = 4.0, edit=lambda k, msg: msg):
    """simple_run's drive with each fix passed through `edit(index, message)`."""
    out = []
    for k in range(int(seconds * 10)):
        t = T0 + k * 100_000_000
        out.append(("/gps/fix", FIX_TYPE, t + 1_000_000, edit(k, fix(f, t))))
        out.append(("/points", CLOUD_TYPE, t + 5_000_000, cloud(f, t)))
    return out


def _zero(k, msg, first=3):
    if k < first:
        msg.latitude, msg.longitude, msg.altitude = 0.0, 0.0, 0.0
    return msg


def test_placeholder_fixes_jumps_and_unknown_altitudes_place_nothing_wrong(tmp_path):
    f = factory()
    plain = ingest([write_log(tmp_path / "plain.mcap", _moving_run(f))], tmp_path / "plain")
    base = plain.frames.set_index("frame")

    # A driver's first fixes at 0, 0: the zone comes from the first real one, nothing between.
    run = ingest([write_log(tmp_path / "zero.mcap", _moving_run(f, edit=_zero))], tmp_path / "z")
    assert run.manifest["crs"] == plain.manifest["crs"]
    placed = run.frames.set_index("frame")
    kept = placed["status"] == "kept"
    assert (placed.index[kept] >= 3).all() and kept.sum() >= 30
    assert (placed.loc[kept, "x"] - base.loc[placed.index[kept], "x"]).abs().max() < 1e-6
    assert any(
        "/gps/fix: 3 fixes at latitude 0, longitude 0" in w for w in run.manifest["warnings"]
    )

    # One fix 111 m off among good ones: left out, named, the clouds around it on the line.
    def jump(k, msg):
        if k == 20:
            msg.latitude += 0.001
        return msg

    run = ingest([write_log(tmp_path / "jump.mcap", _moving_run(f, edit=jump))], tmp_path / "j")
    placed = run.frames.set_index("frame")
    both = placed.index[(placed["status"] == "kept") & (base["status"] == "kept")]
    off = np.hypot(*(placed.loc[both, ["x", "y"]] - base.loc[both, ["x", "y"]]).to_numpy().T)
    assert off.max() < 0.05, off.max()
    assert any(
        "/gps/fix: 1 fixes leap more than 30 m/s" in w and "111 m off" in w
        for w in run.manifest["warnings"]
    )

    # Two wrong fixes in a row, and the very first fix: outvoted by their neighbours all the same.
    def jumps(k, msg):
        if k in (0, 20, 21):
            msg.longitude += 0.002
        return msg

    run = ingest([write_log(tmp_path / "jumps.mcap", _moving_run(f, edit=jumps))], tmp_path / "js")
    placed = run.frames.set_index("frame")
    both = placed.index[(placed["status"] == "kept") & (base["status"] == "kept")]
    off = np.hypot(*(placed.loc[both, ["x", "y"]] - base.loc[both, ["x", "y"]]).to_numpy().T)
    assert off.max() < 0.05 and len(both) >= 30, (off.max(), len(both))
    assert any("/gps/fix: 3 fixes leap more than 30 m/s" in w for w in run.manifest["warnings"])

    # No altitude (NaN, as NavSatFix allows): z from the others, or 0 when none has one.
    def no_alt(k, msg):
        if k % 2 or k == 39:
            msg.altitude = float("nan")
        return msg

    run = ingest([write_log(tmp_path / "alt.mcap", _moving_run(f, edit=no_alt))], tmp_path / "a")
    kept = run.frames["status"] == "kept"
    assert np.isfinite(run.frames.loc[kept, "z"]).all()
    assert np.allclose(run.frames.loc[kept, "z"], plain.frames.loc[kept, "z"])
    assert _warned(
        run,
        "20 of 40 fixes have no altitude (NaN): z is interpolated",
    )


def test_fixes_that_name_no_frame_say_the_antenna_is_assumed(tmp_path):
    # An empty header.frame_id: no transform can place the antenna, whatever /tf_static holds.
    f = factory()
    links = [
        ("base_link", "lidar", (0.8, 0.0, 1.2), 0.0),
        ("base_link", "gps", (-0.3, 0.1, 1.5), 0.0),
    ]
    msgs = _moving_run(f)
    for _, kind, _, msg in msgs:
        if kind == FIX_TYPE:
            msg.header.frame_id = ""
    msgs.append(("/tf_static", TF_TYPE, T0, f.tf_static(T0, links)))
    log = write_log(tmp_path / "noframe.mcap", sorted(msgs, key=lambda m: m[2]))
    run = ingest([log], tmp_path / "run")
    assert run.manifest["mounts"]["antenna"]["source"] == "assumed"
    assert _warned(run, "the fixes name no frame (an empty header.frame_id)")
    given = ingest([log], tmp_path / "given", IngestConfig(antenna_lever=(-0.3, 0.1, 1.5)))
    assert not [w for w in given.manifest["warnings"] if "antenna" in w], given.manifest["warnings"]


def _heading_run(tmp_path, name: str, mount_yaw: float, tf_at_s: float = 0.0):
    """simple_run's drive north with an Imu in frame 'imu', mounted turned by `mount_yaw`."""
    f = factory()
    links = [
        ("base_link", "lidar", (0.8, 0.0, 1.2), 0.0),
        ("base_link", "imu", (0.0, 0.0, 0.5), mount_yaw),
    ]
    msgs = _moving_run(f)
    for k in range(40):  # the robot heads north (ENU yaw 90 degrees); the Imu reads its own frame
        t = T0 + k * SECOND // 10
        imu = f.imu(t, "imu", np.pi / 2 + mount_yaw, 0.01)
        msgs.append(("/imu/heading", IMU_TYPE, t + 2_000_000, imu))
    tf_at = T0 + int(tf_at_s * SECOND)
    msgs.append(("/tf_static", TF_TYPE, tf_at, f.tf_static(tf_at, links)))
    log = write_log(tmp_path / f"{name}.mcap", sorted(msgs, key=lambda m: m[2]))
    return ingest([log], tmp_path / name)


@pytest.mark.parametrize("tf_at_s", [0.0, 2.5])
def test_a_heading_sensor_mounted_turned_reads_the_robots_heading(tmp_path, tf_at_s):
    # An Imu reports its own frame's orientation (REP-145): mounted turned 90 degrees, it reads
    # the robot's heading plus 90; /tf_static holds the turn. Said, and taken off; a /tf_static
    # that comes after the first clouds makes ingest read the log again.
    aligned = _heading_run(tmp_path, "aligned", 0.0)
    turned = _heading_run(tmp_path, "turned", np.pi / 2, tf_at_s)
    kept = turned.frames["status"] == "kept"
    assert kept.sum() > 30 and (aligned.frames["status"] == "kept").sum() == kept.sum()
    assert np.allclose(turned.frames.loc[kept, "yaw"], aligned.frames.loc[kept, "yaw"], atol=1e-6)
    assert _warned(turned, "its frame 'imu' is turned 90.0 degrees in base_link")
    assert not _warned(turned, "differ by a median") and not _warned(aligned, "is turned")


@pytest.mark.parametrize(
    "short", ["Odometry", "PoseStamped", "PoseWithCovarianceStamped"], ids=str.lower
)
def test_an_odometry_or_pose_heading_is_read_when_named_and_never_taken_unasked(tmp_path, short):
    # robot_localization's fused odometry in a map frame (navsat_transform: ENU), or a
    # dual-antenna receiver's ENU pose, carries the robot's heading in its pose; an Odometry's
    # body frame is child_frame_id, a pose's header names its world frame.
    f = factory()
    msgtype = f"{'nav' if short == 'Odometry' else 'geometry'}_msgs/msg/{short}"
    kind = f._t(msgtype)
    msgs = _moving_run(f)
    for k in range(40):  # the robot heads north: ENU yaw 90 degrees
        t = T0 + k * SECOND // 10
        pose = f.pose(t, "map", (0.0, 0.0, 0.0), np.pi / 2)
        with_covariance = f._t("geometry_msgs/msg/PoseWithCovariance")(
            pose=pose.pose, covariance=np.zeros(36)
        )
        if short == "PoseStamped":
            msg = pose
        elif short == "PoseWithCovarianceStamped":
            msg = kind(header=pose.header, pose=with_covariance)
        else:
            still = f._t("geometry_msgs/msg/Twist")(
                linear=f._t("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0),
                angular=f._t("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=0.0),
            )
            msg = kind(
                header=pose.header,
                child_frame_id="base_link",
                pose=with_covariance,
                twist=f._t("geometry_msgs/msg/TwistWithCovariance")(
                    twist=still, covariance=np.zeros(36)
                ),
            )
        msgs.append(("/robot/pose", msgtype, t + 2_000_000, msg))
    log = write_log(tmp_path / "pose.mcap", sorted(msgs, key=lambda m: m[2]))
    unasked = ingest([log], tmp_path / "unasked")
    assert unasked.manifest["heading"]["source"] == "track"
    reason = unasked.manifest["topics"]["heading"]["reason"]
    assert f"/robot/pose ({short}) is read if named with --heading-topic" in reason
    named = ingest([log], tmp_path / "named", IngestConfig(heading_topic="/robot/pose"))
    assert named.manifest["heading"]["source"] == "topic"
    kept = named.frames["status"] == "kept"
    assert kept.sum() > 30
    # ENU north is the UTM grid's north less the meridian convergence (under a degree here).
    assert np.allclose(named.frames.loc[kept, "yaw"], np.pi / 2, atol=np.radians(1.0))
    assert not _warned(named, "is turned")  # base_link is the body frame: no mount to take off


@pytest.mark.parametrize("unset", ["identity", "no estimate"])
def test_a_lidars_own_imu_is_passed_over_for_the_heading_that_holds_one(tmp_path, unset):
    # ouster-ros publishes its IMU at 100 Hz with the identity quaternion (or the Imu's mark of
    # no orientation estimate); by count it won over the GNSS heading, a name without a heading
    # word, and turned every cloud east (or refused the log).
    f = factory()
    msgs = _moving_run(f)
    for k in range(400):
        t = T0 + k * SECOND // 100
        imu = f.imu(t, "os_imu", 0.0, 0.01)
        if unset == "no estimate":
            imu.orientation_covariance[0] = -1.0
        msgs.append(("/os_cloud_node/imu", IMU_TYPE, t + 1_000, imu))
        if k % 10 == 0:  # the GNSS heading: the robot heads north
            msgs.append(("/gps/imu", IMU_TYPE, t + 2_000_000, f.imu(t, "gps", np.pi / 2, 0.01)))
    log = write_log(tmp_path / "imus.mcap", sorted(msgs, key=lambda m: m[2]))
    run = ingest([log], tmp_path / "run")
    heading = run.manifest["topics"]["heading"]
    assert heading["topic"] == "/gps/imu", heading
    assert "passed over: /os_cloud_node/imu holds no heading in its first 50" in heading["reason"]
    kept = run.frames["status"] == "kept"
    assert kept.sum() > 30
    assert np.allclose(run.frames.loc[kept, "yaw"], np.pi / 2, atol=np.radians(1.0))


@pytest.mark.parametrize("late", ["tf_static", "fixes"])
def test_mounts_that_come_after_the_first_clouds_place_every_cloud(tmp_path, late):
    # A recorder started before the transform publisher (its /tf_static 2.5 s in), or before
    # the GNSS driver (fixes from 1 s in): the mounts still hold for every cloud.
    f = factory()
    links = [
        ("base_link", "lidar", (0.8, 0.0, 1.2), 0.0),
        ("base_link", "gps", (-0.3, 0.1, 1.5), 0.0),
    ]
    msgs = _moving_run(f)
    if late == "fixes":
        msgs = [m for m in msgs if m[1] != FIX_TYPE or m[2] >= T0 + SECOND]
    tf_at = T0 + (5 * SECOND // 2 if late == "tf_static" else 0)
    msgs.append(("/tf_static", TF_TYPE, tf_at, f.tf_static(tf_at, links)))
    result = _cli(
        "ingest",
        write_log(tmp_path / "late.mcap", sorted(msgs, key=lambda m: m[2])),
        "--out",
        tmp_path / "run",
        "-q",
    )
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    mounts = manifest["mounts"]
    assert mounts["lidar"]["source"] == "tf_static" and mounts["antenna"]["source"] == "tf_static"
    assert mounts["antenna"]["translation"] == pytest.approx([-0.3, 0.1, 1.5], abs=1e-6)
    assert not any("no transform" in w for w in manifest["warnings"]), manifest["warnings"]
    frames = pd.read_parquet(tmp_path / "run" / "frames.parquet")
    kept = frames[frames["status"] == "kept"]
    assert len(kept) >= 28 and len(frames) == 40
    # the sensor 0.8 m ahead of base_link on every kept cloud, the first ones included
    ahead = np.hypot(kept["sensor_x"] - kept["x"], kept["sensor_y"] - kept["y"])
    assert np.allclose(ahead, 0.8, atol=1e-6), ahead.describe()


# -- every drop reason is the truth ---------------------------------------------------------------


def _reasons(frames: pd.DataFrame) -> dict[int, str]:
    """Dropped frames by cloud index (every cloud of these logs is at T0 + k/10 s + offset)."""
    dropped = frames[frames["status"] == "dropped"]
    return dict(zip(dropped["frame"].tolist(), dropped["reason"].tolist(), strict=True))


def test_last_cloud_after_the_last_fix_is_no_pose(tmp_path):
    # Clouds 50 ms after each fix: the last one has a good fix before it and none after.
    msgs = simple_run(factory(), cloud_stamp=lambda t: t + SECOND // 20)
    frames = _frames(tmp_path, msgs)
    assert _reasons(frames) == {29: "no_pose"}


def test_clouds_before_the_first_fix_are_no_pose(tmp_path):
    msgs = simple_run(factory(), cloud_stamp=lambda t: t - SECOND // 20)
    assert _reasons(_frames(tmp_path, msgs)) == {0: "no_pose"}


def test_clouds_in_a_fix_outage_are_no_pose(tmp_path):
    # No fix at all from 1.0 s to 2.0 s: the clouds there have no fix within the 0.25 s gap.
    msgs = [
        m
        for m in simple_run(factory())
        if not (m[1] == FIX_TYPE and T0 + SECOND <= m[2] < T0 + 2 * SECOND)
    ]
    reasons = _reasons(_frames(tmp_path, msgs))
    # 1.0 s is 0.1 s from the fix at 0.9 s, but the bracket 0.9 .. 2.0 s is too wide to trust.
    assert reasons == dict.fromkeys(range(10, 20), "no_pose")


def test_clouds_between_poor_fixes_are_fix_quality(tmp_path):
    f = factory()
    msgs = simple_run(f)
    for i, (topic, msgtype, log_time, _msg) in enumerate(msgs):
        if msgtype == FIX_TYPE and T0 + SECOND <= log_time < T0 + 2 * SECOND:
            msgs[i] = (topic, msgtype, log_time, fix(f, log_time - 1_000_000, status=0))
    reasons = _reasons(_frames(tmp_path, msgs))
    # 1.0 .. 1.9 s: every fix near is a plain (not RTK) fix. Not bracketed by good fixes but by
    # fixes within the gap; the cloud at 0.9 s sits exactly on a good fix and is kept.
    assert reasons == dict.fromkeys(range(10, 20), "fix_quality")


def test_clouds_past_the_heading_stream_are_no_heading(tmp_path):
    f = factory()
    msgs = simple_run(f)
    for k in range(15):  # heading for the first 1.5 s only
        t = T0 + k * SECOND // 10
        msgs.append(("/imu/heading", IMU_TYPE, t + 2_000_000, f.imu(t, "imu", 0.0, 0.01)))
    msgs.sort(key=lambda m: m[2])
    reasons = _reasons(_frames(tmp_path, msgs))
    assert reasons == dict.fromkeys(range(15, 30), "no_heading")


def test_undecodable_and_empty_roi(tmp_path):
    f = factory()
    msgs = simple_run(f)
    clouds = [m for m in msgs if m[1] == CLOUD_TYPE]
    clouds[5][3].width *= 2  # announces twice the points it holds
    clouds[5][3].row_step *= 2
    empty = cloud(f, T0 + 7 * SECOND // 10)
    empty.data = empty.data.copy()
    points = empty.data.view("<f4").reshape(-1, 4)
    points[:, 0] += 100.0  # every point 100 m ahead, far outside the 30 m region of interest
    topic, msgtype, log_time, _ = clouds[7]
    msgs[msgs.index(clouds[7])] = (topic, msgtype, log_time, empty)
    assert _reasons(_frames(tmp_path, msgs)) == {5: "undecodable", 7: "empty_roi"}
    # Many clouds that do not decode are one warning line, not one each.
    for m in clouds[10:25]:
        m[3].width *= 2
        m[3].row_step *= 2
    log = write_log(tmp_path / "many.mcap", msgs)
    assert _cli("ingest", log, "--out", tmp_path / "run-many", "-q").exit_code == 0
    warnings = json.loads((tmp_path / "run-many" / "run.json").read_text())["warnings"]
    (line,) = [w for w in warnings if "decode" in w]
    assert line.startswith("/points: 16 of 30 clouds do not decode (dropped as undecodable)")
    assert f"the first, stamped {(T0 + SECOND // 2) / 1e9:.3f} s: data holds" in line, line


# -- logs that do not belong to one run -----------------------------------------------------------

YEAR = 365 * 24 * 3600 * SECOND


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="seconds")


def test_logs_years_apart_are_refused(tmp_path):
    a = write_log(tmp_path / "a.mcap", simple_run(factory()))
    b = write_log(tmp_path / "b.mcap", simple_run(factory(), t0=T0 + 3 * YEAR))
    result = _cli("ingest", a, b, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1
    (line,) = _lines(result)
    assert str(a) in line and str(b) in line
    assert _iso(T0) in line and _iso(T0 + 3 * YEAR) in line
    assert "--each" in line
    assert not (tmp_path / "run").exists()


def test_split_recording_with_a_small_gap_still_merges(tmp_path):
    msgs = simple_run(factory(), 4.0)
    first = [m for m in msgs if m[2] < T0 + 2 * SECOND]
    second = [m for m in msgs if m[2] >= T0 + 2 * SECOND + SECOND // 2]  # 0.5 s lost between
    a = write_log(tmp_path / "part_0.mcap", first)
    b = write_log(tmp_path / "part_1.mcap", second)
    result = _cli("ingest", a, b, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["counts"]["clouds_seen"] == 35
    assert len(manifest["sources"]) == 2


def test_a_hole_between_split_files_is_said(tmp_path):
    msgs = simple_run(factory(), 20.0)
    parts = [
        [m for m in msgs if lo <= m[2] - T0 < hi]
        for lo, hi in ((0, 4 * SECOND), (4 * SECOND, 12 * SECOND), (12 * SECOND, 20 * SECOND))
    ]
    logs = [write_log(tmp_path / f"part_{i}.mcap", part) for i, part in enumerate(parts)]
    # The middle file left out: 8 s of the recording are missing, and the warning says where.
    result = _cli("ingest", logs[0], logs[2], "--out", tmp_path / "run", "-q")
    assert result.exit_code == 0, result.output
    warnings = json.loads((tmp_path / "run" / "run.json").read_text())["warnings"]
    (hole,) = [w for w in warnings if "nothing was recorded" in w]
    assert f"{logs[0]} ends 8 s before {logs[2]} begins" in hole, hole
    result = _cli("ingest", *logs, "--out", tmp_path / "whole", "-q")
    assert "nothing was recorded" not in result.output


def test_the_same_clouds_twice_are_dropped_as_duplicates(tmp_path):
    msgs = simple_run(factory(), 3.0)
    twice = [m for m in msgs for _ in range(1 + (m[0] == "/points"))]  # a recorder's repeat
    frames = _frames(tmp_path, twice)
    assert len(frames) == 60 and (frames["reason"] == "duplicate").sum() == 30
    kept = frames[frames["status"] == "kept"]
    assert kept["stamp_ns"].is_unique and len(kept) == 30
    # Split files that overlap: a copy of one given beside the others.
    a = write_log(tmp_path / "part_0.mcap", [m for m in msgs if m[2] < T0 + 2 * SECOND])
    b = write_log(tmp_path / "part_1.mcap", [m for m in msgs if m[2] >= T0 + 2 * SECOND])
    copy = tmp_path / "copy" / "part_1.mcap"
    copy.parent.mkdir()
    copy.write_bytes(b.read_bytes())
    # The same file named two ways is one log, read once.
    _cli("ingest", a, tmp_path / "." / a.name, "--out", tmp_path / "run-once", "-q")
    once = json.loads((tmp_path / "run-once" / "run.json").read_text())
    assert once["counts"]["clouds_seen"] == 20
    result = _cli("ingest", a, b, copy, "--out", tmp_path / "run-split", "-q")
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run-split" / "run.json").read_text())
    assert manifest["counts"]["dropped"]["duplicate"] == 10
    assert manifest["counts"]["kept"] == 30
    assert any("10 clouds repeat the stamp" in w for w in manifest["warnings"])


def _other_points(f, seed: int, *, stamp_ns: int):
    """A cloud of logbuilder's size with points of its own (`seed`), stamped `stamp_ns`."""
    other = cloud(f, seed)  # its points are seeded by the stamp it is built with
    other.header.stamp.sec, other.header.stamp.nanosec = divmod(stamp_ns, SECOND)
    return other


def test_new_clouds_stamped_zero_are_stamp_order_not_duplicates(tmp_path):
    # Three clouds in a row stamped 0 by a sensor clock that lost its time: the second and
    # third were dropped as duplicates of the first ("the same message twice"), their other
    # points notwithstanding.
    f = factory()
    msgs = simple_run(f, 3.0)
    for k in (10, 11, 12):
        topic, kind, log_time, _ = msgs[2 * k + 1]
        msgs[2 * k + 1] = (topic, kind, log_time, _other_points(f, k, stamp_ns=0))
    frames = _frames(tmp_path, msgs)
    reasons = frames.set_index("frame")["reason"]
    assert reasons.loc[[10, 11, 12]].eq("stamp_order").all(), reasons.loc[8:14].tolist()
    assert (frames["reason"] == "duplicate").sum() == 0
    # ...while a new cloud given the last one's stamp is still dropped as a duplicate
    restamped = simple_run(f, 3.0)
    topic, kind, log_time, _ = restamped[21]
    restamped[21] = (topic, kind, log_time, _other_points(f, 1, stamp_ns=T0 + 9 * SECOND // 10))
    (tmp_path / "again").mkdir()
    frames = _frames(tmp_path / "again", restamped)
    assert frames.set_index("frame").loc[10, "reason"] == "duplicate"
    assert frames.loc[frames["status"] == "kept", "stamp_ns"].is_unique


def test_fixes_slower_than_the_pose_gap_allows_are_said_with_the_gap_that_works(tmp_path):
    # 1 Hz fixes: no cloud has its two fixes within twice --max-pose-gap 0.25 s.
    slow = [m for m in simple_run(factory(), 10.0) if m[0] != "/gps/fix" or m[2] % SECOND < 10**8]
    log = write_log(tmp_path / "slow.mcap", slow)
    result = _cli("inspect", log)
    hint = "/gps/fix: fixes come every 1.00 s, more than twice --max-pose-gap 0.25 s"
    assert result.exit_code == 0 and hint in result.output.replace("\n", " "), result.output
    assert "pass --max-pose-gap 0.60" in result.output.replace("\n", " ")  # as ingest says
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert "a cloud between two of them is not placed; pass --max-pose-gap 0.60" in result.output
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["counts"]["kept"] == 10  # only the clouds stamped at a fix's own time
    result = _cli("ingest", log, "--out", tmp_path / "run-0.6", "-q", "--max-pose-gap", "0.6")
    manifest = json.loads((tmp_path / "run-0.6" / "run.json").read_text())
    assert result.exit_code == 0 and manifest["counts"]["kept"] == 91, manifest["counts"]
    assert not any("fixes come every" in w for w in manifest["warnings"])


def test_of_two_fix_topics_the_rtk_one_is_read_and_a_tie_is_called_one(tmp_path):
    f = factory()
    msgs = simple_run(f, 3.0)
    # An SBAS receiver beside the RTK one, first by name and at twice the rate.
    sbas = [("/a/fix", FIX_TYPE, m[2], fix(f, m[2] - 1_000_000, status=1)) for m in msgs]
    sbas = [m for m in sbas if m[0] == "/a/fix"][::5] + sbas  # more messages than the RTK topic
    log = write_log(tmp_path / "two.mcap", sorted(msgs + sbas, key=lambda m: m[2]))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["topics"]["fix"]["topic"] == "/gps/fix"
    assert manifest["topics"]["fix"]["reason"].startswith("the most RTK fixes (100% of its first")
    assert "also: /a/fix (0% RTK)" in manifest["topics"]["fix"]["reason"]
    assert manifest["counts"]["kept"] == 30
    # Two RTK topics alike: nothing tells them apart, and the reason says so.
    twin = [("/b/fix", FIX_TYPE, m[2], m[3]) for m in msgs if m[0] == "/gps/fix"]
    log = write_log(tmp_path / "twin.mcap", sorted(msgs + twin, key=lambda m: m[2]))
    result = _cli("inspect", log)
    assert "the first by name of 2 candidates alike" in result.output.replace("\n", " ")
    assert "--fix-topic" in result.output
    # ingest reads the first by name, and says so among its warnings, not in the table alone.
    run = ingest([log], tmp_path / "twin-run")
    assert any(
        w.startswith("fix topic /b/fix: the first by name of 2 candidates alike")
        for w in run.manifest["warnings"]
    ), run.manifest["warnings"]


def _garbled_fixes(path, msgs, garbled):
    """An MCAP of `msgs` whose fixes numbered in `garbled` are cut to 12 bytes: no NavSatFix."""
    from mcap.writer import Writer

    f = factory()
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start("ros2", "test")
        channels = {}
        n_fix = 0
        for topic, msgtype, log_time, msg in msgs:
            if topic not in channels:
                schema = writer.register_schema(msgtype, "ros2msg", f.msgdef(msgtype).encode())
                channels[topic] = writer.register_channel(topic, "cdr", schema)
            data = bytes(f.serialize(msg, msgtype))
            if topic == "/gps/fix":
                data = data[:12] if n_fix in garbled else data
                n_fix += 1
            writer.add_message(channels[topic], log_time, data, log_time)
        writer.finish()
    return path


def test_fixes_that_do_not_decode_are_said_not_called_absent(tmp_path):
    msgs = simple_run(factory(), 3.0)
    log = _garbled_fixes(tmp_path / "none.mcap", msgs, range(30))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1 and not (tmp_path / "run").exists()
    (line,) = _lines(result)
    assert "/gps/fix: none of its 30 messages decodes; first: " in line, line
    assert "none of its first 30 decodes" in _cli("inspect", log).output
    # A few garbled among good ones: skipped, and counted in a warning.
    log = _garbled_fixes(tmp_path / "some.mcap", msgs, {3, 17})
    result = _cli("ingest", log, "--out", tmp_path / "run-some", "-q")
    assert result.exit_code == 0, result.output
    warnings = json.loads((tmp_path / "run-some" / "run.json").read_text())["warnings"]
    assert any(
        w.startswith("/gps/fix: 2 messages do not decode and were skipped") for w in warnings
    )


@pytest.mark.parametrize("fmt", ["bag", "mcap"])
def test_mounts_repeated_on_tf_are_read_when_there_is_no_tf_static(tmp_path, fmt):
    # ROS 1's static_transform_publisher repeats its transforms on /tf, beside odom's moving one.
    f = factory(fmt)
    msgs = simple_run(f, 3.0)
    for k in range(30):
        t = T0 + k * 100_000_000
        links = [
            ("odom", "base_link", (0.1 * k, 0.0, 0.0), 0.01 * k),
            ("base_link", "lidar", (0.8, 0.0, 1.2), 0.0),
            ("base_link", "gps", (-0.3, 0.1, 1.5), 0.0),
        ]
        msgs.append(("/tf", TF_TYPE, t + 2_000_000, f.tf_static(t, links)))
    log = write_log(tmp_path / f"tf.{fmt}", sorted(msgs, key=lambda m: m[2]), fmt)
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "run" / "run.json").read_text())
    assert manifest["topics"]["tf"]["topic"] == "/tf"
    mounts = manifest["mounts"]
    assert mounts["lidar"]["source"] == "tf" and mounts["antenna"]["source"] == "tf"
    assert mounts["lidar"]["translation"] == pytest.approx([0.8, 0.0, 1.2], abs=1e-6)
    assert mounts["antenna"]["translation"] == pytest.approx([-0.3, 0.1, 1.5], abs=1e-6)
    assert not any("no transform" in w for w in manifest["warnings"])


# -- nothing usable: exit 3, output written whole ------------------------------------------------


def test_ingest_that_keeps_no_cloud_exits_3_with_its_run(tmp_path):
    log = write_log(tmp_path / "log.mcap", simple_run(factory()))
    out = tmp_path / "run"
    result = _cli("ingest", log, "--out", out, "--roi-range", "0.5", "-q")
    assert result.exit_code == 3, result.output
    assert "empty: " in result.output and "no cloud" in result.output
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["counts"]["kept"] == 0
    assert manifest["counts"]["dropped"]["empty_roi"] == 30
    assert len(pd.read_parquet(out / "frames.parquet")) == 30


def test_a_receiver_without_rtk_keeps_no_cloud_and_is_told_which_option_keeps_them(tmp_path):
    # An SBAS receiver (status 1) on every fix: each cloud is fix_quality, and the line says
    # what the fixes were and how to keep them, not only the reason's name.
    f = factory()

    def sbas(k, msg):
        msg.status.status = 1
        return msg

    log = write_log(tmp_path / "sbas.mcap", _moving_run(f, edit=sbas))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 3, result.output
    said = " ".join(result.output.split())
    assert "/gps/fix: 40 of 40 fixes fall short of --min-fix-status 2" in said, said
    assert "40 status 1 (SBAS)" in said and "--min-fix-status 1 keeps them" in said, said
    kept = _cli("ingest", log, "--out", tmp_path / "sbas-run", "-q", "--min-fix-status", "1")
    assert kept.exit_code == 0 and "fall short" not in kept.output, kept.output


def test_an_sbas_receiver_that_reports_its_sigma_is_told_the_sigma_that_keeps_its_fixes(tmp_path):
    # An SBAS receiver reports its metre of sigma as well (robot_localization's Husky bag:
    # status 1, 0.8-1.7 m): --min-fix-status 1 alone keeps nothing, so the line names both.
    f = factory()

    def sbas(k, msg):
        msg.status.status = 1
        msg.position_covariance = np.diag([0.64 if k % 2 else 1.44, 0.64, 4.0]).reshape(-1)
        return msg

    log = write_log(tmp_path / "sbas.mcap", _moving_run(f, edit=sbas))
    said = " ".join(_cli("ingest", log, "--out", tmp_path / "run", "-q").output.split())
    assert "--min-fix-status 1 --max-fix-sigma 1.2 keeps them" in said, said
    kept = _cli(
        "ingest", log, "--out", tmp_path / "kept", "-q",
        "--min-fix-status", "1", "--max-fix-sigma", "1.2",
    )  # fmt: skip
    assert kept.exit_code == 0 and "fall short" not in kept.output, kept.output


def test_a_late_converging_rtk_receiver_beside_an_sbas_one_is_named_as_the_way_out(tmp_path):
    # The RTK receiver converges after 6 s (status 0 before): its first fixes hold no RTK, so
    # the SBAS receiver, at twice its rate, is read; most fixes then fall short of RTK.
    f = factory()

    def converging(k, msg):
        msg.status.status = 0 if k < 60 else 2
        return msg

    msgs = _moving_run(f, 8.0, edit=converging)
    sbas = [
        ("/sbas/fix", FIX_TYPE, m[2] + d, fix(f, m[2] + d - 1_000_000, status=1))
        for m in msgs
        if m[1] == FIX_TYPE
        for d in (0, 50_000_000)
    ]
    log = write_log(tmp_path / "two.mcap", sorted(msgs + sbas, key=lambda m: m[2]))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    said = " ".join(result.output.split())
    assert "the log also holds NavSatFix /gps/fix" in said, said
    assert "ingest with --fix-topic /gps/fix" in said


def test_ingest_each_with_a_run_that_keeps_no_cloud_exits_3(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    write_log(logs / "a.mcap", simple_run(factory()))
    result = _cli("ingest", logs, "--each", "--out", tmp_path / "runs", "--roi-range", "0.5", "-q")
    assert result.exit_code == 3, result.output
    assert "a" in result.output.split("empty: ", 1)[1]
    assert (tmp_path / "runs" / "a" / "run.json").exists()


def test_label_of_a_run_without_kept_frames_says_why(tmp_path, field_run):
    sim, _ = field_run
    run = tmp_path / "empty_run"
    assert _cli("ingest", sim.log, "--out", run, "--roi-range", "0.5", "-q").exit_code == 3
    result = _cli("label", run, "--field", sim.field, "--out", tmp_path / "ds", "-q")
    assert result.exit_code == 1
    (line,) = _lines(result)
    assert "the runs hold no kept frame" in line, line
    assert not (tmp_path / "ds").exists()


def test_every_review_of_a_run_without_kept_frames_is_one_line(tmp_path, field_run, small_trained):
    sim, _ = field_run
    model = small_trained[1].out_dir
    run = tmp_path / "empty_run"
    assert _cli("ingest", sim.log, "--out", run, "--roi-range", "0.5", "-q").exit_code == 3
    common = [run, "--model", model, "--field", sim.field]
    for command in (
        ["evaluate", *common, "--row", "all-test", "--out", tmp_path / "ev"],
        ["review", *common, "--out", tmp_path / "rv"],
        ["fuse", *common, "--out", tmp_path / "fu"],
        ["season", *common, "--out", tmp_path / "se"],
    ):
        result = _cli(*command, "-q")
        assert result.exit_code == 1, result.output
        (line,) = _lines(result)
        assert "no kept frame" in line and "unexpected" not in line, line
        assert not (tmp_path / str(command[-1])).exists()
    # Scores of a run that kept none (no fix good enough): empty, exit 3, into a file or a
    # folder of partitions alike.
    unplaced = tmp_path / "unplaced"
    result = _cli("ingest", sim.log, "--out", unplaced, "--max-fix-sigma", "1e-6", "-q")
    assert result.exit_code == 3, result.output
    for out in (tmp_path / "scores.parquet", tmp_path / "scores"):
        result = _cli("score", unplaced, "--model", model, "--out", out, "-q")
        assert result.exit_code == 3 and "unexpected" not in result.output, result.output
        assert "empty: " in result.output, result.output
        assert pd.read_parquet(out).empty  # the table, with no row: as ingest's empty run


def test_zero_quaternions_are_skipped_not_read_as_east(tmp_path):
    f = factory()
    msgs = simple_run(f)
    for k in range(30):  # heading north (ENU yaw 90 deg); every other message a zero quaternion
        t = T0 + k * SECOND // 10
        imu = f.imu(t, "imu", 1.5708, 0.01)
        if k % 2:
            imu.orientation.x = imu.orientation.y = imu.orientation.z = imu.orientation.w = 0.0
        msgs.append(("/imu/heading", IMU_TYPE, t + 2_000_000, imu))
    msgs.sort(key=lambda m: m[2])
    log = write_log(tmp_path / "log.mcap", msgs)
    result = ingest([log], tmp_path / "run", IngestConfig(max_pose_gap_s=0.25))
    kept = result.frames[result.frames["status"] == "kept"]
    assert len(kept) >= 25
    # Grid yaw is the ENU yaw plus a convergence well under a degree here.
    assert (abs(kept["yaw"] - 1.5708) < 0.05).all(), kept["yaw"].describe()
    assert any("15 messages without an orientation" in w for w in result.manifest["warnings"])


def test_an_imu_without_an_orientation_estimate_is_no_heading(tmp_path):
    # A raw IMU marks its orientation unknown with orientation_covariance[0] = -1 and sends an
    # identity quaternion, which would read as "facing east" on every cloud.
    f = factory()
    msgs = simple_run(f)
    for k in range(30):
        t = T0 + k * SECOND // 10
        imu = f.imu(t, "imu", 0.0, 0.01)
        imu.orientation_covariance[0] = -1.0
        msgs.append(("/imu/data", IMU_TYPE, t + 2_000_000, imu))
    msgs.sort(key=lambda m: m[2])
    log = write_log(tmp_path / "raw_imu.mcap", msgs)
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1 and not (tmp_path / "run").exists()
    (line,) = _lines(result)
    assert "/imu/data: none of 30 messages holds an orientation" in line, line
    assert "orientation_covariance[0] of -1" in line and "--heading-from-track" in line
    # inspect, which says what ingest would read, says so before.
    inspected = _cli("inspect", log)
    assert inspected.exit_code == 0, inspected.output
    said = " ".join(inspected.output.split())
    assert "/imu/data: none of its first 30 messages holds an orientation" in said, said


def test_a_heading_stamped_in_gps_time_is_refused_as_clouds_are(tmp_path):
    # A heading receiver stamping in GPS time (18 s ahead of the fixes' UTC): no recorder lags
    # so long, and each cloud would get the yaw of 18 s later (a row driven the other way).
    f = factory()
    msgs = simple_run(f, 24.0)
    for k in range(240):
        t = T0 + k * SECOND // 10
        msgs.append(
            ("/imu/heading", IMU_TYPE, t + 2_000_000, f.imu(t + 18 * SECOND, "imu", 0.0, 0.01))
        )
    log = write_log(tmp_path / "gps-time.mcap", sorted(msgs, key=lambda m: m[2]))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1 and not (tmp_path / "run").exists(), result.output
    (line,) = _lines(result)
    assert "/imu/heading and /gps/fix" in line and "18.00 s apart" in line, line
    assert "heading of another moment" in line and "--time-source log" in line, line
    vouched = _cli("ingest", log, "--out", tmp_path / "kept", "-q", "--time-source", "header")
    assert vouched.exit_code == 0 and "18.00 s apart" in vouched.output, vouched.output


@pytest.mark.parametrize(("shift_s", "said"), [(2.0, True), (0.0, False)])
def test_a_heading_stamped_by_another_clock_than_the_fixes_is_warned_of(tmp_path, shift_s, said):
    # A heading stamped 2 s ahead of the GNSS: each cloud gets the yaw of 2 s later, unsaid.
    f = factory()
    msgs = simple_run(f, 12.0)
    for k in range(120):
        t = T0 + k * SECOND // 10
        stamp = t + int(shift_s * 1e9)
        msgs.append(("/imu/heading", IMU_TYPE, t + 2_000_000, f.imu(stamp, "imu", 0.0, 0.01)))
    log = write_log(tmp_path / "heading-clock.mcap", sorted(msgs, key=lambda m: m[2]))
    run = ingest([log], tmp_path / "run")
    lines = [w for w in run.manifest["warnings"] if w.startswith("/imu/heading and /gps/fix")]
    assert bool(lines) is said, run.manifest["warnings"]
    if said:
        assert "2.00 s apart" in lines[0] and "(headings ahead)" in lines[0]
        assert "--time-source log" in lines[0]


@pytest.mark.parametrize(
    ("shift_s", "said_as"),
    [(-1.5, "1.50 s apart"), (0.0, None), (-0.3, None), (0.4, "0.40 s apart")],
)
def test_clouds_stamped_by_another_clock_than_the_fixes_are_warned_of(tmp_path, shift_s, said_as):
    # A LiDAR stamped 1.5 s behind the GNSS: paired by stamps, each cloud gets another moment's
    # pose. The log's own times show it; a lag within transport latency (-0.3 s: logged 0.3 s
    # after the stamp) says nothing, but clouds stamped after they were logged (0.4 s) come
    # from a clock ahead of the recorder's, which no latency explains.
    msgs = simple_run(factory(), 12.0, cloud_stamp=lambda t: t + int(shift_s * 1e9))
    log = write_log(tmp_path / "clocks.mcap", msgs)
    run = ingest([log], tmp_path / "run")
    said = [w for w in run.summary.warnings if "header stamps are" in w]
    if said_as:
        side = "(clouds behind)" if shift_s < 0 else "(clouds ahead)"
        assert len(said) == 1 and said_as in said[0] and side in said[0], said
        assert "--time-source log" in said[0]
        again = ingest([log], tmp_path / "by-log", IngestConfig(time_source="log"))
        assert not [w for w in again.summary.warnings if "header stamps are" in w]
    else:
        assert said == [], said


def test_seconds_a_stepped_back_clock_recorded_twice_are_dropped_and_said(tmp_path):
    # At 4 s of an 8 s drive the robot's clock steps back 1.55 s: the log holds 2.45-4.0 s
    # twice, and read in time order each cloud there falls between fixes of both passes,
    # about a metre apart; no stamp goes backwards in that order and no fix leaps far.
    f = factory()
    step = 1_550_000_000
    msgs = []
    for k in range(80):
        t = T0 + k * 100_000_000
        clock = t - (step if k >= 40 else 0)
        lon = 3.94 + (t - clock) * 1e-14  # the fix where the robot really is
        msgs.append(("/gps/fix", FIX_TYPE, clock + 1_000_000, fix(f, clock, lon=lon)))
        msgs.append(("/points", CLOUD_TYPE, clock + 5_000_000, cloud(f, clock)))
    log = write_log(tmp_path / "stepped.mcap", msgs)
    run = ingest([log], tmp_path / "run")
    frames = pd.read_parquet(tmp_path / "run" / "frames.parquet")
    (said,) = [w for w in run.manifest["warnings"] if "a clock stepped back" in w]
    assert "holds about 1.5 s twice" in said or "holds about 1.6 s twice" in said, said
    twice = frames["stamp_ns"].between(T0 + 2_450_000_000, T0 + 4_000_000_000)
    assert (frames.loc[twice, "reason"] == "stamp_order").all()
    # The seconds around them go too (a window's and a pose gap's worth); the rest is kept.
    around = frames["stamp_ns"].between(T0 + 1_500_000_000, T0 + 5_000_000_000)
    assert (frames.loc[~around, "status"] == "kept").all()
    kept = frames.loc[frames["status"] == "kept", "frame"]
    clouds = pd.read_parquet(tmp_path / "run" / "clouds.parquet", columns=["frame"])
    assert set(clouds["frame"]) == set(kept)  # no points of a dropped cloud stay behind


@pytest.mark.parametrize("halved", [CLOUD_TYPE, FIX_TYPE])
def test_a_stream_at_half_its_rate_for_a_while_is_no_stepped_clock(tmp_path, halved):
    # Every other cloud (or fix) missing for the first 9 s of 12 (a recorder that fell behind):
    # the last 3 s come twice as densely as the median period, yet each is one pass, in place.
    f = factory()
    msgs = [
        m
        for k, m in enumerate(_moving_run(f, 12.0))
        if not (m[1] == halved and k // 2 < 90 and (k // 2) % 2)
    ]
    run = ingest([write_log(tmp_path / "half.mcap", msgs)], tmp_path / "run")
    assert not _warned(run, "a clock stepped back")
    assert (run.frames["status"] == "kept").all(), run.frames["reason"].value_counts()


def test_the_in_row_flag_is_matched_on_log_time_whatever_clock_stamps_the_headers(tmp_path):
    # Clouds and fixes stamped in GPS time, 18 s ahead of the recorder's clock (they agree, so
    # the run is placed by them); the flag, a std_msgs/Bool, has only the log's time.
    f = factory()
    gps = 18 * SECOND
    msgs = []
    for k in range(40):
        t = T0 + k * SECOND // 10
        msgs.append(("/gps/fix", FIX_TYPE, t + 1_000_000, fix(f, t + gps)))
        msgs.append(("/points", CLOUD_TYPE, t + 5_000_000, cloud(f, t + gps)))
        msgs.append(("/localization/in_row", "std_msgs/msg/Bool", t + 2_000_000, f.flag(k < 20)))
    run = ingest([write_log(tmp_path / "gps-time.mcap", msgs)], tmp_path / "run")
    kept = run.frames[run.frames["status"] == "kept"]
    assert len(kept) > 30 and kept["in_row_flag"].notna().all()
    first_half = (kept["stamp_ns"] - gps - T0) < 2 * SECOND - 10_000_000
    assert (kept["in_row_flag"].astype(bool) == first_half).all()


@pytest.mark.parametrize(
    ("glitched", "stamp"),
    [(CLOUD_TYPE, 1000 * SECOND), (FIX_TYPE, 1000 * SECOND), (CLOUD_TYPE, 0), (FIX_TYPE, 0)],
)
def test_one_wrong_stamp_costs_its_message_not_the_rest_of_the_run(tmp_path, glitched, stamp):
    # Message 21 of its topic stamped 1000 s ahead, or 0: every later one came "before" it.
    f = factory()
    msgs = _moving_run(f, 6.0)
    msg = next(m[3] for m in msgs if m[1] == glitched and m[2] > T0 + 2 * SECOND)
    msg.header.stamp.sec = (msg.header.stamp.sec + stamp // SECOND) if stamp else 0
    if not stamp:
        msg.header.stamp.nanosec = 0
    run = ingest([write_log(tmp_path / "glitch.mcap", msgs)], tmp_path / "run")
    dropped = run.frames[run.frames["status"] != "kept"]
    if glitched == CLOUD_TYPE:
        assert dropped["reason"].tolist() == ["stamp_order"], dropped
    else:  # the fix is skipped, and said; every cloud keeps its pose
        assert dropped.empty, dropped["reason"].value_counts()
    assert _warned(run, "1 ") and (_warned(run, "past the log's time") or _warned(run, "before"))


@pytest.mark.parametrize("glitched", [CLOUD_TYPE, FIX_TYPE])
def test_a_few_wrong_stamps_in_a_row_cost_those_messages_not_the_rest_of_the_run(
    tmp_path, glitched
):
    # Messages 21-23 of their topic stamped a year ahead, then the stamps go on as before: the
    # second leap looked like a clock that moved on, and every later message came "before" it.
    f = factory()
    msgs = _moving_run(f, 6.0)
    leapt = [m[3] for m in msgs if m[1] == glitched and m[2] > T0 + 2 * SECOND][:3]
    for msg in leapt:
        msg.header.stamp.sec += 365 * 86400
    run = ingest([write_log(tmp_path / "glitch.mcap", msgs)], tmp_path / "run")
    frames = run.frames
    dropped = frames[frames["status"] != "kept"]
    if glitched == CLOUD_TYPE:
        assert dropped["reason"].tolist() == ["stamp_order"] * 3, dropped
        year = frames["stamp_ns"] > T0 + 100 * SECOND
        assert dropped.index.equals(frames.index[year])
        assert _warned(run, "/points: 3 clouds are stamped before")
    else:  # the three fixes are skipped and said; every cloud keeps its pose
        assert dropped.empty, dropped["reason"].value_counts()
        assert _warned(run, "/gps/fix: 3 fixes are stamped before")
    assert (frames["status"] == "kept").sum() == 60 - len(dropped)


@pytest.mark.parametrize("leapt", [1, 3])
def test_wrong_fix_stamps_in_a_split_file_are_no_second_recording(tmp_path, leapt):
    # A recording split in two, the first part with one (or a few) fixes stamped 1000 s ahead:
    # the leapt stamp stood as the first file's latest fix, so the second file's fixes
    # "overlapped" it and the split recording was refused as two recordings of one time.
    f = factory()
    msgs = _moving_run(f, 6.0)
    for msg in [m[3] for m in msgs if m[1] == FIX_TYPE and m[2] > T0 + SECOND][:leapt]:
        msg.header.stamp.sec += 1000
    first = write_log(tmp_path / "part_0.mcap", [m for m in msgs if m[2] < T0 + 3 * SECOND])
    second = write_log(tmp_path / "part_1.mcap", [m for m in msgs if m[2] >= T0 + 3 * SECOND])
    run = ingest([first, second], tmp_path / "run")
    assert (run.frames["status"] == "kept").all(), run.frames["reason"].value_counts()
    assert _warned(run, f"/gps/fix: {leapt} fixes are stamped before")


def test_a_clock_that_moves_on_for_good_costs_one_message_of_each_stream(tmp_path):
    # From 3 s on every header stamp is 30 s later (the robot's clock set forward), the log's
    # time runs on: after the first message of each topic there, the stamps are followed.
    f = factory()
    msgs = []
    for k in range(60):
        t = T0 + k * SECOND // 10
        clock = t + (30 * SECOND if k >= 30 else 0)
        msgs.append(("/gps/fix", FIX_TYPE, t + 1_000_000, fix(f, clock)))
        msgs.append(("/points", CLOUD_TYPE, t + 5_000_000, cloud(f, clock)))
    run = ingest([write_log(tmp_path / "forward.mcap", msgs)], tmp_path / "run")
    assert (run.frames["reason"] == "stamp_order").sum() <= 1
    assert (run.frames["status"] == "kept").sum() >= 50


def test_headings_slower_than_the_pose_gap_allows_are_said_with_the_gap_that_works(tmp_path):
    f = factory()
    msgs = simple_run(f, 10.0)
    for k in range(10):  # a heading once a second
        t = T0 + k * SECOND
        msgs.append(("/imu/heading", IMU_TYPE, t + 2_000_000, f.imu(t, "imu", 0.0, 0.01)))
    log = write_log(tmp_path / "slow-heading.mcap", sorted(msgs, key=lambda m: m[2]))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    said = " ".join(result.output.split())
    assert "/imu/heading: headings come every 1.00 s, more than twice --max-pose-gap" in said
    assert "pass --max-pose-gap 0.60" in said, said


def test_clocks_seconds_apart_are_refused_unless_the_stamps_are_vouched_for(tmp_path):
    # A LiDAR stamped in GPS time, 18 s ahead of the GNSS's UTC: no recorder lags that long.
    msgs = simple_run(factory(), 40.0, cloud_stamp=lambda t: t + 18 * SECOND)
    log = write_log(tmp_path / "gps-time.mcap", msgs)
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1 and not (tmp_path / "run").exists(), result.output
    (line,) = _lines(result)
    assert "18.00 s apart" in line and "--time-source log" in line, line
    by_log = _cli("ingest", log, "--out", tmp_path / "by-log", "-q", "--time-source", "log")
    assert by_log.exit_code == 0 and "s apart" not in by_log.output, by_log.output
    # Vouched for: read by the stamps, warned of (no fix lies 18 s on in the log: none is kept).
    vouched = _cli("ingest", log, "--out", tmp_path / "kept", "-q", "--time-source", "header")
    assert vouched.exit_code == 3 and "18.00 s apart" in vouched.output, vouched.output


def test_fix_and_frame_options_that_cannot_hold_are_refused_and_unchecked_fixes_named(tmp_path):
    f = factory()
    msgs = _moving_run(f)
    links = [("base_link", "lidar", (0.8, 0.0, 1.2), 0.0)]
    msgs.append(("/tf_static", TF_TYPE, T0, f.tf_static(T0, links)))
    log = write_log(tmp_path / "log.mcap", sorted(msgs, key=lambda m: m[2]))
    result = _cli("ingest", log, "--out", tmp_path / "a", "--max-fix-sigma", "-0.1")
    assert result.exit_code == 2 and "--max-fix-sigma" in result.output  # outside its range
    result = _cli("ingest", log, "--out", tmp_path / "a", "--max-fix-sigma", "0")
    assert result.exit_code == 2 and "expected a finite number more than 0" in result.output
    result = _cli("ingest", log, "--out", tmp_path / "b", "--base-frame", "nope")
    assert result.exit_code == 1, result.output
    assert "--base-frame nope: no such frame in /tf_static (its frames: base_link, lidar)" in (
        result.output
    )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()

    # Fixes without a covariance pass --max-fix-sigma unchecked: said once, with the count.
    def no_covariance(k, msg):
        return f.fix(
            T0 + k * 100_000_000,
            "gps",
            msg.latitude,
            msg.longitude,
            150.0,
            status=2,
            sigma_h=None,
            sigma_v=None,
            covariance_type=0,
        )

    log = write_log(tmp_path / "nocov.mcap", _moving_run(f, edit=no_covariance))
    run = ingest([log], tmp_path / "c")
    assert _warned(
        run,
        "/gps/fix: 40 of 40 fixes carry no covariance (type unknown): --max-fix-sigma could not "
        "check them",
    ), run.manifest["warnings"]


def _two_recordings(tmp_path):
    """Two logs of the same seconds whose fixes differ: two robots, or a day's logs together."""
    f = factory()
    here = write_log(tmp_path / "a.mcap", simple_run(f, 3.0))
    moved = [
        (t, m, lt, fix(f, lt - 1_000_000, lat=49.07)) if t == "/gps/fix" else (t, m, lt, msg)
        for t, m, lt, msg in simple_run(f, 3.0, cloud_stamp=lambda s: s + 7)
    ]
    return f, here, write_log(tmp_path / "b.mcap", moved)


def test_two_recordings_of_one_time_are_refused_as_one_run(tmp_path):
    # Merged into one run the poses would jump between the two places.
    _, here, there = _two_recordings(tmp_path)
    result = _cli("ingest", here, there, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1 and not (tmp_path / "run").exists()
    (line,) = _lines(result)
    assert "a.mcap and " in line and "b.mcap both hold /gps/fix fixes around" in line, line
    assert "two recordings, not the split files of one; ingest them with --each" in line


def test_inspect_warns_of_two_recordings_that_ingest_refuses_as_one_run(tmp_path):
    # The same two logs as above, and two logs years apart: inspect shows them, but says in one
    # line each that ingest would refuse them as one run, and how to ingest them instead.
    f, here, there = _two_recordings(tmp_path)
    later = write_log(tmp_path / "c.mcap", simple_run(f, t0=T0 + 3 * YEAR))
    for other, said in (
        (there, "two recordings, not the split files of one"),
        (later, "not the split files of one recording"),
    ):
        result = _cli("inspect", here, other)
        assert result.exit_code == 0, result.output
        (line,) = [w for w in _lines(result) if w.startswith("warning:")]
        line = " ".join(line.split())
        assert said in line and "ingest would refuse them as one run" in line, line
        assert "a.mcap" in line and other.name in line and "--each" in line, line
    # Split files of one recording that overlap (the same fixes in both) are no two recordings.
    msgs = simple_run(f, 4.0)
    first = write_log(tmp_path / "p1.mcap", msgs[:50])
    second = write_log(tmp_path / "p2.mcap", msgs[40:])
    result = _cli("inspect", first, second)
    assert result.exit_code == 0 and "warning:" not in result.output, result.output


def test_inspect_expands_a_quoted_glob_as_ingest_does(tmp_path):
    f = factory()
    (tmp_path / "logs").mkdir()
    for name in ("a", "b"):
        write_log(tmp_path / "logs" / f"{name}.mcap", simple_run(f, 1.0, t0=T0))
    result = _cli("inspect", tmp_path / "logs" / "a*.mcap")
    assert result.exit_code == 0, result.output
    assert "a.mcap" in result.output and "b.mcap" not in result.output
    result = _cli("inspect", tmp_path / "logs" / "*.mcap", "--json")
    assert result.exit_code == 0, result.output
    logs = [Path(log["path"]).name for log in json.loads(result.stdout)["logs"]]
    assert logs == ["a.mcap", "b.mcap"], logs
    result = _cli("inspect", tmp_path / "logs" / "z*.mcap")
    assert result.exit_code == 1, result.output
    (line,) = _lines(result)
    assert "z*.mcap: no file matches" in line, line


def test_an_altitude_outage_longer_than_a_batch_keeps_the_known_altitudes(tmp_path):
    # 10 s of fixes without altitude in a 20 s run: no cloud falls to z = 0 (162 m down).
    f = factory()

    def outage(k, msg):
        if 50 <= k < 150:
            msg.altitude = float("nan")
        return msg

    plain = ingest([write_log(tmp_path / "p.mcap", _moving_run(f, 20.0))], tmp_path / "p")
    run = ingest(
        [write_log(tmp_path / "o.mcap", _moving_run(f, 20.0, edit=outage))], tmp_path / "o"
    )
    kept = run.frames["status"] == "kept"
    assert kept.sum() >= 190
    assert np.allclose(run.frames.loc[kept, "z"], plain.frames.loc[kept, "z"]), run.frames[
        "z"
    ].min()


def test_a_log_with_another_sensors_clouds_is_refused_as_a_split_file(tmp_path):
    # A second log, right after the first, whose clouds all come on another topic: merged, its
    # clouds would have been left out without a word.
    f = factory()
    first = write_log(tmp_path / "a.mcap", simple_run(f, 3.0))
    later = [
        ("/velodyne_points" if t == "/points" else t, m, lt + 3 * SECOND, msg)
        for t, m, lt, msg in simple_run(f, 3.0, t0=T0 + 3 * SECOND)
    ]
    second = write_log(tmp_path / "b.mcap", later)
    result = _cli("ingest", first, second, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1 and not (tmp_path / "run").exists()
    (line,) = _lines(result)
    assert "b.mcap holds no /points clouds, only /velodyne_points: another sensor's" in line
    # Named, the first log's clouds are read with the second's fixes, and a warning says so.
    named = ingest([first, second], tmp_path / "named", IngestConfig(cloud_topic="/points"))
    assert (named.frames["status"] == "kept").sum() >= 25
    assert any("only its other topics are read" in w for w in named.manifest["warnings"])


@pytest.mark.parametrize(
    ("bad", "lat", "lon"),
    [(1, 37.7749, -122.4194), (3, 49.06, 9.5)],
    ids=["a-stale-fix-from-another-continent", "three-fixes-one-zone-east"],
)
def test_first_fixes_from_elsewhere_pick_no_zone_and_place_nothing(tmp_path, bad, lat, lon):
    # A driver's stale last position before its first real solution: the zone is the median
    # of the first fixes', and the stale ones are outvoted as jumps.
    f = factory()
    plain = ingest([write_log(tmp_path / "plain.mcap", _moving_run(f))], tmp_path / "plain")

    def stale(k, msg):
        if k < bad:
            msg.latitude, msg.longitude = lat, lon
        return msg

    run = ingest([write_log(tmp_path / "stale.mcap", _moving_run(f, edit=stale))], tmp_path / "s")
    assert run.manifest["crs"] == plain.manifest["crs"]
    base = plain.frames.set_index("frame")
    placed = run.frames.set_index("frame")
    kept = placed.index[placed["status"] == "kept"]
    assert len(kept) >= 40 - bad - 2
    off = np.hypot(*(placed.loc[kept, ["x", "y"]] - base.loc[kept, ["x", "y"]]).to_numpy().T)
    assert off.max() < 0.05, off.max()
    yaw = np.angle(np.exp(1j * (placed.loc[kept, "yaw"] - base.loc[kept, "yaw"])))
    assert np.abs(yaw).max() < 1e-3
    assert any(f"/gps/fix: {bad} fixes leap more" in w for w in run.manifest["warnings"])


def test_fixes_without_a_position_are_counted(tmp_path):
    # NaN, infinite or out-of-range coordinates among good fixes: they place nothing, said.
    f = factory()

    def broken(k, msg):
        if k % 7 == 3:
            msg.latitude = float("nan")
        elif k % 7 == 5:
            msg.longitude = float("inf") if k < 20 else 540.0
        return msg

    run = ingest([write_log(tmp_path / "nan.mcap", _moving_run(f, edit=broken))], tmp_path / "r")
    assert (run.frames["status"] == "kept").sum() >= 30
    assert _warned(
        run,
        "/gps/fix: 11 fixes with a latitude or longitude that is not a number or out of range "
        "place nothing",
    ), run.manifest["warnings"]


def test_an_outage_of_fixes_without_a_position_is_no_pose_not_fix_quality(tmp_path):
    # A receiver in an outage keeps publishing: NO_FIX status, or a status and no position.
    # The clouds between are placed by nothing, whatever the quality: no_pose, as in a gap.
    f = factory()

    def outage(k, msg):
        if 12 <= k < 20:
            msg.status.status = -1 if k < 16 else msg.status.status
            msg.latitude = msg.longitude = float("nan")
        return msg

    run = ingest([write_log(tmp_path / "out.mcap", _moving_run(f, edit=outage))], tmp_path / "r")
    dropped = run.frames[run.frames["status"] == "dropped"]
    assert len(dropped) >= 6 and (dropped["reason"] == "no_pose").all(), dropped["reason"]


def test_a_recorder_clock_set_wrong_is_named_and_its_times_are_not_read(tmp_path):
    # The robot's computer booted 174 years ahead; the sensors' stamps are right.
    from agrilog.logs.inspect import inspect_logs

    years = int(174 * 365.25 * 86400) * SECOND
    ahead = [(t, m, lt + years, msg) for t, m, lt, msg in simple_run(factory(), 3.0)]
    log = write_log(tmp_path / "ahead.mcap", ahead)
    (said,) = [w for w in inspect_logs([log]).warnings if "/points" in w]
    assert "header stamps 174 years from the log times" in said, said
    assert "a recorder clock set wrong: ingest reads the header stamps" in said, said
    run = ingest([log], tmp_path / "run")
    assert (run.frames["status"] == "kept").sum() >= 25
    assert run.frames["stamp_ns"].min() == T0
    by_log = ingest([log], tmp_path / "by-log", IngestConfig(time_source="log"))
    assert any(
        "--time-source log: " in w and "the header stamps may be the right ones" in w
        for w in by_log.manifest["warnings"]
    )
    # Past what a nanosecond timestamp holds: refused in one line, not a traceback.
    beyond = [(t, m, lt + 2**63 - T0, msg) for t, m, lt, msg in simple_run(factory(), 1.0)]
    result = _cli("ingest", write_log(tmp_path / "beyond.mcap", beyond), "--out", tmp_path / "b")
    assert result.exit_code == 1 and "past 2262-04-11" in _lines(result)[0]


def test_sensor_stamps_years_ahead_of_the_recorder_are_not_said_to_lie_near_1970(tmp_path):
    # Every sensor's clock set 10 years ahead, the recorder's right: inspect told of stamps
    # "near 1970 (a sensor clock never set)", which they are not; a clock at 0 still is.
    from agrilog.logs.inspect import inspect_logs

    years = int(10 * 365.25 * 86400) * SECOND
    ahead = simple_run(factory(), 3.0, t0=T0 + years)
    ahead = [(t, m, lt - years, msg) for t, m, lt, msg in ahead]
    (said,) = [
        w for w in inspect_logs([write_log(tmp_path / "a.mcap", ahead)]).warnings if "/points" in w
    ]
    assert "header stamps 10 years from the log times" in said, said
    assert "near 1970" not in said and "stamps in 2036 (a sensor clock set wrong)" in said, said
    unset = simple_run(factory(), 3.0, t0=SECOND)
    unset = [(t, m, lt - SECOND + T0, msg) for t, m, lt, msg in unset]
    (said,) = [
        w for w in inspect_logs([write_log(tmp_path / "u.mcap", unset)]).warnings if "/points" in w
    ]
    assert "stamps near 1970 (a sensor clock never set)" in said, said


def test_sensor_stamps_days_from_the_recorder_are_said_by_ingest_too(tmp_path):
    # Every sensor's clock 400 days ahead of a recorder whose clock is right: the clouds sit
    # right against the fixes, but the run (its review's and export's clock times) is timed
    # by the wrong clock. inspect said so; ingest wrote the run without a word.
    days = 400 * 86400 * SECOND
    msgs = [(t, m, lt - days, msg) for t, m, lt, msg in simple_run(factory(), 3.0)]
    run = ingest([write_log(tmp_path / "ahead.mcap", msgs)], tmp_path / "run")
    assert (run.frames["status"] == "kept").sum() >= 25
    (said,) = [w for w in run.manifest["warnings"] if "header stamps" in w]
    assert said.startswith("/points: header stamps 400 days ahead of the log times"), said
    assert "--time-source log" in said, said
    plain = ingest([write_log(tmp_path / "plain.mcap", simple_run(factory(), 3.0))], tmp_path / "p")
    assert not [w for w in plain.manifest["warnings"] if "header stamps" in w]


def test_a_broken_mount_is_named_and_an_option_that_replaces_one_is_said(tmp_path):
    f = factory()
    msgs = _moving_run(f)
    links = [
        ("base_link", "lidar", (0.8, 0.0, 1.2), (0.0, 0.0, 0.0, 0.0)),  # no rotation at all
        ("base_link", "gps", (-0.3, 0.1, 1.5), 0.0),
    ]
    msgs.append(("/tf_static", TF_TYPE, T0, f.tf_static(T0, links)))
    log = write_log(tmp_path / "tf.mcap", sorted(msgs, key=lambda m: m[2]))
    run = ingest([log], tmp_path / "run")
    assert _warned(
        run,
        "base_link <- 'lidar' has a zero or non-finite rotation: the LiDAR is assumed",
    ), run.manifest["warnings"]
    # An antenna lever other than the log's: used, and said; one that repeats it says nothing.
    other = ingest([log], tmp_path / "o", IngestConfig(antenna_lever=(-0.3, 0.1, 1.0)))
    assert other.manifest["mounts"]["antenna"]["source"] == "options"
    said = [w for w in other.manifest["warnings"] if "--antenna-lever replaces" in w]
    assert len(said) == 1 and "base_link <- 'gps'" in said[0], other.manifest["warnings"]
    same = ingest([log], tmp_path / "s", IngestConfig(antenna_lever=(-0.3, 0.1, 1.5)))
    assert not [w for w in same.manifest["warnings"] if "replaces" in w]
    # A lever in millimetres: refused before anything is read.
    result = _cli("ingest", log, "--out", tmp_path / "mm", "--antenna-lever", "0,0,1500")
    assert (
        result.exit_code == 1
        and "--antenna-lever 0,0,1500: a lever of more than" in (_lines(result)[0])
    )
    result = _cli("ingest", log, "--out", tmp_path / "mm", "--lidar-mount", "100,0,0,0")
    assert "--lidar-mount 100,0,0,0: a lever" in _lines(result)[0]  # the value as given


def test_a_topic_recorded_with_two_types_is_named_not_read_as_one(tmp_path):
    # A String channel beside the NavSatFix one on /gps/fix: MCAP allows it, each with its schema.
    f = factory("mcap")
    msgs = simple_run(f)
    text = f._t("std_msgs/msg/String")
    extra = [("/gps/fix", "std_msgs/msg/String", lt + 1, text(data="x"))
             for t, _, lt, _ in msgs if t == "/gps/fix"]  # fmt: skip
    log = write_mcap(tmp_path / "mixed.mcap", sorted(msgs + extra, key=lambda m: m[2]))
    for named in ([], ["--fix-topic", "/gps/fix"]):
        result = _cli("ingest", log, "--out", tmp_path / "run", *named, "-q")
        assert result.exit_code == 1 and not (tmp_path / "run").exists()
        (line,) = _lines(result)
        assert "/gps/fix: recorded with 2 message types (sensor_msgs/msg/NavSatFix, " in line
        assert "std_msgs/msg/String); agrilog reads one type a topic" in line


def test_clouds_before_the_heading_topic_begins_have_no_heading_not_the_course(tmp_path):
    # The IMU starts 6 s into a run driving east; it says north. The clouds before it have no
    # heading, rather than the course over ground (east) while the others face north.
    f = factory()
    msgs = _moving_run(f, 8.0)
    for k in range(60, 80):
        t = T0 + k * SECOND // 10
        msgs.append(("/imu/heading", IMU_TYPE, t + 2_000_000, f.imu(t, "imu", 1.5708, 0.01)))
    log = write_log(tmp_path / "late_imu.mcap", sorted(msgs, key=lambda m: m[2]))
    run = ingest([log], tmp_path / "run")
    frames = run.frames
    kept = frames[frames["status"] == "kept"]
    assert len(kept) >= 15 and (abs(kept["yaw"] - 1.5708) < 0.05).all(), kept["yaw"].describe()
    early = frames[frames["stamp_ns"] < T0 + 59 * SECOND // 10]
    assert (early["reason"] == "no_heading").all(), early["reason"].value_counts()
    assert run.manifest["heading"] == {"source": "topic", "topic": "/imu/heading"}


def test_the_older_pointcloud_type_is_named_as_such(tmp_path):
    f = factory()
    old = f._t("sensor_msgs/msg/PointCloud")
    point = f._t("geometry_msgs/msg/Point32")
    msgs = [m for m in simple_run(f) if m[1] == FIX_TYPE]
    for k in range(10):
        t = T0 + k * SECOND // 10
        cloud_msg = old(
            header=f.header(t, "lidar"), points=[point(x=1.0, y=0.0, z=0.5)], channels=[]
        )
        msgs.append(("/scan_cloud", "sensor_msgs/msg/PointCloud", t + 5_000_000, cloud_msg))
    log = write_log(tmp_path / "old.mcap", sorted(msgs, key=lambda m: m[2]))
    result = _cli("ingest", log, "--out", tmp_path / "run", "-q")
    assert result.exit_code == 1
    (line,) = _lines(result)
    assert "/scan_cloud carries the older sensor_msgs/PointCloud, which agrilog does not" in line


@pytest.mark.parametrize("scale", [1.0, 2.0, 0.3])
def test_a_quaternion_of_any_length_is_its_rotation(scale):
    from agrilog.logs.messages import yaw_of_quaternion

    for yaw in (-2.5, 0.0, 1.2, 3.0):  # about z: (0, 0, sin(yaw/2), cos(yaw/2)), then scaled
        z, w = scale * np.sin(yaw / 2), scale * np.cos(yaw / 2)
        assert yaw_of_quaternion(0.0, 0.0, z, w) == pytest.approx(yaw, abs=1e-9)
    assert np.isnan(yaw_of_quaternion(0.0, 0.0, 0.0, 0.0))
    assert np.isnan(yaw_of_quaternion(0.0, 0.0, float("nan"), 1.0))


def _each_epoch_fixed_twice(path: Path, north_deg: float) -> Path:
    """30 epochs of 10 Hz: a fix, a second of the same stamp `north_deg` north, a cloud."""
    f = factory()
    msgs = []
    for k in range(30):
        t = T0 + k * SECOND // 10
        second = fix(f, t)
        second.latitude += north_deg
        msgs += [("/gps/fix", FIX_TYPE, t + 1_000_000, fix(f, t))]
        msgs += [("/gps/fix", FIX_TYPE, t + 2_000_000, second)]
        msgs += [("/points", CLOUD_TYPE, t + 5_000_000, cloud(f, t))]
    return write_log(path, msgs)


def test_fixes_with_the_stamp_of_the_one_before_at_another_position_are_skipped_and_said(tmp_path):
    # Two receivers on one topic, stamping the same epochs 5.6 m apart north-south, while the
    # robot drives east: the course read from one receiver to the other turned every cloud.
    run = ingest([_each_epoch_fixed_twice(tmp_path / "two.mcap", 5e-5)], tmp_path / "run")
    kept = run.frames[run.frames["status"] == "kept"]
    assert len(kept) == 30
    assert np.degrees(np.abs(kept["yaw"])).max() < 2, kept["yaw"].tolist()  # east, as driven
    assert _warned(
        run,
        "/gps/fix: 30 fixes carry the stamp of the fix before them at another position "
        f"(first: {T0 / 1e9:.6f} s, 5.56 m from the fix before): skipped",
    ), run.manifest["warnings"]


def test_one_fix_sent_twice_at_another_rounding_is_no_second_receiver(tmp_path):
    # A driver that publishes each epoch twice, rounded apart by a millimetre: every copy was
    # skipped with a warning of "another position, 0.00 m from the fix before".
    run = ingest([_each_epoch_fixed_twice(tmp_path / "twice.mcap", 1e-8)], tmp_path / "run")
    assert (run.frames["status"] == "kept").sum() == 30
    assert not _warned(run, "carry the stamp of the fix before them"), run.manifest["warnings"]


@pytest.mark.parametrize("rear_yaw", [np.pi, 0.0])
def test_a_cloud_topic_that_switches_to_a_frame_mounted_elsewhere_is_refused(tmp_path, rear_yaw):
    # A mux between a front LiDAR and one mounted backwards at the rear: the rear clouds were
    # placed with the front mount, turned 180 degrees and 2 m off, without a word.
    f = factory()
    msgs = simple_run(f)
    for topic, _, log_time, msg in msgs:
        if topic == "/points":
            msg.header.frame_id = "front" if log_time < T0 + 3 * SECOND // 2 else "/rear"
    rear_x = -1.0 if rear_yaw else 1.0
    mounts = [
        ("base_link", "front", (1.0, 0.0, 1.0), 0.0),
        ("base_link", "rear", (rear_x, 0.0, 1.0), rear_yaw),
    ]
    msgs.insert(0, ("/tf_static", TF_TYPE, T0 - 1, f.tf_static(T0, mounts)))
    log = write_log(tmp_path / "mux.mcap", msgs)
    result = _cli("ingest", log, "--out", tmp_path / "run")
    if not rear_yaw:  # the same mount under two names: nothing to tell apart
        assert result.exit_code == 0, result.output
        return
    assert result.exit_code == 1, result.output
    assert _lines(result) == [
        "error: /points: 15 clouds in frame 'rear' (the first stamped "
        f"{(T0 + 15 * SECOND // 10) / 1e9:.3f} s) beside those in 'front', which /tf_static "
        "mounts elsewhere on base_link: one topic's clouds are placed with one mount; record "
        "each LiDAR on its own topic, or give --lidar-mount to place them all with one"
    ]
    assert not (tmp_path / "run").exists()


def _refused_fixes(log_path: Path, edit) -> list[str]:
    """The refusal's lines for a 3 s moving run whose fixes `edit(k, msg)` changes."""
    log = write_log(log_path, _moving_run(factory(), seconds=3.0, edit=edit))
    result = _cli("ingest", log, "--out", log_path.parent / "run")
    assert result.exit_code == 1, result.output
    return _lines(result)


@pytest.mark.parametrize(
    ("lat", "lon", "said"),
    [
        (
            4903.6,
            356.4,
            "30 with a latitude beyond 90 or a longitude beyond 180 degrees (first: 4903.6, 356.4;",
        ),
        (
            49.06,
            356.4,
            "30 with a latitude beyond 90 or a longitude beyond 180 degrees (first: 49.06, 356.4;",
        ),
        (85.0, 3.94, "30 beyond latitude 84 (outside UTM)"),
    ],
    ids=["nmea-ddmm", "longitude-past-180", "polar"],
)
def test_fixes_whose_angles_are_not_degrees_on_earth_are_named_as_such(tmp_path, lat, lon, said):
    # A driver that passes NMEA's ddmm.mm through was refused as "beyond latitude 84".
    def edit(k, msg):
        msg.latitude, msg.longitude = lat, lon
        return msg

    assert _refused_fixes(tmp_path / "ddmm.mcap", edit) == [
        "error: /gps/fix: 30 NavSatFix messages but not a single fix ("
        + said
        + (" NMEA's ddmm.mm, not degrees?))" if "beyond 90" in said else ")")
    ]


def test_the_clouds_of_a_second_lidar_left_out_are_said(tmp_path):
    # A front and a rear LiDAR, the rear started a cloud later: the busier front one is read,
    # and the rear one's clouds were in no run without a word.
    f = factory()
    msgs = simple_run(f)
    rear = [("/rear/points", CLOUD_TYPE, t + 1, m) for topic, _, t, m in msgs if topic == "/points"]
    log = write_log(tmp_path / "two.mcap", sorted(msgs + rear[1:], key=lambda m: m[2]))
    run = ingest([log], tmp_path / "run")
    assert run.counts["clouds_seen"] == 30
    said = (
        "/points is read, the busiest PointCloud2 topic (30 clouds); those of /rear/points (29) "
        "are in no run: name the one to read with --cloud-topic"
    )
    assert _warned(run, said), run.manifest["warnings"]
    named = ingest([log], tmp_path / "named", IngestConfig(cloud_topic="/rear/points"))
    assert named.counts["clouds_seen"] == 29
    assert not _warned(named, "in no run")


@pytest.mark.parametrize("nan_at", [0, 4])
def test_a_covariance_with_one_variance_left_nan_is_read_by_the_other(tmp_path, nan_at):
    # East (or north) variance NaN, the other 25 m^2: a 5 m fix. The NaN east one hid the
    # north one, and the fix passed as one without a covariance, placing clouds 5 m loose.
    def loose(k, msg):
        cov = np.array(msg.position_covariance, float)
        cov[0] = cov[4] = 25.0
        cov[nan_at] = np.nan
        msg.position_covariance = cov
        return msg

    log = write_log(tmp_path / "nan.mcap", _moving_run(factory(), seconds=3.0, edit=loose))
    run = ingest([log], tmp_path / "run")
    assert (run.frames["reason"] == "fix_quality").all(), run.frames["reason"].tolist()
    assert np.allclose(run.frames["fix_sigma_m"], 5.0)
    assert not _warned(run, "carry no covariance")


@pytest.mark.parametrize("offset_ms", [20, 50])
def test_two_receivers_interleaved_on_one_topic_are_refused(tmp_path, offset_ms):
    # A second receiver 5.6 m north, stamping 20 or 50 ms after the first: every cloud
    # between the two got a pose blended from both, and the course turned near the ends.
    f = factory()
    msgs = []
    for k in range(30):
        t = T0 + k * SECOND // 10
        other = fix(f, t + offset_ms * 1_000_000)
        other.latitude += 5e-5
        msgs += [("/gps/fix", FIX_TYPE, t + 1_000_000, fix(f, t))]
        msgs += [("/gps/fix", FIX_TYPE, t + 60_000_000, other)]
        msgs += [("/points", CLOUD_TYPE, t + 70_000_000, cloud(f, t + 10_000_000))]
    log = write_log(tmp_path / "two.mcap", msgs)
    result = _cli("ingest", log, "--out", tmp_path / "run")
    assert result.exit_code == 1, result.output
    assert _lines(result) == [
        "error: /gps/fix: its fixes zigzag between two tracks a median 5.56 m apart, each fix a "
        "leap from the one before and next to the one two before (two receivers publishing on "
        "one topic?): every cloud's pose would blend the two; nothing was written"
    ]
    assert not (tmp_path / "run").exists()


def test_fixes_of_status_unknown_are_named_by_their_status(tmp_path):
    # ROS 2 Jazzy's STATUS_UNKNOWN (-2) was called "status -1 (no fix)" in the refusal.
    def unknown(k, msg):
        msg.status.status = -2 if k % 3 else -1
        return msg

    assert _refused_fixes(tmp_path / "unknown.mcap", unknown) == [
        "error: /gps/fix: 30 NavSatFix messages but not a single fix (20 with status -2 "
        "(unknown), 10 with status -1 (no fix))"
    ]


def test_a_robot_standing_still_on_the_receivers_grid_is_no_two_tracks(tmp_path):
    # Standing still, RTK fixed (2 mm), latitude on u-blox's 1e-7 degree grid (1.1 cm): each fix
    # lies one grid line away from the one before or on it, as the noise falls. In stamp order
    # they "zigzag" a centimetre, which was refused as two receivers on one topic.
    f = factory()
    rng = np.random.default_rng(2)
    msgs = []
    for k in range(40):
        t = T0 + k * SECOND // 10
        still = fix(f, t)
        still.longitude = 3.94
        still.latitude = np.round((49.06 + 0.5e-7 + rng.normal(0, 0.002) / 111_320) / 1e-7) * 1e-7
        msgs += [("/gps/fix", FIX_TYPE, t + 1_000_000, still)]
        msgs += [("/imu/heading", IMU_TYPE, t + 2_000_000, f.imu(t, "imu", 0.0, 0.01))]
        msgs += [("/points", CLOUD_TYPE, t + 5_000_000, cloud(f, t))]
    result = _cli("ingest", write_log(tmp_path / "still.mcap", msgs), "--out", tmp_path / "run")
    assert result.exit_code == 0, result.output
    assert "zigzag" not in result.output
    frames = pd.read_parquet(tmp_path / "run" / "frames.parquet")
    assert (frames["status"] == "kept").sum() >= 38, frames["reason"].value_counts()
