"""`agrilog export`: the review MCAP read back with the mcap reader, and its timeline."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.model.score import score_run
from agrilog.model.store import load_model
from agrilog.runs.run import load_run

runner = CliRunner()


@pytest.fixture(scope="module")
def exported(field_run, trained, tmp_path_factory):
    """One `agrilog export` of the four-row run, and the library's scores of the same run:
    (export arguments, review.mcap, scored frames in time order, run).

    The row ends are shifted 1 m inwards instead of the model's 5 m: the rows' core then
    reaches where the confidence falls at the row ends, so the export has events to check.
    """
    sim, run_dir = field_run
    _, model = trained
    out = tmp_path_factory.mktemp("export") / "review.mcap"
    args = ["export", str(run_dir), "--model", str(model.out_dir), "--out", str(out)]
    shift = ["--shift", "1", "--allow-label-mismatch"]
    result = runner.invoke(app, [*args, "--field", str(sim.field), *shift, "-q"])
    assert result.exit_code == 0, result.output
    run = load_run(run_dir)
    scored = score_run(run, load_model(model.out_dir)).sort_values("stamp_ns")
    return args, out, scored, run


def test_export_writes_channels_foxglove_reads(exported):
    args, out, scored, _ = exported
    messages, schemas, _ = read_review(out)
    assert schemas["/agrilog/points"] == "sensor_msgs/msg/PointCloud2"
    assert schemas["/agrilog/delta"] == "std_msgs/msg/Float64"
    n = len(scored)
    for topic in ("/tf", "/agrilog/points", "/agrilog/pose", "/agrilog/delta", "/agrilog/label"):
        assert len(messages[topic]) == n, topic
    delta = np.array([m.data for _, m in messages["/agrilog/delta"]])
    np.testing.assert_allclose(delta, scored["delta"].to_numpy())
    assert delta.std() > 0
    assert [t for t, _ in messages["/agrilog/delta"]] == scored["stamp_ns"].tolist()
    labels = {m.data for _, m in messages["/agrilog/label"]}
    assert labels == {"normal", "transition", "anomalous"}
    first = messages["/agrilog/points"][0][1]
    assert first.header.frame_id == "lidar" and first.width > 100
    tf = messages["/tf"][5][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "base_link")
    timeline = pd.read_parquet(out.with_suffix(".parquet"))
    assert list(timeline.columns[:2]) == ["t", "stamp_ns"]
    clock = ["time_utc", "time_iso"]
    assert list(timeline.columns[-2:]) == clock
    assert all(np.issubdtype(d, np.number) for d in timeline.drop(columns=clock).dtypes)
    np.testing.assert_allclose(timeline["delta"], scored["delta"].to_numpy())
    # A second export refuses to overwrite without --force, and writes nothing half-done.
    again = runner.invoke(app, args)
    assert again.exit_code == 1 and "exists" in again.output


def read_review(path):
    """Every decoded message per topic, the schema of each topic, and the metadata records."""
    messages: dict[str, list] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for _, channel, message, decoded in reader.iter_decoded_messages():
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    return messages, schemas, metadata


def test_export_names_its_scoring_and_takes_the_paper_rule(exported, trained, tmp_path):
    args, out, scored, run = exported
    _, model = trained
    (default,) = [data for name, data in read_review(out)[2] if name == "agrilog.scoring"]
    assert default["rule"] == "steady" and len(default["model_sha256"]) == 64
    paper_out = tmp_path / "paper.mcap"
    result = runner.invoke(app, [*args[:-1], str(paper_out), "--rule", "paper", "-q"])
    assert result.exit_code == 0, result.output
    messages, _, metadata = read_review(paper_out)
    (scoring,) = [data for name, data in metadata if name == "agrilog.scoring"]
    assert scoring["rule"] == "paper"
    delta = np.array([m.data for _, m in messages["/agrilog/delta"]])
    paper = score_run(run, load_model(model.out_dir), rule="paper").sort_values("stamp_ns")
    np.testing.assert_allclose(delta, paper["delta"].to_numpy())
    assert not np.allclose(delta, scored["delta"].to_numpy())


def test_export_gives_foxglove_a_map_track_rows_and_events(exported, field_run):
    from pyproj import Transformer

    from agrilog.evaluation.opening import every_pass
    from agrilog.evaluation.passes import CORE
    from agrilog.geo.field import load_field

    sim, _ = field_run
    _, out, scored, run = exported
    messages, schemas, metadata = read_review(out)

    # The map panel's track: NavSatFix in WGS84, at every frame, where the run's poses are.
    assert schemas["/agrilog/fix"] == "sensor_msgs/msg/NavSatFix"
    fixes = messages["/agrilog/fix"]
    assert [t for t, _ in fixes] == scored["stamp_ns"].tolist()
    to_run = Transformer.from_crs(4326, run.projection.epsg, always_xy=True)
    x, y = to_run.transform([m.longitude for _, m in fixes], [m.latitude for _, m in fixes])
    np.testing.assert_allclose(x, scored["x"], atol=1e-3)
    np.testing.assert_allclose(y, scored["y"], atol=1e-3)
    assert {m.status.status for _, m in fixes} <= {-1, 0, 1, 2}

    # The CRS and the origin of the map frame, as metadata.
    (frame,) = [data for name, data in metadata if name == "agrilog.map"]
    assert frame["crs"] == f"EPSG:{run.projection.epsg}" and frame["frame_id"] == "map"
    origin = np.array([float(frame["origin_x"]), float(frame["origin_y"])])
    np.testing.assert_allclose(origin, scored[["x", "y"]].iloc[0], atol=1e-6)
    pose = messages["/agrilog/pose"][10][1].pose.position
    np.testing.assert_allclose([pose.x, pose.y], scored[["x", "y"]].iloc[10] - origin, atol=1e-6)

    # The rows in the 3D panel: one line strip per row of the field, in map.
    assert schemas["/agrilog/rows"] == "visualization_msgs/msg/MarkerArray"
    (rows,) = [m for _, m in messages["/agrilog/rows"]]
    strips = [m for m in rows.markers if m.type == 4]  # LINE_STRIP
    field = load_field(sim.field, run.projection)
    assert sorted(m.text for m in strips) == sorted(r.row_id for r in field.rows)
    for marker in strips:
        line = np.asarray(field.row(marker.text).line.coords)
        assert marker.header.frame_id == "map"
        drawn = np.array([[p.x, p.y] for p in marker.points])
        np.testing.assert_allclose(drawn, line - origin, atol=1e-6)

    # Events: as many metadata records as /agrilog/events messages, each a low-delta stretch
    # of a row's in-row core, the core `agrilog review` finds its events in (base_link more
    # than the shift, 1 m here, from both ends), whatever position the model's labels took.
    events = [data for name, data in metadata if name == "agrilog.event"]
    assert len(events) == len(messages.get("/agrilog/events", []))
    stamps = scored["stamp_ns"].to_numpy()
    core = {
        f
        for p in every_pass(scored, field, shift=1.0)
        for f in p.frames["frame"][p.frames["zone"] == CORE]
    }
    assert events
    for event in events:
        inside = (stamps >= int(event["start_ns"])) & (stamps < int(event["end_ns"]))
        assert inside.any() and (scored["delta"].to_numpy()[inside] < 0.5).all()
        assert set(scored["frame"].to_numpy()[inside]) <= core
        assert float(event["duration_s"]) >= 0.5
        assert pd.Timestamp(event["start_utc"]) == pd.Timestamp(int(event["start_ns"]), tz="UTC")

    # ...written among the frames at their time: read in file order, the log never steps back
    # (the events went first, and the first chunk spanned the whole run)
    with out.open("rb") as stream:
        in_file_order = [
            m.log_time for _, _, m in make_reader(stream).iter_messages(log_time_order=False)
        ]
    assert in_file_order == sorted(in_file_order)

    # PlotJuggler's clock time: a UTC timestamp column, and ISO-8601 text beside it.
    timeline = pd.read_parquet(out.with_suffix(".parquet"))
    assert str(timeline["time_utc"].dtype) == "datetime64[ns, UTC]"
    assert (timeline["time_utc"] == pd.to_datetime(timeline["stamp_ns"], utc=True)).all()
    assert (pd.to_datetime(timeline["time_iso"]) == timeline["time_utc"]).all()
    assert timeline["time_iso"].iloc[0].endswith("Z")


def test_low_delta_episodes_on_a_hand_made_series():
    from agrilog.review.review_log import low_delta_episodes

    stamps = np.arange(100) * 100_000_000  # 10 s at 10 Hz
    delta = np.ones(100)
    delta[10:20] = 0.2  # 1 s low, in the row: an event
    delta[30:33] = 0.1  # 0.3 s: too short
    delta[50:70] = 0.3  # 2 s low, but only 50-60 in the row
    delta[90:] = 0.4  # low to the end
    in_row = np.ones(100, bool)
    in_row[60:80] = False
    episodes = low_delta_episodes(stamps, delta, in_row, min_s=0.5)
    assert [(e.start_ns, e.end_ns) for e in episodes] == [
        (stamps[10], stamps[20]),
        (stamps[50], stamps[60]),
        (stamps[90], stamps[99]),
    ]
    assert [e.min_delta for e in episodes] == [0.2, 0.3, 0.4]
    assert [e.first_frame for e in episodes] == [10, 50, 90]


def test_export_refuses_an_out_that_is_not_mcap(field_run, small_trained, tmp_path):
    _, run_dir = field_run
    out = tmp_path / "review.txt"
    args = ["export", str(run_dir), "--model", str(small_trained[1].out_dir), "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 1
    assert result.output.strip() == f"error: --out {out}: expected an .mcap file name"
    assert list(tmp_path.iterdir()) == []


def test_export_force_replaces_only_an_earlier_export(field_run, small_trained, tmp_path):
    # --force once replaced the run's frames.parquet (the timeline beside frames.mcap) and the
    # simulated log itself; now it replaces an earlier export's pair and nothing else.
    import shutil

    sim, run_dir = field_run
    run_copy = tmp_path / "run"
    shutil.copytree(run_dir, run_copy)
    log_copy = tmp_path / "run.mcap"
    shutil.copy(sim.log, log_copy)
    model = str(small_trained[1].out_dir)

    def export(out, *extra):
        args = ["export", str(run_dir), "--model", model, "--out", str(out), "-q", *extra]
        return runner.invoke(app, args)

    frames = (run_copy / "frames.parquet").read_bytes()
    result = export(run_copy / "frames.mcap", "--force")
    assert result.exit_code == 1 and "nothing was removed" in result.output, result.output
    assert (run_copy / "frames.parquet").read_bytes() == frames
    assert not (run_copy / "frames.mcap").exists()
    log = log_copy.read_bytes()
    result = export(log_copy, "--force")
    assert result.exit_code == 1 and "nothing was removed" in result.output, result.output
    assert log_copy.read_bytes() == log
    review = tmp_path / "review.mcap"
    assert export(review).exit_code == 0
    assert export(review).exit_code == 1  # an earlier export needs --force, as every output
    assert export(review, "--force").exit_code == 0, "an earlier export is replaced"


def test_export_and_review_give_one_event_list_time_without_clouds_included(
    field_run, trained, tmp_path
):
    # A 3 s outage inside a row's core: review's event ("clouds dropped") was missing from the
    # export, which looked for low delta alone.
    import json
    import shutil

    from agrilog.runs.run import drop_clouds

    sim, run_dir = field_run
    _, model = trained
    run = tmp_path / "outage"
    shutil.copytree(run_dir, run)
    frames = pd.read_parquet(run / "frames.parquet")
    in_row = frames.index[(frames["status"] == "kept") & frames["in_row_flag"].fillna(False)]
    first_row = in_row[: int(np.argmax(np.diff(in_row) > 1))]  # the first stay in a row
    middle = first_row[len(first_row) // 2 - 15 : len(first_row) // 2 + 15]  # its core
    frames.loc[middle, ["status", "reason"]] = ["dropped", "no_pose"]
    frames.to_parquet(run / "frames.parquet", index=False)
    drop_clouds(run / "clouds.parquet", set(frames.loc[middle, "frame"]))  # as ingest keeps it
    manifest = json.loads((run / "run.json").read_text())
    manifest["counts"]["kept"] -= len(middle)
    manifest["counts"]["dropped"]["no_pose"] += len(middle)
    (run / "run.json").write_text(json.dumps(manifest))
    common = [str(run), "--model", str(model.out_dir), "--field", str(sim.field), "-q"]
    assert runner.invoke(app, ["review", *common, "--out", str(tmp_path / "rv")]).exit_code == 0
    out = tmp_path / "review.mcap"
    assert runner.invoke(app, ["export", *common, "--out", str(out)]).exit_code == 0
    reviewed = pd.read_parquet(tmp_path / "rv" / "events.parquet")
    gap = int(frames.loc[middle, "stamp_ns"].min())
    outage = reviewed[(reviewed["start_ns"] <= gap) & (reviewed["end_ns"] > gap)]
    assert len(outage) == 1
    # Its place spans the metres driven unseen, from the frame before to the one after.
    before, after = frames.loc[middle[0] - 1], frames.loc[middle[-1] + 1]
    driven = float(np.hypot(after["x"] - before["x"], after["y"] - before["y"]))
    spanned = abs(outage["along_end_m"].iloc[0] - outage["along_start_m"].iloc[0])
    assert spanned >= 0.9 * driven > 1.0
    _, _, metadata = read_review(out)
    exported = {
        (int(m["start_ns"]), int(m["end_ns"])) for name, m in metadata if name == "agrilog.event"
    }
    assert exported == set(zip(reviewed["start_ns"], reviewed["end_ns"], strict=True))


def test_export_without_a_field_warns_its_events_are_not_reviews(
    field_run, small_trained, tmp_path
):
    # Without --field the row ends are unknown: every low stretch became an event, row-end
    # drops included (6 against review's 1), and the --json said "warnings": [].
    import json

    _, run_dir = field_run
    args = ["export", str(run_dir), "--model", str(small_trained[1].out_dir)]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "a.mcap"), "--json"])
    assert result.exit_code == 0, result.output
    (warning,) = [w for w in json.loads(result.stdout)["warnings"] if "--field" in w]
    assert "row ends" in warning and "review" in warning
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "b.mcap")])
    assert result.exit_code == 0, result.output
    assert "without --field" in " ".join(result.output.split())


def test_an_event_without_any_cloud_says_so_not_min_nan():
    from agrilog.review.review_log import Episode, event_text

    start = 1_781_510_499_349_850_858
    silent = Episode(start, start + 3_900_000_000, float("nan"), 0, 0)
    assert event_text(1, silent) == (
        "event 1: no cloud for 3.9 s (no tracking) from 2026-06-15T08:01:39.349850858Z"
    )
    low = Episode(start, start + 700_000_000, 0.397, 3, 7)
    assert event_text(2, low) == (
        "event 2: delta < 0.5 for 0.7 s (min 0.40) from 2026-06-15T08:01:39.349850858Z"
    )


def test_export_refuses_a_field_the_run_never_drives(field_run, small_trained, tmp_path):
    # A field surveyed 300 m off was exported without a word: every frame labelled off the
    # rows and no event, where evaluate, review and fuse refuse it.
    import json

    sim, run_dir = field_run
    field = json.loads(sim.field.read_text())
    for feature in field["features"]:
        coords = feature["geometry"]["coordinates"]
        feature["geometry"]["coordinates"] = [[c[0], c[1] + 300 / 111_320] for c in coords]
    off = tmp_path / "off.geojson"
    off.write_text(json.dumps(field))
    out = tmp_path / "out" / "review.mcap"
    out.parent.mkdir()
    args = ["export", str(run_dir), "-m", str(small_trained[1].out_dir), "-f", str(off)]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 1, result.output
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("error: ") and f"drives none of the rows of {off}" in line
    # how far off, and what to check: the track comes within about the 300 m it was moved
    import re

    (near,) = re.findall(r"the track comes within (\d+) m of them\): is it this run's field", line)
    assert 200 < int(near) <= 300
    assert list(out.parent.iterdir()) == []
