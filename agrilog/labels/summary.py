"""What `agrilog label` produced, as typed values: read from dataset.json in one place."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agrilog.labels.config import LabelConfig
from agrilog.labels.splits import Balance

PREVIEW_FILES = ("preview_samples.png", "preview_map.png", "labels.geojson")  # label --preview


@dataclass(frozen=True)
class LabelCounts:
    """Samples of one split per label."""

    normal: int
    transition: int
    anomalous: int

    def as_dict(self) -> dict[str, int]:
        """The manifest's form."""
        return {"normal": self.normal, "transition": self.transition, "anomalous": self.anomalous}


@dataclass(frozen=True)
class RowRole:
    """A row of the field and the split its frames went to."""

    id: str
    role: str


@dataclass(frozen=True)
class LeftOut:
    """A run `label` could not use, and the one-line reason."""

    name: str
    error: str


@dataclass(frozen=True)
class DatasetSummary:
    """A dataset as the CLI reports it: samples per split and label, the balancing, the rows."""

    dataset_dir: Path
    samples: int
    format: str
    counts: dict[str, LabelCounts]  # train, val, test, unused
    balance: Balance
    rows: tuple[RowRole, ...]
    warnings: tuple[str, ...]
    failures: tuple[LeftOut, ...] = ()
    sight_transitions: int = 0  # U-turn frames that still see the rows, made transition
    sight_share: float = 0.0  # the share that rule asked for (0: off, the paper's rule)
    pairs: tuple[tuple[str, str], ...] = ()  # (run, field) where each run has its own field

    @property
    def preview_files(self) -> list[Path]:
        """What `--preview` wrote into the dataset (none without it)."""
        return [self.dataset_dir / n for n in PREVIEW_FILES if (self.dataset_dir / n).is_file()]

    @classmethod
    def from_manifest(
        cls, dataset_dir: Path, manifest: dict[str, Any], failures: tuple[LeftOut, ...] = ()
    ) -> DatasetSummary:
        """From a dataset directory, its dataset.json, and the runs left out."""
        b = manifest["balance"]
        return cls(
            dataset_dir=Path(dataset_dir),
            samples=int(manifest["samples"]),
            format=str(manifest["format"]),
            counts={
                split: LabelCounts(
                    normal=int(c["normal"]),
                    transition=int(c["transition"]),
                    anomalous=int(c["anomalous"]),
                )
                for split, c in manifest["counts"].items()
            },
            balance=Balance(
                normal_before=int(b["val_normal_before"]),
                anomalous_before=int(b["val_anomalous_before"]),
                kept_each=int(b["val_each"]),
            ),
            rows=tuple(RowRole(id=r["id"], role=r["role"]) for r in manifest["rows"]),
            warnings=tuple(manifest["warnings"]),
            failures=failures,
            sight_transitions=int(manifest.get("sight_transitions", 0)),
            sight_share=LabelConfig.from_dict(manifest["config"]).sight_share,
            pairs=_pairs(manifest.get("inputs", {})),
        )


def _pairs(inputs: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    """Which field labelled which run, where there are several fields (one per run, in order)."""
    runs, fields = inputs.get("runs", []), inputs.get("fields", [])
    if len(fields) < 2 or len(fields) != len(runs):
        return ()
    return tuple((r["path"], f["path"]) for r, f in zip(runs, fields, strict=True))
