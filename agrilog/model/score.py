"""`agrilog score`: raw anomaly score, s and delta for every frame of a run or a dataset.

A run is scored from its clouds, with the Hough parameters stored in the model (so they match
by construction); a dataset is scored from its images, after checking that they were made with
the model's Hough parameters.

A process remembers the raw scores of the last few (run, model) pairs it scored, keyed by the
files' identity: a run that is evaluated, replayed, reviewed and exported in one process (the
demo, a notebook) is scored once, and a run or model rewritten since is scored afresh.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.datasets.dataset import DATASET_MANIFEST
from agrilog.datasets.stream import open_samples
from agrilog.errors import ModelMismatchError, SchemaValidationError
from agrilog.fleet import Outcome, distinct_names, run_tasks
from agrilog.hough.transform import HoughParams, hough_image
from agrilog.labels.label import check_roi_covers
from agrilog.manifest import atomic_output_file, sha256_of
from agrilog.model.health import scored_run_warnings
from agrilog.model.score_table import PARTITION_FILE, write_table
from agrilog.model.store import MODEL_MANIFEST, Model, load_model
from agrilog.model.summary import LabelScores, ScoreSummary
from agrilog.progress import ProgressFn
from agrilog.runs.run import CLOUDS_FILE, FRAMES_FILE, RUN_MANIFEST, Run, in_run_order, load_run

BATCH = 256
WRITE_ROWS = 65_536  # rows of a dataset's score table written at a time
SCORE_COLUMNS = ("score", "s", "delta")
log = logging.getLogger(__name__)
REMEMBERED = 8
"""(run, model) pairs whose raw scores this process keeps (a few floats per frame each)."""
_remembered: OrderedDict[tuple[Any, ...], tuple[np.ndarray, np.ndarray]] = OrderedDict()


@dataclass(frozen=True)
class ScoreResult:
    """Per-frame scores and what they came from."""

    source: Path
    kind: str  # run or dataset
    frames: pd.DataFrame  # metadata columns, then score, s, delta
    warnings: tuple[str, ...] = ()

    def summary(self) -> ScoreSummary:
        """Counts and score statistics, per label where labels are known."""
        return summarise(self.source, self.kind, self.frames, self.warnings)


def summarise(
    source: Path, kind: str, f: pd.DataFrame, warnings: tuple[str, ...] = ()
) -> ScoreSummary:
    """Counts and score statistics of a table with score and delta (and label) columns."""
    per_label = None
    if "label" in f:
        per_label = {
            label: LabelScores(
                frames=len(part),
                score_mean=float(part["score"].mean()),
                share_delta_ge_0_5=float((part["delta"] >= 0.5).mean()),
            )
            for label, part in f.groupby("label")
        }
    return ScoreSummary(
        source=Path(source),
        kind=kind,
        frames=len(f),
        score_mean=float(f["score"].mean()) if len(f) else None,
        delta_mean=float(f["delta"].mean()) if len(f) else None,
        share_delta_ge_0_5=float((f["delta"] >= 0.5).mean()) if len(f) else None,
        per_label=per_label,
        warnings=warnings,
    )


def with_rule(frames: pd.DataFrame, model: Model, rule: str | None = None) -> pd.DataFrame:
    """The frames (with score, stamp_ns) with s and delta by the named rule (None: the model's).

    The steady rule holds state from frame to frame, so s is computed over each run's frames
    in time order (a dataset's samples, too, run by run), whatever order the frames come in.
    """
    kind = model.rule.kind_of(rule)
    out = frames.reset_index(drop=True).copy()
    s = np.zeros(len(out))
    order, new_run = in_run_order(out)
    starts = np.flatnonzero(new_run)
    scores = out["score"].to_numpy(np.float64)
    for start, end in zip(starts, [*starts[1:], len(out)], strict=True):
        picked = order[start:end]
        s[picked] = model.rule.s_of(scores[picked], kind)
    out["s"] = s
    if model.health is not None and model.health.applies(out):
        # Either detector withdraws the confidence: delta = min(delta_rule, delta_health).
        out["delta_health"] = model.health.delta(out)
        out["s"] = np.maximum(out["s"], 1.0 - out["delta_health"])
    out["delta"] = 1.0 - out["s"]
    return out


def run_images(run: Run, hough: HoughParams) -> Iterator[tuple[list[int], np.ndarray]]:
    """Batches of (frame numbers, Hough images) of a run's kept clouds, computed on two threads.

    The numba kernel releases the GIL, so one thread reads clouds while another votes.
    """
    with ThreadPoolExecutor(max_workers=2) as pool:
        pending: list[tuple[int, Any]] = []
        for frame, points in run.iter_clouds():
            pending.append((frame, pool.submit(hough_image, points, hough)))
            if len(pending) >= BATCH:
                yield [f for f, _ in pending], np.stack([job.result() for _, job in pending])
                pending = []
        if pending:
            yield [f for f, _ in pending], np.stack([job.result() for _, job in pending])


def _file_identity(path: Path) -> tuple[Any, ...]:
    stat = path.stat()
    return (str(path.resolve()), stat.st_dev, stat.st_ino, stat.st_size, stat.st_mtime_ns)


def _identity(run: Run, model: Model) -> tuple[Any, ...] | None:
    """What the scores of `model` on `run` depend on: its files and the kept frames.

    None when a file cannot be looked at: then nothing is remembered.
    """
    files = [run.path / name for name in (RUN_MANIFEST, FRAMES_FILE, CLOUDS_FILE)]
    files += [model.path / MODEL_MANIFEST, model.path / model.manifest["files"]["weights"]]
    try:
        stats = [_file_identity(path) for path in files]
    except OSError:
        return None
    kept = run.kept["frame"].to_numpy(np.int64)
    return (*stats, hashlib.blake2b(kept.tobytes(), digest_size=16).digest())


def raw_scores(
    run: Run, models: Sequence[Model], progress: ProgressFn | None = None
) -> tuple[np.ndarray, list[np.ndarray]]:
    """(frames, one raw score array per model) over the run's kept clouds, in cloud order.

    Models with the same Hough parameters share one pass over the clouds; a pair scored
    recently in this process is not scored again.
    """
    keys = [_identity(run, model) for model in models]
    frames = np.empty(0, np.int64)
    scores: list[np.ndarray | None] = [None] * len(models)
    for k, key in enumerate(keys):
        if key is not None and key in _remembered:
            _remembered.move_to_end(key)
            frames, remembered = _remembered[key]
            scores[k] = remembered.copy()
    groups: list[list[int]] = []
    for k in (k for k, s in enumerate(scores) if s is None):
        same = next((g for g in groups if models[g[0]].hough == models[k].hough), None)
        if same is None:
            groups.append([k])
        else:
            same.append(k)
    total = len(run.kept) * max(len(groups), 1)
    done = 0
    for group in groups:
        seen: list[int] = []
        parts: list[list[np.ndarray]] = [[] for _ in group]
        for batch, images in run_images(run, models[group[0]].hough):
            seen += batch
            for part, k in zip(parts, group, strict=True):
                part.append(models[k].score(images))
            done += len(batch)
            if progress is not None:
                progress(done, total)
        frames = np.asarray(seen, np.int64)
        for part, k in zip(parts, group, strict=True):
            got = np.concatenate(part) if part else np.empty(0)
            scores[k] = got
            key = keys[k]
            if key is not None:
                _remembered[key] = (frames, got.copy())
                while len(_remembered) > REMEMBERED:
                    _remembered.popitem(last=False)
    if not groups and progress is not None:
        progress(total, total)
    return frames, [s for s in scores if s is not None]


def check_coverage(run: Run, model: Model) -> None:
    """The run's cropped clouds must hold the model's whole Hough region."""
    check_roi_covers(run, model.hough, whose="the model's", error=ModelMismatchError)


def score_run(
    run: Run, model: Model, progress: ProgressFn | None = None, rule: str | None = None
) -> pd.DataFrame:
    """Scores of every kept frame of a run, delta by the named rule (None: the model's)."""
    check_coverage(run, model)
    kept = run.kept.set_index("frame")
    frames, (scores,) = raw_scores(run, [model], progress)
    columns = ["frame", "stamp_ns", "x", "y", "yaw", "sensor_x", "sensor_y", "in_row_flag"]
    if not len(frames):
        return pd.DataFrame(columns=["run", *columns, *SCORE_COLUMNS])
    out = with_rule(kept.loc[frames].reset_index().assign(score=scores), model, rule)
    out.insert(0, "run", run.path.name)
    log_scored(run, out, model, rule)
    return out[["run", *columns, *SCORE_COLUMNS]]


def log_scored(run: Run, scored: pd.DataFrame, model: Model, rule: str | None) -> None:
    """Say (at -v) how many frames of the run a model scored, and how many it trusted."""
    log.info(
        "run %s: %d frames scored, delta >= 0.5 on %.1f %% of them (model %s, %s rule)",
        run.path,
        len(scored),
        100 * float((scored["delta"] >= 0.5).mean()) if len(scored) else 0.0,
        model.path,
        model.rule.kind_of(rule),
    )


def _dataset_scores(
    path: Path, model: Model, progress: ProgressFn | None
) -> tuple[pd.DataFrame, np.ndarray]:
    """Every sample's metadata and raw score, its images streamed in batches (bounded memory)."""
    reader = open_samples(path)
    model.check_hough(reader.hough, str(path / DATASET_MANIFEST))
    scores = np.zeros(len(reader.samples))
    done = 0
    for positions, images in reader.image_batches(BATCH):
        scores[positions] = model.score(images)
        done += len(positions)
        if progress is not None:
            progress(done, len(scores))
    return reader.samples, scores


def _dataset_s(
    samples: pd.DataFrame, scores: np.ndarray, model: Model, rule: str | None
) -> np.ndarray:
    """The s of every sample, the rule run over each run's samples in time order (it holds state)."""
    keys = [c for c in ("run", "stamp_ns") if c in samples]
    light = samples[keys].reset_index(drop=True).assign(score=scores)
    return with_rule(light, model, rule)["s"].to_numpy()


def score_dataset(
    path: Path, model: Model, progress: ProgressFn | None = None, rule: str | None = None
) -> pd.DataFrame:
    """Scores of every sample of a dataset, its images streamed in batches (bounded memory)."""
    samples, scores = _dataset_scores(path, model, progress)
    return with_rule(samples.assign(score=scores), model, rule)


def score_to_file(
    path: Path,
    model: Model,
    out: Path,
    fmt: str,
    progress: ProgressFn | None = None,
    *,
    rule: str | None = None,
) -> ScoreSummary:
    """Score a run or dataset into `out` (parquet or csv, atomically); its summary (and kind).

    A dataset's table is written WRITE_ROWS rows at a time from its metadata and the raw
    scores, so a season of samples is never one table in memory beside its metadata.
    """
    path = Path(path)
    if not (path / DATASET_MANIFEST).is_file():
        result = score_path(path, model, progress, rule)
        with atomic_output_file(out) as staging:
            write_table([result.frames], staging, fmt, scored_by(model, rule))
        log.info("wrote %s (%s)", out, fmt)
        return result.summary()
    samples, scores = _dataset_scores(path, model, progress)
    s = _dataset_s(samples, scores, model, rule)
    parts = (
        samples.iloc[at : at + WRITE_ROWS]
        .reset_index(drop=True)
        .assign(score=scores[at : at + WRITE_ROWS], s=s[at : at + WRITE_ROWS])
        .assign(delta=lambda part: 1.0 - part["s"])
        for at in range(0, max(len(scores), 1), WRITE_ROWS)
    )
    with atomic_output_file(out) as staging:
        write_table(parts, staging, fmt, scored_by(model, rule))
    log.info("dataset %s: %d samples scored; wrote %s (%s)", path, len(scores), out, fmt)
    light = pd.DataFrame({"score": scores, "delta": 1.0 - s})
    light["label"] = samples["label"].reset_index(drop=True)  # its dtype, as score_path has it
    return summarise(path, "dataset", light, no_health_in(path, model))


def no_health_in(path: Path, model: Model) -> tuple[str, ...]:
    """A dataset's note where the model checks sensor health: its samples carry none.

    A run's delta also falls where the sensor's health leaves its envelope; a dataset keeps only
    the Hough images, so the same frames there get the network's delta alone.
    """
    if model.health is None:
        return ()
    return (
        f"{path}: a dataset's samples carry no sensor health, so delta is the network's alone; "
        "score the run for the health checks too",
    )


def score_path(
    path: Path, model: Model, progress: ProgressFn | None = None, rule: str | None = None
) -> ScoreResult:
    """Score a run directory or a dataset directory, whichever `path` is."""
    path = Path(path)
    if (path / DATASET_MANIFEST).is_file():
        frames = score_dataset(path, model, progress, rule)
        return ScoreResult(path, "dataset", frames, no_health_in(path, model))
    if (path / RUN_MANIFEST).is_file():
        run = load_run(path)
        said = scored_run_warnings(run.path, run.manifest, run.kept, model.health, model.path)
        frames = score_run(run, model, progress, rule)
        return ScoreResult(path, "run", frames, tuple(said))
    missing = "" if os.path.lexists(path) else " (there is nothing at that path)"
    raise SchemaValidationError(
        f"{path}: neither a run (run.json) nor a dataset (dataset.json) directory{missing}"
    )


@dataclass(frozen=True)
class ScoreJob:
    """One run or dataset of a fleet to score, and where its scores go (picklable)."""

    path: Path
    model_path: Path
    out_file: Path | None
    rule: str | None = None


def scored_by(model: Model, rule: str | None) -> dict[str, str]:
    """What a scores table records of its scoring: the model (path, model.json's sha256), rule."""
    return {
        "model": str(model.path.absolute()),
        "model_sha256": sha256_of(model.path / MODEL_MANIFEST),
        "rule": model.rule.kind_of(rule),
    }


def _score_job(job: ScoreJob) -> ScoreSummary:
    model = load_model(job.model_path, again=True)
    result = score_path(job.path, model, rule=job.rule)
    if job.out_file is not None:
        # The partition key names the input; a dataset's own run column keeps another name.
        frames = (
            result.frames.drop(columns="run")
            if result.kind == "run"
            else result.frames.rename(columns={"run": "sample_run"})
        )
        with atomic_output_file(job.out_file) as staging:  # its folder too, if it has to
            write_table([frames], staging, "parquet", scored_by(model, job.rule))
    return result.summary()


def score_each(
    paths: Sequence[Path],
    model_path: Path,
    out_dir: Path | None,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: ProgressFn | None = None,
    rule: str | None = None,
) -> list[Outcome[ScoreSummary]]:
    """Score many runs or datasets; with `out_dir`, hive-partitioned: run=<name>/part-0.parquet.

    The model is loaded once here to refuse a bad one before any work starts, then again in
    each worker (models are small, and a loaded one does not travel between processes).
    """
    load_model(model_path, again=True).rule.kind_of(rule)
    names = distinct_names([Path(p) for p in paths])
    jobs = [
        ScoreJob(
            Path(p).resolve(),
            Path(model_path).resolve(),
            None if out_dir is None else Path(out_dir).resolve() / f"run={name}" / PARTITION_FILE,
            rule,
        )
        for p, name in zip(paths, names, strict=True)
    ]
    return run_tasks(
        _score_job,
        jobs,
        [str(p) for p in paths],
        workers=workers,
        scheduler=scheduler,
        progress=progress,
        keeps=None if out_dir is None else "scores",
        output_of=lambda job: job.out_file,
    )
