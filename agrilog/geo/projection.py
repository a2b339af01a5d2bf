"""WGS84 <-> UTM with pyproj, and the heading correction between true and grid north.

A run is worked in the UTM zone of its first fix (southern zones included). Headings from an IMU
or a dual-antenna receiver are ENU yaw against *true* east; on the UTM grid the same direction has
another angle (meridian convergence, about 2 degrees 3 degrees away from a central meridian), so
every yaw that crosses this boundary goes through `Projection.grid_yaw`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from pyproj import CRS, Transformer
from pyproj.aoi import AreaOfInterest
from pyproj.database import query_utm_crs_info
from pyproj.transformer import TransformerGroup

from agrilog.errors import GeometryError

_NORTH_STEP_DEG = 1e-5  # about 1.1 m: small enough to be local, large enough for float64


@dataclass(frozen=True)
class Projection:
    """One projected CRS with its forward and inverse transformers (reused, never rebuilt)."""

    epsg: int
    name: str
    _forward: Transformer = field(repr=False, compare=False)
    _inverse: Transformer = field(repr=False, compare=False)
    # west, south, east, north (degrees): where the CRS is meant for (a UTM zone's 6 degrees)
    area: tuple[float, float, float, float] | None = field(default=None, compare=False)

    @classmethod
    def from_epsg(cls, epsg: int) -> Projection:
        """Build the projection of an EPSG code (e.g. 32631 for UTM 31N)."""
        crs = CRS.from_epsg(epsg)
        use = crs.area_of_use
        return cls(
            epsg=epsg,
            name=crs.name,
            _forward=Transformer.from_crs("EPSG:4326", crs, always_xy=True),
            _inverse=Transformer.from_crs(crs, "EPSG:4326", always_xy=True),
            area=None if use is None else (use.west, use.south, use.east, use.north),
        )

    def covers(self, lat: float, lon: float) -> bool:
        """Whether the point lies in the CRS's area of use (True where that is unknown)."""
        if self.area is None:
            return True
        west, south, east, north = self.area
        return west <= lon <= east and south <= lat <= north

    def to_xy(self, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project longitudes and latitudes (degrees) to easting and northing (metres)."""
        x, y = self._forward.transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(x, float), np.asarray(y, float)

    def to_lonlat(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inverse of `to_xy`."""
        lon, lat = self._inverse.transform(np.asarray(x, float), np.asarray(y, float))
        return np.asarray(lon, float), np.asarray(lat, float)

    def true_north_angle(self, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        """Angle of true north on the grid, counter-clockwise from grid east (radians)."""
        lon = np.asarray(lon, float)
        lat = np.asarray(lat, float)
        x0, y0 = self.to_xy(lon, lat)
        x1, y1 = self.to_xy(lon, lat + _NORTH_STEP_DEG)
        return np.arctan2(y1 - y0, x1 - x0)

    def grid_yaw(self, enu_yaw: np.ndarray, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        """Convert ENU yaw (true east = 0, CCW) to yaw on the UTM grid."""
        return np.asarray(enu_yaw, float) + (self.true_north_angle(lon, lat) - np.pi / 2)

    def enu_yaw(self, grid_yaw: np.ndarray, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        """Inverse of `grid_yaw`."""
        return np.asarray(grid_yaw, float) - (self.true_north_angle(lon, lat) - np.pi / 2)


def utm_projection(lat: float, lon: float) -> Projection:
    """Return the WGS84 UTM zone that contains a point (north or south)."""
    if not (np.isfinite(lat) and np.isfinite(lon)) or abs(lat) > 84 or abs(lon) > 180:
        raise GeometryError(f"latitude/longitude {lat}, {lon} is outside the UTM domain")
    infos = query_utm_crs_info(
        datum_name="WGS 84",
        area_of_interest=AreaOfInterest(lon, lat, lon, lat),
        contains=True,
    )
    if not infos:
        raise GeometryError(f"no UTM zone found for latitude/longitude {lat}, {lon}")
    # On a zone boundary two zones match; the lower EPSG code is the western one, as good as any.
    code = min(int(info.code) for info in infos if info.auth_name == "EPSG")
    return Projection.from_epsg(code)


def conversion_warning(source: CRS, epsg: int, lon: np.ndarray, lat: np.ndarray) -> str | None:
    """A word when PROJ can bring `source` to the run's CRS only roughly where the points lie.

    A field surveyed in an old local datum (NAD27, DHDN, OSGB36) reaches WGS 84 through a
    datum shift whose accuracy PROJ knows; the best one for an area often needs a grid file
    that pyproj does not ship, and PROJ then falls back to a shift metres worse, or to none
    (a "ballpark" offset). Either moves every row by metres, which the labels and the lateral
    errors would take as the robot's. None: no such word (WGS 84 itself, ETRS89, a grid at hand).
    """
    target = CRS.from_epsg(epsg)
    if source.equals(CRS.from_epsg(4326)) or source.equals(target):
        return None
    lon, lat = np.asarray(lon, float), np.asarray(lat, float)
    finite = np.isfinite(lon) & np.isfinite(lat)
    if not finite.any():
        return None
    area = AreaOfInterest(
        lon[finite].min(), lat[finite].min(), lon[finite].max(), lat[finite].max()
    )
    with warnings.catch_warnings():  # pyproj says the same of a missing grid as a UserWarning
        warnings.simplefilter("ignore")
        group = TransformerGroup(source, target, always_xy=True, area_of_interest=area)
    used = group.transformers[0] if group.transformers else None
    shift = (
        " + ".join(o.name for o in used.operations or () if o.type_name == "Transformation")
        if used is not None
        else ""
    ) or "no datum shift"
    if used is None or used.accuracy < 0:
        return (
            f"PROJ knows no datum shift from {source.name} to {target.name} for these "
            f"coordinates ({shift}): the rows may sit metres off; export the field in WGS 84, "
            "or in the datum the RTK corrections are given in"
        )
    if group.best_available:
        return None
    missing = sorted(
        {
            g.short_name
            for op in group.unavailable_operations[:1]
            for g in op.grids
            if not g.available
        }
    )
    grid = ", ".join(missing) or "a grid"
    return (
        f"{source.name} reaches {target.name} here only through {shift}, accurate "
        f"to {used.accuracy:g} m by PROJ's account: the better transformation needs {grid}, "
        f"which is not installed, so the rows may sit that far off; install it (`pyproj sync "
        f"--file {missing[0] if missing else 'GRID'}`, or PROJ_NETWORK=ON) or export the field "
        "in WGS 84"
    )
