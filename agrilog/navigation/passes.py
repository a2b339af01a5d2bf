"""A replayed pass and its numbers, the result type that `replay` returns and the figures draw."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import pandas as pd


@dataclass(frozen=True)
class ScopeErrors:
    """Errors of the three signals against the truth in one scope of a pass."""

    frames: int  # frames of the scope with a truth
    tracked: int  # of those, frames with a LiDAR track
    rms_lateral_m: dict[str, float | None]  # per signal, over the tracked frames
    rms_heading_deg: dict[str, float | None]
    all_rms_lateral_m: dict[str, float | None]  # fused and gnss over every frame with a truth


@dataclass(frozen=True)
class FusionPass:
    """One replayed pass: its frames with every signal, and its numbers."""

    row_id: str
    index: int
    frames: pd.DataFrame
    lidar_coverage: float | None  # share of row-scope frames the LiDAR tracked
    lidar_minus_gnss_m: float | None  # median, in the core: where the LiDAR puts the row vs the map
    handover_step_m: float | None  # largest jump the blend adds between frames, transitions
    fused_error_step_m: float | None  # largest change of the fused error there (with a truth)
    errors: dict[str, ScopeErrors]  # per scope (row, in_row); empty without a truth

    def as_dict(self) -> dict[str, Any]:
        """JSON form for report.json."""
        f = self.frames
        return {
            "row": self.row_id,
            "index": self.index,
            "start_ns": int(f["stamp_ns"].iloc[0]),
            "end_ns": int(f["stamp_ns"].iloc[-1]),
            "frames": len(f),
            "lidar_coverage": self.lidar_coverage,
            "lidar_minus_gnss_m": self.lidar_minus_gnss_m,
            "handover_step_m": self.handover_step_m,
            "fused_error_step_m": self.fused_error_step_m,
            "errors": {scope: asdict(e) for scope, e in self.errors.items()},
        }
