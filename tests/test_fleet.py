"""Many logs at once: parallel ingest, label and score, failures reported, a Dask LocalCluster."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.datasets.dataset import load_dataset
from agrilog.fleet import distinct_names, expand_logs, expand_runs, run_tasks
from agrilog.labels.label import label_runs
from agrilog.runs.ingest import ingest_each

runner = CliRunner()


def _fails_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three")
    return x * x


def test_run_tasks_keeps_order_and_reports_failures():
    items = [1, 2, 3, 4]
    for workers in (1, 2):
        outcomes = run_tasks(_fails_on_three, items, [f"n{i}" for i in items], workers=workers)
        assert [o.value for o in outcomes] == [1, 4, None, 16]
        assert [o.name for o in outcomes if not o.ok] == ["n3"]
        assert outcomes[2].error == "unexpected ValueError: three"


def test_inputs_expand_from_folders_and_globs(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "one.mcap").write_bytes(b"")
    (tmp_path / "b" / "bag2").mkdir(parents=True)
    (tmp_path / "b" / "bag2" / "metadata.yaml").write_text("x")
    (tmp_path / "b" / "bag2" / "x.db3").write_bytes(b"")
    (tmp_path / "c.bag").write_bytes(b"")
    found = expand_logs([tmp_path])
    assert found == [tmp_path / "c.bag", tmp_path / "a" / "one.mcap", tmp_path / "b" / "bag2"]
    assert expand_logs([str(tmp_path / "*" / "*.mcap")]) == [tmp_path / "a" / "one.mcap"]
    assert distinct_names([tmp_path / "x" / "run.mcap", tmp_path / "y" / "run.mcap"]) == [
        "x-run",
        "y-run",
    ]
    result = runner.invoke(app, ["ingest", str(tmp_path / "nothing*.mcap"), "--out", "o"])
    assert result.exit_code == 1 and "no file matches" in result.output


@pytest.fixture(scope="module")
def fleet_logs(sim_factory, tmp_path_factory):
    """Three small simulated logs, in folders of their own, and one broken log beside them."""
    root = tmp_path_factory.mktemp("fleet")
    logs = []
    for seed in (3, 4, 5):
        sim = sim_factory(seed=seed, max_duration_s=40.0)  # the first row and a U-turn
        logs.append(sim)
    broken = root / "broken.mcap"
    broken.write_bytes(logs[0].log.read_bytes()[:5000])
    return logs, broken


def _frames(run_dir):
    frames = pd.read_parquet(run_dir / "frames.parquet")
    clouds = pd.read_parquet(run_dir / "clouds.parquet")
    return frames, clouds


def test_ingest_many_in_parallel_matches_serial_and_survives_a_broken_log(fleet_logs, tmp_path):
    sims, broken = fleet_logs
    logs = [s.log for s in sims]
    result = runner.invoke(
        app,
        [
            "ingest",
            *map(str, logs),
            str(broken),
            "--each",
            "--workers",
            "2",
            "--out",
            str(tmp_path / "par"),
            "-q",
        ],
    )
    assert result.exit_code == 1
    assert "failed:" in result.output and "broken.mcap" in result.output
    assert "1 of 4 failed" in result.output
    serial = ingest_each(logs, tmp_path / "ser")
    assert all(o.ok for o in serial)
    names = sorted(p.name for p in (tmp_path / "par").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "ser").iterdir()) and len(names) == 3
    for name in names:
        a, b = _frames(tmp_path / "par" / name), _frames(tmp_path / "ser" / name)
        pd.testing.assert_frame_equal(a[0], b[0])
        pd.testing.assert_frame_equal(a[1], b[1])


def test_label_in_parallel_writes_the_same_hive_dataset(fleet_logs, tmp_path):
    sims, _ = fleet_logs
    outcomes = ingest_each([s.log for s in sims], tmp_path / "runs")
    runs = expand_runs([tmp_path / "runs"])
    assert len(runs) == 3
    fields = [s.field for s in sims]
    serial = label_runs(runs, fields, tmp_path / "ser")
    parallel = label_runs(runs, fields, tmp_path / "par", workers=2)
    a, b = load_dataset(serial.out_dir), load_dataset(parallel.out_dir)
    np.testing.assert_array_equal(a.images, b.images)
    pd.testing.assert_frame_equal(a.samples, b.samples)
    parts = sorted(p.name for p in (tmp_path / "par" / "samples").iterdir())
    assert parts == sorted(f"run={o.value.run_dir.name}" for o in outcomes)


def test_label_leaves_out_a_broken_run_and_names_it(fleet_logs, tmp_path):
    sims, _ = fleet_logs
    ingest_each([s.log for s in sims], tmp_path / "runs")
    runs = expand_runs([tmp_path / "runs"])
    (runs[1] / "clouds.parquet").write_bytes(b"not parquet")
    fields = [str(s.field) for s in sims]
    args = ["label", *map(str, runs)] + [a for f in fields for a in ("--field", f)]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "ds"), "-q"])
    assert result.exit_code == 1, result.output
    assert f"failed: {runs[1]}" in result.output
    data = load_dataset(tmp_path / "ds")
    assert set(data.samples["run"]) == {runs[0].name, runs[2].name}
    assert any(w.startswith("left out") for w in data.manifest["warnings"])


def test_dask_local_cluster_gives_the_serial_outputs(fleet_logs, trained, tmp_path):
    distributed = pytest.importorskip("distributed")
    sims, _ = fleet_logs
    logs = [s.log for s in sims[:2]]
    _, model = trained
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        on_dask = ingest_each(logs, tmp_path / "dask", scheduler=address)
        result = runner.invoke(
            app,
            [
                "score",
                str(tmp_path / "dask"),
                "--model",
                str(model.out_dir),
                "--scheduler",
                address,
                "--out",
                str(tmp_path / "scores-dask"),
                "-q",
            ],
        )
        assert result.exit_code == 0, result.output
    serial = ingest_each(logs, tmp_path / "ser")
    assert all(o.ok for o in on_dask) and all(o.ok for o in serial)
    for o in serial:
        name = o.value.run_dir.name
        a, b = _frames(tmp_path / "dask" / name), _frames(tmp_path / "ser" / name)
        pd.testing.assert_frame_equal(a[0], b[0])
        pd.testing.assert_frame_equal(a[1], b[1])
    result = runner.invoke(
        app,
        [
            "score",
            str(tmp_path / "ser"),
            "--model",
            str(model.out_dir),
            "--out",
            str(tmp_path / "scores"),
            "-q",
        ],
    )
    assert result.exit_code == 0, result.output
    a = (
        pd.read_parquet(tmp_path / "scores-dask")
        .sort_values(["run", "frame"])
        .reset_index(drop=True)
    )
    b = pd.read_parquet(tmp_path / "scores").sort_values(["run", "frame"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    assert a["delta"].std() > 0 and set(a["run"].astype(str)) == {
        o.value.run_dir.name for o in serial
    }


def test_scheduler_that_is_not_there_is_one_clear_line(fleet_logs, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr("agrilog.fleet.DASK_CONNECT_TIMEOUT_S", 1)
    sims, _ = fleet_logs
    result = runner.invoke(
        app,
        [
            "ingest",
            str(sims[0].log),
            "--each",
            "--scheduler",
            "tcp://127.0.0.1:9",
            "--out",
            str(tmp_path / "x"),
        ],
    )
    assert result.exit_code == 1 and "cannot connect" in result.output
    assert "Traceback" not in result.output


def test_a_folder_of_one_run_scores_as_a_folder_of_many(field_run, small_trained, tmp_path):
    # A nightly script's `score runs --out scores` writes partitions whether one run or many.
    _, run_dir = field_run
    shutil.copytree(run_dir, tmp_path / "runs" / "a")
    model = str(small_trained[1].out_dir)
    result = runner.invoke(
        app, ["score", str(tmp_path / "runs"), "-m", model, "--out", str(tmp_path / "s"), "-q"]
    )
    assert result.exit_code == 0, result.output
    assert [p.name for p in (tmp_path / "s").iterdir()] == ["run=a"]


def test_a_csv_refused_for_one_run_with_workers_names_the_workers(
    field_run, small_trained, tmp_path
):
    # One run with --workers 2 is a fleet score: its refusal of a .csv said "several inputs".
    _, run_dir = field_run
    model = str(small_trained[1].out_dir)
    out = tmp_path / "scores.csv"
    args = ["score", str(run_dir), "-m", model, "--out", str(out), "--workers", "2", "-q"]
    result = runner.invoke(app, args)
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "several inputs" not in lines[0], lines
    assert lines[0].startswith(f"error: --out {out}: --workers 2 makes a fleet score"), lines
    assert not out.exists()


def test_linked_recordings_are_found_and_a_folder_of_them_is_named(fleet_logs, tmp_path):
    # A folder of links to recordings (one a link back up the tree): --each finds each once;
    # inspect, which reads one log, says what the folder holds instead of "no log".
    sims, _ = fleet_logs
    links = tmp_path / "links"
    for k, sim in enumerate(sims[:2]):
        (links / f"log{k}").mkdir(parents=True)
        (links / f"log{k}" / "run.mcap").symlink_to(sim.log)
    (tmp_path / "linked").symlink_to(links, target_is_directory=True)
    (links / "up").symlink_to(tmp_path, target_is_directory=True)
    from agrilog.fleet import expand_logs

    found = expand_logs([tmp_path / "linked"])
    assert [p.parent.name for p in found] == ["log0", "log1"], found
    result = runner.invoke(app, ["inspect", str(links)])
    assert result.exit_code == 1
    assert "its subfolders hold 2 logs (log0, log1): name one, or ingest them with --each" in (
        result.output
    )


def test_a_fleet_score_writes_only_into_a_new_folder_or_an_earlier_fleet_score(
    field_run, small_trained, tmp_path
):
    _, run_dir = field_run
    runs = tmp_path / "runs"
    for name in ("a", "b"):
        shutil.copytree(run_dir, runs / name)
    model = str(small_trained[1].out_dir)

    def score(out, *extra):
        return runner.invoke(
            app, ["score", str(runs), "-m", model, "--out", str(out), "-q", *extra]
        )

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    assert "output exists already" in score(mine).output
    refused = score(mine, "--force")
    assert refused.exit_code == 1 and "nothing was removed" in refused.output, refused.output
    assert score(runs / "a", "--force").exit_code == 1  # inside a run: not a fleet score either
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    scores = tmp_path / "scores"
    assert score(scores).exit_code == 0
    assert sorted(p.name for p in scores.iterdir()) == ["run=a", "run=b"]
    assert score(scores).exit_code == 1  # an earlier output needs --force, as everywhere
    assert score(scores, "--force").exit_code == 0
    # One run scored again into the fleet's folder: its partition is replaced, the other stays.
    before = (scores / "run=b" / "part-0.parquet").read_bytes()
    args = ["score", str(runs / "a"), "-m", model, "--out", str(scores), "-q", "--force"]
    again = runner.invoke(app, args)
    assert again.exit_code == 0, again.output
    assert (scores / "run=b" / "part-0.parquet").read_bytes() == before


def test_a_worker_interrupt_swallowed_by_a_finalizer_comes_back_unprinted():
    # Ctrl-C landing in a parquet writer's __del__ printed "Exception ignored ... Traceback"
    # and was lost; in a worker it is raised again a moment later, and nothing is printed.
    probe = """
import sys, time
from agrilog import fleet
fleet._worker_started()
fleet._Worker.in_task = True
class Finalized:
    def __del__(self):
        raise KeyboardInterrupt
try:
    f = Finalized(); del f
    t = time.monotonic()
    while time.monotonic() - t < 5: pass
    print("lost")
except KeyboardInterrupt:
    print("raised again")
"""
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    assert done.stdout.strip() == "raised again" and done.stderr == "", done.stderr


def test_ctrl_c_while_the_pool_shuts_down_still_ends_the_workers(monkeypatch):
    # The tasks done, a Ctrl-C that landed in the pool's closing join left the workers and the
    # pool's queues alive past the exit: "resource_tracker: ... 5 leaked semaphore objects".
    import multiprocessing
    import signal
    from concurrent.futures import ProcessPoolExecutor

    real = ProcessPoolExecutor.shutdown

    def ctrl_c_comes(self, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ProcessPoolExecutor, "shutdown", ctrl_c_comes)
    with pytest.raises(KeyboardInterrupt):
        run_tasks(_fails_on_three, [1, 2], ["a", "b"], workers=2)
    monkeypatch.undo()
    assert not multiprocessing.active_children()


def test_a_tasks_system_error_is_told_in_the_systems_words():
    import errno

    from agrilog.fleet import _guarded

    def full(_):
        raise OSError(errno.ENOSPC, "No space left on device", "/data/ds/samples.parquet")

    value, line = _guarded(full, None)
    assert value is None
    assert line == (
        "/data/ds/samples.parquet: No space left on device "
        "(free some space, or write the output elsewhere)"
    )


def test_scores_name_their_model_and_a_folder_of_two_models_is_warned_about(
    field_run, small_trained, trained, tmp_path
):
    from pathlib import Path

    import pyarrow.parquet as pq

    _, run_dir = field_run
    runs = tmp_path / "runs"
    for name in ("a", "b"):
        shutil.copytree(run_dir, runs / name)
    first, second = str(small_trained[1].out_dir), str(trained[1].out_dir)
    scores = tmp_path / "scores"
    done = runner.invoke(app, ["score", str(runs), "-m", first, "--out", str(scores), "-q"])
    assert done.exit_code == 0, done.output
    meta = pq.read_schema(scores / "run=a" / "part-0.parquet").metadata
    assert meta[b"agrilog.model"].decode() == str(Path(first).absolute())
    assert meta[b"agrilog"] == b"scores"
    again = runner.invoke(
        app, ["score", str(runs / "a"), "-m", second, "--out", str(scores), "--force"]
    )
    assert again.exit_code == 0, again.output
    assert "run=b were scored by another model or rule" in again.stderr, again.stderr


def test_a_task_whose_output_is_written_counts_as_finished_though_ctrl_c_beat_its_result(
    tmp_path,
):
    # Ctrl-C right after b wrote its output, before its result came back to the parent.
    from agrilog.errors import Interrupted
    from agrilog.fleet import run_tasks

    (tmp_path / "c").write_text("an earlier run's")  # there before: not this fleet's
    os.utime(tmp_path / "c", (time.time() - 3600, time.time() - 3600))

    def task(item):
        if item == "c":
            raise AssertionError("never reached")
        (tmp_path / item).write_text("done")
        if item == "b":
            raise KeyboardInterrupt
        return item

    names = ["a", "b", "c"]
    with pytest.raises(Interrupted, match=r"^2 of 3 had finished, .* kept \(a, b\)"):
        run_tasks(task, names, names, keeps="runs", output_of=lambda item: tmp_path / item)


def test_a_run_without_kept_frames_among_others_is_said_by_score_and_label(
    field_run, small_trained, tmp_path
):
    import json

    from agrilog.runs.run import drop_clouds

    sim, run_dir = field_run
    for name in ("a", "b"):
        shutil.copytree(run_dir, tmp_path / "runs" / name)
    empty = tmp_path / "runs" / "b"  # ingest dropped every cloud of it
    frames = pd.read_parquet(empty / "frames.parquet")
    frames[["status", "reason"]] = ["dropped", "no_pose"]
    frames.to_parquet(empty / "frames.parquet", index=False)
    drop_clouds(empty / "clouds.parquet", set(frames["frame"]))
    manifest = json.loads((empty / "run.json").read_text())
    manifest["counts"]["dropped"]["no_pose"] += manifest["counts"]["kept"]
    manifest["counts"]["kept"] = 0
    (empty / "run.json").write_text(json.dumps(manifest))
    model = str(small_trained[1].out_dir)
    runs = str(tmp_path / "runs")
    scored = runner.invoke(app, ["score", runs, "-m", model, "--out", str(tmp_path / "s"), "-q"])
    assert scored.exit_code == 0, scored.output
    assert "b: no frame to score (the run holds none)" in " ".join(scored.output.split())
    labelled = runner.invoke(
        app, ["label", runs, "--field", str(sim.field), "--out", str(tmp_path / "ds"), "-q"]
    )
    assert labelled.exit_code == 0, labelled.output
    warned = load_dataset(tmp_path / "ds").manifest["warnings"]
    assert [w for w in warned if w.startswith(str(empty)) and "no kept frame" in w]
    assert set(load_dataset(tmp_path / "ds").samples["run"]) == {"a"}
