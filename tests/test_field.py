"""Fields from GIS formats: GeoPackage, Shapefile and KML load equal to the GeoJSON they came from."""

import json
import sys

import numpy as np
import pytest
import shapely
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.errors import ConfigError, GeometryError, SchemaValidationError
from agrilog.geo.field import load_field
from agrilog.geo.projection import utm_projection

pyogrio = pytest.importorskip("pyogrio", reason="the gis extra (pyogrio) is not installed")
from pyogrio.raw import write  # noqa: E402


def geojson_features(path):
    return json.loads(path.read_text())["features"]


def write_layer(path, features, driver, *, crs="EPSG:4326", transform=None, multi=False):
    """Write GeoJSON-like features with GDAL's own writer for the format."""
    lines = [shapely.geometry.shape(f["geometry"]) for f in features]
    if transform is not None:
        lines = [shapely.transform(line, transform) for line in lines]
    if multi:  # a MultiLineString layer, as QGIS saves line layers to a GeoPackage
        lines = [shapely.MultiLineString([line]) for line in lines]
    props = [f["properties"] for f in features]
    columns = [
        np.array([p.get("id") for p in props], dtype=object),
        np.array([p.get("role") for p in props], dtype=object),
        np.array([p.get("spacing_m", np.nan) for p in props], dtype=float),
    ]
    write(
        path,
        shapely.to_wkb(lines),
        columns,
        ["id", "role", "spacing_m"],
        crs=crs,
        driver=driver,
        geometry_type="MultiLineString" if multi else "LineString",
    )
    return path


def projection_of(field_path):
    lon, lat = geojson_features(field_path)[0]["geometry"]["coordinates"][0]
    return utm_projection(lat, lon)


def assert_same_field(loaded, reference):
    assert [r.row_id for r in loaded.rows] == [r.row_id for r in reference.rows]
    assert [r.role for r in loaded.rows] == [r.role for r in reference.rows]
    assert [r.spacing_m for r in loaded.rows] == pytest.approx(
        [r.spacing_m for r in reference.rows]
    )
    for a, b in zip(loaded.rows, reference.rows, strict=True):
        assert np.allclose(np.asarray(a.line.coords), np.asarray(b.line.coords), atol=1e-3)
    assert loaded.epsg == reference.epsg


@pytest.mark.parametrize(
    ("name", "driver"),
    [
        ("field.gpkg", "GPKG"),
        ("field.shp", "ESRI Shapefile"),
        ("field.kml", "KML"),
        ("libkml.kml", "LIBKML"),
    ],
)
def test_gis_field_loads_equal_to_its_geojson(sim_mcap, tmp_path, name, driver):
    projection = projection_of(sim_mcap.field)
    reference = load_field(sim_mcap.field, projection)
    assert {r.role for r in reference.rows} >= {"train", "test"}  # roles travel too
    path = write_layer(tmp_path / name, geojson_features(sim_mcap.field), driver)
    assert_same_field(load_field(path, projection), reference)


def test_multilinestring_geopackage_loads_equal(sim_mcap, tmp_path):
    projection = projection_of(sim_mcap.field)
    reference = load_field(sim_mcap.field, projection)
    features = geojson_features(sim_mcap.field)
    path = write_layer(tmp_path / "qgis.gpkg", features, "GPKG", multi=True)
    assert_same_field(load_field(path, projection), reference)


def test_projected_geopackage_loads_equal(sim_mcap, tmp_path):
    projection = projection_of(sim_mcap.field)
    reference = load_field(sim_mcap.field, projection)
    from pyproj import Transformer

    to_utm = Transformer.from_crs(4326, projection.epsg, always_xy=True)

    def project(coords):
        x, y = to_utm.transform(coords[:, 0], coords[:, 1])
        return np.column_stack([x, y])

    path = write_layer(
        tmp_path / "utm.gpkg",
        geojson_features(sim_mcap.field),
        "GPKG",
        crs=f"EPSG:{projection.epsg}",
        transform=project,
    )
    assert_same_field(load_field(path, projection), reference)


def test_kml_rows_named_as_in_google_earth(sim_mcap, tmp_path):
    """Paths drawn in Google Earth carry only a name: it becomes the row's id."""
    placemarks = "".join(
        f"<Placemark><name>{f['properties']['id']}</name><LineString><coordinates>"
        + " ".join(f"{lon},{lat},0" for lon, lat in f["geometry"]["coordinates"])
        + "</coordinates></LineString></Placemark>"
        for f in geojson_features(sim_mcap.field)
    )
    path = tmp_path / "drawn.kml"
    path.write_text(
        '<?xml version="1.0" encoding="UTF-8"?><kml xmlns="http://www.opengis.net/kml/2.2">'
        f"<Document><name>vineyard</name><Folder><name>rows</name>{placemarks}</Folder></Document></kml>"
    )
    projection = projection_of(sim_mcap.field)
    loaded = load_field(path, projection)
    reference = load_field(sim_mcap.field, projection)
    assert [r.row_id for r in loaded.rows] == [r.row_id for r in reference.rows]
    assert all(r.role is None for r in loaded.rows)


def test_gis_fields_get_the_geojson_messages(sim_mcap, tmp_path):
    projection = projection_of(sim_mcap.field)
    features = geojson_features(sim_mcap.field)
    dupes = [features[0], {**features[1], "properties": {**features[1]["properties"]}}]
    dupes[1]["properties"]["id"] = dupes[0]["properties"]["id"]
    path = write_layer(tmp_path / "dupes.gpkg", dupes, "GPKG")
    with pytest.raises(SchemaValidationError, match=r"dupes.gpkg: duplicate row id\(s\) r01"):
        load_field(path, projection)

    bad_role = [{**features[0], "properties": {**features[0]["properties"], "role": "training"}}]
    path = write_layer(tmp_path / "role.shp", bad_role, "ESRI Shapefile")
    with pytest.raises(
        SchemaValidationError, match=r"role\.shp: feature 0 .* role 'training' is not train"
    ):
        load_field(path, projection)

    (a0, a1), (b0, b1) = (
        features[0]["geometry"]["coordinates"],
        features[1]["geometry"]["coordinates"],
    )
    crossing = [
        {**features[0], "geometry": {"type": "LineString", "coordinates": [a0, b1]}},
        {**features[1], "geometry": {"type": "LineString", "coordinates": [b0, a1]}},
    ]
    path = write_layer(tmp_path / "crossing.kml", crossing, "KML")
    with pytest.raises(GeometryError, match=r"crossing\.kml: rows r01 and r02 cross each other"):
        load_field(path, projection)

    point = tmp_path / "point.kml"
    point.write_text(
        '<?xml version="1.0" encoding="UTF-8"?><kml xmlns="http://www.opengis.net/kml/2.2">'
        "<Document><Placemark><name>gate</name><Point><coordinates>3.94,49.06,0</coordinates>"
        "</Point></Placemark></Document></kml>"
    )
    with pytest.raises(
        SchemaValidationError, match=r"point.kml: feature 0 \(id gate\) is a 'Point', expected"
    ):
        load_field(point, projection)


def test_unreadable_and_missing_gis_files(tmp_path, sim_mcap):
    projection = projection_of(sim_mcap.field)
    broken = tmp_path / "field.gpkg"
    broken.write_bytes(b"not a geopackage at all")
    with pytest.raises(SchemaValidationError, match=r"field\.gpkg: not a readable GeoPackage file"):
        load_field(broken, projection)
    with pytest.raises(SchemaValidationError, match=r"nope\.kml: no such field file"):
        load_field(tmp_path / "nope.kml", projection)
    (tmp_path / "rows").mkdir()
    with pytest.raises(SchemaValidationError, match=r"rows: a directory; --field takes the field"):
        load_field(tmp_path / "rows", projection)


def test_without_pyogrio_the_error_names_the_extra(tmp_path, sim_mcap, monkeypatch):
    path = write_layer(tmp_path / "field.gpkg", geojson_features(sim_mcap.field), "GPKG")
    monkeypatch.setitem(sys.modules, "pyogrio", None)  # as if the extra were not installed
    monkeypatch.setitem(sys.modules, "pyogrio.raw", None)
    with pytest.raises(ConfigError, match=r"field.gpkg: .*pip install 'agrilog\[gis\]'"):
        load_field(path, projection_of(sim_mcap.field))


def test_label_reads_a_kml_field_from_the_cli(sim_mcap, tmp_path):
    from agrilog.runs.ingest import ingest

    run = ingest([sim_mcap.log], tmp_path / "run")
    kml = write_layer(tmp_path / "field.kml", geojson_features(sim_mcap.field), "KML")
    outcome = CliRunner().invoke(
        app, ["label", str(run.run_dir), "--field", str(kml), "--out", str(tmp_path / "ds"), "-q"]
    )
    assert outcome.exit_code == 0, outcome.output
    manifest = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    reference = {f["properties"]["id"] for f in geojson_features(sim_mcap.field)}
    assert {r["id"] for r in manifest["rows"]} == reference


THREE_ROWS = [
    shapely.LineString([(3.94, 49.06 + k * 1e-5), (3.9403, 49.06 + k * 1e-5)]) for k in range(3)
]
NEAR_THREE_ROWS = utm_projection(49.06, 3.94)


def write_three_rows(path, columns, names, driver):
    """THREE_ROWS as a GIS layer with the given fields, as another tool would write them."""
    write(
        path,
        shapely.to_wkb(THREE_ROWS),
        columns,
        names,
        crs="EPSG:4326",
        driver=driver,
        geometry_type="LineString",
    )
    return path


def test_shapefile_columns_read_whatever_their_case(tmp_path):
    """ArcGIS writes a Shapefile's fields upper-case: ROLE was dropped and the splits drawn."""
    columns = [
        np.array(["r1", "r2", "r3"], dtype=object),
        np.array(["train", "val", "test"], dtype=object),
        np.array([1.2, 1.2, 1.2]),
    ]
    path = write_three_rows(
        tmp_path / "arcgis.shp", columns, ["ID", "ROLE", "SPACING_M"], "ESRI Shapefile"
    )
    field = load_field(path, NEAR_THREE_ROWS)
    assert [(r.row_id, r.role, r.spacing_m) for r in field.rows] == [
        ("r1", "train", 1.2),
        ("r2", "val", 1.2),
        ("r3", "test", 1.2),
    ]


def test_ids_as_gis_tools_and_geojson_writers_store_them(tmp_path):
    """A GIS field's whole-number ids stored as reals read "1", not "1.0"; a GeoJSON Feature's
    own `id` member names its row where its properties do not."""
    gpkg = write_three_rows(tmp_path / "ids.gpkg", [np.array([1.0, 2.0, 3.0])], ["id"], "GPKG")
    projection = NEAR_THREE_ROWS
    assert [r.row_id for r in load_field(gpkg, projection).rows] == ["1", "2", "3"]
    features = [
        {
            "type": "Feature",
            "id": f"r{k}",
            "properties": {},
            "geometry": shapely.geometry.mapping(g),
        }
        for k, g in enumerate(THREE_ROWS)
    ]
    own = tmp_path / "feature_ids.geojson"
    own.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    assert [r.row_id for r in load_field(own, projection).rows] == ["r0", "r1", "r2"]
    features[0] = {**features[0], "properties": {"name": "row one"}}
    del features[0]["id"]
    own.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    with pytest.raises(SchemaValidationError, match=r"no 'id' property \(its properties: name\)"):
        load_field(own, projection)
