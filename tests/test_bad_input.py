"""Every refusal is one clear line, a non-zero exit, no traceback and no half-written run."""

import contextlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.logs.messages import CLOUD_TYPE, FIX_TYPE

from .logbuilder import T0, factory, simple_run, write_log

runner = CliRunner()


def run_cli(*args):
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def refused(tmp_path, *args, match: str):
    out = tmp_path / "run"
    result = run_cli(*args, "--out", out, "-q")
    assert result.exit_code == 1, result.output
    text = result.output.strip()
    assert "Traceback" not in text
    assert match in text, text
    assert len(text.splitlines()) <= 3  # one message (rich may wrap it)
    assert not out.exists()
    assert not list(tmp_path.glob(".run.partial-*"))
    return text


def test_missing_file(tmp_path):
    refused(
        tmp_path, "ingest", tmp_path / "nope.mcap", match="nope.mcap: no such file or directory"
    )


def test_not_a_log(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    refused(tmp_path, "ingest", path, match="not a log agrilog knows")


def test_truncated_mcap_and_salvage(tmp_path, sim_mcap):
    broken = tmp_path / "broken.mcap"
    data = sim_mcap.log.read_bytes()
    broken.write_bytes(data[: int(len(data) * 0.6)])
    refused(tmp_path, "ingest", broken, match="--salvage")
    result = run_cli("ingest", broken, "--out", tmp_path / "salvaged", "--salvage", "-q")
    assert result.exit_code == 0, result.output
    assert "salvaged" in result.output
    manifest = (tmp_path / "salvaged" / "run.json").read_text()
    assert "salvaged" in manifest


def test_unindexed_bag(tmp_path, sim_factory):
    bag = tmp_path / "unindexed.bag"
    shutil.copy(sim_factory(format="ros1", max_duration_s=2.0).log, bag)
    data = bytearray(bag.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)  # what an interrupted recording leaves
    bag.write_bytes(bytes(data))
    refused(tmp_path, "ingest", bag, match="not indexed")
    # --salvage reads MCAP: on a bag it says so, beside what to do instead.
    text = refused(tmp_path, "ingest", bag, "--salvage", match="rosbag reindex")
    assert "--salvage reads damaged MCAP only" in text


def test_a_bag_of_garbage_after_its_magic(tmp_path):
    bag = tmp_path / "garbage.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n" + bytes(4096))
    refused(tmp_path, "ingest", bag, match="a ROS 1 bag whose records do not read")


def test_empty_bag(tmp_path):
    bag = write_log(tmp_path / "empty.bag", [], fmt="ros1")
    refused(tmp_path, "ingest", bag, match="no topic of type sensor_msgs/msg/PointCloud2")


def test_log_without_fix(tmp_path):
    f = factory()
    msgs = [m for m in simple_run(f) if m[1] == CLOUD_TYPE]
    log = write_log(tmp_path / "clouds.mcap", msgs)
    refused(tmp_path, "ingest", log, match="no topic of type sensor_msgs/msg/NavSatFix")


def test_a_cloud_topic_without_a_message_is_said_to_hold_none(tmp_path):
    # The recorder declared the LiDAR's topic, but no cloud came: "no topic of that type"
    # would send the user looking for a topic that is there, with its count of 0.
    from agrilog.logs.writer import open_log_writer

    f = factory()
    log = tmp_path / "no_clouds.mcap"
    writer = open_log_writer(log, "mcap", f)
    writer.add_topic("/points", CLOUD_TYPE)
    writer.add_topic("/gps/fix", FIX_TYPE)
    for topic, msgtype, log_time, msg in simple_run(f):
        if msgtype == FIX_TYPE:
            writer.write(topic, log_time, f.serialize(msg, msgtype))
    writer.close()
    said = "/points (sensor_msgs/msg/PointCloud2) is in the log but holds no message"
    text = refused(tmp_path, "ingest", log, match=said)
    assert "no topic of type" not in text, text
    inspected = run_cli("inspect", log, "--json")
    assert inspected.exit_code == 0, inspected.output
    report = json.loads(inspected.stdout)
    assert [t["count"] for t in report["topics"] if t["topic"] == "/points"] == [0]
    (cloud,) = [c for c in report["selection"] if c["role"] == "cloud"]
    assert cloud["topic"] is None and said in cloud["reason"], cloud


def test_a_split_rosbag2_mcap_directory_missing_a_part_is_refused_not_read_in_part(tmp_path):
    # metadata.yaml lists two MCAP files, the copy holds one: the files present were read as a
    # recording cut short, half the run's clouds left out without a word.
    from agrilog.logs.writer import open_log_writer

    bag = tmp_path / "bag"
    f = factory("rosbag2")
    writer = open_log_writer(bag, "rosbag2", f, storage="mcap")
    seen = set()
    for topic, msgtype, log_time, msg in simple_run(f, 1.0):
        if topic not in seen:
            writer.add_topic(topic, msgtype)
            seen.add(topic)
        writer.write(topic, log_time, f.serialize(msg, msgtype))
    writer.close()
    (part,) = [p.name for p in bag.glob("*.mcap")]
    meta = bag / "metadata.yaml"
    listed = f"relative_file_paths:\n  - {part}\n"
    assert listed in meta.read_text()
    meta.write_text(meta.read_text().replace(listed, f"{listed}  - second_part_1.mcap\n"))
    said = f"{bag}: metadata.yaml names second_part_1.mcap, which the directory lacks"
    refused(tmp_path, "ingest", bag, match=said)
    inspected = run_cli("inspect", bag)
    assert inspected.exit_code == 1 and said in inspected.output, inspected.output


def test_a_rosbag2_metadata_yaml_that_does_not_parse_is_one_line(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("garbage: [\n")
    said = f"{bag}: its metadata.yaml is not valid YAML (line 2, column 1: expected the node"
    text = refused(tmp_path, "ingest", bag, match=said)
    assert len(text.splitlines()) == 1, text
    inspected = run_cli("inspect", bag)
    assert inspected.exit_code == 1 and said in inspected.output, inspected.output
    assert len(inspected.output.strip().splitlines()) == 1, inspected.output


@pytest.mark.parametrize(
    ("option", "value", "said"),
    [
        ("--row-length", "5", "rows must be 12 m"),
        ("--columns", "100", "the os1-16 takes 512, 1024, 2048"),
    ],
)
def test_demo_refuses_what_simulate_refuses_as_a_usage_error(tmp_path, option, value, said):
    out = tmp_path / "demo"
    for command in (("simulate", tmp_path / "sim"), ("demo", "--out", out)):
        result = run_cli(*command, option, value, "-q")
        assert result.exit_code == 2, result.output
        shown = " ".join(result.output.replace("│", " ").split())
        assert option in shown and said in shown, shown
    assert not out.exists() and not (tmp_path / "sim").exists()


def test_calibrate_names_a_run_whose_every_cloud_ingest_dropped(tmp_path):
    # RTK float throughout: ingest keeps no cloud (exit 3) but writes the run. Calibrating on
    # it said "0 normal and 0 anomalous frames", as if the field were at fault.
    from agrilog.errors import EmptyResultError
    from agrilog.model.recalibrate import calibrate_model
    from agrilog.runs.ingest import ingest

    log = write_log(tmp_path / "float.mcap", simple_run(factory(), fix_status=0))
    run = ingest([log], tmp_path / "empty-run")
    assert run.summary.counts.kept == 0
    said = f"{run.run_dir}: no kept frame to calibrate on (ingest dropped every cloud"
    with pytest.raises(EmptyResultError) as caught:
        calibrate_model(tmp_path / "model", [run.run_dir], tmp_path / "f.geojson", tmp_path / "m2")
    assert said in str(caught.value), caught.value
    assert not (tmp_path / "m2").exists()


def test_named_topic_must_exist(tmp_path):
    log = write_log(tmp_path / "ok.mcap", simple_run(factory()))
    refused(
        tmp_path,
        "ingest",
        log,
        "--cloud-topic",
        "/velodyne_points",
        match="--cloud-topic /velodyne_points",
    )
    refused(
        tmp_path,
        "ingest",
        log,
        "--cloud-topic",
        "/gps/fix",
        match="carries sensor_msgs/msg/NavSatFix",
    )


def test_cloud_sizes_that_do_not_match(tmp_path):
    f = factory()
    msgs = simple_run(f)
    for _topic, msgtype, _t, msg in msgs:
        if msgtype == CLOUD_TYPE:
            msg.width = msg.width * 2
            msg.row_step = msg.row_step * 2
    log = write_log(tmp_path / "bad_clouds.mcap", msgs)
    refused(tmp_path, "ingest", log, match="/points")


def test_fix_stream_without_a_fix(tmp_path):
    log = write_log(tmp_path / "nofix.mcap", simple_run(factory(), fix_status=-1))
    refused(tmp_path, "ingest", log, match="not a single fix")


def test_stamps_near_1970(tmp_path):
    msgs = simple_run(factory(), cloud_stamp=lambda t: t - T0 + 12 * 10**9)
    log = write_log(tmp_path / "osc.mcap", msgs)
    refused(tmp_path, "ingest", log, match="near 1970")


def test_a_log_on_simulated_time_is_named_as_such(tmp_path):
    # Header stamps and recording times both near 1970: it blamed a sensor's unset clock.
    log = write_log(tmp_path / "simtime.mcap", simple_run(factory(), t0=5 * 10**9))
    refused(tmp_path, "ingest", log, match="simulated time")


@pytest.mark.parametrize(
    ("shift_s", "said"),
    [
        (-18.0, "/points: messages were logged 18.0"),  # stamps in GPS time, 18 s behind UTC
        (0.5, "/points: header stamps lie 0.49"),
    ],
)
def test_inspect_says_which_way_stamps_are_off(tmp_path, shift_s, said):
    msgs = simple_run(factory(), cloud_stamp=lambda t: t + int(shift_s * 1e9))
    log = write_log(tmp_path / "shifted.mcap", msgs)
    result = runner.invoke(app, ["inspect", str(log)])
    # A warning, so on stderr: stdout keeps the tables a pipe reads.
    warning = next(line for line in result.stderr.splitlines() if "/points:" in line)
    assert result.exit_code == 0 and said in warning, result.stderr
    assert ("about GPS-UTC, 18 s" in warning) is (shift_s == -18.0), warning
    assert "/gps/fix:" not in result.stderr  # its stamps are 1 ms from the log time
    assert "warning:" not in result.stdout


def test_stamps_going_backwards(tmp_path):
    # The clock steps back 0.45 s: the clouds stamped before the latest are dropped and named.
    msgs = simple_run(factory(), cloud_stamp=lambda t: t if t < T0 + 10**9 else t - 45 * 10**7)
    log = write_log(tmp_path / "back.mcap", msgs)
    result = run_cli("ingest", log, "--out", tmp_path / "by_header", "-q")
    assert result.exit_code == 0 and "dropped as stamp_order" in result.stderr, result.output
    # The recording time is the way out the warning names, and it keeps them.
    result = run_cli("ingest", log, "--out", tmp_path / "by_log", "--time-source", "log", "-q")
    assert result.exit_code == 0, result.output
    assert "stamp_order" not in result.stderr


def test_output_exists_needs_force(tmp_path):
    log = write_log(tmp_path / "ok.mcap", simple_run(factory()))
    out = tmp_path / "run"
    assert run_cli("ingest", log, "--out", out, "-q").exit_code == 0
    result = run_cli("ingest", log, "--out", out, "-q")
    assert result.exit_code == 1 and "--force" in result.output
    (out / "note.txt").write_text("an earlier run's")
    result = run_cli("ingest", log, "--out", out, "--force", "-q")
    assert result.exit_code == 0, result.output
    assert (out / "run.json").exists() and not (out / "note.txt").exists()
    (tmp_path / "empty").mkdir()  # an empty folder (an interrupted command's): nothing to lose
    assert run_cli("ingest", log, "--out", tmp_path / "empty", "-q").exit_code == 0
    assert (tmp_path / "empty" / "run.json").is_file()


def test_force_never_removes_what_agrilog_did_not_write(tmp_path, sim_mcap):
    log = write_log(tmp_path / "ok.mcap", simple_run(factory()))
    mine = tmp_path / "precious"
    mine.mkdir()
    (mine / "data.txt").write_text("keep")
    field = tmp_path / "field.geojson"
    field.write_text("{}")
    # A folder of the user's, a file, and an output of another kind holding the inputs.
    sim_dir = tmp_path / "sim"
    shutil.copytree(sim_mcap.log.parent, sim_dir)
    for out, what in ((mine, "no run.json"), (field, "this is a file"), (sim_dir, "no run.json")):
        result = run_cli("ingest", sim_dir / "run.mcap", "--out", out, "--force", "-q")
        text = result.output.strip()
        assert result.exit_code == 1 and what in text and "nothing was removed" in text, text
        assert "Traceback" not in text
    assert (mine / "data.txt").read_text() == "keep" and field.read_text() == "{}"
    assert sorted(p.name for p in sim_dir.iterdir()) == sorted(
        p.name for p in sim_mcap.log.parent.iterdir()
    )
    assert run_cli("ingest", log, "--out", tmp_path / "fresh", "-q").exit_code == 0


@pytest.mark.parametrize(
    ("value", "code"),
    # 2: outside the option's declared range or choices; 1: what only the library can check
    [("--max-pose-gap=-1", 2), ("--max-pose-gap=0", 2), ("--time-source=gps", 2)],
)
def test_bad_option_values(tmp_path, value, code):
    log = write_log(tmp_path / "ok.mcap", simple_run(factory()))
    result = run_cli("ingest", log, "--out", tmp_path / "run", value, "-q")
    assert result.exit_code == code and "Traceback" not in result.output
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "args",
    [
        ("evaluate", "run", "--model", "m", "--field", "f", "--row", "r", "--smooth", "0"),
        ("fuse", "run", "--model", "m", "--field", "f", "--smooth", "0"),
        ("label", "run", "--field", "f", "--heading-gate", "0"),
        ("ingest", "x.mcap", "--max-pose-gap", "1e308"),
        ("label", "run", "--field", "f", "--headland-margin", "1e308"),
    ],
)
def test_values_outside_what_help_shows_are_usage_errors_and_logged(tmp_path, args):
    # The help's bounds are the ones enforced, before any input is read; --log-file keeps the
    # line as it keeps every other error.
    log_file = tmp_path / "agrilog.log"
    done = subprocess.run(
        [sys.executable, "-m", "agrilog", "--log-file", str(log_file), *args, "--out", "o"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith("error: Invalid value for") and args[-2] in line, line
    assert line.removeprefix("error: ") in log_file.read_text()
    assert not (tmp_path / "o").exists()


def _field_variant(tmp_path, sim, change) -> str:
    document = json.loads(sim.field.read_text())
    change(document)
    path = tmp_path / "field.geojson"
    path.write_text(json.dumps(document))
    return path


def _set(feature_index, key, value):
    def change(document):
        props = document["features"][feature_index]["properties"]
        if value is None:
            props.pop(key)
        else:
            props[key] = value

    return change


def _point(document):
    document["features"][1]["geometry"] = {"type": "Point", "coordinates": [4.0, 49.0]}


def _far(document):
    for feature in document["features"]:
        feature["geometry"]["coordinates"] = [
            [lon, lat + 0.5] for lon, lat in feature["geometry"]["coordinates"]
        ]


def _swapped_end(document):
    lon, lat = document["features"][0]["geometry"]["coordinates"][0]
    document["features"][0]["geometry"]["coordinates"][0] = [lat, lon]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d: d.update(type="GeometryCollection"), "expected a GeoJSON FeatureCollection"),
        (lambda d: d.clear(), "FeatureCollection, found an object without 'type'"),
        (_swapped_end, "is a latitude swapped with its longitude?"),
        (_point, "feature 1 (id r02) is a 'Point', expected a LineString"),
        (lambda d: d["features"][1].pop("geometry"), "feature 1 (id r02) has no geometry"),
        (_set(0, "id", None), "feature 0 has no 'id' property"),
        (_set(1, "id", "r01"), "duplicate row id(s) r01"),
        (_set(2, "role", "training"), "role 'training' is not train, val or test"),
        (_far, "no row within 1000 m of run"),
    ],
)
def test_label_refuses_bad_fields(tmp_path, field_run, change, match):
    sim, run_dir = field_run
    field = _field_variant(tmp_path, sim, change)
    text = refused(tmp_path, "label", run_dir, "--field", field, match=match)
    assert "field.geojson" in text


def test_label_refuses_other_schema_version(tmp_path, field_run):
    sim, run_dir = field_run
    other = tmp_path / "old-run"
    shutil.copytree(run_dir, other)
    manifest = json.loads((other / "run.json").read_text())
    manifest["schema_version"] = 99
    (other / "run.json").write_text(json.dumps(manifest))
    refused(tmp_path, "label", other, "--field", sim.field, match="schema_version 99 is not 1")


def test_label_explains_an_empty_result(tmp_path, field_run):
    sim, run_dir = field_run
    refused(
        tmp_path,
        "label",
        run_dir,
        "--field",
        sim.field,
        "--shift",
        "16",
        match="shorter than twice the shift",
    )


def test_label_refuses_unknown_format(tmp_path, field_run):
    sim, run_dir = field_run
    out = tmp_path / "ds"
    result = run_cli("label", run_dir, "--field", sim.field, "--format", "csv", "--out", out)
    assert result.exit_code == 2  # a usage error: click lists the values it takes
    words = " ".join(result.output.replace("│", " ").split())
    assert "'csv' is not one of 'parquet', 'npz'" in words and not out.exists()


@pytest.fixture(scope="module")
def quick_model(trained):
    return trained[1].out_dir


def test_score_refuses_other_hough_parameters(tmp_path, field_run, quick_model):
    sim, run_dir = field_run
    small = tmp_path / "ds64"
    assert (
        run_cli(
            "label", run_dir, "--field", sim.field, "--out", small, "--hough-size", "64", "-q"
        ).exit_code
        == 0
    )
    result = run_cli("score", small, "--model", quick_model, "-q")
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert "n_theta 128 != 64" in result.output and "dataset.json" in result.output


def test_train_refuses_bad_options(tmp_path, labelled):
    _, dataset = labelled
    for option, match in (("--method=knn", "'knn' is not one of"), ("--keep=first", "'first'")):
        result = run_cli("train", dataset.out_dir, option, "--out", tmp_path / "m", "-q")
        assert result.exit_code == 2 and match in result.output  # click refuses a choice
        assert not (tmp_path / "m").exists()
    text = refused(tmp_path, "train", tmp_path / "missing", match="not a dataset directory")
    assert "agrilog label" in text


def test_resume_without_interrupted_training(tmp_path, labelled):
    _, dataset = labelled
    refused(tmp_path, "train", dataset.out_dir, "--resume", match="no interrupted training")


def test_score_needs_a_run_or_dataset(tmp_path, quick_model):
    (tmp_path / "empty").mkdir()
    result = run_cli("score", tmp_path / "empty", "--model", quick_model)
    assert result.exit_code == 1 and "neither a run" in result.output
    result = run_cli("score", tmp_path / "empty", "--model", tmp_path / "nomodel")
    assert result.exit_code == 1 and "not a model directory" in result.output


def _evaluate(tmp_path, run_dir, model, field, *rows, match):
    args = ["evaluate", run_dir, "--model", model, "--field", field]
    for row in rows:
        args += ["--row", row]
    return refused(tmp_path, *args, match=match)


def test_evaluate_refuses_unknown_row(tmp_path, field_run, quick_model):
    sim, run_dir = field_run
    text = _evaluate(tmp_path, run_dir, quick_model, sim.field, "r99", match="no row 'r99'")
    assert "rows: r01, r02, r03, r04" in text


def test_evaluate_refuses_a_row_not_driven(tmp_path, field_run, quick_model):
    sim, run_dir = field_run

    def extra_row(document):
        feature = json.loads(json.dumps(document["features"][0]))
        feature["properties"].update(id="far", role="test")
        feature["geometry"]["coordinates"] = [
            [lon + 0.003, lat] for lon, lat in feature["geometry"]["coordinates"]
        ]
        document["features"].append(feature)

    field = _field_variant(tmp_path, sim, extra_row)
    text = _evaluate(tmp_path, run_dir, quick_model, field, "far", match="row far is not driven")
    assert "rows driven: r01, r02, r03, r04" in text

    def only_the_far_row(document):
        extra_row(document)
        document["features"] = document["features"][-1:]

    field = _field_variant(tmp_path, sim, only_the_far_row)
    for command, rows in (("evaluate", ["--row", "all-test"]), ("review", []), ("fuse", [])):
        args = [command, run_dir, "--model", quick_model, "--field", field, *rows]
        refused(tmp_path, *args, match="the run drives none of the rows")


def test_evaluate_refuses_a_run_cropped_too_tight(tmp_path, field_run, quick_model):
    sim, _ = field_run
    tight = tmp_path / "tight"
    result = run_cli("ingest", sim.log, "--out", tight, "--roi-range", "6", "-q")
    assert result.exit_code == 0, result.output
    _evaluate(tmp_path, tight, quick_model, sim.field, "r04", match="roi_range_m 6 keeps less")


@pytest.mark.parametrize("command", ["evaluate", "fuse", "review", "season", "calibrate"])
def test_an_unwritable_or_existing_output_is_refused_before_the_scoring(
    tmp_path, field_run, quick_model, command
):
    sim, run_dir = field_run
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("an earlier output")  # an empty folder would be no output
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "gone")
    if command == "calibrate":
        args = [command, quick_model, run_dir, "--field", sim.field]
    else:
        args = [command, run_dir, "--model", quick_model, "--field", sim.field]
        args += ["--row", "r04"] if command == "evaluate" else []
    for out, match in (
        (blocker / "report", "file is not a directory"),
        (dangling / "report", "dangling is not a directory"),
        (taken, "--force"),
    ):
        result = run_cli(*args, "--out", out, "-q")
        assert result.exit_code == 1 and "Traceback" not in result.output
        assert match in result.output, result.output
    assert [p.name for p in taken.iterdir()] == ["keep.txt"]


@contextlib.contextmanager
def _tmpfs(folder: Path, options: str):
    """A tmpfs mounted on `folder` for the block (root only: skipped where it cannot be)."""
    folder.mkdir()
    command = ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)]
    mounted = subprocess.run(command, check=False)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs ({options}) here")
    try:
        yield folder
    finally:  # lazily: an fd of the command under test may linger
        subprocess.run(["umount", "--lazy", str(folder)], check=False)


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody may write in: a read-only tmpfs as root (root ignores modes), else 0o555."""
    if os.geteuid() == 0:
        with _tmpfs(tmp_path / "read-only", "ro") as folder:
            yield folder
        return
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    yield folder
    folder.chmod(0o755)


@pytest.fixture
def full_disk(tmp_path):
    """A 512 KiB tmpfs: a disk that fills during the write (root only; skipped elsewhere)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    with _tmpfs(tmp_path / "full", "size=512k") as folder:
        yield folder


def test_a_full_disk_is_one_line_and_leaves_nothing(
    field_run, quick_model, small_dataset, full_disk
):
    sim, run_dir = field_run
    for args in (
        ("ingest", sim.log, "--out", full_disk / "run", "-q"),
        # torch's own writer fails on a full disk with a RuntimeError of its C++ internals
        ("train", small_dataset, "--out", full_disk / "model", "--quick", "--epochs", "2", "-q"),
        ("simulate", full_disk / "sim", "--rows", "2", "--columns", "512", "--duration", "3", "-q"),
        ("export", run_dir, "--model", quick_model, "--out", full_disk / "review.mcap", "-q"),
        ("export-model", quick_model, "--format", "torchscript", "--out", full_disk / "m.pt"),
    ):
        result = run_cli(*args)
        assert result.exit_code == 1 and "Traceback" not in result.output, result.output
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert len(lines) == 1 and "No space left on device" in lines[0], result.output
        output = args[args.index("--out") + 1] if "--out" in args else args[1]
        assert f"error: {output}" in lines[0] or f"error: {full_disk}:" in lines[0], lines[0]
        assert ".partial-" not in lines[0], lines[0]
        assert list(full_disk.iterdir()) == [], list(full_disk.iterdir())


def test_a_fleet_on_a_full_disk_leaves_no_empty_folders(field_run, quick_model, full_disk):
    _, run_dir = field_run
    (full_disk / "fill").write_bytes(b"\0" * (500 << 10))  # a few KiB left
    out = full_disk / "scores"
    result = run_cli("score", run_dir, "--model", quick_model, "--workers", "2", "--out", out)
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert "wrote" not in result.output and not out.exists(), result.output


def test_score_and_export_refuse_an_unwritable_out_before_the_work(
    tmp_path, field_run, quick_model, read_only_dir
):
    _, run_dir = field_run
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    for folder, why in ((blocker, "file is not a directory"), (read_only_dir, "is not writable")):
        for args, what in (
            (("score", run_dir, "--model", quick_model, "--out", folder / "s.parquet"), "file"),
            (("export-model", quick_model, "--format", "onnx", "--out", folder / "m.onnx"), "file"),
            (
                ("score", run_dir, "--model", quick_model, "--workers", "2", "--out", folder / "f"),
                "folder",
            ),
        ):
            result = run_cli(*args)
            assert result.exit_code == 1 and "Traceback" not in result.output, result.output
            assert f"cannot create the output {what} ({folder}" in result.output, result.output
            assert why in result.output


def test_model_and_score_files_are_not_written_over_what_they_are_not(
    tmp_path, field_run, quick_model
):
    _, run_dir = field_run
    field = tmp_path / "field.geojson"
    field.write_text("{}")
    result = run_cli("export-model", quick_model, "--format", "onnx", "--out", field)
    assert result.exit_code == 1 and "expected a .onnx file" in result.output
    assert field.read_text() == "{}" and not (tmp_path / "field.json").exists()
    # --force replaces an earlier output of the command, never a file of another kind.
    sidecar = tmp_path / "rows.onnx.json"  # where the scorer's sidecar would go
    sidecar.write_text('{"type": "FeatureCollection", "features": []}')
    args = ("export-model", quick_model, "--format", "onnx", "--out", tmp_path / "rows.onnx")
    result = run_cli(*args, "--force")
    assert result.exit_code == 1 and "nothing was removed" in result.output, result.output
    assert "FeatureCollection" in sidecar.read_text()
    frames = tmp_path / "run-copy" / "frames.parquet"
    shutil.copytree(run_dir, frames.parent)
    before = frames.read_bytes()
    for table, kind in ((frames, "parquet"), (tmp_path / "rows.csv", "csv")):
        if kind == "csv":
            table.write_text("id,start_lat,start_lon,end_lat,end_lon\nr1,49.06,3.94,49.07,3.94\n")
        result = run_cli("score", run_dir, "--model", quick_model, "--out", table, "--force")
        assert result.exit_code == 1 and "only a scores file" in result.output, result.output
    assert frames.read_bytes() == before and "start_lat" in (tmp_path / "rows.csv").read_text()
    scores = tmp_path / "scores.parquet"
    scores.write_text("not scores")
    args = ("score", run_dir, "--model", quick_model, "--out", scores, "-q")
    result = run_cli(*args)
    assert result.exit_code == 1 and "--force" in result.output
    assert scores.read_text() == "not scores"
    scores.unlink()
    assert run_cli(*args).exit_code == 0 and scores.read_bytes()[:4] == b"PAR1"
    assert run_cli(*args, "--force").exit_code == 0  # its own earlier output
    csv_scores = ("score", run_dir, "--model", quick_model, "--out", tmp_path / "scores.csv")
    exported = ("export-model", quick_model, "--format", "onnx", "--out", tmp_path / "m.onnx")
    for earlier in (csv_scores, exported):  # a CSV of scores, and an exported pair, the same
        assert run_cli(*earlier).exit_code == 0
        assert run_cli(*earlier, "--force").exit_code == 0


@pytest.mark.parametrize(
    "args",
    [
        ("simulate", "s", "--seed", "-1"),
        ("simulate", "s", "--duration", "0"),
        ("train", "ds", "--out", "m", "--width", "0"),
        ("train", "ds", "--out", "m", "--method", "iforest", "--trees", "0"),
        ("label", "run", "--field", "f.geojson", "--out", "l", "--seed", "-1"),
    ],
)
def test_option_values_out_of_range_are_refused_while_parsing(tmp_path, args):
    result = run_cli(*(a.replace("ds", str(tmp_path / "ds")) for a in args))
    assert result.exit_code == 2 and "Invalid value" in result.output, result.output
    assert "Traceback" not in result.output


@pytest.mark.parametrize(
    ("method", "option"),
    [("iforest", ("--epochs", "5")), ("ocsvm", ("--quick",)), ("svdd", ("--trees", "50"))],
)
def test_an_option_the_method_does_not_read_is_refused_not_ignored(tmp_path, method, option):
    result = run_cli("train", tmp_path / "ds", "--out", tmp_path / "m", "--method", method, *option)
    assert result.exit_code == 2 and option[0] in result.output, result.output
    assert f"--method {method} would ignore it" in result.output
    assert not (tmp_path / "m").exists()


def test_a_training_that_diverges_says_so(tmp_path, small_dataset, monkeypatch):
    # A rate past any option's bound (a usage error since 1e308 overflowed elsewhere) is the
    # sure way to overflow float32 in two epochs: the bound is lifted here alone.
    monkeypatch.setattr("agrilog.cli.conventions.LARGEST_QUANTITY", float("inf"))
    text = refused(
        tmp_path, "train", small_dataset, "--epochs", "2", "--lr", "1e30",
        match="training diverged in epoch",
    )  # fmt: skip
    assert "lower --lr" in text


def test_ctrl_c_inside_a_compiled_kernel_is_an_interrupt():
    # numba turns a KeyboardInterrupt raised in a kernel into a SystemError over it.
    import typer

    from agrilog.cli._common import reported_interrupts

    def kernel_interrupted():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("returned a result with an exception set") from None

    for error, code in ((kernel_interrupted, 130), (None, None)):
        with pytest.raises((typer.Exit, SystemError)) as caught, reported_interrupts():
            if error is None:
                raise SystemError("a real one")
            error()
        if code is None:
            assert isinstance(caught.value, SystemError)
        else:
            assert caught.value.exit_code == code


def test_ctrl_c_says_what_had_been_written(tmp_path, capsys):
    # A late Ctrl-C (the output is in place, the summary is printing) must not say "nothing".
    import typer

    from agrilog.cli._common import reported_interrupts
    from agrilog.manifest import atomic_output_file

    target = tmp_path / "scores.csv"
    for written in (False, True):
        with pytest.raises(typer.Exit) as caught, reported_interrupts():
            if written:
                with atomic_output_file(target) as staging:
                    staging.write_text("t,delta\n")
            raise KeyboardInterrupt
        said = capsys.readouterr().err
        assert caught.value.exit_code == 130
        assert ("nothing was written" in said) is not written, said
        assert (str(target) in said) is written, said


def test_a_run_whose_frame_table_is_not_one_is_named(tmp_path, field_run):
    sim, run_dir = field_run
    copy = tmp_path / "broken"
    shutil.copytree(run_dir, copy)
    pd.DataFrame({"t": [0.0], "score": [1.0]}).to_parquet(copy / "frames.parquet")
    text = refused(tmp_path, "label", copy, "--field", sim.field,
                   match="frames.parquet: a run's frame table lacks column(s) frame")  # fmt: skip
    assert "status" in text


def test_a_folder_without_a_log_is_refused_alike_by_inspect_and_ingest(tmp_path):
    empty = tmp_path / "empty"
    (empty / "notes").mkdir(parents=True)
    (empty / "notes" / "readme.txt").write_text("no log here")
    said = f"{empty}: directory holds no metadata.yaml, .mcap, .bag or .db3 file"
    inspected = run_cli("inspect", empty)
    assert inspected.exit_code == 1 and said in inspected.output, inspected.output
    refused(tmp_path, "ingest", empty, match=said)


def test_inspect_warns_of_clouds_ingest_would_refuse():
    corpus = Path(__file__).parent / "bad_inputs"
    result = run_cli("inspect", corpus / "wrong_point_field_type.mcap")
    assert result.exit_code == 0, result.output
    said = "/points: ingest cannot read its first cloud: field 'x' is UINT8"
    assert said in result.output.replace("\n", " "), result.output
    assert "cannot read" not in run_cli("inspect", corpus / "no_fix.mcap").output


def test_label_refuses_hough_sizes_and_regions_the_network_cannot_take(field_run, tmp_path):
    sim, run_dir = field_run
    for option, value, said in (
        ("--hough-size", "100", "100: expected 32, 64, 128, 256"),
        ("--roi-ahead", "-3", "-3: the region must be more than 0 m"),
        ("--roi-half-width", "0", "0: the region must be more than 0 m"),
    ):
        args = ("label", run_dir, "--field", sim.field, "--out", tmp_path / "d", option, value)
        result = run_cli(*args)
        assert result.exit_code == 2 and option in result.output, result.output
        assert said in " ".join(result.output.replace("│", " ").split()), result.output
    assert not (tmp_path / "d").exists()
    # A region past what ingest kept of each cloud: a model of it could score no such run.
    result = run_cli(*args[:6], "--roi-ahead", "40")
    assert result.exit_code == 1 and not (tmp_path / "d").exists(), result.output
    said = " ".join(result.output.split())
    assert "roi_range_m 30 keeps less than the --roi-ahead and --roi-half-width Hough" in said


def test_demo_force_never_deletes_a_folder_it_did_not_write(tmp_path):
    from agrilog.manifest import fresh_output_dir

    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("precious")
    result = run_cli("demo", "--out", mine, "--force", "-q")
    assert result.exit_code == 1 and "nothing was removed" in result.output, result.output
    assert (mine / "chapter1.tex").read_text() == "precious"
    empty = tmp_path / "empty"
    empty.mkdir()  # an empty folder is no output: taken without --force
    assert fresh_output_dir(empty, manifest="demo.json") == empty
    assert [p.name for p in empty.iterdir()] == ["demo.json"]
    (empty / "run-narrow").mkdir()  # a stage of it, then --force: an earlier demo is replaced
    fresh_output_dir(empty, force=True, manifest="demo.json")
    assert [p.name for p in empty.iterdir()] == ["demo.json"]


def test_calibrate_refuses_to_write_over_the_model_it_calibrates(field_run, quick_model):
    sim, run_dir = field_run
    weights = (Path(quick_model) / "weights.safetensors").read_bytes()
    args = ("calibrate", quick_model, run_dir, "--field", sim.field, "--out", quick_model)
    for force in ((), ("--force",)):  # the same line with or without --force: no hint at it
        result = run_cli(*args, *force, "-q")
        assert result.exit_code == 1 and "is the model being calibrated" in result.output
        assert "--force" not in result.output
    assert (Path(quick_model) / "weights.safetensors").read_bytes() == weights


def test_a_simulation_without_a_cloud_exits_3(tmp_path):
    args = ("simulate", tmp_path / "sim", "--duration", "0.1", "--rows", "2", "--columns", "512")
    for extra in ((), ("--json",)):
        result = run_cli(*args, "--force", "-q", *extra)
        assert result.exit_code == 3 and "no cloud in 0.1 s" in result.output, result.output


def test_ctrl_c_under_a_librarys_own_error_is_an_interrupt(capsys):
    # torch.onnx.export interrupted while it imports torch._dynamo: its except clause fails on
    # the half-imported module and the exporter wraps that failure, the interrupt beneath.
    import typer

    from agrilog.cli._common import reported_interrupts

    def exporter_interrupted():
        try:
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt:
                raise AttributeError("module 'torch._dynamo' has no attribute 'exc'") from None
        except AttributeError as err:
            raise RuntimeError("Failed to export the model with torch.export.") from err

    with pytest.raises(typer.Exit) as caught, reported_interrupts():
        exporter_interrupted()
    assert caught.value.exit_code == 130
    assert capsys.readouterr().err.strip() == "interrupted: nothing was written"
    with pytest.raises(ValueError), reported_interrupts():
        raise ValueError("a real one")
    # A command that said its own line for the interrupt (train's --resume) exits with it alone.
    with pytest.raises(typer.Exit) as caught, reported_interrupts():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise typer.Exit(code=130) from None
    assert caught.value.exit_code == 130 and capsys.readouterr().err == ""


def test_a_heading_topic_with_heading_from_track_is_refused_not_ignored(tmp_path):
    args = ["--heading-from-track", "--heading-topic", "/imu"]
    result = run_cli("ingest", tmp_path / "run.mcap", "--out", tmp_path / "run", *args)
    assert result.exit_code == 2 and "--heading-topic /imu would be ignored" in result.output
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("table", ["clouds.parquet", "frames.parquet"])
def test_a_run_missing_a_table_says_it_is_missing(tmp_path, field_run, quick_model, table):
    # A run copied without clouds.parquet was 'unreadable ([Errno 2] Failed to open local
    # file ...)', Arrow's words.
    _, run_dir = field_run
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    (copy / table).unlink()
    result = run_cli("score", copy, "--model", quick_model, "--out", tmp_path / "s.parquet")
    assert result.exit_code == 1 and "Traceback" not in result.output
    said = " ".join(result.output.split())
    assert f"{copy / table}: missing from the run directory (copied in part?)" in said, said
