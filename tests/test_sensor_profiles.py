"""Every sensor profile simulates, writes its driver's layout, and ingests to points in place."""

import numpy as np
import pytest

from agrilog.logs.layouts import LAYOUTS
from agrilog.logs.sources import open_logs
from agrilog.runs.ingest import ingest
from agrilog.runs.run import load_run
from agrilog.simulation.profiles import PROFILES
from agrilog.simulation.simulate import simulate

from .conftest import small_config

# The fewest columns each sensor offers: a few seconds of cloud for each.
TINY = {name: min(p.columns) for name, p in PROFILES.items()}


@pytest.fixture(scope="module")
def profile_runs(tmp_path_factory):
    """A 1.5 s straddle run per sensor, simulated in its driver's layout and ingested."""
    runs = {}
    for name in PROFILES:
        root = tmp_path_factory.mktemp(name)
        config = small_config(
            sensor=name,
            columns=TINY[name],
            layout=None,
            max_duration_s=1.5,
            rows=3,
            row_length=(15.0, 15.0),
        )
        sim = simulate(config, root / "sim")
        runs[name] = (config, sim, ingest([sim.log], root / "run"))
    return runs


@pytest.mark.parametrize("name", list(PROFILES))
def test_cloud_has_the_drivers_layout(profile_runs, name):
    profile = PROFILES[name]
    _, sim, _ = profile_runs[name]
    layout = LAYOUTS[profile.layout]
    with open_logs([sim.log]) as logs:
        raw = next(iter(logs.messages([profile.topic])))
        msg = logs.deserialize(raw)
    assert msg.header.frame_id == profile.frame
    assert msg.point_step == layout.point_step
    assert [(f.name, f.offset, f.datatype) for f in msg.fields] == list(layout.fields)
    data = np.frombuffer(bytes(msg.data), layout.dtype())
    if layout.organized:
        assert (msg.height, msg.width) == (profile.beams, TINY[name])
        assert np.isnan(data["x"]).any()  # no-returns kept as NaN
        rings = data["ring"].reshape(profile.beams, -1)[:, 0]
        assert list(rings) == list(range(profile.beams))  # ring 0 is the top beam
    else:
        assert msg.height == 1 and 0 < msg.width < profile.beams * TINY[name]
        assert np.isfinite(data["x"]).all()  # no-returns dropped
        assert set(np.unique(data["ring"])) <= set(range(profile.beams))
    if profile.layout == "velodyne":
        # ring 0 is the lowest beam: its points lie below the others
        low = data["z"][data["ring"] == 0] / np.hypot(data["x"], data["y"])[data["ring"] == 0]
        high = data["z"][data["ring"] == 15] / np.hypot(data["x"], data["y"])[data["ring"] == 15]
        assert np.median(low) < np.median(high)
        assert data["time"].min() >= 0 and data["time"].max() < 0.1
    if profile.layout == "hesai":
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert abs(data["timestamp"].min() - stamp) < 1e-3 and np.ptp(data["timestamp"]) < 0.1


@pytest.mark.parametrize("name", list(PROFILES))
def test_ingest_keeps_clouds_with_points_where_the_scene_put_them(profile_runs, name):
    config, sim, result = profile_runs[name]
    run = load_run(result.run_dir)
    assert len(run.kept) >= 0.8 * sim.clouds
    lever = config.resolved_levers()[0]
    xs, zs = [], []
    for _, points in run.iter_clouds():
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        # The inter-row ground ahead (base_link axes, origin at the sensor): the robot
        # straddles a vine row, the next rows stand a metre or more to the sides.
        band = (x > 2.0) & (x < 25.0) & (np.abs(y) > 0.3) & (np.abs(y) < 0.6)
        xs.append(x[band])
        zs.append(z[band])
    x, z = np.concatenate(xs), np.concatenate(zs)
    bins = np.floor(x).astype(int)
    lows = [
        (b + 0.5, np.percentile(z[bins == b], 10))
        for b in np.unique(bins)
        if (bins == b).sum() >= 5
    ]
    assert len(lows) >= 3
    slope, height = np.polyfit(*np.array(lows).T, 1)
    # The mount's pitch is undone by ingest: the ground is level and as far down as mounted.
    assert abs(slope) < 0.03
    lift = 0.036 if PROFILES[name].ouster_frames else 0.0
    assert abs(height + lever[2] + lift) < 0.3
