"""The per-frame timeline of a reviewed run (`review.parquet`): clock time, delta, row, place.

Stamps are integer nanoseconds and also ISO-8601 UTC strings with all nine digits, since tools
that read numbers as doubles (JavaScript, PlotJuggler's CSV) lose nanoseconds past 2^53.
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np
import pandas as pd

from agrilog.evaluation.opening import ScoredRun


def iso_utc(stamp_ns: int) -> str:
    """One stamp as ISO-8601 UTC with nanoseconds: 2026-06-15T08:00:00.123456789Z."""
    seconds, nanos = divmod(int(stamp_ns), 10**9)
    clock = datetime.fromtimestamp(seconds, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{clock}.{nanos:09d}Z"


def iso_utc_column(stamps_ns: np.ndarray) -> np.ndarray:
    """`iso_utc` of every stamp, vectorised through numpy's datetime64[ns]."""
    stamps = np.asarray(stamps_ns, np.int64)
    text = np.datetime_as_string(stamps.astype("datetime64[ns]"), unit="ns")
    return np.char.add(text.astype(str), "Z")


def model_suffix(k: int) -> str:
    """Column suffix of the k-th model: none for the first, _2, _3, ... for the others."""
    return "" if k == 0 else f"_{k + 1}"


def frame_timeline(scored_run: ScoredRun) -> pd.DataFrame:
    """One row per kept frame: stamps, run time, place, every model's delta and score, the pass.

    A frame on the boundary between two passes belongs to the earlier one.
    """
    run, projection = scored_run.run, scored_run.run.projection
    start_ns = int(run.frames["stamp_ns"].min())
    parts = [
        p.frames[["frame", "zone", "along_m", "flag"]].assign(row=p.row_id, pass_index=p.index)
        for p in scored_run.passes
    ]
    where = pd.concat(parts, ignore_index=True).drop_duplicates("frame", keep="first")
    base = scored_run.scored
    out = pd.DataFrame(
        {
            "run": run.path.name,
            "frame": base["frame"].to_numpy(np.int64),
            "stamp_ns": base["stamp_ns"].to_numpy(np.int64),
        }
    )
    out["utc"] = iso_utc_column(out["stamp_ns"].to_numpy())
    out["run_s"] = (out["stamp_ns"] - start_ns) / 1e9
    out["x"], out["y"] = base["x"].to_numpy(float), base["y"].to_numpy(float)
    lon, lat = projection.to_lonlat(out["x"].to_numpy(), out["y"].to_numpy())
    out["lat"], out["lon"] = lat, lon
    for k, scores in enumerate(scored_run.scores):
        out[f"delta{model_suffix(k)}"] = scores["delta"].to_numpy(float)
        out[f"score{model_suffix(k)}"] = scores["score"].to_numpy(float)
    out = out.merge(where, on="frame", how="left")
    out["in_row"] = out["flag"].fillna(False).astype(bool)
    fix = run.frames.set_index("frame")["fix_status"]
    out["fix_status"] = fix.reindex(out["frame"]).to_numpy()
    return out.drop(columns="flag")[
        [
            "run",
            "frame",
            "stamp_ns",
            "utc",
            "run_s",
            *[c for c in out.columns if c.startswith(("delta", "score"))],
            "row",
            "pass_index",
            "zone",
            "in_row",
            "along_m",
            "x",
            "y",
            "lat",
            "lon",
            "fix_status",
        ]
    ]
