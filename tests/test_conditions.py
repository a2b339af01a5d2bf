"""Faults and obstacles: placed inside in-row passes, seeded, and doing what they say to a scan."""

import json

import numpy as np
import pandas as pd
import pytest

from agrilog.errors import ConfigError
from agrilog.simulation.conditions import (
    FAULT_KINDS,
    OBSTACLE_KINDS,
    in_row_passes,
    parse_kinds,
    place_conditions,
)
from agrilog.simulation.faults import cast_frame
from agrilog.simulation.lidar import KIND_GROUND, KIND_OBSTACLE, LidarModel
from agrilog.simulation.scene import make_vineyard
from agrilog.simulation.trajectory import plan_trajectory

from .conftest import small_config

LEVER = (0.9, 0.0, 2.3)
MODEL = LidarModel(columns=512)


@pytest.fixture(scope="module")
def field():
    rng = np.random.default_rng(3)
    vineyard = make_vineyard("narrow", 3, (15.0, 15.0), rng, (0.0, 0.0))
    trajectory = plan_trajectory(vineyard, rng)
    return vineyard, trajectory


def place(field, rows="all", seed=7, faults=FAULT_KINDS, obstacles=OBSTACLE_KINDS):
    vineyard, trajectory = field
    return place_conditions(
        np.random.default_rng(seed),
        vineyard,
        trajectory,
        faults=faults,
        obstacles=obstacles,
        rows=rows,
        lidar_x=LEVER[0],
        duration=trajectory.duration,
    )


def frame(field, t, active, seed=0):
    """The scan at run time t, as simulate casts it (sensor frame = base axes, level mount)."""
    vineyard, trajectory = field
    pose = trajectory.at(np.array([t]))
    yaw = float(pose["yaw"][0])
    u, v = pose["u"][0] + np.cos(yaw) * LEVER[0], pose["v"][0] + np.sin(yaw) * LEVER[0]
    z = float(vineyard.ground(pose["u"], pose["v"])[0]) + LEVER[2]
    local = MODEL.directions()
    return cast_frame(
        vineyard,
        MODEL,
        np.array([u, v, z]),
        yaw,
        directions=local,
        local=local,
        active=active,
        rng=np.random.default_rng(seed),
        condition_rng=np.random.default_rng(seed + 1),
    )


def test_conditions_lie_in_in_row_passes_and_are_seeded(field):
    conditions = place(field)
    passes = in_row_passes(field[1])
    rows = {r.row_id: k for k, r in enumerate(field[0].worked_rows)}
    assert len(conditions) == len(passes) * (len(FAULT_KINDS) + len(OBSTACLE_KINDS))
    for c in conditions:
        assert any(k == rows[c.row_id] and t0 <= c.start_s < c.end_s <= t1 for k, t0, t1 in passes)
    starts = np.array([c.start_s for c in conditions])
    ends = np.array([c.end_s for c in conditions])
    assert (starts[1:] >= ends[:-1]).all()  # one condition at a time
    assert [c.start_s for c in place(field)] == list(starts)
    assert [c.start_s for c in place(field, seed=8)] != list(starts)
    test_only = place(field, rows="test")
    assert test_only and {c.role for c in test_only} == {"test"}


def test_too_many_conditions_for_a_pass_are_refused(field):
    with pytest.raises(ConfigError, match="do not fit"):
        place(field, faults=FAULT_KINDS * 3)
    with pytest.raises(ConfigError, match="--faults 'smoke'"):
        parse_kinds("dust,smoke", FAULT_KINDS, "--faults")
    assert parse_kinds("all", OBSTACLE_KINDS, "--obstacles") == OBSTACLE_KINDS


def of_kind(conditions, kind):
    return next(c for c in conditions if c.kind == kind)


def mid(c):
    return 0.5 * (c.start_s + c.end_s)


def test_occlusion_blanks_its_sector(field):
    fault = of_kind(place(field), "occlusion")
    clean, faulty = frame(field, mid(fault), []), frame(field, mid(fault), [fault])
    az = np.degrees(np.arctan2(clean.directions[..., 1], clean.directions[..., 0]))
    off = np.abs((az - fault.params["centre_deg"] + 180) % 360 - 180)
    sector = off < fault.params["width_deg"] / 2
    assert np.isfinite(clean.ranges[sector]).sum() > 100
    assert not np.isfinite(faulty.ranges[sector]).any()
    assert np.isfinite(faulty.ranges[~sector]).sum() == np.isfinite(clean.ranges[~sector]).sum()


def test_dust_adds_near_returns(field):
    fault = of_kind(place(field), "dust")
    clean, faulty = frame(field, mid(fault), []), frame(field, mid(fault), [fault])
    near = lambda scan: int((scan.ranges < 1.5).sum())  # noqa: E731
    assert near(faulty) > near(clean) + 0.05 * faulty.ranges.size


def test_rain_drops_returns_sparsely(field):
    fault = of_kind(place(field), "rain")
    clean, faulty = frame(field, mid(fault), []), frame(field, mid(fault), [fault])
    kept = np.isfinite(faulty.ranges).sum() / np.isfinite(clean.ranges).sum()
    assert 0.6 < kept < 0.95


def test_dropout_returns_nothing(field):
    fault = of_kind(place(field), "dropout")
    assert not np.isfinite(frame(field, mid(fault), [fault]).ranges).any()


def ground_plane(scan):
    """Slopes along x and y of the ground returns, in the frame the sensor reports them."""
    on_ground = (scan.kind == KIND_GROUND) & np.isfinite(scan.ranges)
    xyz = scan.ranges[on_ground][:, None] * scan.directions[on_ground]
    design = np.column_stack([np.ones(len(xyz)), xyz[:, 0], xyz[:, 1]])
    _, along, across = np.linalg.lstsq(design, xyz[:, 2], rcond=None)[0]
    return along, across


def test_tilt_tilts_the_ground_the_sensor_sees(field):
    fault = of_kind(place(field), "tilt")
    clean, faulty = frame(field, mid(fault), []), frame(field, mid(fault), [fault])
    pitch = np.radians(fault.params["pitch_deg"])
    roll = np.radians(fault.params["roll_deg"])
    assert np.abs(ground_plane(clean)).max() < 0.03
    # Knocked nose-down by `pitch`, the sensor sees the ground ahead rise by about tan(pitch);
    # rolled by `roll` (left side up), the ground on its left falls.
    along, across = ground_plane(faulty)
    assert along == pytest.approx(np.tan(pitch), abs=0.03)
    assert across == pytest.approx(-np.tan(roll), abs=0.03)
    assert np.hypot(pitch, roll) > np.radians(3.5)


@pytest.mark.parametrize("kind", OBSTACLE_KINDS)
def test_obstacles_are_hit_ahead_while_they_stand(field, kind):
    obstacle = of_kind(place(field), kind)
    # Seen from its appearance until it is so close that it slips under the lowest beam.
    scan = frame(field, obstacle.start_s + 0.2, [obstacle])
    hit = scan.kind == KIND_OBSTACLE
    assert hit.sum() >= 5  # a low bin meets one or two of 16 beams at 512 columns
    x = scan.ranges[hit] * scan.directions[hit][:, 0]
    ahead = np.cos(float(field[1].at(np.array([obstacle.end_s]))["yaw"][0]))
    assert (np.sign(ahead) * x > 0).all() and np.median(np.abs(x)) < 7.0
    assert not (frame(field, obstacle.start_s + 0.2, []).kind == KIND_OBSTACLE).any()


def test_simulate_marks_every_interval_in_truth(sim_factory):
    result = sim_factory(
        rows=3,
        row_length=(15.0, 15.0),
        faults=("occlusion",),
        obstacles=("bin",),
        condition_rows="all",
        max_duration_s=28.0,
    )
    truth = pd.read_parquet(result.truth)
    listed = json.loads((result.out_dir / "simulation.json").read_text())["conditions"]
    assert [c["kind"] for c in listed] == [c.kind for c in result.conditions]
    assert {c["kind"] for c in listed} == {"occlusion", "bin"}
    for c in listed:
        inside = truth["stamp_ns"].between(c["start_ns"], c["end_ns"])
        column = "fault" if c["category"] == "fault" else "obstacle"
        assert inside.sum() >= 10 and (truth.loc[inside, column] == c["kind"]).all()
        assert truth.loc[inside, "in_row"].all()
    marked = (truth["fault"] != "") | (truth["obstacle"] != "")
    assert marked.sum() == sum(
        truth["stamp_ns"].between(c["start_ns"], c["end_ns"]).sum() for c in listed
    )
    occluded = truth["fault"] == "occlusion"
    assert (
        truth.loc[occluded, "returns"].mean()
        < 0.9 * truth.loc[~marked & truth["in_row"], "returns"].mean()
    )
    # returns on an obstacle only while one stands there, and on most of its frames
    binned = truth["obstacle"] == "bin"
    assert (truth.loc[~binned, "obstacle_returns"] == 0).all()
    assert (truth.loc[binned, "obstacle_returns"] > 0).mean() > 0.5
    # ...never more than the rays that would reach it with nothing in the way, and those only
    # while it stands there (close in front, it passes under the lowest beam: none)
    assert (truth.loc[~binned, "obstacle_rays"] == 0).all()
    assert (truth.loc[binned, "obstacle_rays"] > 0).mean() > 0.5
    assert (truth["obstacle_returns"] <= truth["obstacle_rays"]).all()


def test_obstacle_rays_count_what_nothing_hides():
    """A 1 m cube 5 m ahead, with no scene around it: the rays through its face, counted."""
    from agrilog.simulation.raycast import OBSTACLE_BOX, obstacle_rays

    # A fan of rays from 1 m up, level and at 0.1 degree steps of azimuth: the cube's near face
    # (x = 5, y in [-0.5, 0.5], z in [0, 1]) spans atan(0.5 / 5) = 5.71 degrees either side.
    az = np.radians(np.arange(-30.0, 30.05, 0.1))
    rays = np.ascontiguousarray(np.stack([np.cos(az), np.sin(az), np.zeros_like(az)]))
    cube = np.array([[OBSTACLE_BOX, 5.0, 6.0, -0.5, 0.5, 1.0]])
    origin = np.array([0.0, 0.0, 0.5])
    inside = int((np.abs(np.degrees(az)) < np.degrees(np.arctan(0.5 / 5.0))).sum())
    still = np.zeros(az.size)  # no range noise
    assert obstacle_rays(rays, origin, cube, still, (0.3, 100.0)) == inside
    assert obstacle_rays(rays, origin, cube, still, (0.3, 4.0)) == 0  # beyond the sensor's range
    # the range noise moves a ray across the limit as it moves the ray's return
    assert obstacle_rays(rays, origin, cube, still + 1.0, (0.3, 5.5)) == 0
    above = np.array([0.0, 0.0, 1.5])  # level rays over the cube's top
    assert obstacle_rays(rays, above, cube, still, (0.3, 100.0)) == 0


def test_bad_condition_is_refused(tmp_path):
    from agrilog.simulation.simulate import simulate

    with pytest.raises(ConfigError, match="--faults 'smoke'"):
        simulate(small_config(faults=("smoke",)), tmp_path / "x")
    with pytest.raises(ConfigError, match="no complete in-row pass of a test row"):
        simulate(small_config(faults=("dust",), max_duration_s=5.0), tmp_path / "y")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
