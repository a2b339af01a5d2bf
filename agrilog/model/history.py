"""One line of history.csv per epoch: what training returns and the training plot draws."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class EpochStats:
    """One line of history.csv."""

    epoch: int
    loss: float
    val_auc: float | None
    seconds: float


def write_history(path: Path, history: list[EpochStats]) -> None:
    """Write the per-epoch history as CSV (epoch, loss, val_auc, seconds)."""
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["epoch", "loss", "val_auc", "seconds"])
        for h in history:
            auc = "" if h.val_auc is None else f"{h.val_auc:.6f}"
            writer.writerow([h.epoch, f"{h.loss:.8g}", auc, f"{h.seconds:.3f}"])
