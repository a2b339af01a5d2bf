"""field.geojson: the worked rows as the farm surveyed them (end points, optionally off)."""

from __future__ import annotations

import numpy as np

from agrilog.geo.projection import Projection
from agrilog.simulation.scene import Vineyard


def survey_errors(rng: np.random.Generator, vineyard: Vineyard, error_m: float) -> np.ndarray:
    """(rows, 2 ends, 2) field-frame displacements of the surveyed end points, each error_m long."""
    angle = rng.uniform(-np.pi, np.pi, (len(vineyard.worked_rows), 2))
    return error_m * np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def field_geojson(vineyard: Vineyard, projection: Projection, survey: np.ndarray) -> dict:
    """The FeatureCollection of the worked rows in WGS84, each end point moved by `survey`."""
    features = []
    for row, error in zip(vineyard.worked_rows, survey, strict=True):
        u = np.array([row.u_start, row.u_end])
        x, y = vineyard.to_grid(u + error[:, 0], vineyard.row_v(row.v, u) + error[:, 1])
        lon, lat = projection.to_lonlat(x, y)
        features.append(
            {
                "type": "Feature",
                "properties": {
                    "id": row.row_id,
                    "role": row.role,
                    "spacing_m": round(vineyard.spacing, 3),
                },
                "geometry": {
                    "type": "LineString",
                    "coordinates": [
                        [round(float(a), 9), round(float(b), 9)]
                        for a, b in zip(lon, lat, strict=True)
                    ],
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "name": f"simulated {vineyard.kind}" + ("" if vineyard.kind == "orchard" else " vineyard"),
        "features": features,
    }
