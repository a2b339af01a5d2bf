"""Field files as GIS tools write them: the legacy crs member, and the geometry types they pick."""

import json

import numpy as np
import pytest
from pyproj import Transformer

from agrilog.errors import SchemaValidationError
from agrilog.geo.field import load_field
from agrilog.geo.projection import utm_projection

LAT, LON = 49.0608, 3.9408
PROJECTION = utm_projection(LAT, LON)


def rows_utm():
    """Three parallel 20 m rows, 1.5 m apart, in the run's UTM zone."""
    x0, y0 = Transformer.from_crs(4326, PROJECTION.epsg, always_xy=True).transform(LON, LAT)
    return {f"r0{k + 1}": [[x0, y0 + 1.5 * k], [x0 + 20.0, y0 + 1.5 * k]] for k in range(3)}


def collection(rows, **members):
    features = [
        {
            "type": "Feature",
            "properties": {"id": row_id},
            "geometry": {"type": "LineString", "coordinates": coords},
        }
        for row_id, coords in rows.items()
    ]
    return {"type": "FeatureCollection", **members, "features": features}


def write(tmp_path, document):
    path = tmp_path / "field.geojson"
    path.write_text(json.dumps(document))
    return path


def test_a_named_projected_crs_is_read(tmp_path):
    crs = {"type": "name", "properties": {"name": f"urn:ogc:def:crs:EPSG::{PROJECTION.epsg}"}}
    field = load_field(write(tmp_path, collection(rows_utm(), crs=crs)), PROJECTION)
    for row, coords in zip(field.rows, rows_utm().values(), strict=True):
        assert np.allclose(np.asarray(row.line.coords), coords, atol=1e-6)


@pytest.mark.parametrize(
    "crs",
    [
        None,
        "EPSG:32631",
        {"type": "EPSG", "properties": {"code": 32631}},
        {"type": "link", "properties": {"href": "http://example.org/32631.wkt"}},
    ],
)
def test_a_crs_member_that_names_no_crs_is_refused_in_one_line(tmp_path, crs):
    path = write(tmp_path, collection(rows_utm(), crs=crs))
    with pytest.raises(SchemaValidationError) as err:
        load_field(path, PROJECTION)
    assert str(err.value).startswith(f"{path}: crs {json.dumps(crs)} is not a named CRS")


def as_multi(document, parts=1):
    for feature in document["features"]:
        line = feature["geometry"]["coordinates"]
        feature["geometry"] = {"type": "MultiLineString", "coordinates": [line] * parts}
    return document


def test_a_multilinestring_of_one_line_is_that_row(tmp_path):
    crs = {"type": "name", "properties": {"name": f"EPSG:{PROJECTION.epsg}"}}
    path = write(tmp_path, as_multi(collection(rows_utm(), crs=crs)))
    field = load_field(path, PROJECTION)
    assert [r.row_id for r in field.rows] == list(rows_utm())
    for row, coords in zip(field.rows, rows_utm().values(), strict=True):
        assert np.allclose(np.asarray(row.line.coords), coords, atol=1e-6)


def test_a_multilinestring_of_several_lines_is_refused(tmp_path):
    path = write(tmp_path, as_multi(collection(rows_utm()), parts=2))
    with pytest.raises(SchemaValidationError) as err:
        load_field(path, PROJECTION)
    assert str(err.value) == (
        f"{path}: feature 0 (id r01) is a MultiLineString of 2 lines, expected one line per row"
    )
