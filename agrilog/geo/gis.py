"""Fields drawn in GIS tools: GeoPackage, Shapefile and KML layers read through GDAL (pyogrio).

The layers become the same GeoJSON-like FeatureCollection that a field.geojson gives, so that
every field, whatever its format, goes through one validation with the same messages.
pyogrio bundles GDAL (about 100 MB), so it is the optional extra `agrilog[gis]`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pyproj import CRS
from pyproj.exceptions import CRSError

from agrilog.errors import ConfigError, SchemaValidationError

GIS_FORMATS = {
    ".gpkg": "GeoPackage",
    ".shp": "Shapefile",
    ".kml": "KML",
    ".kmz": "KML",
}
KML_SUFFIXES = (".kml", ".kmz")
PROPERTIES = ("id", "role", "spacing_m")  # what a row's feature carries


def _pyogrio(path: Path) -> Any:
    try:
        import pyogrio
        import pyogrio.raw
    except ImportError as err:
        raise ConfigError(
            f"{path}: reading a {GIS_FORMATS[path.suffix.lower()]} field needs GDAL's "
            "binding pyogrio: pip install 'agrilog[gis]'"
        ) from err
    return pyogrio


def _present(value: Any) -> Any:
    """A property value, or None for the ways GDAL spells a missing one (None, NaN, '')."""
    if value is None or (isinstance(value, float) and math.isnan(value)) or value == "":
        return None
    return value.item() if hasattr(value, "item") else value


def _named(names: list[str], key: str) -> str:
    """The layer's field for `key`: that name, else one differing only in case.

    A dBase (Shapefile) field name is case-insensitive, and ArcGIS writes it upper-case (ID,
    ROLE, SPACING_M).
    """
    if key in names:
        return key
    return next((name for name in names if name.lower() == key), key)


def _kml_id(properties: dict[str, Any]) -> Any:
    """A KML row's id: its ExtendedData `id`, else its name, else the Placemark's id attribute.

    GDAL's LIBKML reader calls the Placemark's XML id attribute `id` and renames an
    ExtendedData field of the same name to `id2`.
    """
    for key in ("id2", "Name", "id"):
        value = _present(properties.get(key))
        if value is not None:
            return value
    return None


def read_gis_field(path: Path) -> tuple[dict[str, Any], CRS]:
    """Every feature of every layer of the file as a FeatureCollection, and the layers' CRS."""
    import shapely
    from shapely.geometry import mapping

    pyogrio = _pyogrio(path)
    kind = GIS_FORMATS[path.suffix.lower()]
    if not path.exists():
        raise SchemaValidationError(f"{path}: no such field file")
    try:
        layers = [str(name) for name, _ in pyogrio.list_layers(path)]
        read = [pyogrio.raw.read(path, layer=name, force_2d=True) for name in layers]
    except (pyogrio.errors.DataSourceError, pyogrio.errors.DataLayerError) as err:
        raise SchemaValidationError(f"{path}: not a readable {kind} file ({err})") from err
    features: list[dict[str, Any]] = []
    crs_names = set()
    kml = path.suffix.lower() in KML_SUFFIXES
    for meta, _, geometry, columns in read:
        if meta["crs"]:
            crs_names.add(meta["crs"])
        names = [str(n) for n in meta["fields"]]
        field_of = {key: "id" if kml and key == "id" else _named(names, key) for key in PROPERTIES}
        for i, wkb in enumerate(geometry):
            raw = {name: column[i] for name, column in zip(names, columns, strict=True)}
            if kml:
                raw["id"] = _kml_id(raw)
            values = {key: _present(raw.get(field_of[key])) for key in PROPERTIES}
            properties = {key: value for key, value in values.items() if value is not None}
            shape = None if wkb is None else shapely.from_wkb(wkb)
            features.append(
                {
                    "type": "Feature",
                    "geometry": None if shape is None else _plain(mapping(shape)),
                    "properties": properties,
                }
            )
    if len(crs_names) > 1:
        raise SchemaValidationError(
            f"{path}: its layers are in different CRSs ({', '.join(sorted(crs_names))})"
        )
    crs = CRS.from_epsg(4326)
    if crs_names:
        (name,) = crs_names
        try:
            crs = CRS.from_user_input(name)
        except CRSError as err:
            raise SchemaValidationError(f"{path}: CRS {name!r} is not one pyproj knows") from err
    return {"type": "FeatureCollection", "features": features}, crs


def _plain(geometry: Any) -> Any:
    """The geometry of shapely.mapping() as JSON-like lists, which the field schema expects."""
    if isinstance(geometry, dict):
        return {key: _plain(value) for key, value in geometry.items()}
    if isinstance(geometry, (list, tuple)):
        return [_plain(value) for value in geometry]
    return geometry
