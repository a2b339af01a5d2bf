"""Geodesy and field geometry: WGS84 to the run's UTM zone, grid yaw, rows."""

from agrilog.geo.projection import Projection, utm_projection

__all__ = ["Projection", "utm_projection"]
