"""`agrilog calibrate`: refit a model's decision rules and health envelope on a new field's run.

A model trained elsewhere often still ranks a new sensor's or field's frames well (in-row below
U-turn) while its threshold, fitted on another score scale, no longer carries: delta is 0 or 1
everywhere. The run's own automatic labels (the same rule as `agrilog label`: row end points,
shift, heading gate) give normal and anomalous frames to refit th, the spreads and the steady
rule on, in seconds, without training. Transition frames are left out, as in training. The
health envelope (`agrilog.model.health`) is refitted on the same normal frames: another
sensor's missing share, near returns or lane strips are not the training sensor's.

The new model directory holds the same weights (copied) and a model.json whose rule records
where its calibration came from: the runs and field (paths and sha256), the label settings and
the counts. Calibrating on the run one then evaluates is optimistic; calibrate on one run of
the field and evaluate on another, or on some of its rows (`rows`) and evaluate the others.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from agrilog.errors import ConfigError, EmptyResultError, TrainingError
from agrilog.geo.field import chosen_rows, load_field
from agrilog.labels.config import LabelConfig
from agrilog.labels.label import label_frames
from agrilog.labels.zones import ANOMALOUS, NORMAL
from agrilog.manifest import (
    atomic_output_dir,
    check_output_dir,
    refuse_output_in_place,
    sha256_of,
    write_manifest,
)
from agrilog.model.health import fit_health
from agrilog.model.rule import DecisionRule, calibrate
from agrilog.model.score import score_run
from agrilog.model.steady import DEFAULT_RULE
from agrilog.model.store import MODEL_MANIFEST, SCORE_PLOT, load_model
from agrilog.model.summary import CalibrateSummary
from agrilog.runs.run import RUN_MANIFEST, load_run

ProgressFn = Callable[[int, int], None]
MIN_EACH = 20  # fewer normal or anomalous frames than this cannot place a threshold
FEW_HEALTH_FRAMES = 200  # below this, an envelope's 99.5th percentile is about the maximum


@dataclass(frozen=True)
class CalibrateResult:
    """What `calibrate` wrote, and the rule before and after."""

    out_dir: Path
    manifest: dict[str, Any]
    before: DecisionRule
    after: DecisionRule
    auc: float  # ranking of the run's labelled frames by the (unchanged) network
    health_frames: int | None = None  # normal frames the health envelope was refitted on
    added_warnings: tuple[str, ...] = ()  # this calibration's, beside the model's own

    @property
    def summary(self) -> CalibrateSummary:
        """The new model's typed summary, what the CLI reports."""
        return CalibrateSummary.from_manifest(
            self.out_dir,
            self.manifest,
            self.before,
            self.auc,
            health_frames=self.health_frames,
            added_warnings=self.added_warnings,
        )


def label_config_of(manifest: dict[str, Any]) -> LabelConfig:
    """The label settings the model was trained with, where model.json records them."""
    return LabelConfig.from_dict(manifest.get("labels") or manifest.get("label") or {})


def calibrate_model(
    model_path: Path,
    run_paths: Sequence[Path],
    field_path: Path,
    out_dir: Path,
    *,
    label: LabelConfig | None = None,
    rows: Sequence[str] = (),
    force: bool = False,
    progress: ProgressFn | None = None,
) -> CalibrateResult:
    """Score the runs, label their frames, refit both rules and write the new model directory.

    `rows` (ids, or `all-train` and the like) keeps the frames those rows own: their in-row
    frames and the U-turns that follow them, so that other rows of the same run stay unseen for
    an evaluation. Empty: every row.
    """
    refuse_output_in_place(out_dir, model_path, "the model being calibrated")
    check_output_dir(out_dir, force=force, manifest=MODEL_MANIFEST)
    names = [Path(p).resolve().name for p in run_paths]
    if len(set(names)) != len(names):
        # Frames are keyed by their run's directory name, as in a dataset (`agrilog label`).
        raise ConfigError(f"runs must have distinct directory names, got {', '.join(names)}")
    runs = [load_run(path) for path in run_paths]
    empty = [run for run in runs if run.kept.empty]
    if len(empty) == len(runs):  # ingest's exit 3: no label could count, whatever the field
        raise EmptyResultError(
            f"{', '.join(str(run.path) for run in empty)}: no kept frame to calibrate on "
            "(ingest dropped every cloud: run.json's counts say why)"
        )
    model = load_model(model_path)
    config = label if label is not None else label_config_of(model.manifest)
    config.check()
    parts, sources, kept_rows, normal_frames = [], [], None, []
    for run in runs:
        field = model.with_training_roles(load_field(field_path, run.projection))
        if rows:
            kept_rows = chosen_rows(field, rows)
        scored = score_run(run, model, progress)
        labels = label_frames(run, field, config, model.hough)
        if kept_rows is not None:
            labels = labels[labels["row_id"].isin(kept_rows)]
        parts.append(
            scored[["frame", "score"]].merge(labels[["frame", "label"]], on="frame", how="inner")
        )
        normal_frames.append(labels.loc[labels["label"] == NORMAL, ["run", "frame", "label"]])
        sources.append(
            {"path": str(run.path.absolute()), "sha256": sha256_of(run.path / RUN_MANIFEST)}
        )
    frames = pd.concat(parts, ignore_index=True)
    used = frames[frames["label"].isin([NORMAL, ANOMALOUS])]
    counts = {k: int((used["label"] == k).sum()) for k in (NORMAL, ANOMALOUS)}
    if min(counts.values()) < MIN_EACH:
        of_rows = f" (rows {', '.join(kept_rows)})" if kept_rows else ""
        raise EmptyResultError(
            f"{', '.join(str(p) for p in run_paths)}: {counts[NORMAL]} normal and "
            f"{counts[ANOMALOUS]} anomalous frames against {field_path}{of_rows}; calibrate "
            f"needs at least {MIN_EACH} of each (a run over whole rows and their U-turns)"
        )
    scores = used["score"].to_numpy(np.float64)
    anomalous = (used["label"] == ANOMALOUS).to_numpy()
    before = model.rule
    kind = before.kind if before.steady is not None else DEFAULT_RULE
    after, warnings = calibrate(scores, anomalous, kind=kind)
    after = replace(
        after,
        calibration={
            "source": "run",
            "runs": sources,
            "field": {
                "path": str(Path(field_path).absolute()),
                "sha256": sha256_of(Path(field_path)),
            },
            "rows": kept_rows,
            "label": asdict(config),
            "counts": counts,
            "transition_left_out": int(len(frames) - len(used)),
            "from_model": {
                "path": str(model.path.absolute()),
                "sha256": sha256_of(model.path / MODEL_MANIFEST),
            },
        },
    )
    auc = float(roc_auc_score(anomalous, scores))
    rule = after.as_dict()
    steady = rule.get("steady")
    if auc < 0.5 or (steady and steady["median_anomalous"] < steady["median_normal"]):
        # No rule on a score can turn a ranking round: such a model.json is refused on load.
        raise TrainingError(
            f"{', '.join(str(p) for p in run_paths)}: model {model.path} scores this field's "
            f"U-turns below its rows (ranking AUC {auc:.3f}): its network does not tell them "
            "apart here, and no refit of the rule can; train a model on this field's runs "
            "(agrilog label, then agrilog train)"
        )
    manifest = {**model.manifest, "rule": rule}
    # The health envelope is a sensor's and a field's as much as the rule is: refitted on the
    # same normal frames, as `train` fits it on its dataset's (kept where the runs lack it).
    health_warnings: list[str] = []
    envelope = fit_health(
        {"inputs": {"runs": [{"path": str(Path(p).absolute())} for p in run_paths]}},
        pd.concat(normal_frames, ignore_index=True).assign(split="train"),
        health_warnings,
    )
    if envelope is not None:
        manifest["health"] = envelope.as_dict()
        if envelope.fitted_on["frames"] < FEW_HEALTH_FRAMES:
            health_warnings.append(
                f"the health envelope rests on {envelope.fitted_on['frames']} normal frames: its "
                "99.5th percentiles are about their maxima; calibrate on more rows for a "
                "steadier one"
            )
    elif "health" in model.manifest:
        health_warnings.append("the health envelope is the original model's")
    added = [*warnings, *health_warnings]
    manifest["warnings"] = [*model.manifest["warnings"], *added]
    with atomic_output_dir(out_dir, force=force, manifest=MODEL_MANIFEST) as staging:
        for name in _model_files(model.manifest):
            if (model.path / name).is_file() and name != SCORE_PLOT:
                shutil.copy2(model.path / name, staging / name)
        # The network is the same, so its training curves are; the scores and the rule are not.
        from agrilog.model.figures import write_score_plot

        write_score_plot(
            staging / SCORE_PLOT,
            scores,
            anomalous,
            after,
            manifest["method"],
            scored="Calibration rows'",
            auc=auc,
        )
        write_manifest(staging / MODEL_MANIFEST, manifest, "model")
    frames = None if envelope is None else int(envelope.fitted_on["frames"])
    return CalibrateResult(Path(out_dir), manifest, before, after, auc, frames, tuple(added))


def _model_files(manifest: dict[str, Any]) -> list[str]:
    files = manifest["files"]
    names = [files["weights"], files.get("history"), *(files.get("plots") or [])]
    return [n for n in names if n and Path(n).name == n]
