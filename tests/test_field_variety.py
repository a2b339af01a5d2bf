"""Field variety: spacing, canopy from winter to summer, missing vines and gaps, slopes, orchards."""

import numpy as np
import pandas as pd
import pytest

from agrilog.errors import ConfigError
from agrilog.simulation.lidar import KIND_CANOPY, KIND_GROUND, LidarModel, cast
from agrilog.simulation.scene import FieldVariety, make_vineyard
from agrilog.simulation.simulate import simulate

from .conftest import small_config

MODEL = LidarModel(columns=512)


def field(kind="wide", **variety):
    return make_vineyard(
        kind,
        3,
        (20.0, 20.0),
        np.random.default_rng(5),
        (0.0, 0.0),
        bend_rng=np.random.default_rng(6),
        variety=FieldVariety(**variety),
    )


def scan_in_row(vineyard, height=1.3, seed=0):
    row = vineyard.worked_rows[1]
    origin = np.array([0.5 * (row.u_start + row.u_end), row.v, height])
    return cast(vineyard, MODEL, origin, 0.0, np.random.default_rng(seed))


def test_spacing_is_set_and_orchards_stand_tall_and_thick():
    assert field("wide", spacing_m=3.5).spacing == 3.5
    assert field("narrow", spacing_m=1.0).spacing == 1.0
    orchard = field("orchard")
    assert 3.0 <= orchard.spacing <= 3.5
    assert all(r.canopy_high > 2.5 and r.thickness > 0.8 for r in orchard.vine_rows)
    assert max(np.diff(orchard.vine_rows[0].posts_u)) > 8.0


def test_winter_vines_return_far_less_canopy_than_summer():
    def canopy_hits(level):
        return int((scan_in_row(field(canopy=level)).kind == KIND_CANOPY).sum())

    winter, summer = canopy_hits(0.0), canopy_hits(1.0)
    assert summer > 2 * winter and winter > 0
    assert field(canopy=0.0).vine_rows[0].canopy_high < 1.2


def test_long_gaps_and_missing_vines():
    gappy = field(missing=0.3, long_gaps=2)
    for row in gappy.vine_rows:
        widths = row.gaps[:, 1] - row.gaps[:, 0]
        assert widths.max() >= 2.0 and (row.gaps[1:, 0] > row.gaps[:-1, 1]).all()
        inside = (row.vines_u[:, None] >= row.gaps[None, :, 0]) & (
            row.vines_u[:, None] <= row.gaps[None, :, 1]
        )
        assert not inside.any()
    assert sum(len(r.vines_u) for r in gappy.vine_rows) < 0.8 * sum(
        len(r.vines_u) for r in field().vine_rows
    )


def test_on_a_slope_the_robot_tilts_with_the_ground():
    flat, slope = scan_in_row(field()), scan_in_row(field(slope_deg=10.0))
    for scan in (flat, slope):
        ground = (scan.kind == KIND_GROUND) & np.isfinite(scan.ranges)
        xyz = scan.ranges[ground][:, None] * scan.directions[ground]
        along = np.polyfit(xyz[:, 0], xyz[:, 2], 1)[0]
        assert abs(along) < 0.03  # the sensor rides on the plane: the ground looks level
    assert not np.array_equal(np.isfinite(flat.ranges), np.isfinite(slope.ranges))


def test_slope_raises_the_altitude_along_the_rows(sim_factory):
    sloped = pd.read_parquet(sim_factory(slope_deg=6.0, max_duration_s=6.0).truth)
    flat = pd.read_parquet(sim_factory(max_duration_s=6.0).truth)
    # The same scene and drive: the altitudes differ by the plane alone.
    np.testing.assert_allclose(sloped["u"], flat["u"])
    rising = np.polyfit(sloped["u"], sloped["z"] - flat["z"], 1)[0]
    assert rising == pytest.approx(np.tan(np.radians(6.0)), abs=1e-6)


def test_bad_field_options_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"--spacing 4\.0"):
        simulate(small_config(spacing_m=4.0), tmp_path / "x")
    with pytest.raises(ConfigError, match="--canopy 2"):
        simulate(small_config(canopy=2.0), tmp_path / "y")
