"""Event detection and likely causes on hand-made series and frames (no simulation)."""

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from agrilog.hough.transform import HoughParams
from agrilog.review.causes import (
    CANOPY_GAP,
    CLOUDS_DROPPED,
    FIX_DEGRADED,
    LANE_BLOCKED,
    NEAR_RETURNS,
    ROW_END_IN_VIEW,
    SCATTERED_HOLES,
    SECTOR_MISSING,
    SENSOR_TILTED,
    FixLimits,
    Reference,
    cloud_stats,
    lane_usual_strips,
    likely_causes,
    usual_holes,
    usual_tilt,
)
from agrilog.review.eventlist import Event, events_frame
from agrilog.review.events import disagreements, low_episodes
from agrilog.review.timeline import iso_utc, iso_utc_column

T = np.round(np.arange(0, 10, 0.1), 6)  # 10 s at 10 Hz


def series(*low_spans):
    """delta 0.9 everywhere except 0.1 in the half-open [a, b) spans."""
    delta = np.full(T.size, 0.9)
    for a, b in low_spans:
        delta[(a - 1e-9 <= T) & (b - 1e-9 > T)] = 0.1
    return delta


def spans(episodes):
    return [(round(e.start_s, 6), round(e.end_s, 6)) for e in episodes]


def test_known_episodes_are_found_with_their_edges():
    episodes = low_episodes(T, series((2.0, 3.0), (5.0, 5.6)))
    assert spans(episodes) == [(2.0, 3.0), (5.0, 5.6)]
    assert [(e.first, e.last) for e in episodes] == [(20, 29), (50, 55)]
    assert episodes[0].duration_s == pytest.approx(1.0)


def test_min_duration_keeps_half_a_second_and_drops_less():
    delta = series((1.0, 1.5), (4.0, 4.4))
    assert spans(low_episodes(T, delta, min_duration_s=0.5)) == [(1.0, 1.5)]
    assert spans(low_episodes(T, delta, min_duration_s=0.3)) == [(1.0, 1.5), (4.0, 4.4)]
    assert low_episodes(T, delta, min_duration_s=2.0) == []


def test_episodes_at_the_series_ends():
    episodes = low_episodes(T, series((0.0, 1.0), (9.0, 10.0)))
    # The last one ends one frame period after its last frame.
    assert spans(episodes) == [(0.0, 1.0), (9.0, 10.0)]


def test_exactly_one_half_is_confident():
    delta = series()
    delta[30:40] = 0.5
    assert low_episodes(T, delta) == []
    delta[30:40] = 0.4999
    assert spans(low_episodes(T, delta)) == [(3.0, 4.0)]


def test_nan_counts_as_low_and_joins_its_neighbours():
    delta = series((3.0, 3.3))
    delta[33:36] = np.nan  # 3.3 .. 3.6 unscored
    assert spans(low_episodes(T, delta)) == [(3.0, 3.6)]


def test_a_gap_in_time_lengthens_the_episode_and_a_confident_frame_splits_it():
    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(5, 8, 0.1)], 6)  # none in 3..5 s
    delta = np.where((t >= 2.5) & (t < 5.3), 0.1, 0.9)
    assert spans(low_episodes(t, delta)) == [(2.5, 5.3)]
    delta[np.argmin(np.abs(t - 5.0))] = 0.9  # one confident frame just after the gap
    assert spans(low_episodes(t, delta, min_duration_s=0.1)) == [(2.5, 5.0), (5.1, 5.3)]


def test_frames_outside_the_core_end_an_episode():
    delta = series((2.0, 6.0))
    eligible = ~((T >= 3.9) & (T < 4.1))
    assert spans(low_episodes(T, delta, eligible)) == [(2.0, 3.9), (4.1, 6.0)]


def test_disagreements_name_the_model_that_trusted():
    a = series((2.0, 3.0))
    b = series((6.0, 7.0))
    found = disagreements(T, a, b)
    assert [(round(e.start_s, 6), who) for e, who in found] == [(2.0, "b"), (6.0, "a")]
    assert disagreements(T, a, a) == []


def test_iso_stamps_keep_nanoseconds():
    stamp = 1_781_510_400_000_000_001
    assert iso_utc(stamp) == "2026-06-15T08:00:00.000000001Z"
    assert iso_utc_column(np.array([stamp]))[0] == iso_utc(stamp)
    assert float(stamp) != stamp  # why the string exists: a double loses the last digit


LIMITS = FixLimits(min_status=2, max_sigma_m=0.10)


def window(n=5, **columns):
    base = {
        "stamp_ns": np.arange(n) * 100_000_000,
        "status": ["kept"] * n,
        "reason": [None] * n,
        "fix_status": [2] * n,
        "fix_sigma_m": [0.01] * n,
        "dt_fix_s": [0.02] * n,
    }
    base.update(columns)
    return pd.DataFrame(base)


def test_fix_and_dropped_clouds_are_read_from_frames():
    assert likely_causes(window(), [], Reference(None, None, None), LIMITS)[0] == []
    causes, evidence = likely_causes(
        window(fix_status=[2, 0, 2, 2, 2]), [], Reference(None, None, None), LIMITS
    )
    assert causes == [FIX_DEGRADED] and evidence["worst_fix_status"] == 0
    causes, _ = likely_causes(
        window(fix_sigma_m=[0.01, 0.3, 0.01, 0.01, 0.01]), [], Reference(None, None, None), LIMITS
    )
    assert causes == [FIX_DEGRADED]
    causes, evidence = likely_causes(
        window(
            status=["kept", "dropped", "dropped", "kept", "kept"],
            reason=[None, "no_pose", "empty_roi", None, None],
        ),
        [],
        Reference(None, None, None),
        LIMITS,
    )
    assert causes == [CLOUDS_DROPPED]
    assert evidence["clouds_dropped"] == {"empty_roi": 1, "no_pose": 1}


def test_clouds_dropped_before_their_fix_was_looked_up_do_not_say_fix_degraded():
    """A stepped-back clock's clouds lose their pose columns: that is no fix's fault."""
    causes, evidence = likely_causes(
        window(
            status=["kept", "dropped", "dropped", "kept", "kept"],
            reason=[None, "stamp_order", "stamp_order", None, None],
            dt_fix_s=[0.02, np.nan, np.nan, 0.02, 0.02],
        ),
        [],
        Reference(None, None, None),
        LIMITS,
    )
    assert causes == [CLOUDS_DROPPED]
    assert evidence["clouds_dropped"] == {"stamp_order": 2}


def test_a_blocked_lane_is_named_against_the_runs_own_strips():
    row = 0b1111 << 6  # the vine row a straddle robot straddles, blocked in every frame
    usual = lane_usual_strips(window(20, health_lane_strips=[float(row)] * 20))
    assert usual == row
    clean = window(health_lane_strips=[float(row)] * 5)
    assert likely_causes(clean, [], Reference(None, None, None), LIMITS, lane_usual=usual)[0] == []
    person = window(health_lane_strips=[float(row | 0b111 << 12)] * 4 + [np.nan])
    causes, evidence = likely_causes(
        person, [], Reference(None, None, None), LIMITS, lane_usual=usual
    )
    assert causes == [LANE_BLOCKED] and evidence["lane_blocked_m"] == pytest.approx(0.3)
    # A run ingested before the lane statistic: no column, no cause.
    assert lane_usual_strips(window()) is None
    assert (
        likely_causes(window(), [], Reference(None, None, None), LIMITS, lane_usual=None)[0] == []
    )


@pytest.mark.parametrize("toward_start", [False, True])
def test_a_lane_that_reaches_past_the_row_end_names_no_obstacle(toward_start):
    # A 20 m row along x, driven either way; the lane reaches 8 m ahead of the sensor. The
    # headland's clutter blocks the lane of the frames within 8 m of the far end only.
    from shapely.geometry import LineString

    from agrilog.evaluation.passes import RowPass
    from agrilog.geo.field import Row
    from agrilog.review.eventlist import _lane_inside_row

    row = Row("r01", None, None, LineString([(0.0, 0.0), (20.0, 0.0)]))
    along = np.arange(0.0, 20.0, 0.5)
    along = along[::-1] if toward_start else along
    driven = pd.DataFrame({"along_m": along, "flag": True})
    p = RowPass("r01", 0, driven, "log")
    usual = 0b1111 << 6
    ahead = along if toward_start else 20.0 - along
    clutter = np.where(ahead < 8.0, usual | 0b111 << 12, usual).astype(float)
    frames = window(along.size, health_lane_strips=clutter).assign(sensor_x=along, sensor_y=0.0)
    inside = _lane_inside_row(p, frames, row, 8.0)
    assert len(inside) == int((ahead >= 8.0).sum()) > 0
    end = frames[ahead < 10.0]  # an episode in the last 10 m: its lane mostly sees the headland
    ref = Reference(None, None, None)
    assert likely_causes(end, [], ref, LIMITS, lane_usual=usual)[0] == [LANE_BLOCKED]
    lane_frames = _lane_inside_row(p, end, row, 8.0)
    assert likely_causes(end, [], ref, LIMITS, lane_usual=usual, lane_frames=lane_frames)[0] == []


def test_scattered_drop_outs_are_named_against_the_runs_own_holes():
    usual = usual_holes(window(20, health_holes=[0.0, 0.004] * 10))
    assert usual == pytest.approx(0.002)
    quiet = window(health_holes=[0.01, 0.02, 0.01, np.nan, 0.02])
    assert likely_causes(quiet, [], Reference(None, None, None), LIMITS, holes_usual=usual)[0] == []
    rain = window(health_holes=[0.12, 0.15, 0.09, 0.14, np.nan])
    causes, evidence = likely_causes(
        rain, [], Reference(None, None, None), LIMITS, holes_usual=usual
    )
    assert causes == [SCATTERED_HOLES] and evidence["holes_share"] == pytest.approx(0.13)
    # A run ingested before the statistic: no column, no cause.
    assert usual_holes(window()) is None


def canopy_cloud(rng, *, gap=False, dust=False, blind_sector=None):
    """Ground, two canopy walls 1 m either side running ahead, optional dust or a gap."""
    ground = np.column_stack(
        [rng.uniform(-8, 8, 3000), rng.uniform(-8, 8, 3000), np.full(3000, -1.5)]
    )
    walls = []
    for side in (-1.0, 1.0):
        x = rng.uniform(-10, 10, 1500)
        if gap:
            x = x[(x < 0) | (x > 9)]
        walls.append(
            np.column_stack([x, side + rng.normal(0, 0.05, x.size), rng.uniform(-1.0, 0.5, x.size)])
        )
    parts = [ground, *walls]
    if dust:
        parts.append(
            np.column_stack(
                [
                    rng.uniform(0.2, 0.7, 300),
                    rng.uniform(-0.3, 0.3, 300),
                    rng.uniform(-0.5, 0.5, 300),
                ]
            )
        )
    xyz = np.concatenate(parts)
    if blind_sector is not None:
        azimuth = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
        xyz = xyz[~((azimuth > blind_sector[0]) & (azimuth < blind_sector[1]))]
    return np.column_stack([xyz, np.zeros(len(xyz))]).astype(np.float32)


@pytest.fixture(scope="module")
def reference():
    rng = np.random.default_rng(0)
    return Reference.of([cloud_stats(canopy_cloud(rng), HoughParams()) for _ in range(5)])


@pytest.mark.parametrize(
    ("kind", "expected"),
    [
        ({}, []),
        ({"gap": True}, [CANOPY_GAP]),
        ({"dust": True}, [NEAR_RETURNS]),
        ({"blind_sector": (-110, -70)}, [SECTOR_MISSING]),
    ],
)
def test_cloud_causes_against_the_run_reference(reference, kind, expected):
    rng = np.random.default_rng(1)
    stats = [cloud_stats(canopy_cloud(rng, **kind), HoughParams()) for _ in range(3)]
    causes, evidence = likely_causes(window(), stats, reference, LIMITS)
    assert causes == expected
    if expected == [SECTOR_MISSING]:
        assert evidence["missing_sectors_deg"] == [[247.5, 292.5]]  # right of the robot


def test_silence_inside_the_core_is_an_episode_even_between_confident_frames():
    from agrilog.review.events import fill_gaps

    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(5, 8, 0.1)], 6)
    delta = np.full(t.size, 0.9)
    filled = fill_gaps(t, delta, np.ones(t.size, bool))
    assert filled.filler.sum() == 1 and filled.origin[filled.filler][0] == 29
    found = low_episodes(filled.t_s, filled.delta, filled.eligible)
    assert spans(found) == [(3.0, 5.0)]  # from one period after the last cloud to the next
    # A gap entering the core counts; silence outside the core is no event.
    filled = fill_gaps(t, delta, t >= 5)
    assert spans(low_episodes(filled.t_s, filled.delta, filled.eligible)) == [(3.0, 5.0)]
    eligible = t < 2
    filled = fill_gaps(t, delta, eligible)
    assert low_episodes(filled.t_s, filled.delta, filled.eligible) == []


def test_silence_in_a_rows_end_zone_is_an_event_while_the_robot_is_in_the_row():
    # A 3.8 s dropout 1-4.8 m into a row (its end zone, frames on both sides outside the core)
    # was no event, while the same dropout ending 5.02 m in was one.
    from agrilog.evaluation.passes import RowPass
    from agrilog.review.events import pass_episodes

    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(6.8, 9, 0.1)], 6)
    frames = pd.DataFrame(
        {"t_s": t, "delta": 0.9, "zone": "transition", "unseen_core_s": 0.0, "flag": True}
    )
    _, found = pass_episodes(RowPass("r01", 0, frames, "log"), min_duration_s=0.5)
    assert spans(found) == [(3.0, 6.8)]
    # the same silence in the headland, out of the row on both sides: no event of the row's
    _, found = pass_episodes(
        RowPass("r01", 0, frames.assign(flag=False), "log"), min_duration_s=0.5
    )
    assert found == []


EVENT = Event(
    number=1, run="a", row="r1", pass_index=0, start_ns=1, end_ns=2,
    start_utc="2026-06-15T08:00:00Z", end_utc="2026-06-15T08:00:01Z",
    start_run_s=0.0, end_run_s=1.0, duration_s=1.0, along_start_m=5.0, along_end_m=6.0,
    frame=3, x=1.0, y=2.0, lat=49.0, lon=3.9, min_delta=None, peak_score=None,
    causes=["row end in view"], evidence={"near_points": 0.0},
)  # fmt: skip


def test_an_event_free_runs_table_reads_with_another_runs(tmp_path):
    """events.parquet of a run without events has the columns' types, not null ones."""
    events_frame([EVENT]).to_parquet(tmp_path / "a.parquet", index=False)
    events_frame([]).to_parquet(tmp_path / "b.parquet", index=False)
    both = pd.read_parquet([tmp_path / "a.parquet", tmp_path / "b.parquet"])
    assert len(both) == 1 and both["duration_s"].dtype == np.float64
    assert pq.read_schema(tmp_path / "a.parquet").equals(pq.read_schema(tmp_path / "b.parquet"))


def test_an_event_free_runs_geopackage_has_its_events_layer_empty(tmp_path):
    pyogrio = pytest.importorskip("pyogrio")
    from agrilog.review import gis

    layers = {}
    for name, events in (("some", [EVENT]), ("none", [])):
        path = tmp_path / f"{name}.gpkg"
        track = [{"type": "Feature", "geometry": gis.line_geometry([[3.9, 49.0], [3.91, 49.0]]),
                  "properties": {"run": "a", "delta_mean": 0.9}}]  # fmt: skip
        layer = {"track": track, "events": gis.event_features(events)}
        assert gis.write_geopackage(path, layer) is None
        layers[name] = pyogrio.read_info(path, layer="events")
    assert layers["none"]["features"] == 0 and layers["none"]["geometry_type"] == "Point"
    for key in ("fields", "dtypes"):
        assert list(layers["none"][key]) == list(layers["some"][key])


def test_the_run_timeline_draws_no_delta_across_a_time_without_clouds():
    from agrilog.review.causes import FixLimits
    from agrilog.review.plots import timeline_figure

    t = np.round(np.r_[np.arange(0, 3, 0.1), np.arange(7, 10, 0.1)], 6)  # 4 s without clouds
    stamps = (1_781_510_400 * 10**9 + t * 1e9).astype(np.int64)
    timeline = pd.DataFrame({"stamp_ns": stamps, "zone": "in_row_core", "delta": 0.9})
    frames = pd.DataFrame(
        {"stamp_ns": stamps, "fix_status": 2, "fix_sigma_m": 0.02, "status": "kept", "reason": ""}
    )
    fig = timeline_figure(
        timeline, frames, [], limits=FixLimits(2, 0.1), model_names=["m"], title="run"
    )
    line = fig.axes[0].lines[0]
    x = np.asarray(line.get_xdata()).astype("datetime64[ns]").astype(np.int64)
    y = np.asarray(line.get_ydata(), float)
    assert np.isnan(y).sum() == 1  # the line stops once, one frame period after the last cloud
    gap = (x > stamps[29]) & (x < stamps[30])
    assert np.isnan(y[gap]).all() and gap.sum() == 1
    assert np.isfinite(y[~gap]).all() and (~gap).sum() == t.size


def test_the_fix_strip_reads_a_plain_fix_of_decimetres_as_rtk_float():
    # The u-blox driver reports RTK float as a plain fix (status 0): it showed as "single".
    from agrilog.review.causes import FixLimits
    from agrilog.review.plots import fix_class

    frames = pd.DataFrame(
        {
            "fix_status": [2, 2, 0, 0, 1, 0, -1],
            "fix_sigma_m": [0.02, 0.3, 0.3, 2.0, 0.8, np.nan, np.nan],
        }
    )
    classes = fix_class(frames, FixLimits(2, 0.10)).tolist()
    assert classes == [
        "rtk_fixed", "rtk_float", "rtk_float", "single", "single", "single", "none",
    ]  # fmt: skip


def test_an_episode_without_a_kept_cloud_is_not_the_row_end_in_view():
    # A 2.6 s dropout 8.5 m before a row's end read "row end in view; clouds dropped": the
    # expected early warning, though the model saw no cloud at all there.
    nothing = Reference(None, None, None)
    near_end = {"end_ahead_m": 8.5, "reach_m": 12.0}
    seen = likely_causes(window(), [], nothing, LIMITS, **near_end)[0]
    assert seen == [ROW_END_IN_VIEW]
    dropout = window(status=["dropped"] * 5, reason=["empty_roi"] * 5)
    causes, evidence = likely_causes(dropout, [], nothing, LIMITS, **near_end)
    assert causes == [CLOUDS_DROPPED] and "row_end_ahead_m" not in evidence


def _drive_a_row(tmp_path, delta):
    """A hand-made scored run: 40 s at 1 m/s along a 40 m row (a `find_events` input)."""
    from types import SimpleNamespace

    from shapely.geometry import LineString

    from agrilog.evaluation.passes import RowPass
    from agrilog.geo.field import Field, Row
    from agrilog.geo.projection import Projection

    x0, y0 = 500000.0, 5400000.0
    row = Row("r01", None, None, LineString([(x0, y0), (x0 + 40.0, y0)]))
    t = np.round(np.arange(0, 40, 0.1), 6)
    n = t.size
    frames = pd.DataFrame(
        {
            "frame": np.arange(n),
            "stamp_ns": (t * 1e9).astype(np.int64),
            "status": "kept",
            "reason": "",
            "fix_status": 2,
            "fix_sigma_m": 0.01,
            "dt_fix_s": 0.05,
            "x": x0 + t,
            "y": y0,
            "sensor_x": x0 + t,
            "sensor_y": y0,
        }
    )
    zone = np.where((t > 5) & (t < 35), "in_row_core", "transition")
    scored = frames.assign(
        t_s=t, delta=delta, score=1.0, zone=zone, unseen_core_s=0.0, flag=True, along_m=t
    )
    rng = np.random.default_rng(0)
    points = rng.uniform([0.5, -2.0, 0.5, 0.0], [9.5, 2.0, 1.5, 1.0], (60, 4))
    pd.DataFrame(
        {
            "frame": np.repeat(np.arange(n), len(points)),
            **{c: np.tile(points[:, k], n) for k, c in enumerate(("x", "y", "z", "intensity"))},
        }
    ).to_parquet(tmp_path / "clouds.parquet", index=False)
    run = SimpleNamespace(
        path=tmp_path, frames=frames, manifest={}, projection=Projection.from_epsg(32631)
    )
    hough = HoughParams(x_range=(0.0, 10.0), y_half_width=5.0, z_band=(0.4, 2.2), count_scale=100.0)
    scored_run = SimpleNamespace(
        run=run,
        passes=(RowPass("r01", 0, scored, "log"),),
        models=(SimpleNamespace(hough=hough),),
        field=Field(tmp_path / "field.geojson", (row,), 32631),
    )
    return scored_run, scored


def test_an_episode_a_confident_core_frame_ends_is_not_the_row_end_in_view(tmp_path):
    # A tilt 8-11 m before a 40 m row's far end (the model's region reaching 10 m) read "row end
    # in view", though delta came back above 0.5 right after it, with the end nearer still.
    from agrilog.review.eventlist import find_events

    along = np.round(np.arange(0, 40, 0.1), 6)
    tilt = np.where((along >= 29) & (along < 32), 0.0, 0.9)
    scored_run, timeline = _drive_a_row(tmp_path, tilt)
    (event,) = find_events(scored_run, timeline, min_event_s=0.5)
    assert event.start_run_s == pytest.approx(29.0) and event.end_run_s == pytest.approx(32.0)
    assert ROW_END_IN_VIEW not in event.causes
    # Delta low from 31 m on until the robot leaves the core: the early warning of the end,
    # 5.1 m ahead at the episode's last core frame (34.9 m).
    early = np.where(along >= 31, 0.0, 0.9)
    scored_run, timeline = _drive_a_row(tmp_path, early)
    (event,) = find_events(scored_run, timeline, min_event_s=0.5)
    assert event.causes == [ROW_END_IN_VIEW]
    assert event.evidence["row_end_ahead_m"] == pytest.approx(5.1)


def test_an_event_without_a_cloud_of_its_own_gets_no_thumbnails(tmp_path):
    # A 3 s dropout's event showed the Hough image and cloud of the confident frame before it.
    from agrilog.review.eventlist import find_events, numbered
    from agrilog.review.review import _thumbnails

    along = np.round(np.arange(0, 40, 0.1), 6)
    tilt = np.where((along >= 10) & (along < 12), 0.0, 0.9)
    scored_run, timeline = _drive_a_row(tmp_path, tilt)
    silent = (along >= 20) & (along < 23)  # no cloud came
    scored_run.run.frames = scored_run.run.frames[~silent]
    p = scored_run.passes[0]
    scored_run.passes = (type(p)(p.row_id, p.index, p.frames[~silent], p.flag_source),)
    timeline = timeline[~silent]
    tilted, dropout = numbered(find_events(scored_run, timeline, min_event_s=0.5))
    assert tilted.min_delta == 0.0 and dropout.min_delta is None
    thumbnails = _thumbnails({tilted.run: scored_run}, [tilted, dropout])
    assert set(thumbnails) == {tilted.number}


def test_a_tilted_sensor_is_named_against_the_runs_own_ground_plane():
    # A sensor knocked 7.5 degrees in pitch read "gap in the canopy" alone: the plane under it,
    # which ingest measures in every frame, was not looked at.
    usual = usual_tilt(window(20, health_pitch_deg=[0.0, 0.2] * 10, health_roll_deg=0.1))
    assert usual == pytest.approx({"health_pitch_deg": 0.1, "health_roll_deg": 0.1})
    knocked = window(health_pitch_deg=7.5, health_roll_deg=1.9)
    causes, evidence = likely_causes(
        knocked, [], Reference(None, None, None), LIMITS, tilt_usual=usual
    )
    assert causes == [SENSOR_TILTED]
    assert evidence["pitch_deg"] == pytest.approx(7.5) and "roll_deg" not in evidence
    # within three resolutions of the run's own plane (a sloping lane, a bump): nothing
    bump = window(health_pitch_deg=1.4, health_roll_deg=2.9)
    assert likely_causes(bump, [], Reference(None, None, None), LIMITS, tilt_usual=usual)[0] == []
