"""The field: the rows to be worked, from GeoJSON, CSV, or a GeoPackage, Shapefile or KML layer.

A row is a LineString from its start to its end point, with an `id`, an optional `role`
(train, val, test) and an optional `spacing_m`. Rows are projected into the run's CRS and
handled with shapely there.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import shapely
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError
from shapely.geometry import LineString

from agrilog.errors import GeometryError, SchemaValidationError
from agrilog.geo.gis import GIS_FORMATS, read_gis_field
from agrilog.geo.projection import Projection, conversion_warning
from agrilog.manifest import require_columns, validate

ROLES = ("train", "val", "test")
ALL_TEST = "all-test"  # `--row all-test`: every test row; all-train and all-val likewise
FAR_FROM_RUN_M = 1000.0
CSV_COLUMNS = ("id", "start_lat", "start_lon", "end_lat", "end_lon")

RawRow = tuple[str, str | None, float | None, np.ndarray]
"""A row as read from its file: id, role, spacing_m, (lon, lat) or projected coordinates."""

MAX_ROW_M = 5000.0  # longer than any vineyard or orchard row: a coordinate is wrong


@dataclass(frozen=True)
class Row:
    """One row in the run's projected CRS."""

    row_id: str
    role: str | None
    spacing_m: float | None
    line: LineString  # start to end point, projected

    @property
    def length(self) -> float:
        """Length between the end points, metres."""
        return float(self.line.length)

    @property
    def direction(self) -> float:
        """Grid angle from start to end point, radians."""
        (x0, y0), (x1, y1) = self.line.coords[0], self.line.coords[-1]
        return float(np.arctan2(y1 - y0, x1 - x0))

    def directions_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Grid angle of the row's line at the points nearest (x, y), radians.

        A row surveyed as a polyline (a contour row that curves) turns along its length: near
        its ends a robot that follows it heads off the straight start-to-end line by the
        curve's turn there. Two-point rows read `direction` everywhere.
        """
        coords = np.asarray(self.line.coords, np.float64)[:, :2]
        if len(coords) <= 2:
            return np.full(np.shape(x), self.direction)
        steps = np.diff(coords, axis=0)
        ends = np.cumsum(np.hypot(steps[:, 0], steps[:, 1]))
        at = shapely.line_locate_point(self.line, shapely.points(x, y))
        segment = np.minimum(np.searchsorted(ends, at, side="left"), len(steps) - 1)
        return np.arctan2(steps[segment, 1], steps[segment, 0])

    def heading_off(
        self, yaw: np.ndarray, x: np.ndarray | None = None, y: np.ndarray | None = None
    ) -> np.ndarray:
        """How far (radians, 0 to pi/2) headings `yaw` are from the row's line, either way along.

        With the positions (x, y), from the line where it passes them (`directions_at`).
        """
        yaw = np.asarray(yaw, np.float64)
        line = self.direction if x is None or y is None else self.directions_at(x, y)
        d = np.abs(np.angle(np.exp(1j * (yaw - line))))
        return np.minimum(d, np.pi - d)


@dataclass(frozen=True)
class Field:
    """The rows of a field, in one projected CRS."""

    path: Path
    rows: tuple[Row, ...]
    epsg: int
    warnings: tuple[str, ...] = ()
    datum: str | None = None  # PROJ converts its CRS only roughly here (also in `warnings`)

    def datum_hint(self) -> str:
        """The datum word for a refusal that finds the run off the rows ("" when none)."""
        return "" if self.datum is None else f"; {self.datum}"

    def row(self, row_id: str) -> Row:
        """The row of an id."""
        for row in self.rows:
            if row.row_id == row_id:
                return row
        raise GeometryError(
            f"{self.path}: no row {row_id!r} (rows: {', '.join(r.row_id for r in self.rows)})"
        )

    def spacing(self, row: Row) -> float:
        """The row's spacing: its own `spacing_m`, else the distance to its nearest row."""
        if row.spacing_m:
            return row.spacing_m
        others = [r.line for r in self.rows if r is not row]
        if not others:
            raise GeometryError(
                f"{self.path}: row {row.row_id} has no spacing_m and no neighbour to infer it from"
            )
        middle = row.line.interpolate(0.5, normalized=True)
        return float(min(other.distance(middle) for other in others))


def _checked_spacing(path: Path, where: str, value: object) -> float | None:
    """A row's spacing_m: absent (None, empty, NaN) or a positive number of metres."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise SchemaValidationError(f"{path}: {where}: spacing_m {value!r} is not a number")
    if not np.isfinite(value) or value <= 0:
        raise SchemaValidationError(
            f"{path}: {where}: spacing_m {value!r} must be a positive number of metres"
        )
    return float(value)


def _check_points(path: Path, where: str, coords: np.ndarray, geographic: bool) -> None:
    """Two finite points at least, and longitude/latitude within their ranges where geographic."""
    if len(coords) < 2:
        raise SchemaValidationError(
            f"{path}: {where}: a row needs its start and end point, found {len(coords)} point(s)"
        )
    bad = ~np.isfinite(coords).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        x, y = ("lon ", "lat ") if geographic else ("", "")
        raise SchemaValidationError(
            f"{path}: {where}: point {k + 1} ({x}{coords[k, 0]:g}, {y}{coords[k, 1]:g}) is not "
            "two finite numbers"
        )
    if geographic:
        lon, lat = coords[:, 0], coords[:, 1]
        if (np.abs(lat) > 90).any() or (np.abs(lon) > 180).any():
            k = int(np.flatnonzero((np.abs(lat) > 90) | (np.abs(lon) > 180))[0])
            raise SchemaValidationError(
                f"{path}: {where}: point {k + 1} has longitude {lon[k]:g}, latitude {lat[k]:g}, "
                "beyond +-180 / +-90 degrees (projected metres without a crs?)"
            )


def _feature_crs(document: dict, path: Path) -> CRS:
    """The legacy `crs` member's CRS; WGS84 longitude, latitude without one (RFC 7946)."""
    if "crs" not in document:
        return CRS.from_epsg(4326)
    member = document["crs"]
    props = member.get("properties") if isinstance(member, dict) else None
    name = props.get("name") if isinstance(props, dict) else None
    if not isinstance(name, str) or not name.strip():
        raise SchemaValidationError(
            f"{path}: crs {json.dumps(member)} is not a named CRS: give "
            '{"type": "name", "properties": {"name": "EPSG:32631"}}, or leave crs out for '
            "WGS84 longitude, latitude"
        )
    try:
        crs = CRS.from_user_input(name)
    except CRSError as err:
        raise SchemaValidationError(f"{path}: crs {name!r} is not a CRS pyproj knows") from err
    return crs


def _read_geojson(path: Path) -> tuple[list[RawRow], CRS]:
    try:
        document = json.loads(path.read_text(encoding="utf-8-sig"))  # a BOM, as Windows tools write
    except FileNotFoundError as err:
        raise SchemaValidationError(f"{path}: no such field file") from err
    except IsADirectoryError as err:
        raise SchemaValidationError(
            f"{path}: a directory; --field takes the field file (.geojson or .csv)"
        ) from err
    except OSError as err:
        raise SchemaValidationError(f"{path}: unreadable ({err.strerror})") from err
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        if path.suffix.lower() in (".geojson", ".json"):
            raise SchemaValidationError(f"{path}: not valid JSON ({err})") from err
        kinds: dict[str, list[str]] = {}
        for suffix, kind in GIS_FORMATS.items():
            kinds.setdefault(kind, []).append(suffix)
        gis = ", ".join(f"{kind} ({', '.join(suffixes)})" for kind, suffixes in kinds.items())
        raise SchemaValidationError(
            f"{path}: not a field file: expected GeoJSON (.geojson, .json), CSV (.csv), {gis}"
        ) from err
    if not isinstance(document, dict) or document.get("type") != "FeatureCollection":
        if isinstance(document, dict):
            found = repr(document["type"]) if "type" in document else "an object without 'type'"
        else:
            found = f"a JSON {type(document).__name__}"
        raise SchemaValidationError(f"{path}: expected a GeoJSON FeatureCollection, found {found}")
    crs = _feature_crs(document, path)
    return _rows_of_collection(document, path, crs), crs


def _row_id(value: Any) -> str:
    """A row's id as text; a whole number stored as a float (GIS fields often are) without ".0"."""
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _single_line(path: Path, i: int, props: dict, geometry: dict) -> dict:
    """A MultiLineString of one line as that LineString, as QGIS and ArcGIS store line layers.

    A GeoPackage or Shapefile line layer is often typed MultiLineString even where every
    feature is one line; a feature of several lines is refused, since a row is one line.
    """
    if geometry.get("type") != "MultiLineString" or not isinstance(
        geometry.get("coordinates"), list
    ):
        return geometry
    parts = geometry["coordinates"]
    if len(parts) != 1:
        raise SchemaValidationError(
            f"{path}: feature {i} (id {props.get('id', '?')}) is a MultiLineString of "
            f"{len(parts)} lines, expected one line per row"
        )
    return {**geometry, "type": "LineString", "coordinates": parts[0]}


def _rows_of_collection(document: dict, path: Path, crs: CRS) -> list[RawRow]:
    """The rows of a FeatureCollection in `crs`, checked with messages that name the feature."""
    features = document.get("features")
    if features == []:
        raise SchemaValidationError(f"{path}: the FeatureCollection holds no row")
    for i, feature in enumerate(features if isinstance(features, list) else []):
        # Friendly words for the common mistakes; the schema below catches the rest.
        if not isinstance(feature, dict):
            raise SchemaValidationError(f"{path}: feature {i} is not a GeoJSON Feature object")
        geometry = feature.get("geometry") if isinstance(feature.get("geometry"), dict) else {}
        props = feature.get("properties") if isinstance(feature.get("properties"), dict) else {}
        if "id" not in props and isinstance(feature.get("id"), str | int):
            props = feature["properties"] = {**props, "id": feature["id"]}  # the Feature's own id
        geometry = _single_line(path, i, props, geometry)
        if geometry:
            feature["geometry"] = geometry
        if geometry.get("type") != "LineString":
            found = f"is a {geometry['type']!r}" if "type" in geometry else "has no geometry"
            raise SchemaValidationError(
                f"{path}: feature {i} (id {props.get('id', '?')}) {found}, "
                "expected a LineString row"
            )
        if "id" not in props:
            found = f"its properties: {', '.join(map(str, props))}" if props else "no properties"
            raise SchemaValidationError(f"{path}: feature {i} has no 'id' property ({found})")
        if isinstance(props["id"], str) and not props["id"].strip():
            raise SchemaValidationError(f"{path}: feature {i} has an empty 'id'")
        if props.get("role") not in (*ROLES, None):
            raise SchemaValidationError(
                f"{path}: feature {i} (id {props['id']}): role {props['role']!r} is not train, val or test"
            )
        coords = geometry.get("coordinates")
        if isinstance(coords, list) and all(
            isinstance(c, list) and len(c) in (2, 3) and all(isinstance(v, int | float) for v in c)
            for c in coords
        ):
            where = f"feature {i} (id {props['id']})"
            points = np.asarray([c[:2] for c in coords], float).reshape(-1, 2)
            _check_points(path, where, points, crs.is_geographic)
            _checked_spacing(path, where, props.get("spacing_m"))
    validate(document, "field", where=str(path))
    rows = []
    for feature in document["features"]:
        props = feature["properties"]
        spacing = props.get("spacing_m")
        rows.append(
            (
                _row_id(props["id"]),
                props.get("role"),
                float(spacing) if spacing else None,
                np.asarray(feature["geometry"]["coordinates"], float)[:, :2],
            )
        )
    return rows


def _csv_dialect(path: Path) -> dict[str, str]:
    """Comma, or the semicolon and decimal comma of spreadsheets in much of Europe, or tabs.

    Told from the header, which names the columns: its separator splits it into the most.
    """
    with path.open(encoding="utf-8-sig", errors="replace") as handle:
        header = handle.readline()
    sep = max((",", ";", "\t"), key=header.count)
    return {"sep": sep, "decimal": "," if sep == ";" else "."}


def _read_csv(path: Path) -> tuple[list[RawRow], CRS]:
    options: dict[str, Any] = {"encoding": "utf-8-sig", "skipinitialspace": True}
    try:
        options |= _csv_dialect(path)
        # Headers as people type them: "ID", "Start_Lat", a space after each comma.
        names = pd.read_csv(path, nrows=0, **options).columns
        ids = {n: str for n in names if str(n).strip().lower() == "id"}  # "07" stays "07"
        table = pd.read_csv(path, dtype=ids, **options)
        table.columns = [str(c).strip().lower() for c in table.columns]
    except FileNotFoundError as err:
        raise SchemaValidationError(f"{path}: no such field file") from err
    except pd.errors.EmptyDataError as err:
        raise SchemaValidationError(f"{path}: the field file is empty") from err
    except (OSError, pd.errors.ParserError, UnicodeDecodeError) as err:
        raise SchemaValidationError(f"{path}: not a readable CSV ({err})") from err
    require_columns(path, table.columns, CSV_COLUMNS, "CSV")
    if table.empty:
        raise SchemaValidationError(f"{path}: the CSV holds no row, only its header")
    rows = []
    for i, rec in table.iterrows():
        if pd.isna(rec["id"]) or not str(rec["id"]).strip():  # read as NaN: the row "nan"
            raise SchemaValidationError(f"{path}: line {i + 2} has no id")
        role = (
            rec.get("role")
            if "role" in table.columns and isinstance(rec.get("role"), str)
            else None
        )
        if role not in (*ROLES, None):
            raise SchemaValidationError(
                f"{path}: line {i + 2} (id {rec['id']}): role {role!r} is not train, val or test"
            )
        try:
            coords = np.array(
                [
                    [float(rec["start_lon"]), float(rec["start_lat"])],
                    [float(rec["end_lon"]), float(rec["end_lat"])],
                ]
            )
        except (TypeError, ValueError) as err:
            raise SchemaValidationError(
                f"{path}: line {i + 2} (id {rec['id']}): coordinates are not numbers"
            ) from err
        where = f"line {i + 2} (id {rec['id']})"
        _check_points(path, where, coords, geographic=True)
        spacing = rec.get("spacing_m") if "spacing_m" in table.columns else None
        if isinstance(spacing, str):  # a column with text in it is read as text throughout
            with contextlib.suppress(ValueError):
                spacing = float(spacing)
        rows.append((str(rec["id"]), role, _checked_spacing(path, where, spacing), coords))
    return rows, CRS.from_epsg(4326)


def _read_rows(path: Path) -> tuple[list[RawRow], CRS]:
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path)
    if suffix in GIS_FORMATS:
        document, crs = read_gis_field(path)
        return _rows_of_collection(document, path, crs), crs
    return _read_geojson(path)


def _datum_warning(crs: CRS, projection: Projection, raw: list[RawRow]) -> str | None:
    """`conversion_warning` for the rows' own area (their longitudes and latitudes, roughly)."""
    if crs.equals(CRS.from_epsg(4326)):
        return None
    points = np.concatenate([coords for *_, coords in raw]) if raw else np.empty((0, 2))
    if crs.is_geographic:
        lon, lat = points[:, 0], points[:, 1]
    else:
        lon, lat = Transformer.from_crs(crs, CRS.from_epsg(4326), always_xy=True).transform(
            points[:, 0], points[:, 1]
        )
    return conversion_warning(crs, projection.epsg, lon, lat)


def load_field(path: Path, projection: Projection, *, min_length_m: float = 0.0) -> Field:
    """Read a field file and project its rows into the run's CRS.

    Rows shorter than `min_length_m` (twice the labelling shift) are kept but warned about:
    they cannot give a single normal sample.
    """
    path = Path(path)
    raw, crs = _read_rows(path)
    ids = [r[0] for r in raw]
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise SchemaValidationError(f"{path}: duplicate row id(s) {', '.join(dupes)}")
    to_run = Transformer.from_crs(crs, CRS.from_epsg(projection.epsg), always_xy=True)
    datum = _datum_warning(crs, projection, raw)
    rows = []
    for row_id, role, spacing, coords in raw:
        x, y = to_run.transform(coords[:, 0], coords[:, 1])
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise GeometryError(f"{path}: row {row_id} does not project into {projection.name}")
        line = LineString(np.column_stack([x, y]))
        if line.length <= 0:
            raise GeometryError(f"{path}: row {row_id} has zero length")
        # A vertex surveyed or clicked twice is a segment of no length and no direction: the
        # row's end segments (along_row before and past its ends, the headland margin) need one.
        line = shapely.remove_repeated_points(line)
        if line.length > MAX_ROW_M:  # a swapped or garbled coordinate, not a row
            raise GeometryError(
                f"{path}: row {row_id} is {line.length / 1000:.1f} km long (at most "
                f"{MAX_ROW_M / 1000:g} km): is a latitude swapped with its longitude?"
            )
        rows.append(Row(row_id, role, spacing, line))
    warnings = [f"field {path}: {datum}"] if datum else []
    for i, a in enumerate(rows):
        for b in rows[i + 1 :]:
            if a.line.crosses(b.line):
                raise GeometryError(f"{path}: rows {a.row_id} and {b.row_id} cross each other")
        if a.length < min_length_m:
            warnings.append(
                f"row {a.row_id} is {a.length:.1f} m long, shorter than twice the shift: no normal sample"
            )
    return Field(
        path=path, rows=tuple(rows), epsg=projection.epsg, warnings=tuple(warnings), datum=datum
    )


def nearest_row_m(field: Field, x: np.ndarray, y: np.ndarray) -> float | None:
    """How close the track (x, y; up to 200 of its points) comes to any row; None: no point."""
    if x.size == 0:
        return None
    lines = shapely.multilinestrings([r.line for r in field.rows])
    sample = np.linspace(0, x.size - 1, min(x.size, 200)).astype(int)
    return float(np.min(shapely.distance(lines, shapely.points(x[sample], y[sample]))))


def check_near(field: Field, x: np.ndarray, y: np.ndarray, where: str) -> None:
    """Refuse a field with no row within 1 km of the run."""
    nearest = nearest_row_m(field, x, y)
    if nearest is not None and nearest > FAR_FROM_RUN_M:
        raise GeometryError(
            f"{field.path}: no row within {FAR_FROM_RUN_M:.0f} m of run {where} "
            f"(nearest {nearest / 1000:.1f} km): is it the field of this run, "
            "with each latitude and longitude in its place?"
        )


def row_group(name: str) -> str | None:
    """The role a `--row` name stands for (`all-test`: test), None for a row id."""
    role = name.removeprefix("all-")
    return role if name.startswith("all-") and role in ROLES else None


def chosen_rows(field: Field, rows: Sequence[str]) -> list[str]:
    """The row ids asked for, each once; `all-test`, `all-train`, `all-val`: that role's rows.

    Unknown ids, and a role no row has, are refused.
    """
    ids = [r.row_id for r in field.rows]
    chosen: list[str] = []
    for name in rows:
        role = row_group(name)
        if role is not None:
            of_role = [r.row_id for r in field.rows if r.role == role]
            if not of_role:
                raise GeometryError(
                    f"{field.path}: --row {name}, but no row has role {role} "
                    f"(rows: {', '.join(ids)})"
                )
            chosen += of_role
        elif name not in ids:
            raise GeometryError(f"{field.path}: no row {name!r} (rows: {', '.join(ids)})")
        else:
            chosen.append(name)
    return list(dict.fromkeys(chosen))
