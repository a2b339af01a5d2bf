"""A run's ground truth for `agrilog fuse`: the true deviation from the row at each cloud stamp.

Any source will do (a simulation, a total station, a post-processed RTK track) as long as it gives,
per cloud stamp of the run, the columns below, in parquet or CSV:

- `stamp_ns`: the cloud's stamp in integer nanoseconds, the run's `stamp_ns` (frames.parquet);
- `track_row`: the field's id of the row the deviations refer to (bare, without a `<field>/`);
- `lateral_m`: metres of base_link from the row's line, positive when base_link is left of it;
- `heading_dev_rad`: robot yaw minus the line's direction, in radians, wrapped to (-pi, pi].

The line's direction is taken the way the robot faces, so both numbers are the ones a steering
controller would use (the convention of docs/architecture.md, "Hybrid navigation replay"). Rows
without a truth (a U-turn far from any row) may hold NaN deviations. A truth none of whose stamps
is a cloud of the run's passes with the row the robot is on there (another run's, another
field's ids) is refused, as one with no stamp in the run's time is.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from agrilog.errors import SchemaValidationError
from agrilog.manifest import require_columns

if TYPE_CHECKING:
    from agrilog.evaluation.passes import RowPass

TRUTH_COLUMNS = ("stamp_ns", "track_row", "lateral_m", "heading_dev_rad")
TRUTH_FORMATS = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv"}


def find_truth(source_paths: list[Path]) -> Path | None:
    """A simulated run's truth.parquet, beside one of the logs it was ingested from."""
    for source in source_paths:
        candidate = Path(source).parent / "truth.parquet"
        if candidate.is_file():
            return candidate
    return None


def _read(path: Path) -> pd.DataFrame:
    fmt = TRUTH_FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise SchemaValidationError(f"{path}: a truth must be .csv or .parquet")
    if path.is_dir():
        raise SchemaValidationError(f"{path}: a directory; a truth is one .csv or .parquet file")
    if not path.is_file():
        raise SchemaValidationError(f"{path}: truth file not found")
    if path.stat().st_size == 0:
        raise SchemaValidationError(f"{path}: the truth file is empty")
    try:
        if fmt == "csv":
            return pd.read_csv(path, dtype={"track_row": str}, keep_default_na=True)
        return pd.read_parquet(path)
    except pd.errors.EmptyDataError as err:
        raise SchemaValidationError(f"{path}: the truth file is empty") from err
    except Exception as err:  # pyarrow and the CSV parser raise several kinds
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        reason = reason.rsplit("': ", 1)[-1]  # pyarrow repeats the path before its reason
        raise SchemaValidationError(f"{path}: unreadable {fmt} truth ({reason})") from err


def _numeric(path: Path, truth: pd.DataFrame, column: str) -> np.ndarray:
    values = pd.to_numeric(truth[column], errors="coerce")
    bad = values.isna() & truth[column].notna()
    if bad.any():
        first = int(np.flatnonzero(bad.to_numpy())[0])
        raise SchemaValidationError(
            f"{path}: column {column} is not numeric (row {first + 1}: {truth[column].astype(object).iloc[first]!r})"
        )
    return values.to_numpy(dtype=float)


def _stamps(path: Path, raw: pd.Series) -> np.ndarray:
    """Integer nanoseconds, exactly: a float64 near 2026 is only good to 256 ns."""
    stamps = pd.to_numeric(raw, errors="coerce") if raw.dtype == object else raw
    if pd.api.types.is_integer_dtype(stamps):
        return stamps.to_numpy(dtype=np.int64)
    numeric = pd.to_numeric(stamps, errors="coerce")
    bad = (numeric.isna() | (numeric != numeric.round())).to_numpy()
    first = int(np.flatnonzero(bad)[0]) if bad.any() else 0
    raise SchemaValidationError(
        f"{path}: column stamp_ns must hold integer nanoseconds (row {first + 1}: "
        f"{raw.astype(object).iloc[first]!r})"
    )


def load_truth(path: Path, start_ns: int, end_ns: int) -> pd.DataFrame:
    """Read and check a truth file against the run's time span [start_ns, end_ns]."""
    path = Path(path)
    truth = _read(path)
    require_columns(path, truth.columns, TRUTH_COLUMNS, "truth")
    if truth.empty:
        raise SchemaValidationError(f"{path}: the truth holds no row")
    stamps_ns = _stamps(path, truth["stamp_ns"])
    lateral = _numeric(path, truth, "lateral_m")
    heading = _numeric(path, truth, "heading_dev_rad")
    if np.isinf(lateral).any() or np.isinf(heading).any():
        raise SchemaValidationError(f"{path}: lateral_m and heading_dev_rad must be finite or NaN")
    inside = (stamps_ns >= start_ns) & (stamps_ns <= end_ns)
    if not inside.any():
        raise SchemaValidationError(
            f"{path}: no stamp_ns within the run's time ({start_ns} to {end_ns} ns); the truth "
            f"spans {int(stamps_ns.min())} to {int(stamps_ns.max())} ns (another run, or "
            "seconds instead of nanoseconds?)"
        )
    return pd.DataFrame(
        {
            "stamp_ns": stamps_ns,
            "track_row": truth["track_row"].astype(str).to_numpy(),
            "lateral_m": lateral,
            "heading_dev_rad": heading,
        }
    )


def check_truth_matches(path: Path, truth: pd.DataFrame, passes: Sequence[RowPass]) -> None:
    """Refuse a truth that gives no frame of the run's passes its deviation from its row.

    `load_truth`'s span check lets through another run's truth whose stamps fall inside this
    run's time but on none of its clouds, and one whose track_row names other rows than the
    field's: each would leave every pass without a truth, and the report a table of dashes.
    """
    frames = [p.frames["stamp_ns"].to_frame().assign(row=p.row_id) for p in passes]
    if not frames:
        return
    driven = pd.concat(frames, ignore_index=True)
    # A row id in a multi-field dataset is "<field>/<id>"; the truth knows the bare id.
    driven["row"] = driven["row"].str.rsplit("/", n=1).str[-1]
    met = driven.merge(truth[["stamp_ns", "track_row"]], on="stamp_ns")
    if met.empty:
        raise SchemaValidationError(
            f"{path}: none of its stamp_ns is the stamp of a cloud the run keeps on a row (the "
            f"truth spans {int(truth['stamp_ns'].min())} to {int(truth['stamp_ns'].max())} ns): "
            "another run's truth, or its clock shifted?"
        )
    if not (met["track_row"] == met["row"]).any():
        named = sorted(set(met["track_row"]))
        shown = ", ".join(named[:5]) + (", ..." if len(named) > 5 else "")
        rows = ", ".join(dict.fromkeys(driven["row"]))
        raise SchemaValidationError(
            f"{path}: its track_row never names the row the run is on at those stamps (it "
            f"names {shown}; rows driven: {rows}): another run's truth, or other row ids?"
        )
