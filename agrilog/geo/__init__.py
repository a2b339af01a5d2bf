"""Geodesy and field geometry: WGS84 to the run's UTM zone, grid yaw, rows."""
