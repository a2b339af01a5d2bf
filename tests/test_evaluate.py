"""Row review: metrics on hand-made series, report numbers recomputed, files valid, browser."""

import base64
import html
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
from shapely import LineString
from sklearn.metrics import roc_auc_score

from agrilog.evaluation.evaluate import evaluate
from agrilog.evaluation.passes import (
    CORE,
    TRANSITION,
    UTURN,
    causal_smooth,
    crossings,
    pass_metrics,
    row_passes,
)
from agrilog.geo.field import Field, Row
from agrilog.manifest import validate

from .figure_checks import assert_labels_apart, close_rows


def hand_made(delta_of_t):
    """A 10 s pass at 10 Hz and 1 m/s; the flag is up from 3 s to 8 s."""
    t = np.round(np.arange(0, 10, 0.1), 6)
    flag = (t >= 3) & (t < 8)
    zone = np.where(flag, CORE, UTURN).astype(object)
    zone[(np.abs(t - 3) < 1) | (np.abs(t - 8) < 1)] = TRANSITION
    frames = pd.DataFrame(
        {"t_s": t, "path_m": t, "flag": flag, "zone": zone, "score": np.where(flag, 1.0, 5.0)}
    )
    frames["covered_s"], frames["unseen_core_s"] = 0.1, 0.0  # no gap between frames
    return frames, np.array([delta_of_t(v) for v in t])


def _straight_row_run(drop: tuple[float, float]) -> tuple[Field, pd.DataFrame]:
    """A 20 m row driven at 1 m/s, 10 Hz, flagged in it, delta 1 all along; no cloud in `drop`."""
    row = Row("r1", None, 2.0, LineString([(0.0, 0.0), (20.0, 0.0)]))
    t = np.round(np.arange(-5.0, 25.0, 0.1), 6)
    keep = ~((t >= drop[0]) & (t < drop[1]))
    t = t[keep]
    scored = pd.DataFrame(
        {
            "stamp_ns": (1_700_000_000 + t) * 1e9,
            "x": t,
            "y": np.zeros(t.size),
            "in_row_flag": (t >= 0) & (t <= 20),
            "score": np.ones(t.size),
            "delta": np.ones(t.size),
        }
    )
    scored["stamp_ns"] = scored["stamp_ns"].astype(np.int64)
    return Field(Path("f.geojson"), (row,), 32631), scored


@pytest.mark.parametrize(
    ("drop", "confident"),
    [
        ((0.0, 0.0), 1.0),  # every cloud: the core is 10 s, all of it confident
        ((8.0, 10.0), 0.8),  # 2 s without a cloud inside the core: not trusted time
        ((3.0, 17.0), 0.0),  # an outage over the whole core: no frame in it, none trusted
    ],
)
def test_time_without_any_cloud_in_the_core_is_not_confident(drop, confident):
    field, scored = _straight_row_run(drop)
    (p,) = row_passes(scored, field, field.rows[0], shift=5.0)
    m = pass_metrics(p.frames, p.frames["delta"].to_numpy())
    assert m.in_row_confident == pytest.approx(confident, abs=0.02)
    core_s = p.frames.loc[p.frames.zone == CORE, "covered_s"].sum() + p.frames.unseen_core_s.sum()
    assert core_s == pytest.approx(10.0, abs=0.15)  # the core's 10 m at 1 m/s, seen or not


def test_leads_and_flicker_on_a_hand_made_series():
    # delta up at 2.0 s, a dip at 5.0-5.2 s, down at 7.0 s.
    frames, delta = hand_made(lambda v: 1.0 if 2 <= v < 7 and not 5 <= v < 5.2 else 0.0)
    m = pass_metrics(frames, delta)
    assert m.rise_lead_s == pytest.approx(1.0) and m.rise_lead_m == pytest.approx(1.0)
    assert m.fall_lead_s == pytest.approx(1.0) and m.fall_lead_m == pytest.approx(1.0)
    assert m.extra_crossings == 2
    assert m.auc == 1.0
    core = frames["zone"] == CORE
    assert m.in_row_confident == pytest.approx(((delta >= 0.5) & core).sum() / core.sum())
    uturn = frames["zone"] == UTURN
    assert m.uturn_unconfident == pytest.approx(((delta < 0.5) & uturn).sum() / uturn.sum())
    assert m.mean_score == {
        CORE: 1.0,
        TRANSITION: pytest.approx(frames.loc[frames.zone == TRANSITION, "score"].mean()),
        UTURN: 5.0,
    }


def test_late_delta_gives_negative_leads():
    frames, delta = hand_made(lambda v: 1.0 if 4 <= v < 9 else 0.0)
    m = pass_metrics(frames, delta)
    assert m.rise_lead_s == pytest.approx(-1.0) and m.rise_lead_m == pytest.approx(-1.0)
    assert m.fall_lead_s == pytest.approx(-1.0)
    assert m.extra_crossings == 0


def test_never_confident():
    frames, delta = hand_made(lambda v: 0.2)
    m = pass_metrics(frames, delta)
    assert m.rise_lead_s is None and m.fall_lead_s is None
    assert m.in_row_confident == 0.0 and m.extra_crossings == 0


def test_crossings_and_causal_smoothing():
    up, down = crossings(np.array([0, 0.6, 0.4, 0.5, 0.5, 0.1]))
    assert up.tolist() == [1, 3] and down.tolist() == [2, 5]
    t = np.arange(0, 5, 0.01)
    step = (t >= 1).astype(float)
    smooth = causal_smooth(step, t, tau=0.5)
    assert (smooth[t < 1] == 0).all()  # nothing before the step: causal
    assert smooth[np.searchsorted(t, 1.5)] == pytest.approx(1 - np.exp(-1), abs=0.01)


@pytest.fixture(scope="module")
def review(trained, field_run, tmp_path_factory):
    _, result = trained
    sim, run_dir = field_run
    out = tmp_path_factory.mktemp("review") / "report"
    return evaluate(run_dir, result.out_dir, sim.field, ["all-test"], out, smooth_tau=1.0)


def test_report_numbers_follow_from_the_scores(review):
    report = json.loads((review.out_dir / "report.json").read_text())
    validate(report, "report", where="report.json")
    assert report["flag_source"] == "log"
    frames = pd.read_parquet(review.out_dir / "passes.parquet")
    assert len(report["passes"]) == frames.groupby(["row_id", "pass_index"]).ngroups >= 1
    for entry in report["passes"]:
        part = frames[(frames["row_id"] == entry["row"]) & (frames["pass_index"] == entry["index"])]
        t = part["t_s"].to_numpy()
        dt = np.diff(t, append=t[-1] + np.median(np.diff(t)))
        core = (part["zone"] == CORE).to_numpy()
        confident = (part["delta"] >= 0.5).to_numpy()
        assert entry["metrics"]["in_row_confident"] == pytest.approx(
            dt[core & confident].sum() / dt[core].sum()
        )
        flag = part["flag"].to_numpy(bool)
        assert entry["metrics"]["auc"] == pytest.approx(roc_auc_score(~flag, part["score"]))
        assert entry["frames"] == len(part)
        # The rise of delta and of the flag, read off the frames.
        up_delta = t[np.flatnonzero(np.diff((part["delta"] >= 0.5).astype(int)) == 1)[0] + 1]
        up_flag = t[np.flatnonzero(np.diff(flag.astype(int)) == 1)[0] + 1]
        assert entry["metrics"]["rise_lead_s"] == pytest.approx(up_flag - up_delta)
        # The simulated LiDAR sits ahead of the robot's centre: delta rises before the flag.
        assert entry["metrics"]["rise_lead_s"] > 0
        assert entry["smoothed"]["extra_crossings"] <= entry["metrics"]["extra_crossings"]


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags, self.images = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag == "img":
            self.images.append(dict(attrs)["src"])


def test_files_are_valid(review):
    for name in ("timeline.png", "map.png"):
        image = matplotlib.image.imread(review.out_dir / name)
        assert image.shape[0] > 300 and image.std() > 0.01
    parser = _Collect()
    text = (review.out_dir / "report.html").read_text()
    parser.feed(text)
    assert {"html", "table", "img"} <= set(parser.tags)
    assert len(parser.images) == 2
    for src in parser.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http://" not in text and "https://" not in text  # self-contained


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def chromium_flags(tmp_path):
    return [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--window-size=1200,2400",
        "--hide-scrollbars",
    ]


# Appended to a copy of the page: what a script on the page gets from JSON.parse of the
# embedded data, written into the DOM so that --dump-dom carries it out.
READ_BACK = """<pre id="read-back"></pre><script>
const out = document.getElementById("read-back");
try {
  const data = JSON.parse(document.getElementById("report-data").textContent);
  out.textContent = "OK " + JSON.stringify(data);
} catch (err) {
  out.textContent = "FAILED " + err;
}
</script>"""


def as_javascript_reads_it(value):
    """JSON data with every number a double, as in JavaScript (ns stamps lose their last digits)."""
    if isinstance(value, dict):
        return {k: as_javascript_reads_it(v) for k, v in value.items()}
    if isinstance(value, list):
        return [as_javascript_reads_it(v) for v in value]
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def data_parsed_in_chromium(page, tmp_path):
    """The report's embedded JSON as Chromium's JSON.parse reads it from the page."""
    text = page.read_text(encoding="utf-8")
    end = text.rindex("</body>")
    probe = tmp_path / "probe.html"
    probe.write_text(text[:end] + READ_BACK + text[end:], encoding="utf-8")
    dom = subprocess.run(
        [CHROMIUM, *chromium_flags(tmp_path), "--dump-dom", probe.as_uri()],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    found = re.search(r'<pre id="read-back">(.*?)</pre>', dom, re.DOTALL)
    assert found, dom[-2000:]
    outcome = html.unescape(found.group(1))
    assert outcome.startswith("OK "), outcome[:300]
    return json.loads(outcome[3:])


@pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)
def test_report_renders_in_headless_chromium(review, tmp_path):
    shot = tmp_path / "shot.png"
    flags = chromium_flags(tmp_path)
    subprocess.run(
        [CHROMIUM, *flags, f"--screenshot={shot}", (review.out_dir / "report.html").as_uri()],
        check=True,
        capture_output=True,
        timeout=120,
    )
    image = matplotlib.image.imread(shot)[..., :3]
    assert image.shape[:2] == (2400, 1200)
    # The plots render: many non-white pixels and several colours, not an empty page.
    ink = (image.mean(axis=2) < 0.9).mean()
    assert ink > 0.05, ink
    reds = ((image[..., 0] > 0.7) & (image[..., 1] < 0.3) & (image[..., 2] < 0.3)).sum()
    blues = ((image[..., 2] > 0.6) & (image[..., 0] < 0.3)).sum()
    assert reds > 200 and blues > 200  # delta (red) and the flag (blue) of the timeline


def test_evaluate_from_the_cli_without_smoothing(trained, field_run, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from agrilog.cli._common import console
    from agrilog.cli.main import app

    _, result = trained
    sim, run_dir = field_run
    out = tmp_path / "review"
    # as in an 80-column terminal: a width set in code holds even though the output is captured
    monkeypatch.setattr(console, "_width_in_code", 80)
    monkeypatch.setattr(console, "_width", 80)
    args = ["evaluate", str(run_dir), "--model", str(result.out_dir), "--field", str(sim.field)]
    outcome = CliRunner().invoke(app, [*args, "--row", "all-test", "--out", str(out), "-q"])
    assert outcome.exit_code == 0, outcome.output
    assert outcome.exception is None
    assert "τ" not in outcome.output  # no smoothed line without --smooth
    assert (out / "report.html").is_file()
    assert max(len(line) for line in outcome.output.splitlines()) <= 80
    # one unwrapped line per rule and pass, the rule behind delta first and marked
    report = json.loads((out / "report.json").read_text())
    used = report["config"]["rule"]
    for p in report["passes"]:
        for rule in p["rules"]:
            marked = r" \*" if rule == used else ""
            line = re.compile(
                rf"^\s*{re.escape(p['row'])}\s+{p['index'] + 1}\s+{re.escape(rule)}{marked}\s+[-+]",
                re.MULTILINE,
            )
            assert len(line.findall(outcome.output)) == 1, outcome.output


@pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)
def test_embedded_data_parses_in_chromium(review, tmp_path):
    page = review.out_dir / "report.html"
    report = json.loads((review.out_dir / "report.json").read_text())
    parsed = data_parsed_in_chromium(page, tmp_path)
    assert as_javascript_reads_it(parsed) == as_javascript_reads_it(report)


@pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)
def test_embedded_data_with_markup_parses_in_chromium(tmp_path):
    from agrilog.reports.html import write_page

    hostile = 'a "quoted" </script><script>alert(1)</script> <!-- & &amp; \u2028 é'
    report = {
        "inputs": {"run": {"path": f"runs/{hostile}", "sha256": "0" * 64}},
        "warnings": [hostile, "</SCRIPT >", "<!--<script>"],
        "agrilog_version": "0",
        "created": "2026-01-01T00:00:00Z",
        "numbers": [0.1, -2, None, True],
    }
    page = tmp_path / "page.html"
    write_page(page, title=hostile, body="<p>body</p>", report=report, images={})
    text = page.read_text(encoding="utf-8")
    # The script element ends at the first "</script" after its tag: all the JSON comes before.
    start = text.index('id="report-data">') + len('id="report-data">')
    assert json.loads(text[start : text.lower().index("</script", start)]) == report
    parsed = data_parsed_in_chromium(page, tmp_path)
    assert as_javascript_reads_it(parsed) == as_javascript_reads_it(report)


def test_a_row_named_that_the_field_gives_to_training_is_warned_about(field_run):
    from agrilog.evaluation.opening import trained_row_warning
    from agrilog.geo.field import load_field
    from agrilog.runs.run import load_run

    sim, run_dir = field_run
    field = load_field(sim.field, load_run(run_dir).projection)
    by_role = {r.role: r.row_id for r in field.rows}
    said = trained_row_warning(field, by_role["train"])
    assert f"--row {by_role['train']}: " in said and "role train, so the model has seen it" in said
    assert trained_row_warning(field, by_role["test"]) == ""


def test_passes_driven_across_their_row_are_warned_about(field_run):
    from agrilog.evaluation.opening import across_rows_warnings
    from agrilog.evaluation.passes import RowPass
    from agrilog.geo.field import load_field
    from agrilog.runs.run import load_run

    sim, run_dir = field_run
    field = load_field(sim.field, load_run(run_dir).projection)
    row = field.rows[0]

    def drive(yaw):  # a pass of 20 frames heading `yaw`, either way along the row or not
        return RowPass(row.row_id, 0, pd.DataFrame({"yaw": np.full(20, yaw)}), "log")

    assert across_rows_warnings([drive(row.direction), drive(row.direction + np.pi)], field) == []
    (said,) = across_rows_warnings([drive(row.direction + np.pi / 2)], field)
    assert f"row {row.row_id}: the robot headed 90 deg off its line" in said


def _with_a_far_test_row(sim, path, *, r04_role="test"):
    """The run's field and one more test row, 200 m east of the others, that no pass reaches."""
    document = json.loads(Path(sim.field).read_text())
    feature = json.loads(json.dumps(document["features"][0]))
    feature["properties"].update(id="far", role="test")
    feature["geometry"]["coordinates"] = [
        [lon + 0.003, lat] for lon, lat in feature["geometry"]["coordinates"]
    ]
    document["features"].append(feature)
    for f in document["features"]:
        if f["properties"]["id"] == "r04":
            f["properties"]["role"] = r04_role
    path.write_text(json.dumps(document))
    return path


@pytest.mark.parametrize("command", ["evaluate", "fuse"])
def test_all_test_leaves_out_the_test_rows_the_run_does_not_drive(
    command, small_trained, field_run, tmp_path
):
    # One undriven test row made `--row all-test` refuse everything ("row far is not driven"),
    # while review and season show it as "-" and go on.
    from typer.testing import CliRunner

    from agrilog.cli.main import app

    sim, run_dir = field_run
    field = _with_a_far_test_row(sim, tmp_path / "field.geojson")
    args = [command, str(run_dir), "--model", str(small_trained[1].out_dir), "-f", str(field)]
    out = tmp_path / "out"
    result = CliRunner().invoke(app, [*args, "--row", "all-test", "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)["report"]
    assert {p["row"] for p in report["passes"]} == {"r04"}
    (warning,) = [w for w in report["warnings"] if "far" in w]
    assert "--row all-test" in warning and "not driven" in warning
    # A row named on its own is still refused, and so is a group none of whose rows is driven.
    for rows, field_path in (
        (["--row", "far"], field),
        (["--row", "all-test"], _with_a_far_test_row(sim, tmp_path / "f2.geojson", r04_role="val")),
    ):
        args[-1] = str(field_path)
        result = CliRunner().invoke(app, [*args, *rows, "--out", str(tmp_path / "no"), "-q"])
        assert result.exit_code == 1, result.output
        assert "far" in result.output and "not driven" in result.output
        assert not (tmp_path / "no").exists()


def test_a_frame_on_the_shifted_end_marks_one_crossing_and_an_unplaced_frame_none():
    from agrilog.evaluation.evaluate import _shifted_end_times

    frames = pd.DataFrame(
        {"along_m": [3.0, 4.0, 5.0, np.nan, 6.0, 7.0], "t_s": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]}
    )
    assert _shifted_end_times(frames, 100.0, 5.0) == [0.1]


def test_the_pass_timeline_draws_no_line_across_a_time_without_clouds():
    from agrilog.evaluation.figures import timeline_figure
    from agrilog.evaluation.passes import PassMetrics, PassReport

    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(7, 10, 0.1)], 6)  # 4 s without clouds
    frames = pd.DataFrame(
        {"t_s": t, "zone": "in_row_core", "score": 0.2, "flag": True, "delta": 0.9}
    )
    metrics = PassMetrics(None, None, None, None, 1.0, None, 0, 0.0, None, {})
    report = PassReport("r1", 0, frames, "derived", metrics, None, None, 1.0, [])
    lines = {line.get_label(): line for line in timeline_figure([report], "run").axes[0].lines}
    for label in ("confidence delta", "raw score / the score where the rule is sure of an anomaly"):
        x, y = (np.asarray(data, float) for data in lines[label].get_data())
        gap = (x > 2.95) & (x < 6.95)
        assert gap.sum() == 1 and np.isnan(y[gap]).all()
        assert np.isfinite(y[~gap]).all() and (~gap).sum() == t.size


def test_rows_the_model_was_trained_on_are_warned_about_whatever_the_field_says(
    field_run, small_trained, tmp_path
):
    # The field's roles edited to all test: --row all-test reviewed the very frames the model
    # was trained and validated on, without a word.
    sim, run_dir = field_run
    geojson = json.loads(Path(sim.field).read_text())
    trained_on = sorted(
        f["properties"]["id"] for f in geojson["features"] if f["properties"]["role"] != "test"
    )
    for feature in geojson["features"]:
        feature["properties"]["role"] = "test"
    edited = tmp_path / "all-test.geojson"
    edited.write_text(json.dumps(geojson))
    model_dir = small_trained[1].out_dir
    report = evaluate(run_dir, model_dir, edited, ["all-test"], tmp_path / "eval").report
    (said,) = [w for w in report["warnings"] if "trained or validated on these" in w]
    assert f"rows {', '.join(trained_on)} of {run_dir}" in said
    # the same log ingested again is the same run: its run.json differs, its log does not
    from agrilog.runs.ingest import ingest

    again = ingest([sim.log], tmp_path / "again").run_dir
    report = evaluate(again, model_dir, edited, ["all-test"], tmp_path / "eval2").report
    (said,) = [w for w in report["warnings"] if "trained or validated on these" in w]
    assert f"rows {', '.join(trained_on)} of {again}" in said
    # the field as the model knew it: its train and val rows say so by their roles, its test row
    # it never saw; no such line, for the test row or every row
    every = [f["properties"]["id"] for f in geojson["features"]]
    for rows in (["all-test"], every):
        honest = evaluate(run_dir, model_dir, sim.field, rows, tmp_path / f"t{len(rows)}").report
        assert not [w for w in honest["warnings"] if "trained or validated on these" in w]


def test_the_maps_row_labels_do_not_overlap(tmp_path, monkeypatch):
    # Three rows 1 m apart, each labelled at its start point: "r01", "r02" and "r03" ran into
    # one another ("r0r02r03") on evaluate's map.
    from matplotlib.figure import Figure

    from agrilog.evaluation.figures import write_map

    saved = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: saved.append(fig))
    rows = close_rows()
    write_map(tmp_path / "map.png", [], Field(tmp_path / "f.geojson", rows, 32631), 32631)
    (fig,) = saved
    assert_labels_apart(fig, {r.row_id for r in rows})
