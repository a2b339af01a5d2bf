"""Two agrilog processes writing the same output: one wins whole, the other refuses in one line."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from safetensors.numpy import load_file

from agrilog.datasets.dataset import load_dataset
from agrilog.errors import ConcurrentOutputError
from agrilog.manifest import atomic_output_dir, atomic_output_file, publish_dir
from agrilog.model.staging import TrainingInterrupted
from agrilog.model.train import train_model
from agrilog.runs.run import load_run

from .conftest import FAST


def _refusals(out: Path) -> set[str]:
    """The two lines a process that lost the race may give."""
    return {
        f"error: {out}: output exists already; pass --force to replace it",
        f"error: {out}: another agrilog process wrote it while this one ran; pass --force to "
        "replace it",
    }


def _together(*commands: list[str]) -> list[subprocess.CompletedProcess]:
    """Start every command at once and wait for all of them."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "agrilog", *args, "-q"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for args in commands
    ]
    done = []
    for args, proc in zip(commands, procs, strict=True):
        stdout, stderr = proc.communicate(timeout=600)
        done.append(subprocess.CompletedProcess(args, proc.returncode, stdout, stderr))
    return done


def _one_won(done: list[subprocess.CompletedProcess], out: Path) -> int:
    """Index of the process that wrote `out`; the other refused in exactly one line."""
    codes = [d.returncode for d in done]
    assert sorted(codes) == [0, 1], [d.stderr for d in done]
    loser = done[codes.index(1)]
    lines = [line for line in loser.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0] in _refusals(out), loser.stderr
    assert "Traceback" not in loser.stderr
    return codes.index(0)


def _leftovers(out: Path) -> list[Path]:
    return [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_an_output_that_appears_while_staging_is_not_replaced(tmp_path):
    target = tmp_path / "out"
    with (
        pytest.raises(ConcurrentOutputError, match="another agrilog process wrote it"),
        atomic_output_dir(target) as first,
    ):
        (first / "who").write_text("first")
        with atomic_output_dir(target) as second:
            (second / "who").write_text("second")
    assert (target / "who").read_text() == "second"
    assert sorted(p.name for p in target.iterdir()) == ["who"]
    assert not _leftovers(target)


def test_an_empty_directory_that_appears_is_not_replaced_either(tmp_path):
    # A plain rename(2) replaces an empty directory; the output must refuse that too.
    target = tmp_path / "out"
    with pytest.raises(ConcurrentOutputError), atomic_output_dir(target) as staging:
        (staging / "data").write_text("x")
        target.mkdir()
    assert list(target.iterdir()) == [] and not _leftovers(target)


def test_force_replaces_what_appeared_whole(tmp_path):
    target = tmp_path / "out"
    with atomic_output_dir(target, force=True) as first:
        (first / "a").write_text("first")
        with atomic_output_dir(target, force=True) as second:
            (second / "b").write_text("second")
    assert sorted(p.name for p in target.iterdir()) == ["a"]
    assert not _leftovers(target)


def test_publish_never_renames_into_a_file(tmp_path):
    target, staging = tmp_path / "out", tmp_path / "staging"
    staging.mkdir()
    target.write_text("someone's file")
    with pytest.raises(ConcurrentOutputError):
        publish_dir(staging, target)
    assert target.read_text() == "someone's file"


def test_files_of_dead_writers_are_swept(tmp_path):
    target = tmp_path / "scores.parquet"
    orphan = tmp_path / f".scores.parquet.partial-{_dead_pid()}-abc"
    orphan.write_text("half")
    with atomic_output_file(target) as staging:
        staging.write_text("whole")
    assert target.read_text() == "whole" and not _leftovers(target)


def test_concurrent_ingests_give_one_whole_run(sim_mcap, tmp_path):
    out = tmp_path / "run"
    done = _together(
        ["ingest", str(sim_mcap.log), "--out", str(out), "--roi-range", "30"],
        ["ingest", str(sim_mcap.log), "--out", str(out), "--roi-range", "12"],
    )
    winner = _one_won(done, out)
    run = load_run(out)
    roi = run.manifest["config"]["roi_range_m"]
    assert roi == (30.0, 12.0)[winner]
    points = pq.read_table(out / "clouds.parquet", columns=["x", "y"]).to_pandas()
    assert points.abs().max().max() <= roi  # every point from the process that wrote run.json
    assert run.manifest["counts"]["kept"] == len(run.kept) > 0
    assert not _leftovers(out)


def test_concurrent_labels_give_one_whole_dataset(field_run, tmp_path):
    sim, run_dir = field_run
    out = tmp_path / "ds"
    base = ["label", str(run_dir), "--field", str(sim.field), "--out", str(out)]
    done = _together([*base, "--hough-size", "64"], [*base, "--hough-size", "32"])
    winner = _one_won(done, out)
    data = load_dataset(out)  # refuses images of another size than the manifest's
    assert data.hough.n_rho == (64, 32)[winner] == data.images.shape[1]
    counts = data.manifest["counts"]
    assert sum(sum(c.values()) for c in counts.values()) == len(data.samples)
    assert not _leftovers(out)


def _train_args(dataset: Path, out: Path, seed: int) -> list[str]:
    return [
        "train",
        str(dataset),
        "--out",
        str(out),
        "--epochs",
        "2",
        "--lr",
        "1e-4",
        "--batch-size",
        "32",
        "--seed",
        str(seed),
    ]


def _check_model(out: Path, seeds: tuple[int, ...]) -> None:
    manifest = json.loads((out / "model.json").read_text())
    assert manifest["config"]["seed"] in seeds
    weights = load_file(str(out / "weights.safetensors"))
    np.testing.assert_allclose(weights["centre"], manifest["centre"], rtol=1e-6)
    with (out / "history.csv").open() as stream:
        assert [int(r["epoch"]) for r in csv.DictReader(stream)] == [1, 2]
    assert not (out / "checkpoint.pt").exists()


def test_concurrent_trainings_give_one_whole_model(small_dataset, tmp_path):
    out = tmp_path / "model"
    done = _together(_train_args(small_dataset, out, 0), _train_args(small_dataset, out, 1))
    winner = _one_won(done, out)
    _check_model(out, (winner,))
    assert not _leftovers(out)


def test_concurrent_forced_trainings_both_finish_and_one_model_stays(small_dataset, tmp_path):
    out = tmp_path / "model"
    done = _together(
        [*_train_args(small_dataset, out, 0), "--force"],
        [*_train_args(small_dataset, out, 1), "--force"],
    )
    assert [d.returncode for d in done] == [0, 0], [d.stderr for d in done]
    _check_model(out, (0, 1))
    assert not _leftovers(out)


def test_interrupt_before_the_first_epoch_says_nothing_is_kept(small_dataset, tmp_path):
    dataset = small_dataset

    def interrupt(done, total, note):
        raise KeyboardInterrupt

    out = tmp_path / "cut"
    with pytest.raises(TrainingInterrupted, match="no epoch had finished") as caught:
        train_model(dataset, out, config=FAST, progress=interrupt)
    assert not caught.value.resumable
    assert not out.exists() and not _leftovers(out)


def test_interrupt_after_an_epoch_says_which_is_kept(small_dataset, tmp_path):
    dataset = small_dataset
    config = replace(FAST, epochs=3)

    def interrupt(done, total, note):
        if note.startswith("epoch 2/"):
            raise KeyboardInterrupt

    out = tmp_path / "cut"
    with pytest.raises(TrainingInterrupted, match="epoch 1 of 3, the last finished, is kept"):
        train_model(dataset, out, config=config, progress=interrupt)
    (kept,) = _leftovers(out)
    assert kept.name.startswith(".cut.partial-") and (kept / "checkpoint.pt").is_file()
    resumed = train_model(dataset, out, config=config, resume=True)
    assert [h.epoch for h in resumed.history] == [1, 2, 3] and not _leftovers(out)


def test_resume_adopts_the_newest_checkpoint_of_a_dead_process(small_dataset, tmp_path):
    dataset = small_dataset
    config = replace(FAST, epochs=2)
    out = tmp_path / "cut"

    def stop_at(epoch):
        def interrupt(done, total, note):
            if note.startswith(f"epoch {epoch}/"):
                raise KeyboardInterrupt

        return interrupt

    cuts = []
    for epoch in (2, 3):  # an older cut (epoch 1 kept), then a newer one (epoch 2 kept)
        with pytest.raises(TrainingInterrupted):
            train_model(dataset, out, config=replace(config, epochs=3), progress=stop_at(epoch))
        (staging,) = [p for p in _leftovers(out) if p not in cuts]
        cuts.append(staging)
    for epoch, staging in zip((1, 2), cuts, strict=True):
        # As if the process had died: its staging now names a pid that is not running.
        staging.rename(out.parent / f".cut.partial-{_dead_pid()}-e{epoch}")
    assert len(_leftovers(out)) == 2
    ran = set()
    resumed = train_model(
        dataset,
        out,
        config=replace(config, epochs=3),
        resume=True,
        progress=lambda done, total, note: ran.add(note.split()[1]),
    )
    assert ran == {"3/3"}  # it went on from epoch 2, the newest checkpoint
    assert [h.epoch for h in resumed.history] == [1, 2, 3]
    assert resumed.manifest["training"]["epochs_run"] == 3
    assert not _leftovers(out)  # the older one is swept


def test_resume_with_other_settings_keeps_the_checkpoint(small_dataset, tmp_path):
    dataset = small_dataset
    config = replace(FAST, epochs=3)

    def interrupt(done, total, note):
        if note.startswith("epoch 2/"):
            raise KeyboardInterrupt

    out = tmp_path / "cut"
    with pytest.raises(TrainingInterrupted):
        train_model(dataset, out, config=config, progress=interrupt)
    with pytest.raises(Exception, match="checkpoint is kept"):
        train_model(dataset, out, config=replace(config, lr=1e-3), resume=True)
    resumed = train_model(dataset, out, config=config, resume=True)
    assert [h.epoch for h in resumed.history] == [1, 2, 3]
