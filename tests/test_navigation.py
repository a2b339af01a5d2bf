"""Row tracking, GNSS deviation, the fusion rule, and `agrilog fuse` end to end."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from shapely.geometry import LineString
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.geo.field import Row
from agrilog.manifest import validate
from agrilog.navigation.fusion import bridge_gaps, fuse, fuse_angle
from agrilog.navigation.gnss import gnss_deviation
from agrilog.navigation.tracking import track_rows
from agrilog.runs.run import load_run

runner = CliRunner()


def test_fusion_is_equation_3_on_hand_made_signals():
    delta = np.array([0.0, 0.25, 0.5, 1.0, 0.75])
    lidar = np.array([0.5, 0.5, -0.25, 0.125, np.nan])
    gnss = np.array([1.0, 1.0, 0.25, -1.0, 0.5])
    assert fuse(delta, lidar, gnss).tolist() == [1.0, 0.875, 0.0, 0.125, 0.5]
    # Angles blend through their wrapped difference: +179 and -179 degrees meet at 180.
    a = np.radians([179.0, 10.0])
    b = np.radians([-179.0, 20.0])
    blended = np.degrees(fuse_angle(np.array([0.5, 0.5]), a, b))
    assert abs(abs(blended[0]) - 180.0) < 1e-9 and abs(blended[1] - 15.0) < 1e-9


def test_bridging_carries_the_offset_and_fades_it():
    t = np.arange(6) * 0.5
    gnss = np.array([0.2, 0.2, 0.3, 0.3, 0.3, 0.3])
    lidar = np.array([0.0, 0.05, np.nan, np.nan, 0.1, np.nan])
    out = bridge_gaps(lidar, gnss, t, hold_s=1.0)
    offset = 0.05 - 0.2
    expected = [
        0.0,
        0.05,
        0.3 + offset * np.exp(-0.5),
        0.3 + offset * np.exp(-1.0),
        0.1,
        0.3 - 0.2 * np.exp(-0.5),
    ]
    np.testing.assert_allclose(out, expected, atol=1e-12)
    assert np.isnan(bridge_gaps(lidar, gnss, t, hold_s=0.0)[2])


def test_gnss_deviation_follows_the_convention():
    row = Row("r1", None, None, LineString([(0.0, 0.0), (10.0, 0.0)]))
    lateral, heading = gnss_deviation(
        np.array([5.0, 5.0, 12.0]),
        np.array([0.3, 0.3, -0.2]),
        np.array([0.1, np.pi - 0.1, 0.0]),
        row,
    )
    # Facing along the row, 0.3 m to its left; facing back, the same point is to the right.
    np.testing.assert_allclose(lateral, [0.3, -0.3, -0.2], atol=1e-9)
    np.testing.assert_allclose(heading, [0.1, -0.1, 0.0], atol=1e-9)
    # A polyline row: the local segment's direction counts.
    bent = Row("r2", None, None, LineString([(0, 0), (10, 0), (20, 1)]))
    lateral, heading = gnss_deviation(np.array([15.0]), np.array([0.5]), np.array([0.0]), bent)
    slope = np.arctan2(1, 10)
    assert abs(heading[0] + slope) < 1e-9
    assert abs(lateral[0] - (0.5 - 0.5) * np.cos(slope)) < 1e-9


def test_tracking_a_clean_row_recovers_the_truth(field_run):
    sim, run_dir = field_run
    run = load_run(run_dir)
    truth = pd.read_parquet(sim.truth).set_index("stamp_ns")
    stamps = run.kept.set_index("frame")["stamp_ns"]
    tx, ty = run.manifest["mounts"]["lidar"]["translation"][:2]
    lateral, heading = [], []
    for frame, points in run.iter_clouds():
        t = truth.loc[stamps[frame]]
        # The core of the rows: inside them and more than 5 m from the end points.
        if not (t.in_row and 5.0 < t.u < 25.0):
            continue
        track = track_rows(points, sim.vineyard.spacing, (-tx, -ty))
        lateral.append(track.lateral_m - t.lateral_m)
        heading.append(np.degrees(track.heading_rad - t.heading_dev_rad))
    lateral, heading = np.array(lateral), np.array(heading)
    assert len(lateral) > 100
    tracked = np.isfinite(lateral)
    assert tracked.mean() >= 0.95
    # Within 5 cm and 1 degree, frame by frame (a rare frame of a sparse 512-column cloud aside).
    assert np.mean(np.abs(lateral[tracked]) <= 0.05) >= 0.99
    assert np.sqrt(np.mean(lateral[tracked] ** 2)) <= 0.025
    assert np.abs(heading[tracked]).max() <= 1.0


@pytest.fixture(scope="module")
def bent_run(sim_factory, tmp_path_factory):
    """Three bending rows whose end points are surveyed 0.2 m off, ingested."""
    from agrilog.runs.ingest import ingest

    sim = sim_factory(rows=3, row_length=(25.0, 25.0), bend_m=0.2, survey_error_m=0.2)
    return sim, ingest([sim.log], tmp_path_factory.mktemp("bent") / "run").run_dir


def test_bent_rows_and_survey_errors_reach_the_truth_and_the_field(bent_run, sim_factory):
    bent, _ = bent_run
    straight = sim_factory(rows=3, row_length=(25.0, 25.0), max_duration_s=1.0)
    errors = json.loads((bent.out_dir / "simulation.json").read_text())["survey_errors_m"]
    assert all(abs(np.hypot(*end) - 0.2) < 1e-3 for ends in errors.values() for end in ends)
    a = json.loads(bent.field.read_text())["features"][0]["geometry"]["coordinates"]
    b = json.loads(straight.field.read_text())["features"][0]["geometry"]["coordinates"]
    assert a != b
    truth = pd.read_parquet(bent.truth)
    core = truth[truth.in_row]
    # The robot follows the bent rows: its true deviation stays small while its v bends.
    assert core.lateral_m.abs().max() < 0.15
    assert core.groupby("track_row").v.agg(lambda v: v.max() - v.min()).max() > 0.1


def test_fuse_command_beats_gnss_inside_the_rows(bent_run, trained, tmp_path):
    sim, run_dir = bent_run
    _, model = trained
    out = tmp_path / "fusion"
    result = runner.invoke(
        app,
        [
            "fuse",
            str(run_dir),
            "--model",
            str(model.out_dir),
            "--field",
            str(sim.field),
            "--row",
            "r03",
            "--out",
            str(out),
            "--smooth",
            "1",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    validate(report, "fusion", where="report.json")
    assert "truth" in report["inputs"]
    (p,) = report["passes"]
    inside = p["errors"]["in_row"]["all_rms_lateral_m"]
    assert inside["fused"] <= 0.7 * inside["gnss"]
    assert p["lidar_coverage"] > 0.5
    frames = pd.read_parquet(out / "fusion.parquet")
    assert {"lidar_lateral_m", "gnss_lateral_m", "fused_lateral_m", "truth_lateral_m"} <= set(
        frames
    )
    assert frames["fused_lateral_m"].std() > 0
    assert (out / "report.html").stat().st_size > 10_000


def test_fuse_refuses_an_undriven_row_and_a_bad_truth(bent_run, trained, tmp_path):
    sim, run_dir = bent_run
    _, model = trained
    bad = tmp_path / "truth.parquet"
    pd.DataFrame({"stamp_ns": [1]}).to_parquet(bad)
    base = ["fuse", str(run_dir), "--model", str(model.out_dir), "--field", str(sim.field), "-q"]
    result = runner.invoke(app, [*base, "--row", "r09", "--out", str(tmp_path / "a")])
    assert result.exit_code != 0 and "no row 'r09'" in result.output
    result = runner.invoke(app, [*base, "--truth", str(bad), "--out", str(tmp_path / "b")])
    assert result.exit_code != 0 and "truth lacks column(s) track_row, lateral_m" in result.output
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_fuse_without_a_truth_reports_what_it_can(bent_run, trained, tmp_path, monkeypatch):
    from agrilog.navigation.replay import replay

    sim, run_dir = bent_run
    _, model = trained
    monkeypatch.setattr("agrilog.navigation.replay.find_truth", lambda run: None)
    result = replay(run_dir, model.out_dir, sim.field, [], tmp_path / "f", smooth_tau=1.0)
    assert "truth" not in result.report["inputs"] and len(result.passes) == 3
    for p in result.report["passes"]:
        assert p["errors"] == {} and p["fused_error_step_m"] is None
        # Without a truth the map's error still shows: the LiDAR sees the row off the mapped line.
        assert p["lidar_minus_gnss_m"] is not None and p["handover_step_m"] is not None


def _rms(err):
    # From the second second on: a pass's in-row core starts after the transition zone, where
    # the blend's estimates warm up.
    return float(np.sqrt(np.mean(np.square(err[10:]))))


@pytest.mark.parametrize("seed", [0, 1])
def test_variance_fusion_keeps_an_accurate_map_and_corrects_a_bad_one(seed):
    from agrilog.navigation.fusion import variance_blend

    rng = np.random.default_rng(seed)
    t = np.arange(400) * 0.1  # a 40 s pass at 10 Hz, driven at 1 m/s
    truth = 0.03 * np.sin(t / 3.0)
    delta = np.ones_like(t)  # a confident LiDAR: equation (3) follows it whatever its noise
    sigma = np.full_like(t, 0.01)
    gnss_noise = rng.normal(0, 0.009, t.size)
    # A well-surveyed field: RTK at 0.9 cm, the LiDAR tracker noisy at 4 cm.
    gnss, lidar = truth + gnss_noise, truth + rng.normal(0, 0.04, t.size)
    paper = fuse(delta, lidar, gnss)
    blend = variance_blend(delta, lidar, gnss, t, gnss_sigma=sigma)
    weighted = blend.fused(lidar, gnss)
    best = min(_rms(lidar - truth), _rms(gnss - truth))
    assert _rms(paper - truth) > 2 * best
    assert _rms(weighted - truth) <= 1.1 * best
    # End points surveyed 0.2 m off: the map's line drifts across the row; the LiDAR is good.
    gnss = truth + np.linspace(0.2, -0.15, t.size) + gnss_noise
    lidar = truth + rng.normal(0, 0.015, t.size)
    blend = variance_blend(delta, lidar, gnss, t, gnss_sigma=sigma)
    weighted = blend.fused(lidar, gnss)
    assert _rms(weighted - truth) <= 0.7 * _rms(gnss - truth)
    assert _rms(weighted - truth) <= 1.1 * min(_rms(lidar - truth), _rms(gnss - truth))
    # An unconfident delta withdraws the LiDAR whatever its spread.
    unconfident = variance_blend(np.zeros_like(t), lidar, gnss, t, gnss_sigma=sigma)
    assert unconfident.weight.max() == 0.0 and not unconfident.gnss_correction.any()


def test_variance_fusion_carries_the_maps_error_over_unconfident_stretches():
    from agrilog.navigation.fusion import variance_blend

    rng = np.random.default_rng(4)
    t = np.arange(400) * 0.1
    truth = 0.03 * np.sin(t / 3.0)
    delta = np.where((t > 15) & (t < 25), 0.1, 0.9)  # ten seconds the LiDAR is not trusted
    sigma = np.full_like(t, 0.01)
    gnss_noise = rng.normal(0, 0.009, t.size)
    # End points 0.25 m off: over the stretch, the map's error seen before it is taken off GNSS.
    gnss = truth + 0.25 + np.linspace(0, 0.03, t.size) + gnss_noise
    lidar = truth + rng.normal(0, 0.015, t.size)
    blend = variance_blend(delta, lidar, gnss, t, gnss_sigma=sigma)
    fused = blend.fused(lidar, gnss)
    stretch = (t > 15) & (t < 25)
    assert _rms((fused - truth)[stretch]) < 0.2 * _rms((gnss - truth)[stretch])
    assert _rms(fused - truth) <= 1.1 * min(_rms(lidar - truth), _rms(gnss - truth))
    # An accurate map and a tracker with a steady 1.5 cm bias: the map is left nearly as it is.
    gnss = truth + gnss_noise
    lidar = truth + 0.015 + rng.normal(0, 0.01, t.size)
    blend = variance_blend(delta, lidar, gnss, t, gnss_sigma=sigma)
    assert np.abs(blend.gnss_correction).max() < 0.005  # a third of the bias at most
    fused = blend.fused(lidar, gnss)
    assert _rms((fused - truth)[stretch]) <= 1.1 * _rms((gnss - truth)[stretch])


@pytest.mark.parametrize("fusion", ["paper", "variance"])
def test_fusion_page_describes_the_blend_it_used(fusion, tmp_path):
    # The page always gave equation (3) although the default blend is the variance one.
    from agrilog.navigation.figures import write_fusion_html

    report = {
        "run": "run",
        "delta": "raw",
        "config": {"fusion": fusion},
        "passes": [],
        "inputs": {},
        "warnings": [],
        "agrilog_version": "0",
        "created": "now",
    }
    page = tmp_path / "report.html"
    write_fusion_html(page, report, {})
    text = page.read_text()
    paper = "d = delta &middot; LiDAR + (1 &minus; delta) &middot; GNSS"
    assert (paper in text) == (fusion == "paper")
    assert ("inverse-variance" in text) == (fusion == "variance")


def _truth_variant(tmp_path, sim, change):
    truth = change(pd.read_parquet(sim.truth))
    path = tmp_path / "truth.parquet"
    truth.to_parquet(path)
    return path


def _half_a_frame_later(truth):
    step = int(np.median(np.diff(truth["stamp_ns"])))
    return truth.assign(stamp_ns=truth["stamp_ns"] + step // 2)


def _other_row_ids(truth):
    return truth.assign(track_row="row-" + truth["track_row"].astype(str))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (_half_a_frame_later, "none of its stamp_ns is the stamp of a cloud"),
        (_other_row_ids, "its track_row never names the row"),
    ],
)
def test_fuse_refuses_a_truth_that_matches_no_frame(
    field_run, small_trained, tmp_path, change, match
):
    # Another run's truth, or one with other row ids, gave one "no truth for the frames of row"
    # warning per row, a table of dashes and exit 0.
    sim, run_dir = field_run
    truth = _truth_variant(tmp_path, sim, change)
    out = tmp_path / "fusion"
    args = ["fuse", str(run_dir), "--model", str(small_trained[1].out_dir), "-f", str(sim.field)]
    result = runner.invoke(app, [*args, "--truth", str(truth), "--out", str(out), "-q"])
    assert result.exit_code == 1, result.output
    text = result.output.strip()
    assert text.startswith(f"error: {truth}: ") and match in " ".join(text.split()), text
    assert len(text.splitlines()) <= 3 and "Traceback" not in text
    assert not out.exists()


def test_the_handover_step_ignores_a_step_across_time_without_clouds():
    from agrilog.navigation.replay import _pass_numbers

    # 3 s in the transition with the LiDAR withdrawn and GNSS 1.2 m off the LiDAR's row, 10 s
    # without clouds (an RTK outage), then 3 s trusted LiDAR agreeing with GNSS: no frame-to-frame
    # handover happened, the robot drove unseen from one to the other.
    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(13, 16, 0.1)], 6)
    before = t < 5
    f = pd.DataFrame(
        {
            "t_s": t,
            "zone": "transition",
            "lidar_lateral_m": np.where(before, 0.05, -0.03),
            "lidar_bridged_lateral_m": np.where(before, 0.05, -0.03),
            "gnss_lateral_m": np.where(before, -1.2, -0.02),
            "lidar_weight": np.where(before, 0.0, 1.0),
        }
    )
    assert _pass_numbers("r1", 0, f, has_truth=False).handover_step_m == pytest.approx(0.0)
    # The same step between two frames a period apart is a handover of 1.25 m.
    f["t_s"] = np.round(np.arange(t.size) * 0.1, 6)
    assert _pass_numbers("r1", 0, f, has_truth=False).handover_step_m == pytest.approx(1.25)


def test_fuse_says_why_its_truth_columns_are_blank(field_run, small_trained, tmp_path):
    # A run without a truth (every real one) printed three columns of '-' under a legend of
    # "RMS errors against the truth", without a word that there was none or how to give one.
    import shutil

    from agrilog.runs.ingest import ingest

    sim, _ = field_run
    log = tmp_path / "log" / "run.mcap"  # the log alone: no truth.parquet beside it
    log.parent.mkdir()
    shutil.copy(sim.log, log)
    run_dir = ingest([log], tmp_path / "run").run_dir
    args = [str(run_dir), "-m", str(small_trained[1].out_dir), "-f", str(sim.field)]
    result = runner.invoke(app, ["fuse", *args, "--out", str(tmp_path / "f")])
    assert result.exit_code == 0, result.output
    said = " ".join(result.stdout.split())
    assert "this run has no truth (give one with --truth)" in said
    truth = sim.log.parent / "truth.parquet"
    result = runner.invoke(
        app, ["fuse", *args, "--truth", str(truth), "--out", str(tmp_path / "t")]
    )
    assert result.exit_code == 0, result.output
    assert "this run has no truth" not in " ".join(result.stdout.split())


def test_the_fusion_plot_draws_no_signal_across_a_time_without_clouds(tmp_path, monkeypatch):
    # A 3 s dropout in a row: GNSS, fused and delta were drawn as straight lines across it, as if
    # the replay had gone on where no cloud came.
    from matplotlib.figure import Figure

    from agrilog.navigation.figures import write_fusion_plot
    from agrilog.navigation.passes import FusionPass

    saved = []
    monkeypatch.setattr(Figure, "savefig", lambda fig, *a, **k: saved.append(fig))
    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(6, 9, 0.1)], 6)
    value = np.linspace(-0.05, 0.05, t.size)
    frames = pd.DataFrame(
        {
            "t_s": t,
            "zone": "in_row_core",
            "flag": True,
            "delta": 0.9,
            **{
                f"{signal}_{kind}": value
                for signal in ("gnss", "lidar", "fused")
                for kind in ("lateral_m", "heading_rad")
            },
        }
    )
    write_fusion_plot(
        tmp_path / "f.png", [FusionPass("r01", 0, frames, 1.0, 0.0, 0.0, None, {})], "run"
    )
    (fig,) = saved
    lines = [line for ax in fig.axes for line in ax.lines if line.get_linestyle() == "-"]
    drawn = [line for line in lines if line.get_label() in ("GNSS", "fused", "delta used")]
    assert len(drawn) == 5  # GNSS and fused twice (lateral, heading), delta once
    for line in drawn:
        x = np.asarray(line.get_xdata(), float)
        y = np.asarray(line.get_ydata(), float)
        inside = (x > 2.95) & (x < 6.0)
        assert inside.any() and np.isnan(y[inside]).all()
