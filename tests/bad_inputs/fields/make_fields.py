"""Write the broken field and truth files of this corpus (python make_fields.py).

The fields start from the first two rows of the simulated four-row vineyard the tests label
(tests/conftest.py `field_run`), then break one thing each. The truths break the columns a
`fuse --truth` file must have. fields.json holds the exact line each must give.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

HERE = Path(__file__).parent
ROWS = {
    "r01": [[3.940794242, 49.060797792], [3.941153697, 49.060935611]],
    "r02": [[3.940791858, 49.060807738], [3.941148719, 49.060944562]],
}


def _collection(**changes) -> dict:
    features = [
        {
            "type": "Feature",
            "properties": {"id": row_id, "role": "train"},
            "geometry": {"type": "LineString", "coordinates": coords},
        }
        for row_id, coords in ROWS.items()
    ]
    document = {"type": "FeatureCollection", "features": features}
    for key, value in changes.items():
        prop, _, index = key.rpartition("_")
        feature = document["features"][int(index)]
        if prop == "coordinates":
            feature["geometry"]["coordinates"] = value
        else:
            feature["properties"][prop] = value
    return document


def _geojson(name: str, document: dict) -> None:
    (HERE / name).write_text(json.dumps(document) + "\n")  # json writes NaN as NaN


def _csv(name: str, *lines: str) -> None:
    (HERE / name).write_text("".join(f"{line}\n" for line in lines))


CSV_HEADER = "id,role,spacing_m,start_lat,start_lon,end_lat,end_lon"
R01 = "49.060797792,3.940794242,49.060935611,3.941153697"
R02 = "49.060807738,3.940791858,49.060944562,3.941148719"


def main() -> None:
    _geojson("empty_collection.geojson", {"type": "FeatureCollection", "features": []})
    _geojson("one_point_row.geojson", _collection(coordinates_0=ROWS["r01"][:1]))
    _geojson(
        "nan_coordinate.geojson",
        _collection(coordinates_0=[[float("nan"), 49.0608], ROWS["r01"][1]]),
    )
    _geojson("latitude_200.geojson", _collection(coordinates_1=[[3.9408, 200.0], ROWS["r02"][1]]))
    _geojson("duplicate_ids.geojson", _collection(id_1="r01"))
    _geojson("blank_id.geojson", _collection(id_1=" "))
    _geojson("role_validation.geojson", _collection(role_0="validation"))
    _geojson("spacing_negative.geojson", _collection(spacing_m_0=-1.0))
    _geojson("spacing_string.geojson", _collection(spacing_m_1="wide"))
    far = copy.deepcopy(_collection())
    for feature in far["features"]:  # the same rows 0.1 degree north: 11 km away
        feature["geometry"]["coordinates"] = [
            [x, y + 0.1] for x, y in feature["geometry"]["coordinates"]
        ]
    _geojson("far_from_run.geojson", far)
    (HERE / "empty_file.geojson").write_text("")
    (HERE / "empty_file.csv").write_text("")
    (HERE / "notes.txt").write_text("rows 1-4 of the north block, surveyed in May\n")
    _csv("header_only.csv", CSV_HEADER)
    _csv(
        "nan_coordinate.csv",
        CSV_HEADER,
        "r01,train,,,3.940794242,49.060935611,3.941153697",
        f"r02,train,,{R02}",
    )
    _csv(
        "latitude_200.csv",
        CSV_HEADER,
        f"r01,train,,{R01}",
        "r02,train,,200,3.940791858,49.060944562,3.941148719",
    )
    _csv("duplicate_ids.csv", CSV_HEADER, f"r01,train,,{R01}", f"r01,train,,{R02}")
    _csv("blank_id.csv", CSV_HEADER, f"r01,train,,{R01}", f",train,,{R02}")
    _csv("role_validation.csv", CSV_HEADER, f"r01,validation,,{R01}", f"r02,train,,{R02}")
    _csv("spacing_negative.csv", CSV_HEADER, f"r01,train,-1,{R01}", f"r02,train,,{R02}")
    _csv("spacing_string.csv", CSV_HEADER, f"r01,train,,{R01}", f"r02,train,wide,{R02}")
    _csv(
        "far_from_run.csv",
        CSV_HEADER,
        "r01,train,,49.160797792,3.940794242,49.160935611,3.941153697",
        "r02,train,,49.160807738,3.940791858,49.160944562,3.941148719",
    )
    # Truth files for `fuse --truth`.
    truth_header = "stamp_ns,track_row,lateral_m,heading_dev_rad"
    (HERE / "truth_empty.csv").write_text("")
    _csv("truth_header_only.csv", truth_header)
    _csv("truth_missing_column.csv", "stamp_ns,track_row,lateral_m", "1,r01,0.0")
    _csv("truth_not_numeric.csv", truth_header, "1000,r01,0.01,0.0", "2000,r01,left,0.0")
    _csv("truth_seconds.csv", truth_header, "1.5,r01,0.01,0.0", "1.6,r01,0.02,0.0")
    _csv("truth_outside_run.csv", truth_header, "1000,r01,0.01,0.0", "2000,r01,0.02,0.0")
    (HERE / "truth_not_a_table.parquet").write_text("not parquet\n")
    _csv("truth_wrong_suffix.txt", truth_header, "1000,r01,0.01,0.0")


if __name__ == "__main__":
    main()
