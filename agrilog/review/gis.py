"""The delta-coloured track and the events for QGIS: GeoJSON always, GeoPackage with pyogrio.

GeoJSON is WGS84 longitude, latitude (RFC 7946). The track is cut into pieces of consecutive
frames whose delta falls in the same tenth, so a GIS styles it by `delta_band` without a point
per frame. Stamps ride along as ISO-8601 strings and as integer nanoseconds.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.review.eventlist import Event

BANDS = 10
LOW_SPACE_BYTES = 16 * 2**20  # a GeoPackage write that fails with less left: a full disk


def track_features(timeline: pd.DataFrame) -> list[dict[str, Any]]:
    """LineString pieces of each run's track, one per stretch of delta in one band."""
    features = []
    for run, part in timeline.groupby("run", sort=False):
        delta = part["delta"].to_numpy(float)
        band = np.where(np.isfinite(delta), np.minimum((delta * BANDS).astype(int), BANDS - 1), -1)
        change = np.flatnonzero(band[1:] != band[:-1]) + 1
        for a, b in zip(np.r_[0, change], np.r_[change, len(part)], strict=True):
            stop = min(b + 1, len(part))  # share the next piece's first point: no holes
            piece = part.iloc[a:stop]
            coords = piece[["lon", "lat"]].to_numpy().tolist()
            if len(coords) < 2:
                coords = coords * 2
            d = piece["delta"].iloc[: b - a].to_numpy(float)
            features.append(
                {
                    "type": "Feature",
                    "geometry": line_geometry(coords),
                    "properties": {
                        "run": str(run),
                        "row": None if pd.isna(piece["row"].iloc[0]) else str(piece["row"].iloc[0]),
                        "delta_band": None if band[a] < 0 else float(band[a]) / BANDS,
                        "delta_mean": float(np.nanmean(d)) if np.isfinite(d).any() else None,
                        "start_utc": str(piece["utc"].iloc[0]),
                        "end_utc": str(piece["utc"].iloc[-1]),
                        "start_ns": int(piece["stamp_ns"].iloc[0]),
                    },
                }
            )
    return features


def line_geometry(coords: list[list[float]]) -> dict[str, Any]:
    """A LineString, or a MultiLineString cut at the antimeridian (RFC 7946, 3.1.9).

    A track from longitude 179.99999 to -179.99999 is a few metres; drawn as one line, a GIS
    would take it the long way round the world.
    """
    parts = [[coords[0]]]
    for (lon0, lat0), (lon1, lat1) in pairwise(coords):
        if abs(lon1 - lon0) > 180.0:
            edge = 180.0 if lon0 > 0 else -180.0
            east = lon1 + 360.0 if lon0 > 0 else lon1 - 360.0  # lon1 on lon0's side
            w = (edge - lon0) / (east - lon0) if east != lon0 else 0.0
            lat = lat0 + w * (lat1 - lat0)
            parts[-1].append([edge, lat])
            parts.append([[-edge, lat]])
        parts[-1].append([lon1, lat1])
    if len(parts) == 1:
        return {"type": "LineString", "coordinates": coords}
    return {"type": "MultiLineString", "coordinates": parts}


# The events layer's fields, so that a run without events still has the layer, empty (a QGIS
# project or a script that opens it would find no layer at all).
EVENT_FIELDS = {
    "number": np.int64,
    "run": object,
    "row": object,
    "start_utc": object,
    "end_utc": object,
    "duration_s": np.float64,
    "along_m": np.float64,
    "min_delta": np.float64,
    "causes": object,
}
EMPTY_LAYERS = {"events": ("Point", EVENT_FIELDS)}


def event_features(events: list[Event]) -> list[dict[str, Any]]:
    """A Point per event, at its lowest delta."""
    return [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [e.lon, e.lat]},
            "properties": {
                "number": e.number,
                "run": e.run,
                "row": e.row,
                "start_utc": e.start_utc,
                "end_utc": e.end_utc,
                "duration_s": e.duration_s,
                "along_m": e.along_start_m,
                "min_delta": e.min_delta,
                "causes": "; ".join(e.causes),
            },
        }
        for e in events
    ]


def write_geojson(path: Path, features: list[dict[str, Any]], name: str) -> None:
    """A FeatureCollection file."""
    document = {"type": "FeatureCollection", "name": name, "features": features}
    path.write_text(json.dumps(document, allow_nan=False), encoding="utf-8")


def write_geopackage(path: Path, layers: dict[str, list[dict[str, Any]]]) -> str | None:
    """Write each layer into one GeoPackage; None when done, else why it was skipped."""
    try:
        import pyogrio.raw
        import shapely
        from pyogrio.errors import DataLayerError, DataSourceError
    except ImportError:
        return "GeoPackage skipped: pyogrio is not installed (pip install pyogrio); GeoJSON written"
    for name, features in layers.items():
        if not features:
            if name not in EMPTY_LAYERS:
                continue
            kind, schema = EMPTY_LAYERS[name]
            geometry, keys = [], list(schema)
            fields = [np.array([], dtype) for dtype in schema.values()]
        else:
            geometry, kind, keys, fields = _layer(features, shapely)
        try:
            pyogrio.raw.write(
                path,
                geometry=np.asarray(geometry, dtype=object),
                field_data=fields,
                fields=keys,
                layer=name,
                driver="GPKG",
                geometry_type=kind,
                crs="EPSG:4326",
                append=path.exists(),
            )
        except (DataSourceError, DataLayerError) as err:
            raise _write_failed(path, name, err) from err
    return None


def _layer(features: list[dict[str, Any]], shapely: Any) -> tuple[Any, str, list[str], list]:
    """A layer's WKB geometries, geometry type, field names and typed field arrays."""
    shapes = [shapely.geometry.shape(f["geometry"]) for f in features]
    kind = features[0]["geometry"]["type"]
    if any(f["geometry"]["type"] == "MultiLineString" for f in features):
        kind = "MultiLineString"  # one geometry type a layer: the others become multi too
        shapes = [
            shapely.MultiLineString([g]) if g.geom_type == "LineString" else g for g in shapes
        ]
    geometry = shapely.to_wkb(shapes, output_dimension=2)
    keys = list(features[0]["properties"])
    fields = [np.array([f["properties"][k] for f in features], dtype=object) for k in keys]
    for k, values in enumerate(fields):
        if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            fields[k] = np.array(values, np.int64)  # stamps keep their nanoseconds
        elif all(isinstance(v, int | float) or v is None for v in values):
            fields[k] = np.array([np.nan if v is None else v for v in values], float)
    return geometry, kind, keys, fields


def _write_failed(path: Path, layer: str, err: Exception) -> OSError:
    """GDAL's refusal to write the GeoPackage, as the OSError a Python write would raise.

    pyogrio raises its own errors in SQLite's words: on a full disk "no such table:
    gpkg_contents", which points nowhere near the cause. As an OSError naming the file it is
    one line like every other failed write (and the staged name becomes the output's); with
    almost no space left on the disk it is said to be full.
    """
    try:
        full = shutil.disk_usage(path.parent).free < LOW_SPACE_BYTES
    except OSError:
        full = False
    if full:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
    said = " ".join(str(err).replace(str(path), path.name).split()) or type(err).__name__
    return OSError(errno.EIO, f"GDAL could not write its {layer} layer ({said})", str(path))
