import json

import numpy as np
import pandas as pd
import pytest
from shapely.geometry import shape

from agrilog.errors import ConfigError
from agrilog.logs.pointcloud import cloud_points
from agrilog.logs.sources import open_logs
from agrilog.manifest import sha256_of
from agrilog.simulation.simulate import simulate

from .conftest import small_config

SHORT = 5.0  # seconds of run: enough for the seed to reach every kind of draw of the scene


def test_same_seed_same_log(tmp_path, sim_factory):
    first = sim_factory(max_duration_s=SHORT)
    again = simulate(small_config(max_duration_s=SHORT), tmp_path / "again")
    assert sha256_of(again.log) == sha256_of(first.log)
    pd.testing.assert_frame_equal(pd.read_parquet(again.truth), pd.read_parquet(first.truth))


def test_other_seed_other_log(sim_factory):
    other = sim_factory(seed=4, max_duration_s=SHORT)
    assert sha256_of(other.log) != sha256_of(sim_factory(max_duration_s=SHORT).log)


def test_field_geojson_rows(sim_mcap):
    field = json.loads(sim_mcap.field.read_text())
    assert field["type"] == "FeatureCollection"
    ids = [f["properties"]["id"] for f in field["features"]]
    assert len(ids) == 2 and len(set(ids)) == 2
    for feature in field["features"]:
        line = shape(feature["geometry"])
        assert line.geom_type == "LineString"
        lon, lat = line.coords[0]
        assert 3.9 < lon < 4.0 and 49.0 < lat < 49.1
        assert 1.0 <= feature["properties"]["spacing_m"] <= 1.5
    assert {f["properties"]["role"] for f in field["features"]} == {"train", "test"}


@pytest.mark.parametrize(("kind", "lo", "hi"), [("narrow", 1.0, 1.5), ("wide", 2.0, 3.0)])
def test_vineyard_spacing(sim_factory, kind, lo, hi):
    result = sim_factory(vineyard=kind, max_duration_s=1.0)  # the field is drawn in full
    assert lo <= result.vineyard.spacing <= hi


def test_truth_covers_rows_and_uturns(sim_mcap):
    truth = pd.read_parquet(sim_mcap.truth)
    assert set(truth["segment"]) >= {"approach", "row", "uturn", "exit"}
    assert truth["in_row"].any() and not truth["in_row"].all()
    dt = np.diff(truth["stamp_ns"].to_numpy()) / 1e9
    assert np.allclose(dt, 0.1, atol=0.002)  # 10 Hz LiDAR


def test_ouster_layout_is_organized_with_nan_returns(sim_factory):
    result = sim_factory(layout="ouster", max_duration_s=3.0)
    with open_logs([result.log]) as logs:
        raw = next(iter(logs.messages(["/ouster/points"])))
        msg = logs.deserialize(raw)
    assert (msg.height, msg.width, msg.point_step) == (16, 512, 48)
    assert [f.name for f in msg.fields] == [
        "x",
        "y",
        "z",
        "intensity",
        "t",
        "reflectivity",
        "ring",
        "ambient",
        "range",
    ]
    assert [f.offset for f in msg.fields] == [0, 4, 8, 16, 20, 24, 26, 28, 32]
    xyz = np.frombuffer(msg.data.tobytes(), np.float32).reshape(-1, 12)[:, :3]
    assert np.isnan(xyz).any()  # sky and out-of-range rays return nothing
    points, total = cloud_points(msg)
    assert total == 16 * 512 and 0 < len(points) < total


def test_southern_hemisphere(sim_factory):
    result = sim_factory(origin=(-33.93, 18.86), max_duration_s=3.0)
    field = json.loads(result.field.read_text())
    lon, lat = field["features"][0]["geometry"]["coordinates"][0]
    assert lat == pytest.approx(-33.93, abs=0.01) and lon == pytest.approx(18.86, abs=0.01)


def test_gnss_outages_degrade_fixes(sim_factory):
    result = sim_factory(gnss_outages=2)
    with open_logs([result.log]) as logs:
        statuses = [logs.deserialize(m).status.status for m in logs.messages(["/gnss/fix"])]
    assert {2, 0, -1} <= set(statuses)


def test_bad_config_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="--columns 300"):
        simulate(small_config(columns=300), tmp_path / "x")
    assert not (tmp_path / "x").exists()
