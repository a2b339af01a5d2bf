"""Distances along a row: on its line, for a contour row that curves as for a straight one."""

from pathlib import Path

import numpy as np
from shapely.geometry import LineString

from agrilog.geo.field import Row
from agrilog.labels.zones import along_row


def _arc_row(length: float = 100.0, turn_deg: float = 54.0) -> Row:
    """A surveyed contour row: a polyline along an arc that turns `turn_deg` over its length."""
    radius = length / np.radians(turn_deg)
    a = np.linspace(-np.radians(turn_deg) / 2, np.radians(turn_deg) / 2, 28)
    return Row("1", "test", 2.5, LineString(np.c_[radius * np.sin(a), radius * (1 - np.cos(a))]))


def test_a_curving_rows_end_point_lies_its_length_along_it():
    row = _arc_row()
    coords = np.asarray(row.line.coords)
    along = along_row(coords[:, 0], coords[:, 1], row)
    expected = np.r_[0.0, np.cumsum(np.hypot(*np.diff(coords, axis=0).T))]
    np.testing.assert_allclose(along, expected, atol=1e-6)
    assert abs(along[-1] - row.length) < 1e-6


def test_before_and_past_a_curving_row_along_its_end_segments():
    row = _arc_row()
    coords = np.asarray(row.line.coords)
    first = (coords[1] - coords[0]) / np.linalg.norm(coords[1] - coords[0])
    last = (coords[-1] - coords[-2]) / np.linalg.norm(coords[-1] - coords[-2])
    start, end = coords[0] - 3.0 * first, coords[-1] + 4.0 * last
    along = along_row(np.array([start[0], end[0]]), np.array([start[1], end[1]]), row)
    np.testing.assert_allclose(along, [-3.0, row.length + 4.0], atol=1e-6)


def test_a_straight_row_reads_the_projection_on_its_chord():
    row = Row("2", None, 2.5, LineString([(10.0, 5.0), (10.0, 45.0)]))
    along = along_row(np.array([11.0, 9.0, 10.5, np.nan]), np.array([2.0, 20.0, 50.0, 1.0]), row)
    np.testing.assert_allclose(along[:3], [-3.0, 15.0, 45.0])
    assert np.isnan(along[3])


def test_the_headland_margin_extends_a_curving_row_along_its_end_segments():
    from agrilog.geo.field import Field
    from agrilog.labels.zones import TRANSITION, label_positions, row_zones

    row = _arc_row()
    field = Field(Path("field.geojson"), (row,), 32631)
    zones = row_zones(field, 5.0, headland_margin=6.0)
    coords = np.asarray(row.line.coords)
    first = (coords[1] - coords[0]) / np.linalg.norm(coords[1] - coords[0])
    last = (coords[-1] - coords[-2]) / np.linalg.norm(coords[-1] - coords[-2])
    # 5 m into the headland, straight on from each end, heading out of the row
    before, past = coords[0] - 5.0 * first, coords[-1] + 5.0 * last
    yaw = np.array([np.arctan2(-first[1], -first[0]), np.arctan2(last[1], last[0])])
    labels = label_positions(
        np.array([before[0], past[0]]), np.array([before[1], past[1]]), yaw, zones, np.pi / 9
    )
    assert list(labels["label"]) == [TRANSITION, TRANSITION]


def test_a_row_with_a_vertex_given_twice_has_end_segments(tmp_path):
    # A row surveyed north whose first and last points were each recorded twice (a double
    # click in QGIS, a logger's repeated point): its end segments had no length, so a frame
    # 3 m before the start read 0 along the row and the headland margin was NaN.
    import json

    from agrilog.geo.field import load_field
    from agrilog.geo.projection import utm_projection
    from agrilog.labels.zones import TRANSITION, label_positions, row_zones

    d = 1 / 111_320
    points = [[3.94, 49.06], [3.94, 49.06], [3.94, 49.06 + 50 * d], [3.94, 49.06 + 100 * d]]
    points.append(points[-1])
    path = tmp_path / "field.geojson"
    feature = {"type": "Feature", "properties": {"id": "r1", "spacing_m": 3.0}}
    feature["geometry"] = {"type": "LineString", "coordinates": points}
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    field = load_field(path, utm_projection(49.06, 3.94))
    row = field.rows[0]
    (x0, y0), (x1, y1) = row.line.coords[0], row.line.coords[-1]
    along = along_row(np.array([x0, x1]), np.array([y0 - 3.0, y1 + 4.0]), row)
    np.testing.assert_allclose(along, [-3.0, row.length + 4.0], atol=0.05)
    zones = row_zones(field, 5.0, headland_margin=6.0)
    labels = label_positions(
        np.array([x0, x1]),
        np.array([y0 - 5.0, y1 + 5.0]),
        np.array([-np.pi / 2, np.pi / 2]),
        zones,
        np.pi / 9,
    )
    assert list(labels["label"]) == [TRANSITION, TRANSITION]
