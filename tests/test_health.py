"""Sensor-health statistics at ingest and the health detector beside the network's rule."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from agrilog.hough.transform import hough_image
from agrilog.manifest import validate
from agrilog.model.health import HealthEnvelope, fit_envelope
from agrilog.model.store import load_model
from agrilog.runs.cloud_pass import cloud_health
from agrilog.runs.health import HEALTH_COLUMNS
from agrilog.runs.run import load_run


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


def test_envelope_is_one_sided_and_round_trips():
    rng = np.random.default_rng(1)
    values = pd.DataFrame(
        {"health_near": rng.uniform(0, 0.002, 300), "health_roll_deg": rng.normal(0.3, 0.1, 300)}
    )
    envelope = fit_envelope(values, {"frames": 300})
    assert envelope is not None and set(envelope.high) == {"health_near", "health_roll_deg"}
    probe = pd.DataFrame({"health_near": [0.0, 0.001, 0.2], "health_roll_deg": [0.0, 0.3, 0.3]})
    delta = envelope.delta(probe)
    assert delta[0] == 1.0 and delta[1] == 1.0 and delta[2] == 0.0
    again = HealthEnvelope.from_dict(json.loads(json.dumps(envelope.as_dict())))
    np.testing.assert_array_equal(again.delta(probe), delta)
    # Frames without the statistics (older runs): no evidence, full confidence.
    assert not envelope.applies(pd.DataFrame({"frame": [1]}))


def test_dusty_frames_lose_the_confidence_the_network_alone_keeps(field_run, trained):
    _, run_dir = field_run
    _, result = trained
    run, model = load_run(run_dir), load_model(result.out_dir)
    assert set(HEALTH_COLUMNS) <= set(run.frames) and "health" in run.manifest
    validate(run.manifest, "run", where="run.json")
    assert model.health is not None and "health" in result.manifest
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
