import numpy as np
import pytest
from pyproj import Proj

from agrilog.errors import GeometryError
from agrilog.geo.projection import utm_projection


@pytest.mark.parametrize(
    ("lat", "lon", "epsg"),
    [(49.06, 3.94, 32631), (-33.9, 18.9, 32734), (44.8, -0.6, 32630), (-41.3, 174.8, 32760)],
)
def test_zone_of_point(lat, lon, epsg):
    assert utm_projection(lat, lon).epsg == epsg


def test_round_trip_is_millimetric():
    p = utm_projection(-33.9, 18.9)
    lon, lat = np.array([18.9, 18.91]), np.array([-33.9, -33.91])
    x, y = p.to_xy(lon, lat)
    lon2, lat2 = p.to_lonlat(x, y)
    assert np.allclose(lon, lon2, atol=1e-9) and np.allclose(lat, lat2, atol=1e-9)
    assert (y > 6e6).all()  # false northing of a southern zone


@pytest.mark.parametrize(("lat", "lon"), [(49.06, 5.9), (49.06, 0.2), (-33.9, 18.9)])
def test_grid_convergence_matches_pyproj(lat, lon):
    p = utm_projection(lat, lon)
    expected = Proj(p._forward.target_crs).get_factors(lon, lat).meridian_convergence
    got = np.degrees(p.true_north_angle(lon, lat) - np.pi / 2)
    assert got == pytest.approx(expected, abs=1e-4)
    # ENU yaw and grid yaw are inverse of each other.
    assert p.enu_yaw(p.grid_yaw(0.3, lon, lat), lon, lat) == pytest.approx(0.3)


def test_outside_utm_is_refused():
    with pytest.raises(GeometryError, match="outside the UTM domain"):
        utm_projection(88.0, 0.0)
