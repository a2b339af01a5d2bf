"""What `train`, `score` and `calibrate` produced, as typed values, each built in one place.

The CLI prints and serialises these instead of digging into model.json or a summary dict; a
fleet's score outcomes carry `ScoreSummary`, a plain frozen dataclass that pickles.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agrilog.model.rule import DecisionRule


@dataclass(frozen=True)
class TrainSummary:
    """A model as the CLI reports it: method, training, validation AUC, the decision rule."""

    model_dir: Path
    method: str
    samples: int  # normal training images
    seconds: float
    epochs_run: int | None
    chosen_epoch: int | None  # the epoch kept (best validation AUC), None for the baselines
    validation_auc: float | None
    rule: DecisionRule
    warnings: tuple[str, ...]

    @classmethod
    def from_manifest(cls, model_dir: Path, manifest: dict[str, Any]) -> TrainSummary:
        """From a model directory and its model.json."""
        training = manifest["training"]
        return cls(
            model_dir=Path(model_dir),
            method=str(manifest["method"]),
            samples=int(training["samples"]),
            seconds=training["seconds"],
            epochs_run=training.get("epochs_run"),
            chosen_epoch=training.get("chosen_epoch"),
            validation_auc=manifest["validation"]["auc"],
            rule=DecisionRule.from_dict(manifest["rule"]),
            warnings=tuple(manifest["warnings"]),
        )


@dataclass(frozen=True)
class LabelScores:
    """Score statistics of the frames of one label."""

    frames: int
    score_mean: float
    share_delta_ge_0_5: float


@dataclass(frozen=True)
class ScoreSummary:
    """Counts and score statistics of one scored run or dataset (per label where known)."""

    source: Path
    kind: str  # run or dataset
    frames: int
    score_mean: float | None  # None when there is no frame
    delta_mean: float | None
    share_delta_ge_0_5: float | None
    per_label: dict[str, LabelScores] | None = None  # None when the frames carry no label
    warnings: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The JSON form (schemas/cli-score.schema.json, less `out`)."""
        out: dict[str, Any] = {
            "source": str(self.source),
            "kind": self.kind,
            "frames": self.frames,
            "score_mean": self.score_mean,
            "delta_mean": self.delta_mean,
            "share_delta_ge_0_5": self.share_delta_ge_0_5,
        }
        if self.per_label is not None:
            out["per_label"] = {
                label: {
                    "frames": part.frames,
                    "score_mean": part.score_mean,
                    "share_delta_ge_0_5": part.share_delta_ge_0_5,
                }
                for label, part in self.per_label.items()
            }
        if self.warnings:
            out["warnings"] = list(self.warnings)
        return out


@dataclass(frozen=True)
class CalibrateSummary:
    """A recalibrated model as the CLI reports it: the frames used and the rule before and after."""

    model_dir: Path
    auc: float  # ranking of the runs' labelled frames by the unchanged network
    normal: int  # frames the rule was refitted on, per label
    anomalous: int
    before: DecisionRule
    after: DecisionRule
    warnings: tuple[str, ...]
    health_frames: int | None = None  # normal frames the health envelope was refitted on
    added_warnings: tuple[str, ...] = ()  # the calibration's own, beside the model's

    @classmethod
    def from_manifest(
        cls,
        model_dir: Path,
        manifest: dict[str, Any],
        before: DecisionRule,
        auc: float,
        *,
        health_frames: int | None = None,
        added_warnings: tuple[str, ...] = (),
    ) -> CalibrateSummary:
        """From the new model directory, its model.json, the rule it replaced and the AUC."""
        after = DecisionRule.from_dict(manifest["rule"])
        counts = (after.calibration or {}).get("counts", {})
        return cls(
            model_dir=Path(model_dir),
            auc=auc,
            normal=int(counts.get("normal", 0)),
            anomalous=int(counts.get("anomalous", 0)),
            before=before,
            after=after,
            warnings=tuple(manifest["warnings"]),
            health_frames=health_frames,
            added_warnings=added_warnings,
        )
