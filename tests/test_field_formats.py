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


def rows_lonlat():
    """rows_utm's rows as longitude, latitude."""
    back = Transformer.from_crs(PROJECTION.epsg, 4326, always_xy=True)
    return {k: [list(back.transform(*p)) for p in v] for k, v in rows_utm().items()}


def datum_words(field):
    return [w for w in field.warnings if "datum" in w or "PROJ" in w]


def test_a_field_in_a_datum_proj_cannot_shift_is_warned_about(tmp_path):
    """No datum shift known: PROJ's ballpark moves the rows by metres, and the user is told."""
    crs = {"type": "name", "properties": {"name": "+proj=longlat +ellps=intl +no_defs"}}
    path = write(tmp_path, collection(rows_lonlat(), crs=crs))
    [word] = datum_words(load_field(path, PROJECTION))
    assert word.startswith(f"field {path}: PROJ knows no datum shift from unknown to WGS 84")


@pytest.mark.parametrize("name", [None, "EPSG:4258", f"EPSG:{PROJECTION.epsg}"])
def test_wgs84_etrs89_and_the_runs_own_crs_get_no_datum_word(tmp_path, name):
    if name is None:
        document = collection(rows_lonlat())
    else:
        crs = {"type": "name", "properties": {"name": name}}
        rows = rows_utm() if name.endswith(str(PROJECTION.epsg)) else rows_lonlat()
        document = collection(rows, crs=crs)
    assert datum_words(load_field(write(tmp_path, document), PROJECTION)) == []


@pytest.mark.filterwarnings("ignore:Best transformation is not available")
def test_a_datum_whose_grid_is_missing_is_warned_about(tmp_path):
    """NTF, the old French datum: its best shift to WGS 84 needs IGN's grid (1 m, not 2 m)."""
    from pyproj.aoi import AreaOfInterest
    from pyproj.transformer import TransformerGroup

    here = AreaOfInterest(LON - 0.01, LAT - 0.01, LON + 0.01, LAT + 0.01)
    if TransformerGroup(4275, 4326, area_of_interest=here).best_available:
        pytest.skip("this PROJ has the NTF grid installed")
    crs = {"type": "name", "properties": {"name": "EPSG:4275"}}
    path = write(tmp_path, collection(rows_lonlat(), crs=crs))
    [word] = datum_words(load_field(path, PROJECTION))
    assert word.startswith(f"field {path}: NTF reaches WGS 84 / UTM zone 31N here only through")
    assert "not installed" in word and "pyproj sync --file" in word
