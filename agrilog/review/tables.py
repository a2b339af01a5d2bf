"""Coverage (every pass over every row) and the per-row table, from the scored passes.

Times are weighted like the evaluation's: each frame stands for the time until the next one,
and time without any cloud in the core counts in the core's time, never in its confident time
(`agrilog.evaluation.passes`).
*In-row* is the in-row flag (the log's, else the corridor's); *confident* is delta >= 0.5 in
the in-row core, the part of the row more than the shift from both end points.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from agrilog.evaluation.passes import CORE, RowPass
from agrilog.geo.field import Field
from agrilog.review.eventlist import Event
from agrilog.review.events import CONFIDENT
from agrilog.review.timeline import iso_utc


def pass_entry(
    run_name: str,
    field: Field,
    p: RowPass,
    events: list[Event],
    other_deltas: Sequence[np.ndarray] = (),
) -> dict[str, Any]:
    """One line of the coverage table; `other_deltas`: the other models' delta on its frames."""
    f = p.frames
    dt = f["covered_s"].to_numpy(float)
    unseen_core = float(f["unseen_core_s"].sum())
    flag = f["flag"].to_numpy(bool)
    core = (f["zone"] == CORE).to_numpy()
    confident = f["delta"].to_numpy(float) >= CONFIDENT
    by_model = [confident, *(np.asarray(d, float) >= CONFIDENT for d in other_deltas)]
    steps = np.r_[np.diff(f["path_m"].to_numpy()), 0.0]
    along = f["along_m"].to_numpy()[flag]
    mine = [
        e for e in events if e.run == run_name and e.row == p.row_id and e.pass_index == p.index
    ]
    row = field.row(p.row_id)
    return {
        "run": run_name,
        "row": p.row_id,
        "role": row.role,
        "pass": p.index + 1,
        "start_utc": iso_utc(int(f["stamp_ns"].iloc[0])),
        "end_utc": iso_utc(int(f["stamp_ns"].iloc[-1])),
        "direction": None
        if along.size < 2
        else ("start to end" if along[-1] >= along[0] else "end to start"),
        "flag_source": p.flag_source,
        "metres_in_row": float(steps[flag].sum()),
        "in_row_s": float(dt[flag].sum()),
        "core_s": float(dt[core].sum()) + unseen_core,
        "confident_s": float(dt[core & confident].sum()),
        "confident_share": float(dt[core & confident].sum() / (dt[core].sum() + unseen_core))
        if core.any() or unseen_core
        else None,
        "confident_s_by_model": [float(dt[core & c].sum()) for c in by_model],
        "events": len(mine),
        "event_s": float(sum(e.duration_s for e in mine)),
    }


def row_table(
    field: Field, coverage: list[dict[str, Any]], events: list[Event], models: int = 1
) -> list[dict[str, Any]]:
    """One line per row of the field, driven or not, summed over every pass of every run."""
    out = []
    for row in field.rows:
        passes = [c for c in coverage if c["row"] == row.row_id]
        mine = [e for e in events if e.row == row.row_id]
        core = sum(c["core_s"] for c in passes)
        confident = sum(c["confident_s"] for c in passes)
        by_model = np.zeros(models)
        for c in passes:
            by_model += c["confident_s_by_model"]
        out.append(
            {
                "row": row.row_id,
                "role": row.role,
                "length_m": row.length,
                "passes": len(passes),
                "metres_driven": float(sum(c["metres_in_row"] for c in passes)),
                "in_row_s": float(sum(c["in_row_s"] for c in passes)),
                "core_s": float(core),
                "confident_s": float(confident),
                "confident_share": float(confident / core) if core > 0 else None,
                "confident_share_by_model": [
                    float(c / core) if core > 0 else None for c in by_model
                ],
                "events": len(mine),
                "event_s": float(sum(e.duration_s for e in mine)),
                "event_m": float(sum(abs(e.along_end_m - e.along_start_m) for e in mine)),
            }
        )
    return out
