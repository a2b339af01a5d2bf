"""Write the broken-input corpus beside this file (deterministic; rerun after format changes).

    python tests/bad_inputs/make_corpus.py

Each file is small and broken in one way; `expected.json` names the command that reads it and
the exact error line it must give ({input} stands for the file's path).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from agrilog.simulation.messages import CLOUD_TYPE  # noqa: E402
from tests.logbuilder import factory, simple_run, write_log  # noqa: E402


def _clouds(change, seconds: float = 1.0):
    f = factory()
    msgs = simple_run(f, seconds)
    for _topic, msgtype, _t, msg in msgs:
        if msgtype == CLOUD_TYPE:
            change(msg)
    return msgs


def _absurd(msg) -> None:
    msg.width = 200_000_000  # 3.2 GB of points announced, a few kB sent
    msg.row_step = msg.point_step * msg.width


def _wrong_type(msg) -> None:
    for field in msg.fields:
        if field.name == "x":
            field.datatype = 2  # UINT8 where a coordinate must be a float


def main() -> None:
    (HERE / "not_a_log.mcap").write_text("this is a text file, not a recording\n")
    (HERE / "empty.bag").write_bytes(b"")
    whole = write_log(HERE / "_whole.mcap", simple_run(factory(), 1.0))
    (HERE / "truncated.mcap").write_bytes(whole.read_bytes()[:1500])
    whole.unlink()
    write_log(HERE / "no_fix.mcap", [m for m in simple_run(factory(), 1.0) if m[1] == CLOUD_TYPE])
    write_log(HERE / "absurd_cloud_size.mcap", _clouds(_absurd))
    write_log(HERE / "wrong_point_field_type.mcap", _clouds(_wrong_type))
    (HERE / "field_not_json.geojson").write_text('{"type": "FeatureCollection", "features": [')
    (HERE / "field_point.geojson").write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {"id": "r1"},
                        "geometry": {"type": "Point", "coordinates": [3.94, 49.06]},
                    }
                ],
            }
        )
    )
    (HERE / "field_without_id.geojson").write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {
                            "type": "LineString",
                            "coordinates": [[3.94, 49.06], [3.9401, 49.0604]],
                        },
                    }
                ],
            }
        )
    )
    (HERE / "field_bad_columns.csv").write_text("name,lat,lon\nr1,49.06,3.94\n")


if __name__ == "__main__":
    main()
