"""The compiled ray caster gives the scans of the numpy caster it replaced, draw for draw."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from agrilog.simulation.conditions import Obstacle
from agrilog.simulation.faults import tilt_matrix
from agrilog.simulation.lidar import (
    KIND_CANOPY,
    KIND_GROUND,
    KIND_OBSTACLE,
    KIND_POST,
    KIND_TREE,
    KIND_TRUNK,
    LidarModel,
    cast,
)
from agrilog.simulation.profiles import sensor_profile
from agrilog.simulation.scene import FieldVariety, make_vineyard
from agrilog.simulation.trajectory import plan_trajectory

_spec = importlib.util.spec_from_file_location(
    "reference_cast", Path(__file__).resolve().parents[1] / "benchmarks" / "reference_cast.py"
)
reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(reference)

OBSTACLES = (Obstacle(6.0, 0.4, 0.3, 0.3, 1.7, radius=0.25), Obstacle(9.0, -0.3, 0.5, 0.4, 0.9))


@pytest.mark.parametrize(
    "case",
    [
        ("narrow", "os1-16", 0.0, 0.0, False, False),
        ("narrow", "os1-16", 0.15, 0.0, False, False),
        ("wide", "vlp-16", 0.0, 6.0, True, False),
        ("orchard", "os0-32", 0.0, 0.0, False, True),
    ],
)
def test_compiled_caster_matches_the_reference(case):
    kind, sensor, bend_m, slope_deg, obstacles, tilted = case
    rng = np.random.default_rng(11)
    vineyard = make_vineyard(
        kind,
        2,
        (15.0, 15.0),
        rng,
        (0.0, 0.0),
        bend_m=bend_m,
        bend_rng=np.random.default_rng(12),
        variety=FieldVariety(slope_deg=slope_deg, cross_slope_deg=slope_deg / 2, missing=0.2),
    )
    profile = sensor_profile(sensor)
    model = LidarModel(
        columns=profile.columns[0],
        elevations_deg=profile.elevations_deg,
        max_range=profile.max_range_m,
        min_range=profile.min_range_m,
        range_sigma=profile.range_sigma_m,
    )
    directions = model.directions()
    if tilted:
        directions = directions @ tilt_matrix({"roll_deg": 4.0, "pitch_deg": -6.0}).T
    drive = plan_trajectory(vineyard, rng)
    pose = drive.at(np.linspace(0.5, drive.duration - 0.5, 6))
    solids = OBSTACLES if obstacles else ()
    seen = set()
    for k in range(6):
        u, v, yaw = float(pose["u"][k]), float(pose["v"][k]), float(pose["yaw"][k])
        origin = np.array([u, v, float(vineyard.ground(np.array(u), np.array(v))) + 0.9])
        scans, states = [], []
        for caster in (cast, reference.cast_reference):
            gen = np.random.default_rng([k, 7])
            scans.append(
                caster(vineyard, model, origin, yaw, gen, directions=directions, obstacles=solids)
            )
            states.append(gen.bit_generator.state["state"]["state"])
        fast, ref = scans
        assert states[0] == states[1]  # the same draws, in the same sizes and order
        assert (fast.kind != ref.kind).mean() <= 1e-4
        both = np.isfinite(fast.ranges) & np.isfinite(ref.ranges)
        assert (np.isfinite(fast.ranges) != np.isfinite(ref.ranges)).mean() <= 1e-4
        np.testing.assert_allclose(fast.ranges[both], ref.ranges[both], rtol=0, atol=1e-9)
        seen |= set(np.unique(ref.kind).tolist())
    assert {KIND_GROUND, KIND_CANOPY} <= seen and {KIND_TRUNK, KIND_POST, KIND_TREE} & seen
    if obstacles:
        assert KIND_OBSTACLE in seen
