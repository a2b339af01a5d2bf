"""`agrilog review` on a small simulated run: numbers follow from the files, the page in Chromium."""

import html
import json
import re
import shutil
import subprocess
from itertools import pairwise

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.errors import ConfigError
from agrilog.evaluation.passes import CORE
from agrilog.manifest import validate
from agrilog.review.events import CONFIDENT
from agrilog.review.review import review_runs
from agrilog.review.timeline import iso_utc

runner = CliRunner()
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)


@pytest.fixture(scope="module")
def reviewed(trained, field_run, tmp_path_factory):
    _, model = trained
    sim, run_dir = field_run
    out = tmp_path_factory.mktemp("rev") / "review"
    # The paper's rule, a short minimum and a core reaching 3 m from the row ends, so that the
    # quick model's dips near the row ends make events to check (the default steady rule does
    # not dip there, and at the model's own 5 m the core holds none).
    result = review_runs(
        [run_dir],
        [model.out_dir],
        sim.field,
        out,
        min_event_s=0.1,
        formats=["parquet", "csv"],
        rule="paper",
        shift=3.0,
        allow_label_mismatch=True,
    )
    return result, sim, run_dir


def test_report_is_valid_and_covers_every_row(reviewed):
    result, sim, _ = reviewed
    report = json.loads((result.out_dir / "report.json").read_text())
    validate(report, "review", where="report.json")
    assert report == json.loads(json.dumps(result.report))
    assert [r["row"] for r in report["rows"]] == ["r01", "r02", "r03", "r04"]
    assert all(r["passes"] >= 1 and r["metres_driven"] > 20 for r in report["rows"])
    assert sum(r["passes"] for r in report["rows"]) == len(report["coverage"])
    assert [r["role"] for r in report["rows"]] == ["train", "train", "val", "test"]
    run = report["runs"][0]
    assert run["duration_s"] == pytest.approx((run["end_ns"] - run["start_ns"]) / 1e9)
    assert run["logs"] == [str(sim.log)]


def test_events_follow_from_the_per_frame_timeline(reviewed):
    result, _, _ = reviewed
    report = result.report
    frames = pd.read_parquet(result.out_dir / "review.parquet")
    events = pd.read_parquet(result.out_dir / "events.parquet")
    assert len(report["events"]) == len(events) >= 1
    assert events["number"].tolist() == list(range(1, len(events) + 1))
    assert events["start_ns"].is_monotonic_increasing
    for e in report["events"]:
        assert e["duration_s"] >= 0.1 - 1e-9
        inside = frames[(frames["stamp_ns"] >= e["start_ns"]) & (frames["stamp_ns"] < e["end_ns"])]
        core = inside[inside["zone"] == CORE]
        assert (core["row"] == e["row"]).all()
        assert (core["pass_index"] == e["pass_index"]).all()  # the tables join on it
        assert (core["delta"] < CONFIDENT).all()  # every scored frame of an event is low
        if e["min_delta"] is not None:
            assert e["min_delta"] == pytest.approx(core["delta"].min())
            assert e["peak_score"] == pytest.approx(core["score"].max())
        # The frame just after an event is confident or outside the core.
        after = frames[frames["stamp_ns"] >= e["end_ns"]].head(1)
        assert (
            after.empty or (after["delta"].iloc[0] >= CONFIDENT) or (after["zone"].iloc[0] != CORE)
        )
        assert e["start_utc"] == iso_utc(e["start_ns"])
    per_row = events.groupby("row").size()
    for r in report["rows"]:
        assert r["events"] == per_row.get(r["row"], 0)


def test_confident_time_recomputed_from_review_parquet(reviewed):
    result, _, _ = reviewed
    frames = pd.read_parquet(result.out_dir / "review.parquet")
    for c in result.report["coverage"]:
        part = frames[(frames["row"] == c["row"]) & (frames["pass_index"] == c["pass"] - 1)]
        t = part["run_s"].to_numpy()
        dt = np.diff(t, append=t[-1] + np.median(np.diff(t)))
        core = (part["zone"] == CORE).to_numpy()
        assert c["core_s"] == pytest.approx(dt[core].sum(), abs=0.2)
        confident = core & (part["delta"] >= CONFIDENT).to_numpy()
        assert c["confident_s"] == pytest.approx(dt[confident].sum(), abs=0.2)


def test_tables_csv_and_gis_files(reviewed):
    result, _, _ = reviewed
    out = result.out_dir
    frames = pd.read_parquet(out / "review.parquet")
    assert frames["utc"].tolist()[:3] == [iso_utc(s) for s in frames["stamp_ns"].head(3)]
    assert {"stamp_ns", "utc", "delta", "score", "row", "along_m", "lat", "lon"} <= set(frames)
    assert len(pd.read_csv(out / "review.csv")) == len(frames)
    assert pd.read_csv(out / "events.csv")["start_ns"].tolist() == [
        e["start_ns"] for e in result.report["events"]
    ]
    track = json.loads((out / "track.geojson").read_text())
    points = np.concatenate([f["geometry"]["coordinates"] for f in track["features"]])
    assert np.allclose(points.min(axis=0), frames[["lon", "lat"]].min().to_numpy(), atol=1e-9)
    assert {f["properties"]["delta_band"] for f in track["features"]} >= {0.0, 0.9}
    events = json.loads((out / "events.geojson").read_text())
    assert [f["properties"]["number"] for f in events["features"]] == [
        e["number"] for e in result.report["events"]
    ]


def _embedded(html_text):
    match = re.search(
        r'<script type="application/json" id="report-data">(.*?)</script>', html_text, re.S
    )
    return match.group(1)


def test_embedded_json_equals_report_json(reviewed):
    result, _, _ = reviewed
    text = (result.out_dir / "report.html").read_text()
    assert json.loads(_embedded(text)) == json.loads((result.out_dir / "report.json").read_text())
    assert not re.search(r"(src|href)=['\"]https?:", text)  # self-contained: nothing fetched
    for anchor in ("id='rows'", "id='events'", 'id="map"', "How to read this"):
        assert anchor in text


def _chromium(args, tmp_path):
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    return subprocess.run(
        [CHROMIUM, *flags, *args], check=True, capture_output=True, text=True, timeout=120
    )


@needs_chromium
def test_the_browser_parses_the_embedded_data(reviewed, tmp_path):
    result, _, _ = reviewed
    page = tmp_path / "probe.html"
    probe = (
        "<pre id='parsed'></pre><script>document.getElementById('parsed').textContent = "
        "JSON.stringify(JSON.parse(document.getElementById('report-data').textContent));</script>"
    )
    page.write_text(
        (result.out_dir / "report.html").read_text().replace("</body>", probe + "</body>")
    )
    dom = _chromium(["--dump-dom", page.as_uri()], tmp_path).stdout
    parsed = re.search(r"<pre id=\"parsed\">(.*?)</pre>", dom, re.S).group(1)
    browser = json.loads(html.unescape(parsed))
    report = json.loads((result.out_dir / "report.json").read_text())
    assert _same(browser, report)
    # JavaScript numbers are doubles: nanosecond stamps come back rounded, hence the ISO strings.
    assert browser["runs"][0]["start_utc"] == report["runs"][0]["start_utc"]


def _same(a, b):
    """Equal, except integers past 2^53, which JavaScript holds to a double's precision."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(b, int) and not isinstance(b, bool) and abs(b) > 2**53:
        return isinstance(a, int | float) and float(a) == float(b)
    return a == b


@needs_chromium
def test_the_page_shows_map_table_and_events(reviewed, tmp_path):
    result, _, _ = reviewed
    shot = tmp_path / "shot.png"
    _chromium(
        [
            "--window-size=1200,3000",
            "--hide-scrollbars",
            f"--screenshot={shot}",
            (result.out_dir / "report.html").as_uri(),
        ],
        tmp_path,
    )
    image = matplotlib.image.imread(shot)[..., :3]
    assert image.shape[:2] == (3000, 1200)
    assert (image.mean(axis=2) < 0.9).mean() > 0.05  # drawn, not an empty page
    # cividis' yellow (the map's trusted frames) and the events' red are on the screen.
    yellow = ((image[..., 0] > 0.85) & (image[..., 1] > 0.8) & (image[..., 2] < 0.4)).sum()
    assert yellow > 200
    dom = _chromium(["--dump-dom", (result.out_dir / "report.html").as_uri()], tmp_path).stdout
    for element in ('<table id="rows"', '<table id="events"', '<figure id="map"'):
        assert element in dom
    assert dom.count('alt="Hough image of event') == len(result.events)


def test_two_models_share_one_timeline(trained, field_run, tmp_path):
    _, model = trained
    sim, run_dir = field_run
    # the same model twice by one path is refused; a copy (of the same name) is a choice
    copy = tmp_path / "copy" / model.out_dir.name
    shutil.copytree(model.out_dir, copy)
    with pytest.raises(ConfigError, match="the same model twice"):
        review_runs([run_dir], [model.out_dir, model.out_dir], sim.field, tmp_path / "twice")
    result = review_runs([run_dir], [model.out_dir, copy], sim.field, tmp_path / "r")
    assert result.report["disagreements"] == [] and result.report["agreement_share"] == 1.0
    frames = pd.read_parquet(tmp_path / "r" / "review.parquet")
    assert np.array_equal(frames["delta"], frames["delta_2"])
    assert [m["name"] for m in result.report["models"]] == ["svdd (1)", "svdd (2)"]
    driven = [r for r in result.report["rows"] if r["confident_share"] is not None]
    assert driven and all(
        r["confident_share_by_model"] == [r["confident_share"]] * 2 for r in driven
    )


def test_a_field_elsewhere_is_refused_in_one_line(trained, field_run, tmp_path):
    _, model = trained
    _, run_dir = field_run
    far = tmp_path / "far.csv"
    far.write_text(
        "id,start_lat,start_lon,end_lat,end_lon\na,49.2,3.9,49.2003,3.9\nb,49.2,3.90002,49.2003,3.90002\n"
    )
    out = tmp_path / "r"
    result = runner.invoke(
        app,
        [
            "review",
            str(run_dir),
            "--model",
            str(model.out_dir),
            "--field",
            str(far),
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 1
    assert "far.csv" in result.output and "no row within" in result.output
    assert "Traceback" not in result.output
    assert not out.exists()


def test_rows_that_got_worse():
    from agrilog.review.season import worse_rows

    shares = pd.DataFrame(
        {"d1": [0.9, 0.9, 0.5], "d2": [0.95, 0.9, np.nan], "d3": [0.7, 0.85, 0.4]},
        index=["a", "b", "c"],
    )
    worse = worse_rows(shares)
    assert [w["row"] for w in worse] == ["a"]  # b fell 5 points, c 10 (not more than 10)
    assert worse[0]["before"] == pytest.approx(0.925) and worse[0]["run"] == "d3"


def test_season_is_the_same_on_one_process_or_two(small_trained, field_run, tmp_path):
    from agrilog.review.season import season

    _, model = small_trained
    sim, run_dir = field_run
    second = tmp_path / "runs" / "second"
    shutil.copytree(run_dir, second)
    inputs = [run_dir, second]
    serial = season(inputs, model.out_dir, sim.field, tmp_path / "s1")
    parallel = season(inputs, model.out_dir, sim.field, tmp_path / "s2", workers=2)
    for key in ("runs", "rows", "worse", "events"):
        assert serial.report[key] == parallel.report[key]
    validate(serial.report, "season", where="season.json")
    assert serial.report["config"]["rule"] == "steady"
    # The paper's rule, named: recorded, and its own confident shares.
    paper = season([run_dir], model.out_dir, sim.field, tmp_path / "s3", rule="paper")
    assert paper.report["config"]["rule"] == "paper"
    assert (
        paper.report["rows"]
        != season([run_dir], model.out_dir, sim.field, tmp_path / "s4").report["rows"]
    )
    events = pd.read_parquet(tmp_path / "s1" / "season_events.parquet")
    pd.testing.assert_frame_equal(
        events, pd.read_parquet(tmp_path / "s2" / "season_events.parquet")
    )
    assert len(events) == serial.report["events"]
    assert set(events["run"]) <= {run_dir.name, "second"}
    assert 'id="heatmap"' in (tmp_path / "s1" / "season.html").read_text()


def test_season_numbers_its_events_as_review_does(small_trained, field_run, tmp_path):
    # season_events.parquet numbered every event 0: no event of a season could be named.
    from agrilog.review.review import review_runs
    from agrilog.review.season import season

    _, model = small_trained
    sim, run_dir = field_run
    second = tmp_path / "runs" / "second"
    shutil.copytree(run_dir, second)
    season([run_dir, second], model.out_dir, sim.field, tmp_path / "s")
    events = pd.read_parquet(tmp_path / "s" / "season_events.parquet")
    assert len(events) > 0
    assert events["number"].tolist() == list(range(1, len(events) + 1))
    review_runs([run_dir, second], [model.out_dir], sim.field, tmp_path / "r")
    same = ["number", "run", "row", "start_ns", "end_ns"]
    table = pd.read_parquet(tmp_path / "r" / "events.parquet")
    pd.testing.assert_frame_equal(events[same], table[same])


def test_geopackage_layers_read_back_like_the_geojson(reviewed):
    pyogrio = pytest.importorskip("pyogrio")
    result, _, _ = reviewed
    gpkg = result.out_dir / "review.gpkg"
    assert {tuple(layer) for layer in pyogrio.list_layers(gpkg)} == {
        ("track", "LineString"),
        ("events", "Point"),
    }
    for layer in ("track", "events"):
        meta, _, geometry, fields = pyogrio.raw.read(gpkg, layer=layer)
        geojson = json.loads((result.out_dir / f"{layer}.geojson").read_text())["features"]
        assert meta["crs"] == "EPSG:4326" and len(geometry) == len(geojson)
        columns = dict(zip(meta["fields"], fields, strict=True))
        assert list(columns["start_utc"]) == [f["properties"]["start_utc"] for f in geojson]
    meta, _, _, fields = pyogrio.raw.read(gpkg, layer="track")
    stamps = dict(zip(meta["fields"], fields, strict=True))["start_ns"]
    track = json.loads((result.out_dir / "track.geojson").read_text())["features"]
    assert stamps.tolist() == [f["properties"]["start_ns"] for f in track]  # nanoseconds kept


def test_two_models_name_who_trusted_each_disagreement(trained, small_trained, field_run, tmp_path):
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    models = [str(trained[1].out_dir), str(small_trained[1].out_dir)]
    out = tmp_path / "r"
    args = ["review", str(run_dir), "-m", models[0], "-m", models[1], "-f", str(sim.field)]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    names = [m["name"] for m in report["models"]]
    assert {d["trusted_by"] for d in report["disagreements"]} <= set(names)
    said = f"{names[0]} and {names[1]} agree on {report['agreement_share']:.0%}"
    assert said in " ".join(result.output.split())
    assert f"{len(report['disagreements'])} stretches" in " ".join(result.output.split())
    # The table gives each model's confident share of every row, the first model's first.
    shares = {r["row"]: r["confident_share_by_model"] for r in report["rows"]}
    assert all(len(v) == 2 for v in shares.values())
    for r in report["rows"]:
        assert shares[r["row"]][0] == r["confident_share"]
    lines = result.output.splitlines()  # piped: the table is not cut to a terminal's width
    header = next(line for line in lines if "row" in line and "role" in line)
    assert all(f"δ≥0.5 {name}" in header for name in names), header
    for r in report["rows"]:
        line = next(x for x in lines if x.split("│")[1:2] == [f" {r['row']} "])
        for share in shares[r["row"]]:
            assert ("-" if share is None else f"{share:.0%}") in line
    # and so does the page: a confident column per model
    page = (out / "report.html").read_text()
    assert all(f"confident, {html.escape(name)}" in page for name in names), names


def test_a_track_across_the_antimeridian_is_cut_there():
    from agrilog.review.gis import line_geometry

    across = line_geometry([[179.9999, -16.5], [-179.9999, -16.5002], [-179.9998, -16.5003]])
    assert across["type"] == "MultiLineString"
    (west, east) = across["coordinates"]
    assert west[-1][0] == 180.0 and east[0][0] == -180.0 and west[-1][1] == east[0][1]
    assert all(abs(b[0] - a[0]) < 1 for part in (west, east) for a, b in pairwise(part))
    here = [[3.94, 49.06], [3.9401, 49.0601]]
    assert line_geometry(here) == {"type": "LineString", "coordinates": here}


@pytest.mark.parametrize("free", [10**9, 4096])
def test_a_geopackage_gdal_cannot_write_is_one_line_naming_it(tmp_path, monkeypatch, free):
    # On a nearly full disk GDAL fails in SQLite's words (no such table: gpkg_contents), raised
    # as pyogrio's own error: it is an OSError naming the output, said in one line, and a disk
    # with almost no space left is said to be full.
    import collections

    import pyogrio.raw
    from pyogrio.errors import FeatureError

    from agrilog.errors import system_error_line
    from agrilog.manifest import atomic_output_dir
    from agrilog.review import gis

    def refuse(path, **kwargs):
        raise FeatureError(
            f"failed to write feature 0 to {path}: sqlite3_exec(INSERT ...) failed:\n"
            "no such table: gpkg_contents"
        )

    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(pyogrio.raw, "write", refuse)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**10, 10**10 - free, free))
    point = {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [3.94, 49.06]},
        "properties": {"number": 1},
    }
    target = tmp_path / "review"
    with pytest.raises(OSError) as caught, atomic_output_dir(target) as staging:
        gis.write_geopackage(staging / "review.gpkg", {"events": [point]})
    line = system_error_line(caught.value)
    assert line.startswith(f"{target / 'review.gpkg'}: "), line
    assert "\n" not in line and ".partial" not in line, line
    if free > 10**6:
        assert "could not write its events layer" in line and "gpkg_contents" in line, line
    else:
        assert "No space left on device (free some space" in line, line
    assert not target.exists()


def test_season_says_a_bad_field_once_not_once_per_run(small_trained, field_run, tmp_path):
    # A field of Polygons, two runs: its one error was said twice on one long line.
    from agrilog.errors import AgrilogError
    from agrilog.review.season import season

    _, model = small_trained
    _, run_dir = field_run
    second = tmp_path / "runs" / "second"
    shutil.copytree(run_dir, second)
    ring = [[3.94, 49.06], [3.941, 49.06], [3.941, 49.061], [3.94, 49.06]]
    polygons = tmp_path / "poly.geojson"
    polygons.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"id": "r01"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}},
    ]}))  # fmt: skip
    with pytest.raises(AgrilogError) as err:
        season([run_dir, second], model.out_dir, polygons, tmp_path / "s")
    said = str(err.value)
    assert said.startswith("no run of the season could be reviewed, all 2 for one reason: ")
    assert said.count(str(polygons)) == 1, said


def test_force_does_not_replace_another_commands_report(tmp_path):
    """evaluate, fuse and review all write a report.json: `--force` replaces only its own kind."""
    from agrilog.errors import AgrilogError
    from agrilog.evaluation.evaluate import evaluate
    from agrilog.manifest import manifest_header
    from agrilog.navigation.replay import replay

    missing = tmp_path / "not-read"  # the output is checked before any input is opened
    commands = {
        "report": lambda out: evaluate(missing, missing, missing, ["r01"], out, force=True),
        "fusion": lambda out: replay(missing, missing, missing, [], out, force=True),
        "review": lambda out: review_runs([missing], [missing], missing, out, force=True),
    }
    for kind, command in commands.items():
        for other in set(commands) - {kind}:
            out = tmp_path / f"{other}-output"
            out.mkdir(exist_ok=True)
            report = out / "report.json"
            report.write_text(json.dumps(manifest_header(other, {})), encoding="utf-8")
            with pytest.raises(AgrilogError) as caught:
                command(out)
            assert "--force replaces only an earlier output" in str(caught.value), (kind, other)
            assert f"'{other}'" in str(caught.value) and "nothing was removed" in str(caught.value)
            assert json.loads(report.read_text(encoding="utf-8"))["kind"] == other  # untouched
        # its own kind passes the output check, and the command goes on to its missing inputs
        own = tmp_path / f"{kind}-own"
        own.mkdir()
        (own / "report.json").write_text(json.dumps(manifest_header(kind, {})), encoding="utf-8")
        with pytest.raises(AgrilogError) as caught:
            command(own)
        assert "--force replaces only" not in str(caught.value), (kind, str(caught.value))
