"""Fuzzing the commands with mutated logs and fields: a clean result or one clear error line.

Never a traceback, never a hang (each case has a deadline), and never more than MEMORY_BOUND of
Python and numpy allocations for one case (tracemalloc sees numpy's buffers). The whole file is
bounded to well under a minute on CI by the example counts.
"""

from __future__ import annotations

import copy
import json
import tracemalloc
from datetime import timedelta
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.logs.messages import CLOUD_TYPE
from agrilog.runs.run import load_run
from tests.logbuilder import factory, simple_run, write_log

MEMORY_BOUND = 512 * 2**20
runner = CliRunner()
FUZZ = settings(
    max_examples=25,
    deadline=timedelta(seconds=20),
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
)


def _run(args: list[str], out: Path) -> None:
    tracemalloc.start()
    try:
        result = runner.invoke(app, args)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < MEMORY_BOUND, f"{peak / 2**20:.0f} MiB for one case"
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    if result.exit_code in (0, 3):  # 3: ran to its end with nothing usable, output written
        assert out.exists()
        return
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert not out.exists()


_VALID: dict[str, bytes] = {}


def _valid_log(tmp: Path) -> bytes:
    if "log" not in _VALID:
        _VALID["log"] = write_log(tmp / "valid.mcap", simple_run(factory(), 1.5)).read_bytes()
    return _VALID["log"]


@settings(FUZZ, max_examples=15)
@given(data=st.data())
def test_mutated_logs(tmp_path_factory, data):
    tmp = tmp_path_factory.mktemp("fuzz")
    raw = bytearray(_valid_log(tmp))
    kind = data.draw(st.sampled_from(["truncate", "flip"]))
    if kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    else:
        for _ in range(data.draw(st.integers(1, 8))):
            at = data.draw(st.integers(0, len(raw) - 1))
            raw[at] ^= data.draw(st.integers(1, 255))
    log = tmp / "mutated.mcap"
    log.write_bytes(bytes(raw))
    _run(["ingest", str(log), "--out", str(tmp / "run"), "-q"], tmp / "run")
    if (tmp / "run").exists():
        assert len(load_run(tmp / "run").frames) >= 0


@settings(FUZZ, max_examples=12)  # each case ingests under tracemalloc, which is slow
@given(
    width=st.integers(0, 2**26),
    height=st.integers(0, 64),
    point_step=st.integers(0, 64),
    datatype=st.integers(0, 10),
    offset=st.integers(0, 70),
    field=st.sampled_from(["x", "y", "z", "intensity"]),
)
def test_absurd_point_clouds(tmp_path_factory, width, height, point_step, datatype, offset, field):  # noqa: PLR0917
    tmp = tmp_path_factory.mktemp("clouds")
    msgs = simple_run(factory(), 1.0)
    for _topic, msgtype, _t, msg in msgs:
        if msgtype == CLOUD_TYPE:
            msg.width, msg.height, msg.point_step = width, height, point_step
            msg.row_step = min(point_step * width, 2**32 - 1)
            for f in msg.fields:
                if f.name == field:
                    f.datatype, f.offset = datatype, offset
    log = write_log(tmp / "clouds.mcap", msgs)
    _run(["ingest", str(log), "--out", str(tmp / "run"), "-q"], tmp / "run")


JSON_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.floats(-200, 200), max_size=3),
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(node, list):
        for k, value in enumerate(node):
            yield from _paths(value, (*prefix, k))


@pytest.fixture(scope="module")
def short_run(sim_factory, tmp_path_factory):
    """The first 25 s of the four-row scene: labelling it takes a second, not ten."""
    from agrilog.runs.ingest import ingest

    sim = sim_factory(rows=4, row_length=(30.0, 30.0), max_duration_s=25.0)
    return sim, ingest([sim.log], tmp_path_factory.mktemp("short") / "run").run_dir


@settings(FUZZ, max_examples=20)
@given(data=st.data())
def test_mutated_fields(short_run, tmp_path_factory, data):
    sim, run_dir = short_run
    document = json.loads(sim.field.read_text())
    mutated = copy.deepcopy(document)
    paths = [p for p in _paths(mutated) if p]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        parent = mutated
        try:
            for key in path[:-1]:
                parent = parent[key]
            if data.draw(st.booleans()) and isinstance(parent, dict):
                parent.pop(path[-1], None)
            else:
                parent[path[-1]] = data.draw(JSON_VALUES)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced this path
    tmp = tmp_path_factory.mktemp("fields")
    field = tmp / "field.geojson"
    field.write_text(json.dumps(mutated, allow_nan=True))
    out = tmp / "ds"
    _run(["label", str(run_dir), "--field", str(field), "--out", str(out), "-q"], out)
