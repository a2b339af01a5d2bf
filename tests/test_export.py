"""`agrilog export`: the review MCAP read back with the mcap reader, and its timeline."""

from __future__ import annotations

import numpy as np
import pandas as pd
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.model.score import score_run
from agrilog.model.store import load_model
from agrilog.runs.run import load_run

runner = CliRunner()


def test_export_writes_channels_foxglove_reads(field_run, trained, tmp_path):
    sim, run_dir = field_run
    _, model = trained
    out = tmp_path / "review.mcap"
    args = ["export", str(run_dir), "--model", str(model.out_dir), "--out", str(out)]
    result = runner.invoke(app, [*args, "--field", str(sim.field), "-q"])
    assert result.exit_code == 0, result.output
    run = load_run(run_dir)
    scored = score_run(run, load_model(model.out_dir)).sort_values("stamp_ns")
    messages: dict[str, list] = {}
    with out.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        schemas = {
            c.topic: reader.get_summary().schemas[c.schema_id].name
            for c in reader.get_summary().channels.values()
        }
        for _, channel, message, decoded in reader.iter_decoded_messages():
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    assert schemas["/agrilog/points"] == "sensor_msgs/msg/PointCloud2"
    assert schemas["/agrilog/delta"] == "std_msgs/msg/Float64"
    n = len(scored)
    for topic in ("/tf", "/agrilog/points", "/agrilog/pose", "/agrilog/delta", "/agrilog/label"):
        assert len(messages[topic]) == n, topic
    delta = np.array([m.data for _, m in messages["/agrilog/delta"]])
    np.testing.assert_allclose(delta, scored["delta"].to_numpy())
    assert delta.std() > 0
    assert [t for t, _ in messages["/agrilog/delta"]] == scored["stamp_ns"].tolist()
    labels = {m.data for _, m in messages["/agrilog/label"]}
    assert labels == {"normal", "transition", "anomalous"}
    first = messages["/agrilog/points"][0][1]
    assert first.header.frame_id == "lidar" and first.width > 100
    tf = messages["/tf"][5][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("map", "base_link")
    timeline = pd.read_parquet(out.with_suffix(".parquet"))
    assert list(timeline.columns[:2]) == ["t", "stamp_ns"]
    assert all(np.issubdtype(d, np.number) for d in timeline.dtypes)
    np.testing.assert_allclose(timeline["delta"], scored["delta"].to_numpy())
    # A second export refuses to overwrite without --force, and writes nothing half-done.
    again = runner.invoke(app, args)
    assert again.exit_code == 1 and "exists" in again.output
