"""The opening every review shares: load run, models and field, check them, score, find passes.

Written once so that `evaluate`, `fuse` and `export` can adopt it: they all start from a run
scored by a model, the field in the run's CRS, and the passes over its rows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from agrilog.errors import ConfigError, GeometryError
from agrilog.evaluation.passes import RowPass, row_passes
from agrilog.geo.field import Field, check_near, load_field
from agrilog.model.score import check_coverage, run_images, with_rule
from agrilog.model.store import Model, load_model
from agrilog.runs.run import Run, load_run

ProgressFn = Callable[[int, int], None]
SCORED_COLUMNS = ["frame", "stamp_ns", "x", "y", "yaw", "sensor_x", "sensor_y", "in_row_flag"]


@dataclass(frozen=True)
class ScoredRun:
    """A run, the field in its CRS, its kept frames scored by each model, its passes."""

    run: Run
    field: Field
    models: tuple[Model, ...]
    scores: tuple[pd.DataFrame, ...]  # one per model, same frames in the same order
    passes: tuple[RowPass, ...]  # over every row the run drives, in time order (first model)

    @property
    def scored(self) -> pd.DataFrame:
        """The first model's scores."""
        return self.scores[0]


def score_models(
    run: Run,
    models: Sequence[Model],
    progress: ProgressFn | None = None,
    rule: str | None = None,
):
    """Every kept frame scored by each model; Hough images shared by models that share them."""
    for model in models:
        check_coverage(run, model)
    kept = run.kept.set_index("frame")
    parts: list[list[pd.DataFrame]] = [[] for _ in models]
    groups: list[list[int]] = []
    for k, model in enumerate(models):
        for group in groups:
            if models[group[0]].hough == model.hough:
                group.append(k)
                break
        else:
            groups.append([k])
    total = len(kept) * len(groups)
    done = 0
    for group in groups:
        for frames, images in run_images(run, models[group[0]].hough):
            meta = kept.loc[frames].reset_index()[SCORED_COLUMNS]
            for k in group:
                parts[k].append(meta.assign(score=models[k].score(images)))
            done += len(frames)
            if progress is not None:
                progress(done, total)
    out = []
    for model_parts in parts:
        if not model_parts:
            frame = pd.DataFrame(columns=[*SCORED_COLUMNS, "score", "s", "delta"])
        else:
            frame = with_rule(pd.concat(model_parts, ignore_index=True), models[len(out)], rule)
        out.append(frame.sort_values("stamp_ns", kind="stable").reset_index(drop=True))
    return tuple(out)


def every_pass(scored: pd.DataFrame, field: Field, *, shift: float) -> tuple[RowPass, ...]:
    """The passes over every row of the field the run drives, in time order."""
    passes = [p for row in field.rows for p in row_passes(scored, field, row, shift=shift)]
    return tuple(sorted(passes, key=lambda p: int(p.frames["stamp_ns"].iloc[0])))


def open_scored_run(
    run_path: Path,
    model_paths: Sequence[Path],
    field_path: Path,
    *,
    shift: float = 5.0,
    progress: ProgressFn | None = None,
    rule: str | None = None,
) -> ScoredRun:
    """Load and check the inputs, score the run with each model and find every pass."""
    if not model_paths:
        raise ConfigError("name at least one --model")
    if shift < 0:
        raise ConfigError(f"--shift {shift}: metres must not be negative")
    run = load_run(run_path)
    models = tuple(load_model(p) for p in model_paths)
    field = load_field(field_path, run.projection)
    kept = run.kept
    check_near(field, kept["x"].to_numpy(float), kept["y"].to_numpy(float), str(run.path))
    for model in models:
        model.rule.kind_of(rule)  # refuse a rule a model lacks before scoring anything
    scores = score_models(run, models, progress, rule)
    if scores[0].empty:
        raise GeometryError(f"{run.path}: no kept frame to review")
    passes = every_pass(scores[0], field, shift=shift)
    if not passes:
        raise GeometryError(
            f"{run.path}: the run drives none of the rows of {field.path} "
            f"(rows: {', '.join(r.row_id for r in field.rows)})"
        )
    return ScoredRun(run, field, models, scores, passes)


def run_clock(run: Run) -> tuple[int, int]:
    """First and last stamp (ns) of every cloud of the run, kept or dropped."""
    stamps = run.frames["stamp_ns"].to_numpy(np.int64)
    return int(stamps.min()), int(stamps.max())
