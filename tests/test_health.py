"""Sensor-health statistics at ingest and the health detector beside the network's rule."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pandas as pd
import pytest

from agrilog.hough.transform import hough_image
from agrilog.manifest import load_schema, validate
from agrilog.model.health import NEAR_OF_ROOM, HealthEnvelope, fit_envelope
from agrilog.model.store import load_model
from agrilog.runs.cloud_pass import cloud_health
from agrilog.runs.health import HEALTH_COLUMNS
from agrilog.runs.lane import LANE_HALF_WIDTH_M, lane_path, lane_statistics
from agrilog.runs.run import load_run
from agrilog.simulation.conditions import OBSTACLE_KINDS


def _ground_and_walls(rng: np.random.Generator) -> np.ndarray:
    """Ground 1 m below the sensor all around, two canopy walls 1.5 m either side."""
    a = rng.uniform(-np.pi, np.pi, 6000)
    r = rng.uniform(2.0, 12.0, 6000)
    ground = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(a.size, -1.0)])
    x = rng.uniform(-10, 10, 4000)
    walls = np.column_stack([x, np.where(x > 0, 1.5, -1.5), rng.uniform(-0.5, 0.8, x.size)])
    xyz = np.vstack([ground, walls])
    return np.column_stack([xyz, np.ones(len(xyz))]).astype(np.float32)


def _dust(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A tenth of the returns ahead replaced by returns 0.4-3 m out on the same ray."""
    out = points.copy()
    azimuth = np.degrees(np.arctan2(out[:, 1], out[:, 0]))
    hit = np.flatnonzero((np.abs(azimuth) < 60) & (rng.random(len(out)) < 0.1))
    scale = rng.uniform(0.4, 3.0, hit.size) / np.linalg.norm(out[hit, :3], axis=1)
    out[hit, :3] *= scale[:, None].astype(np.float32)
    return out


def test_statistics_see_a_blocked_sector_near_returns_missing_points_and_a_tilt():
    rng = np.random.default_rng(0)
    cloud = _ground_and_walls(rng)
    clean = cloud_health(cloud, len(cloud), np.eye(3))
    assert clean["health_missing"] == 0 and clean["health_near"] == 0
    assert clean["health_gap_deg"] <= 4 and clean["health_pitch_deg"] < 0.5
    azimuth = np.degrees(np.arctan2(cloud[:, 1], cloud[:, 0]))
    leaf = cloud[np.abs(azimuth - 90) > 30]  # 60 degrees covered, those points lost
    blocked = cloud_health(leaf, len(cloud), np.eye(3))
    assert 56 <= blocked["health_gap_deg"] <= 64
    assert abs(blocked["health_missing"] - (1 - len(leaf) / len(cloud))) < 1e-9
    assert cloud_health(_dust(cloud, rng), len(cloud), np.eye(3))["health_near"] > 0.005
    a = np.radians(5.0)
    pitch = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    tilted = cloud_health(cloud, len(cloud), pitch)  # the mount's rotation, knocked by 5 deg
    assert 4.5 < tilted["health_pitch_deg"] < 5.5 and tilted["health_roll_deg"] < 0.5


def test_the_ground_is_found_where_it_shows_in_a_sixth_of_the_cells():
    # A sensor high above a narrow vineyard: the ground 2.3 m below shows only ahead, along
    # the lane (28 of 178 cells); behind and beside, the lowest return of every cell is a
    # canopy top 1.4-1.9 m above the ground. (The fit on the lowest 30 % ran through the
    # canopy here; with fewer ground cells than the trimmed tenth, 14 of 164, it still does.)
    rng = np.random.default_rng(4)
    x, y = rng.uniform(5, 12, 3000), rng.uniform(-1.5, 1.5, 3000)
    ground = np.column_stack([x, y, rng.normal(-2.3, 0.02, x.size)])
    x, y = rng.uniform(-12, 2, 20000), rng.uniform(-6, 6, 20000)
    canopy = np.column_stack([x, y, -2.3 + rng.uniform(1.4, 1.9, x.size)])
    xyz = np.vstack([ground, canopy])
    cloud = np.column_stack([xyz, np.ones(len(xyz))]).astype(np.float32)
    level = cloud_health(cloud, len(cloud), np.eye(3))
    assert level["health_pitch_deg"] < 0.5 and level["health_roll_deg"] < 1.0
    a = np.radians(5.0)
    pitch = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    knocked = cloud_health(cloud, len(cloud), pitch)
    assert 4.5 < knocked["health_pitch_deg"] < 5.5


def test_envelope_is_one_sided_and_round_trips():
    rng = np.random.default_rng(1)
    values = pd.DataFrame(
        {"health_near": rng.uniform(0, 0.002, 300), "health_roll_deg": rng.normal(0.3, 0.1, 300)}
    )
    envelope = fit_envelope(values, {"frames": 300})
    assert envelope is not None and set(envelope.high) == {NEAR_OF_ROOM, "health_roll_deg"}
    probe = pd.DataFrame({"health_near": [0.0, 0.001, 0.2], "health_roll_deg": [0.0, 0.3, 0.3]})
    delta = envelope.delta(probe)
    assert delta[0] == 1.0 and delta[1] == 1.0 and delta[2] == 0.0
    again = HealthEnvelope.from_dict(json.loads(json.dumps(envelope.as_dict())))
    np.testing.assert_array_equal(again.delta(probe), delta)
    # Frames without the statistics (older runs): no evidence, full confidence.
    assert not envelope.applies(pd.DataFrame({"frame": [1]}))


def test_near_returns_count_against_the_room_not_the_returns_left():
    # At a row's end the rows ahead give way to open headland: the far returns go, the near
    # ones (the last vines beside the sensor) stay, and their share of the returns rises.
    rng = np.random.default_rng(7)
    missing = rng.normal(0.10, 0.002, 400)
    near_of_room = rng.normal(0.45, 0.002, 400)
    training = pd.DataFrame(
        {"health_missing": missing, "health_near": near_of_room / (1 - missing)}
    )
    envelope = fit_envelope(training, {"frames": 400})
    assert envelope is not None and NEAR_OF_ROOM in envelope.high
    row_end = pd.DataFrame({"health_missing": [0.14], "health_near": [0.45 / 0.86]})
    assert envelope.delta(row_end)[0] > 0.7  # the missing share alone: 0.7 scales out
    # Dust adds returns near the window: their share of the room rises, whatever lies beyond.
    dust = pd.DataFrame({"health_missing": [0.10], "health_near": [0.55 / 0.90]})
    assert envelope.delta(dust)[0] == 0.0


def _near_envelope(seed):
    """An envelope fitted on one statistic, the near returns, and its high and scale."""
    rng = np.random.default_rng(seed)
    envelope = fit_envelope(
        pd.DataFrame({"health_near": rng.normal(0.5, 0.01, 400)}), {"frames": 400}
    )
    assert envelope is not None
    return envelope, envelope.high[NEAR_OF_ROOM], envelope.scale[NEAR_OF_ROOM]


def test_the_band_past_the_envelope_is_stored_and_older_models_keep_theirs():
    envelope, high, scale = _near_envelope(4)
    # Frames of four runs: no play carries from one to the next, the band alone.
    past = pd.DataFrame(
        {"health_near": high + scale * np.array([0.0, 1.0, 1.5, 3.0]), "run": list("abcd")}
    )
    np.testing.assert_allclose(envelope.delta(past), [1.0, 2 / 3, 0.5, 0.0])
    stored = envelope.as_dict()
    assert stored["half_at_scales"] == 1.5 and stored["play_scales"] == 0.25
    jsonschema.validate(stored, load_schema("model")["properties"]["health"])
    del stored["half_at_scales"]  # a model.json written before the band was stored
    np.testing.assert_allclose(HealthEnvelope.from_dict(stored).delta(past), [1.0, 0.5, 0.25, 0.0])


def test_a_statistic_hovering_at_the_bands_middle_does_not_flip_delta_but_a_rise_passes():
    envelope, high, scale = _near_envelope(5)
    # In time order: at the middle (1.5 scales past) with noise of 0.2 scales, then a fault.
    wobble = 1.5 + 0.2 * np.where(np.arange(40) % 2, 1.0, -1.0)
    series = np.r_[wobble, np.full(10, 4.0)]
    frames = pd.DataFrame({"health_near": high + scale * series, "stamp_ns": np.arange(50)})
    held = envelope.delta(frames)
    unheld = HealthEnvelope.from_dict({**envelope.as_dict(), "play_scales": 0.0}).delta(frames)

    def flips(delta: np.ndarray) -> int:
        return int(np.abs(np.diff((delta[:40] >= 0.5).astype(int))).sum())

    assert flips(unheld) >= 30 and flips(held) <= 1
    assert (held[40:] == 0.0).all()  # a fault's rise passes through, less a quarter scale
    older = envelope.as_dict()
    del older["play_scales"]  # a model.json written before the play: scored without one
    np.testing.assert_allclose(HealthEnvelope.from_dict(older).delta(frames), unheld)


def test_missing_returns_of_a_cloud_that_drops_them_count_only_for_a_model_that_knows_it():
    # Velodyne-like frames: the message carries the returns only, its room is estimated.
    rng = np.random.default_rng(3)
    slots = np.full(300, 28_800)
    total = (slots * rng.uniform(0.5, 0.53, 300)).astype(int)
    values = pd.DataFrame(
        {"health_missing": 1 - total / slots, "points_slots": slots, "points_total": total}
    )
    envelope = fit_envelope(values, {"frames": 300})
    assert envelope is not None and envelope.missing_of == "slots"
    rain = pd.DataFrame(
        {"health_missing": [0.48, 0.7], "points_slots": 28_800, "points_total": [14_900, 8_600]}
    )
    np.testing.assert_array_equal(envelope.delta(rain), [1.0, 0.0])
    again = HealthEnvelope.from_dict(json.loads(json.dumps(envelope.as_dict())))
    np.testing.assert_array_equal(again.delta(rain), [1.0, 0.0])
    # A model fitted before the room was estimated learnt 0 for such clouds: no evidence.
    old = envelope.as_dict()
    del old["missing_of"]
    old["statistics"]["health_missing"] = {"median": 0.0, "high": 0.0, "scale": 0.02}
    np.testing.assert_array_equal(HealthEnvelope.from_dict(old).delta(rain), [1.0, 1.0])
    # ...while on an organized cloud (room = points carried) it still reads the share.
    organized = rain.assign(points_total=28_800)
    np.testing.assert_array_equal(HealthEnvelope.from_dict(old).delta(organized), [0.0, 0.0])


def test_a_sparse_low_obstacle_blocks_its_strips_and_one_stray_return_blocks_none():
    # Flat ground 1 m under the sensor; what stands in the lane 7 m ahead, 0.6 m above it.
    def blocked(*lateral: float, height: float = 0.6) -> float:
        ground = [(x, y, -1.0) for x in np.arange(2.0, 12.0, 0.5) for y in (-3.0, 3.0)]
        standing = [(7.0, y, height - 1.0) for y in lateral]
        xyz = np.asarray(ground + standing, np.float32)
        return lane_statistics(xyz, (0.0, 0.0, -1.0))["health_lane_blocked_m"]

    # One return in each 0.1 m strip (a sparse sensor's one beam across a bin's top): each
    # strip has a neighbour's return beside its own.
    assert blocked(*np.arange(-0.25, 0.3, 0.1)) == pytest.approx(0.6)
    assert blocked(0.05) == 0.0  # a raindrop, a midge
    assert blocked(-0.45, 0.05, 0.55) == 0.0  # strays apart from each other
    assert blocked(0.04, 0.06) == pytest.approx(0.1)  # two in one strip
    assert blocked(*np.arange(-0.25, 0.3, 0.1), height=0.3) == 0.0  # grass under LANE_LOW_M
    # A lane of one or two strips (a narrow robot): its strips and no more.
    xyz = np.asarray([(7.0, y, -0.4) for y in (-0.05, -0.04, 0.03)], np.float32)
    for half, strips in ((0.05, 1), (0.1, 2)):
        stats = lane_statistics(xyz, (0.0, 0.0, -1.0), half)
        assert stats["health_lane_blocked_m"] == pytest.approx(strips * 0.1)
        assert int(stats["health_lane_strips"]) == 2**strips - 1


def test_the_lane_follows_the_path_the_robot_drove_through_a_bend():
    # A row bending right (its centre y = -0.015 x^2) with its canopy 0.85-0.95 m either side,
    # and the robot driving down its centre: 7 m ahead the canopy's inner edge stands 0.74 m
    # to the right of the sensor's heading, inside a straight lane.
    def centre(x):
        return -0.015 * x**2

    x = np.arange(1.0, 8.0, 0.05)
    ground = [(gx, gy, -1.0) for gx in np.arange(2.0, 12.0, 0.5) for gy in (-3.0, 3.0)]
    canopy = [
        (cx, centre(cx) + side * off, 0.0) for cx in x for off in (0.85, 0.95) for side in (-1, 1)
    ]
    xyz = np.asarray(ground + canopy, np.float32)
    driven = np.arange(0.0, 10.0, 0.1)
    path, known = lane_path(driven, centre(driven))
    assert known
    plane = (0.0, 0.0, -1.0)
    assert lane_statistics(xyz, plane)["health_lane_blocked_m"] >= 0.3  # straight on: walls
    assert lane_statistics(xyz, plane, path=path)["health_lane_blocked_m"] == 0.0
    # A bin on the path 6 m on, 0.4 m wide: in the bent lane, across its four centre strips.
    bin_ = [(6.0, centre(6.0) + y, -0.3) for y in np.arange(-0.19, 0.2, 0.038)]
    both = np.asarray(ground + canopy + bin_, np.float32)
    stats = lane_statistics(both, plane, path=path)
    assert stats["health_lane_blocked_m"] == pytest.approx(0.4)
    assert int(stats["health_lane_strips"]) == 0b1111000000


def test_the_driven_path_stops_where_it_turned_back_and_is_known_when_it_reaches_the_lane_end():
    # Standing still adds no point; 3 m of driving is not known yet; turning back is.
    path, known = lane_path(np.r_[0.0, 0.0, 0.01, 0.005, 1.0, 2.0, 3.0], np.zeros(7))
    assert path[0].tolist() == [0.0, 0.01, 1.0, 2.0, 3.0] and not known
    path, known = lane_path(np.r_[0.0, 1.0, 2.0, 1.2, 0.5], np.r_[0.0, 0.1, 0.3, 0.6, 0.8])
    assert path[0].tolist() == [0.0, 1.0, 2.0] and known
    path, known = lane_path(np.r_[0.0, 1.0, 2.0, 3.0], np.r_[0.0, 0.4, 1.2, 2.0])  # sideways
    assert path[0].tolist() == [0.0, 1.0] and known
    assert lane_path(np.arange(0.0, 9.0), np.zeros(9))[1]


def test_lane_envelope_learns_the_rows_own_strips_and_reads_old_runs_and_models():
    # Strips 6-9 (the straddled vine row) are blocked in every frame, strip 2 in 3 % of them
    # (inside the envelope, though not one of the row's own strips); a frame blocking strips
    # 12-15 as well is an obstacle; one of an older run has no mask.
    rng = np.random.default_rng(2)
    row = 0b1111 << 6
    masks = np.where(rng.random(400) < 0.03, row | 0b100, row).astype(float)
    values = pd.DataFrame({"health_lane_strips": masks, "health_lane_blocked_m": 0.4})
    envelope = fit_envelope(values, {"frames": 400})
    assert envelope is not None and envelope.lane_usual == row
    probe = pd.DataFrame({"health_lane_strips": [row, row | 0b100, row | (0b1111 << 12), np.nan]})
    np.testing.assert_array_equal(envelope.delta(probe), [1.0, 1.0, 0.0, 1.0])
    again = HealthEnvelope.from_dict(json.loads(json.dumps(envelope.as_dict())))
    np.testing.assert_array_equal(again.delta(probe), envelope.delta(probe))
    assert envelope.delta(pd.DataFrame({"health_near": [0.0]}))[0] == 1.0  # a run without it
    old = envelope.as_dict()
    del old["lane"]  # a model.json written before the lane: its statistic has no mask to read
    old["statistics"].pop("health_lane_unusual_m")
    assert HealthEnvelope.from_dict(old).delta(probe)[2] == 1.0


def test_an_unusual_lane_width_seen_twice_holds_over_the_next_metre_the_robot_drives():
    # A run driven at 0.12 m a frame whose frames 5 and 6 block strips 12-15: the doubt starts
    # at the second sighting and holds to frame 14 (under 1 m on); frame 15's lone sighting
    # (1.08 m past the last) and run b's (the first of its run) hold nothing, and a frame
    # without a position ends the hold. Frames come shuffled, as a table may hold them.
    row = 0b1111 << 6
    envelope = fit_envelope(pd.DataFrame({"health_lane_strips": np.full(100, float(row))}), {})
    assert envelope is not None and envelope.lane_hold_m == envelope.lane_confirm_m == 1.0
    n = 30
    masks = np.full(2 * n, float(row))
    blocked = [5, 6, 15, n - 4, n - 3, n + 1]
    masks[blocked] = row | (0b1111 << 12)
    x = np.r_[np.arange(n), np.arange(n)] * 0.12
    x[n - 2] = np.nan  # run a's frame after its last blocked one has no position
    frames = pd.DataFrame(
        {
            "run": ["a"] * n + ["b"] * n,
            "stamp_ns": np.r_[np.arange(n), np.arange(n)] * 100_000_000,
            "x": x,
            "y": 0.0,
            "health_lane_strips": masks,
        }
    )
    shuffled = frames.sample(frac=1.0, random_state=1)
    delta = pd.Series(envelope.delta(shuffled), index=shuffled.index).sort_index().to_numpy()
    doubted = np.flatnonzero(delta < 0.5)
    assert doubted.tolist() == [*range(6, 14 + 1), n - 3], doubted
    stored = envelope.as_dict()
    again = HealthEnvelope.from_dict(json.loads(json.dumps(stored)))
    assert again.lane_hold_m == again.lane_confirm_m == 1.0
    del stored["lane"]["hold_m"], stored["lane"]["confirm_m"]  # a model.json of before both
    older = HealthEnvelope.from_dict(stored).delta(frames)
    assert np.flatnonzero(older < 0.5).tolist() == blocked


def test_dusty_frames_lose_the_confidence_the_network_alone_keeps(field_run, trained):
    _, run_dir = field_run
    _, result = trained
    run, model = load_run(run_dir), load_model(result.out_dir)
    assert set(HEALTH_COLUMNS) <= set(run.frames) and "health" in run.manifest
    validate(run.manifest, "run", where="run.json")
    assert model.health is not None and "health" in result.manifest
    assert {"health_lane_blocked_m", "health_lane_unusual_m"} <= set(model.health.high)
    validate(result.manifest, "model", where="model.json")
    # What the reviews score carries every column the envelope reads (its compatibility
    # rule reads the points' counts), so that they and `score` give one delta.
    from agrilog.evaluation.opening import score_models
    from agrilog.model.health import ENVELOPE_INPUTS
    from agrilog.model.score import score_run

    reviewed = score_models(run, [model])[0]
    assert set(ENVELOPE_INPUTS) <= set(reviewed.columns)
    scored = score_run(run, model).set_index("frame").loc[reviewed["frame"]]
    np.testing.assert_allclose(reviewed["delta"], scored["delta"])
    frames = run.kept.set_index("frame")
    core = frames.index[frames["in_row_flag"].fillna(False).astype(bool)]
    pick = set(core[:: max(1, len(core) // 24)][:24])
    rng = np.random.default_rng(2)
    clouds = {f: p for f, p in run.iter_clouds() if f in pick}
    clean_health = model.health.delta(frames.loc[sorted(clouds)])
    dusty = {f: _dust(p, rng) for f, p in clouds.items()}
    stats = pd.DataFrame(
        [cloud_health(p, int(frames.loc[f, "points_total"]), np.eye(3)) for f, p in dusty.items()]
    )
    images = np.stack([hough_image(p, model.hough) for p in dusty.values()])
    network_alone = model.rule.delta(model.score(images))
    combined = np.minimum(network_alone, model.health.delta(stats))
    assert (clean_health >= 0.5).mean() >= 0.9  # the detector leaves clean rows confident
    assert (combined < 0.5).mean() >= 0.9
    assert (combined < 0.5).mean() > (network_alone < 0.5).mean()


def test_a_cloud_that_lost_most_returns_is_measured_with_the_sensors_room():
    # 300 clouds of a 16-beam, 900-firing sensor: one saw only sky with its top beam (15
    # rings), one lost 70 % of its returns (its own firing estimate halves), one lost nearly
    # all (no estimate), one carries a stray ring value 300, and one is a dual-return cloud
    # with 20 000 points, 9 000 of them its firings' second returns.
    from agrilog.runs.align import _every_beams_room

    beams = np.full(300, 16)
    firings = np.full(300, 900)
    valid = np.full(300, 7200)
    second = np.zeros(300, int)
    beams[1], (firings[2], valid[2]), (firings[3], valid[3]), beams[4] = (
        15,
        (450, 4320),
        (0, 40),
        300,
    )
    valid[5], second[5] = 20_000, 9_000
    total = valid.copy()
    frames = pd.DataFrame(
        {
            "beams": beams,
            "firings": firings,
            "second_returns": second,
            "points_total": total,
            "points_valid": valid,
            "points_slots": np.maximum(total, beams * firings),
            "health_missing": 0.0,
        }
    )
    out = _every_beams_room(frames)
    assert set(out["points_slots"]) == {16 * 900}
    np.testing.assert_allclose(
        out["health_missing"].iloc[[0, 2, 3, 5]], [0.5, 0.7, 1 - 40 / 14400, 1 - 11_000 / 14400]
    )


def test_rain_on_a_sensor_whose_driver_drops_no_returns_is_caught(sim_factory, tmp_path):
    # Velodyne's (and Hesai's) drivers leave the no-returns out of the cloud, so before the
    # revolution's room was estimated, health_missing read 0 there and rain went unseen. The
    # envelope of the run's clean in-row frames is judged on its rain frames.
    from agrilog.runs.ingest import ingest

    sim = sim_factory(
        sensor="vlp-16",
        columns=900,
        layout=None,
        row_length=(12.0, 12.0),
        faults=("rain",),
        condition_rows="all",
    )
    frames = load_run(ingest([sim.log], tmp_path / "run").run_dir).kept
    truth = pd.read_parquet(sim.truth, columns=["stamp_ns", "in_row", "fault"])
    frames = frames.merge(truth, on="stamp_ns")
    inside = frames[frames["in_row"]]
    rain = inside[inside["fault"] == "rain"]
    clean = inside[inside["fault"].fillna("") == ""]
    assert (frames["points_slots"] > frames["points_total"]).all()
    assert set(frames["points_slots"]) == {16 * 900}  # every beam, where the top one saw sky
    # The drop-outs show in the estimated room's missing share, past every clean frame's...
    assert rain["health_missing"].median() > clean["health_missing"].quantile(0.995)
    # ...by less than a canopy gap moves it (RESOLUTION): the holes beside it catch rain.
    columns = ["health_missing", "points_slots", "health_holes"]
    envelope = fit_envelope(clean[columns], {"frames": len(clean)})
    assert envelope is not None and envelope.missing_of == "slots"
    assert len(rain) >= 20 and (envelope.delta(rain) < 0.5).mean() >= 0.9


@pytest.mark.parametrize(("sensor", "columns"), [("os1-16", 512), ("vlp-16", 900)])
def test_rain_in_a_wide_field_is_caught_by_its_holes_where_the_missing_share_hides_it(
    sim_factory, tmp_path, sensor, columns
):
    # Between two wide rows the share of rays that see nothing moves with the canopy and the
    # sky so much that rain's drop-outs stay inside its envelope; the one-point holes of the
    # ground beams do not move. Organized (ouster-ros) and no-return-dropping (Velodyne) clouds.
    from agrilog.runs.ingest import ingest

    sim = sim_factory(
        sensor=sensor,
        vineyard="wide",
        columns=columns,
        layout=None,
        row_length=(12.0, 12.0),
        faults=("rain",),
        condition_rows="all",
    )
    frames = load_run(ingest([sim.log], tmp_path / "run").run_dir).kept
    truth = pd.read_parquet(sim.truth, columns=["stamp_ns", "in_row", "fault", "row_id"])
    inside = frames.merge(truth, on="stamp_ns").query("in_row")
    rain = inside[inside["fault"] == "rain"]
    clean = inside[inside["fault"].fillna("") == ""]
    both = fit_envelope(clean[["health_missing", "health_holes"]], {"frames": len(clean)})
    assert both is not None and set(both.high) == {"health_missing", "health_holes"}
    assert len(rain) >= 20 and (both.delta(rain) < 0.5).mean() >= 0.95
    missing_alone = fit_envelope(clean[["health_missing"]], {"frames": len(clean)})
    assert missing_alone is not None and (missing_alone.delta(rain) < 0.5).mean() < 0.5
    # Fitted on the clean frames of every row but the last, judged on the last row's.
    held_out = clean["row_id"] == clean["row_id"].max()
    holes_alone = fit_envelope(clean.loc[~held_out, ["health_holes"]], {})
    assert holes_alone is not None and held_out.sum() >= 20
    assert (holes_alone.delta(rain) < 0.5).mean() >= 0.95
    assert (holes_alone.delta(clean[held_out]) == 1.0).mean() >= 0.98


def _scan_points(scan) -> np.ndarray:
    """A cast revolution as the decoded cloud: the returns' x, y, z, intensity."""
    hit = np.isfinite(scan.ranges)
    xyz = scan.ranges[hit][:, None] * scan.directions[hit]
    return np.column_stack([xyz, np.ones(len(xyz))]).astype(np.float32)


# A straddle robot in these 1.04 m rows has its wheels 0.52 m either side of the vine row: its
# lane is narrower than the default's 1.6 m robot. The bin stands beside the straddled canopy,
# below its top: from a sensor above the row's centre the canopy hides it (not asserted there).
@pytest.mark.parametrize(
    ("kind", "half_width", "seen"),
    [("narrow", 0.6, ("person", "vehicle")), ("wide", LANE_HALF_WIDTH_M, OBSTACLE_KINDS)],
)
def test_an_obstacle_in_the_lane_is_caught_and_clean_rows_stay_confident(kind, half_width, seen):
    # A seeded three-row scene and drive with a person, a bin and a vehicle in every in-row
    # pass, cast as simulate casts it (without writing a log). The lane statistic's envelope
    # is fitted on the in-row core of two rows driven without them, and judged on the third
    # row's core and on every obstacle frame.
    from agrilog.simulation.conditions import in_row_passes, place_conditions
    from agrilog.simulation.faults import cast_frame
    from agrilog.simulation.lidar import LidarModel
    from agrilog.simulation.profiles import sensor_profile
    from agrilog.simulation.scene import make_vineyard
    from agrilog.simulation.trajectory import plan_trajectory

    rng = np.random.default_rng(3)
    vineyard = make_vineyard(kind, 3, (20.0, 20.0), rng, (0.0, 0.0))
    trajectory = plan_trajectory(vineyard, rng)
    lever = sensor_profile("os1-16").mount(kind)
    lidar = LidarModel(columns=512)
    conditions = place_conditions(
        np.random.default_rng(7),
        vineyard,
        trajectory,
        faults=(),
        obstacles=OBSTACLE_KINDS,
        rows="all",
        lidar_x=lever[0],
        duration=trajectory.duration,
    )

    def stats(t: float, active: list) -> dict:
        pose = trajectory.at(np.array([t]))
        yaw = float(pose["yaw"][0])
        u = pose["u"][0] + np.cos(yaw) * lever[0]
        v = pose["v"][0] + np.sin(yaw) * lever[0]
        z = float(vineyard.ground(pose["u"], pose["v"])[0]) + lever[2]
        local = lidar.directions()
        scan = cast_frame(
            vineyard,
            lidar,
            np.array([u, v, z]),
            yaw,
            directions=local,
            local=local,
            active=active,
            rng=np.random.default_rng(int(t * 10)),
            condition_rng=np.random.default_rng(1),
        )
        return cloud_health(_scan_points(scan), scan.ranges.size, np.eye(3), half_width)

    clean, obstacle = {}, []
    for row, t0, t1 in in_row_passes(trajectory):
        core = np.arange(t0 + 5.0, t1 - 5.0, 0.25)  # more than 5 m inside the row ends
        clean.setdefault(row, []).extend(stats(t, []) for t in core)  # the same drive, no obstacle
    for c in conditions:
        obstacle.extend(
            {**stats(t, [c]), "kind": c.kind} for t in np.arange(c.start_s, c.end_s, 0.25)
        )
    fit = pd.DataFrame(clean[0] + clean[1])
    lane = [c for c in fit if c.startswith("health_lane")]
    envelope = fit_envelope(fit[lane], {"frames": len(fit)})
    assert envelope is not None and set(envelope.high) == {
        "health_lane_blocked_m",
        "health_lane_unusual_m",
    }
    held_out = envelope.delta(pd.DataFrame(clean[2]))
    frames = pd.DataFrame(obstacle)
    caught = pd.Series(envelope.delta(frames) < 0.5).groupby(frames["kind"]).mean()
    assert len(held_out) >= 20 and len(frames) >= 100
    assert (held_out >= 0.5).mean() >= 0.95
    assert (caught[list(seen)] >= 0.9).all(), caught


def test_a_run_ingested_unlike_the_models_training_runs_is_named(field_run, trained, tmp_path):
    # The model records how its training runs' statistics were taken; a run whose run.json
    # tells another ground fit and lane rule (an older ingest) is named when it is scored.
    import shutil
    import subprocess
    import sys

    from agrilog.model.health import health_pass, health_pass_warning

    _, run_dir = field_run
    _, result = trained
    model = load_model(result.out_dir)
    assert model.health.fitted_on["taken_with"] == health_pass(load_run(run_dir).manifest)
    assert (
        health_pass_warning(run_dir, load_run(run_dir).manifest, model.health, model.path) is None
    )
    old = tmp_path / "old-run"
    shutil.copytree(run_dir, old)
    manifest = json.loads((old / "run.json").read_text())
    del manifest["health"]["ground_fit"], manifest["health"]["lane"]["min_returns_over_strips"]
    (old / "run.json").write_text(json.dumps(manifest))
    done = subprocess.run(
        [sys.executable, "-m", "agrilog", "score", str(old), "--model", str(result.out_dir)],
        check=False,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stderr.splitlines() if "health statistics were taken" in line]
    assert len(lines) == 1 and "ground_fit, lane.min_returns_over_strips" in lines[0], lines
    # The reviews (evaluate, fuse, review, export) carry it in their warnings.
    from agrilog.evaluation.opening import open_scored_run

    sim, _ = field_run
    opened = open_scored_run(old, [result.out_dir], sim.field, rows=["all-test"])
    assert sum("health statistics were taken" in w for w in opened.warnings) == 1
    # Only the lane's width differs: the option is named, with both values.
    wide = json.loads((run_dir / "run.json").read_text())
    wide["health"]["lane"]["half_width_m"] = 0.5
    line = health_pass_warning(run_dir, wide, model.health, model.path)
    assert line is not None and "--lane-half-width 0.5" in line and "with 0.8" in line
    # A model of an earlier version records no pass: it says so instead of staying silent.
    older = model.health.as_dict()
    del older["fitted_on"]["taken_with"]
    line = health_pass_warning(
        run_dir, load_run(run_dir).manifest, HealthEnvelope.from_dict(older), model.path
    )
    assert line is not None and "does not record" in line


def test_a_run_of_another_lidar_than_training_is_warned_of(trained, field_run):
    # A model trained on one LiDAR meets another: its scores say "row end in view" everywhere
    # with no word of why. The room of a revolution tells the two apart.
    from types import SimpleNamespace

    from agrilog.model.health import other_sensor_warning
    from agrilog.model.store import load_model

    _, result = trained
    health = load_model(result.out_dir).health
    _, run_dir = field_run
    frames = pd.read_parquet(run_dir / "frames.parquet")
    trained_slots = health.fitted_on["points_slots_median"]
    assert trained_slots == frames["points_slots"].median()  # the same sensor: no word
    assert other_sensor_warning(run_dir, frames, health, result.out_dir) is None
    vlp16 = frames.assign(points_slots=16 * 1800)  # a VLP-16 at 10 Hz
    line = other_sensor_warning(run_dir, vlp16, health, result.out_dir)
    assert line is not None and "another LiDAR" in line and "28800 points" in line, line
    older = SimpleNamespace(fitted_on={"frames": 100})  # a model of an earlier version
    assert other_sensor_warning(run_dir, vlp16, older, result.out_dir) is None
