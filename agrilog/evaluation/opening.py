"""The opening every review shares: load run, models and field, check them, score, find passes.

`evaluate`, `fuse`, `export`, `review` and `season` all start from a run scored by one or more
models, the field in the run's CRS, the label config the models were trained with, and the
passes over the field's rows. It lives here, in the evaluation layer, so that navigation and
review (one layer up, beside each other) can both use it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from agrilog.errors import ConfigError, GeometryError, ModelMismatchError
from agrilog.evaluation.passes import RowPass, row_passes
from agrilog.geo.field import (
    ALL_TEST,  # noqa: F401 (scripts of earlier versions import it here)
    Field,
    check_near,
    chosen_rows,
    load_field,
    nearest_row_m,
    row_group,
)
from agrilog.labels.config import LabelConfig
from agrilog.manifest import sha256_of
from agrilog.model.health import ENVELOPE_INPUTS, scored_run_warnings
from agrilog.model.score import (
    SCORE_COLUMNS,
    check_coverage,
    log_scored,
    raw_scores,
    with_rule,
)
from agrilog.model.store import Model, load_model
from agrilog.progress import ProgressFn
from agrilog.runs.run import RUN_MANIFEST, Run, load_run

SCORED_COLUMNS = ["frame", "stamp_ns", "x", "y", "yaw", "sensor_x", "sensor_y", "in_row_flag"]
# Carried where the run has them: the fix's sigma (the fusion weighs GNSS by it) and what the
# model's health envelope reads (the sensor-health statistics and the points' counts).
OPTIONAL_COLUMNS = ("fix_sigma_m", *ENVELOPE_INPUTS)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScoredRun:
    """A run, the field in its CRS, its kept frames scored by each model, its passes."""

    run: Run
    field: Field | None  # None only where the caller asked for no field (export)
    models: tuple[Model, ...]
    scores: tuple[pd.DataFrame, ...]  # one per model, same frames in the same order (by time)
    passes: tuple[RowPass, ...]  # over every row the run drives, in time order (first model)
    labels: LabelConfig  # the models' label config, the shift replaced where that was allowed
    chosen: tuple[str, ...] = ()  # the rows to review: those named, else every field row
    warnings: tuple[str, ...] = ()  # a label mismatch that was allowed

    @property
    def scored(self) -> pd.DataFrame:
        """The first model's scores."""
        return self.scores[0]

    @property
    def shift(self) -> float:
        """Metres of transition zone at each row end: the models' labelling shift."""
        return self.labels.shift_m

    def chosen_passes(self) -> list[RowPass]:
        """The passes over the chosen rows, row by row in that order, each row's in time order."""
        return [p for row_id in self.chosen for p in self.passes if p.row_id == row_id]


def score_models(
    run: Run,
    models: Sequence[Model],
    progress: ProgressFn | None = None,
    rule: str | None = None,
) -> tuple[pd.DataFrame, ...]:
    """Every kept frame scored by each model; Hough images shared by models that share them.

    delta is by the named rule (None: each model's default), applied once over the whole run
    in time order, because the steady rule carries state from frame to frame.
    """
    for model in models:
        check_coverage(run, model)
    kept = run.kept.set_index("frame")
    columns = [*SCORED_COLUMNS, *(c for c in OPTIONAL_COLUMNS if c in kept)]
    frames, scores = raw_scores(run, models, progress)
    meta = kept.loc[frames].reset_index()[columns]
    out = []
    for model, model_scores in zip(models, scores, strict=True):
        if not len(frames):
            frame = pd.DataFrame(columns=[*columns, *SCORE_COLUMNS])
        else:
            frame = with_rule(meta.assign(score=model_scores), model, rule)
        frame.insert(0, "run", run.path.name)
        out.append(frame.sort_values("stamp_ns", kind="stable").reset_index(drop=True))
        log_scored(run, frame, model, rule)
    return tuple(out)


def every_pass(scored: pd.DataFrame, field: Field, *, shift: float) -> tuple[RowPass, ...]:
    """The passes over every row of the field the run drives, in time order."""
    passes = [p for row in field.rows for p in row_passes(scored, field, row, shift=shift)]
    return tuple(sorted(passes, key=lambda p: int(p.frames["stamp_ns"].iloc[0])))


def check_driven(
    run: Run, field: Field, rows: Sequence[str], *, shift: float
) -> tuple[tuple[RowPass, ...], tuple[str, ...]]:
    """Refuse a run that drives none of the rows, or a named row it misses; give its passes.

    Returns the passes found and the rows of a group (`all-test`) the run does not drive. A
    group stands for the rows of a role, some of which one run may never reach (review and
    season show them as "-"): those are left out, and only a group none of whose rows is
    driven, with no row named beside it, is refused. Passes depend on the kept frames'
    positions and flags alone, so they are found here on those, before any scoring: a wrong
    --row or field costs seconds of loading, not a scoring of the whole run.
    """
    passes = every_pass(run.kept[SCORED_COLUMNS], field, shift=shift)
    driven = {p.row_id for p in passes}
    if not driven:
        kept = run.kept
        nearest = nearest_row_m(field, kept["x"].to_numpy(float), kept["y"].to_numpy(float))
        apart = "" if nearest is None else f"; the track comes within {nearest:.0f} m of them"
        raise GeometryError(
            f"{run.path}: the run drives none of the rows of {field.path} "
            f"(rows: {', '.join(r.row_id for r in field.rows)}{apart}): is it this run's field?"
            + field.datum_hint()
        )
    names = ", ".join(r.row_id for r in field.rows if r.row_id in driven)
    named = [name for name in rows if row_group(name) is None]
    missing = [row_id for row_id in named if row_id not in driven]
    if missing:
        raise GeometryError(
            f"{run.path}: row {missing[0]} is not driven in this run (rows driven: {names})"
        )
    grouped = [r for r in chosen_rows(field, rows) if r not in named] if rows else []
    left_out = tuple(r for r in grouped if r not in driven)
    if left_out and len(left_out) == len(grouped) and not named:
        raise GeometryError(
            f"{run.path}: no row of --row {_groups(rows)} is driven in this run ({', '.join(left_out)} "
            f"not driven; rows driven: {names})"
        )
    return passes, left_out


def _groups(rows: Sequence[str]) -> str:
    """The `--row` names that stand for a role's rows (`all-test`), as the user typed them."""
    return ", ".join(name for name in rows if row_group(name) is not None)


def left_out_warning(run: Run, field: Field, rows: Sequence[str], left_out: Sequence[str]) -> str:
    """The line that names the rows of a group a run does not drive, which it reviews without."""
    kind = "rows" if len(left_out) > 1 else "row"
    return (
        f"--row {_groups(rows)}: {kind} {', '.join(left_out)} of {field.path} not driven in run "
        f"{run.path.name}, left out"
    )


def review_labels(
    models: Sequence[Model], shift: float | None, *, allow_mismatch: bool = False
) -> tuple[LabelConfig, list[str]]:
    """The first model's label config at `shift` (None: its own), the others checked against it."""
    config, warnings = models[0].label_config(shift, allow_mismatch=allow_mismatch)
    for model in models[1:]:
        if model.labels.shift_m == config.shift_m:
            continue
        line = (
            f"model {model.path} was trained with shift {model.labels.shift_m:g} m; "
            f"reviewing every model at {config.shift_m:g} m"
        )
        if not allow_mismatch:
            raise ModelMismatchError(f"{line} is refused: pass --allow-label-mismatch")
        warnings.append(line)
    return config, warnings


def open_scored_run(
    run_path: Path | Run,
    model_paths: Sequence[Path],
    field_path: Path | None,
    *,
    rows: Sequence[str] | None = None,
    shift: float | None = None,
    allow_label_mismatch: bool = False,
    find_passes: bool = True,
    rule: str | None = None,
    what: str = "review",
    check_passes: Callable[[Sequence[RowPass]], None] | None = None,
    progress: ProgressFn | None = None,
) -> ScoredRun:
    """Load and check the inputs, score the run with each model and find every pass.

    `run_path` may be a run already opened, by a caller that checks more inputs against it
    before the scoring.

    `shift` None reviews at the models' own shift; another is refused unless
    `allow_label_mismatch` (model.Model.label_config). `rows` names the rows to review (ids or
    `all-test`, checked before scoring); none: every row of the field. A run that drives none
    of the field's rows is refused, the export's too (`find_passes` False: it labels frames and
    needs no pass, but a field it never drives would label every frame off the rows); without
    a field (the export's labels are optional) there are no passes.
    A row of a group (`all-test`) the run does not drive is left out of the chosen rows, with
    a warning (`check_driven`). `rule` names the decision rule of delta (None: each model's
    default). `what` names the command in the refusals. `check_passes` is given the passes
    found on the kept frames, before the scoring, to refuse a caller's input that fits none of
    them (fuse: a truth of another run).
    """
    if not model_paths:
        raise ConfigError("name at least one --model")
    seen: set[Path] = set()
    for path in model_paths:
        if Path(path).resolve() in seen:
            raise ConfigError(f"--model {path}: the same model twice; name another to compare")
        seen.add(Path(path).resolve())
    if shift is not None and shift < 0:
        raise ConfigError(f"--shift {shift}: metres must not be negative")
    run = run_path if isinstance(run_path, Run) else load_run(run_path)
    if run.kept.empty:  # ingest's exit 3: the run is whole, for its drop reasons alone
        raise GeometryError(
            f"{run.path}: no kept frame to {what} (ingest dropped every cloud: run.json's"
            " counts say why)"
        )
    models = tuple(load_model(p) for p in model_paths)
    for model in models:
        model.rule.kind_of(rule)  # a rule the model does not hold is refused before scoring
    labels, warnings = review_labels(models, shift, allow_mismatch=allow_label_mismatch)
    field = None if field_path is None else load_field(field_path, run.projection)
    if field is not None:
        field = models[0].with_training_roles(field)
    chosen: tuple[str, ...] = ()
    if field is not None:
        chosen = tuple(chosen_rows(field, rows) if rows else (r.row_id for r in field.rows))
        seen: set[str] = set()
        # Rows the field gives to train or val say so themselves (and when named on their own).
        held_out = [r.row_id for r in field.rows if r.row_id in chosen and r.role not in TRAINED]
        for model in models:
            if mine := seen_rows(run, model, held_out):
                warnings.append(seen_rows_warning(run, model, mine))
                seen.update(mine)
        warnings += [
            w
            for row in rows or ()
            if row in chosen and row not in seen and (w := trained_row_warning(field, row))
        ]
        kept = run.kept
        check_near(field, kept["x"].to_numpy(float), kept["y"].to_numpy(float), str(run.path))
        if find_passes:
            found, left_out = check_driven(run, field, rows or (), shift=labels.shift_m)
            if left_out:
                chosen = tuple(r for r in chosen if r not in left_out)
                warnings.append(left_out_warning(run, field, rows or (), left_out))
            if check_passes is not None:
                check_passes(found)
        else:  # the export labels frames by the field: one it never drives labels nothing
            check_driven(run, field, (), shift=labels.shift_m)
    for model in models:
        warnings += scored_run_warnings(run.path, run.manifest, run.kept, model.health, model.path)
        warnings += [w for w in [calibrated_here_warning(run, model, chosen)] if w]
    scores = score_models(run, models, progress, rule)
    if scores[0].empty:
        raise GeometryError(f"{run.path}: no kept frame to {what}")
    passes: tuple[RowPass, ...] = ()
    if field is not None and find_passes:
        passes = every_pass(scores[0], field, shift=labels.shift_m)
        warnings += across_rows_warnings(passes, field)
        log.info(
            "%d passes over %d rows of %s (shift %g m); reviewing rows %s",
            len(passes),
            len({p.row_id for p in passes}),
            field.path,
            labels.shift_m,
            ", ".join(chosen),
        )
    return ScoredRun(
        run,
        field,
        models,
        scores,
        passes,
        labels,
        chosen=chosen,
        warnings=tuple(warnings),
    )


ACROSS_ROWS_DEG = 30.0  # a pass whose robot heads further off its row's line crossed the rows


def across_rows_warnings(passes: Sequence[RowPass], field: Field) -> list[str]:
    """A line per row whose passes the robot drove across rather than along (median heading).

    A field file of another block, or rows whose end points were swapped for their sides,
    still yields passes (frames inside a row's corridor); their figures then mean nothing.
    """
    rows = {r.row_id: r for r in field.rows}
    off: dict[str, list[float]] = {}
    for p in passes:
        frames, row = p.frames, rows[p.row_id]
        if "yaw" not in frames:
            continue
        yaw = frames["yaw"].to_numpy(np.float64)
        if {"x", "y"} <= set(frames.columns):  # where they stand: a curving row turns
            x, y = frames["x"].to_numpy(np.float64), frames["y"].to_numpy(np.float64)
            known = np.isfinite(yaw) & np.isfinite(x) & np.isfinite(y)
            angles = row.heading_off(yaw[known], x[known], y[known])
        else:
            angles = row.heading_off(yaw[np.isfinite(yaw)])
        off.setdefault(p.row_id, []).extend(angles)
    out = []
    for row_id, angles in off.items():
        median = float(np.degrees(np.median(angles))) if angles else 0.0
        if median > ACROSS_ROWS_DEG:
            out.append(
                f"row {row_id}: the robot headed {median:.0f} deg off its line over its passes "
                f"(median): it drove across the row, not along it; is {field.path} this run's "
                "field?"
            )
    return out


TRAINED = ("train", "val")


def trained_row_warning(field: Field, row_id: str) -> str:
    """A line when a row named on its own is one the field gives to training (or validation).

    Its figures are those of a row the model has seen: better than on a row it never saw.
    """
    role = next((r.role for r in field.rows if r.row_id == row_id), None)
    if role not in TRAINED:
        return ""
    return (
        f"--row {row_id}: {field.path} gives it role {role}, so the model has seen it; its "
        "figures are better than on a row the model never saw (--row all-test)"
    )


def seen_rows(run: Run, model: Model, chosen: Sequence[str]) -> list[str]:
    """The chosen rows whose frames of this very run the model was trained or validated on.

    Read from model.json's `seen_rows` (by the run's run.json sha256, or its logs' where it was
    ingested again), so that a field file whose roles were edited, or another field file of the
    same rows, does not hide them.
    """
    entries = model.manifest.get("seen_rows") or []
    if not entries:
        return []
    own = sha256_of(run.path / RUN_MANIFEST)
    logs = sorted(s["sha256"] for s in run.manifest.get("sources", []))
    rows = {
        r
        for e in entries
        if e.get("run_sha256") == own or (logs and e.get("sources") == logs)
        for r in e.get("rows", [])
    }
    return [r for r in chosen if r in rows]


def seen_rows_warning(run: Run, model: Model, rows: Sequence[str]) -> str:
    """The line for `seen_rows`: those rows' figures are not those of a row never seen."""
    what = f"rows {', '.join(rows)}" if len(rows) > 1 else f"row {rows[0]}"
    return (
        f"{what} of {run.path}: the model at {model.path} was trained or validated on these "
        "very frames, whatever roles the field file names now; their figures are better than on "
        "a row the model never saw"
    )


def calibrated_here_warning(run: Run, model: Model, chosen: Sequence[str]) -> str:
    """A line when `agrilog calibrate` fitted the model's rule on this run's chosen rows.

    Its threshold was then set on the very frames reviewed: their figures are not held out.
    """
    calibration = model.rule.calibration or {}
    calibrated_on = calibration.get("runs", [])
    if not calibrated_on:  # trained, not calibrated: nothing to hash
        return ""
    own = sha256_of(run.path / RUN_MANIFEST)
    if not any(r.get("sha256") == own for r in calibrated_on):
        return ""
    fitted_on = calibration.get("rows")  # None: every row of the field
    reviewed = [r for r in chosen if fitted_on is None or r in fitted_on]
    if not reviewed:
        return ""
    return (
        f"model {model.path}: its rule was calibrated (agrilog calibrate) on this run's rows "
        f"{', '.join(reviewed)}, so their figures are not held out; calibrate on other rows or "
        "another run to measure it"
    )


def run_clock(run: Run) -> tuple[int, int]:
    """First and last stamp (ns) of every cloud of the run, kept or dropped."""
    stamps = run.frames["stamp_ns"].to_numpy(np.int64)
    return int(stamps.min()), int(stamps.max())
