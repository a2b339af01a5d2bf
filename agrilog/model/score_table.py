"""The scores table `agrilog score` writes: parquet row groups or CSV, and how it is known again.

Light on purpose (pandas and pyarrow, no torch): the command line checks an existing `--out`
with `is_scores_file` before it loads the model.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from agrilog.errors import AgrilogError, OutputExistsError
from agrilog.manifest import check_creatable, marked_schema, parquet_marked

SCORES_KIND = b"scores"
"""The mark (`manifest.OUTPUT_MARK`) in a scores parquet's metadata: `agrilog score` wrote it."""
SCORES_FILE = "a scores file written by `agrilog score`"


def is_scores_file(path: Path) -> bool:
    """Whether `path` is a table `agrilog score` wrote, which `score --force` may replace.

    A parquet file carries the mark in its metadata; a CSV, which has none, its header.
    """
    try:
        if path.suffix.lower() == ".csv":
            with path.open(encoding="utf-8", errors="replace") as handle:
                header = handle.readline().strip().split(",")
            return {"score", "s", "delta"} <= set(header)
    except OSError:
        return False
    return parquet_marked(path, SCORES_KIND)


PARTITION_FILE = "part-0.parquet"


def check_scores_dir(out: Path, *, force: bool = False) -> None:
    """Refuse a fleet score's `--out` folder unless it is new, empty, or (with `force`) one.

    A fleet writes `run=<name>/part-0.parquet` per input. Without `force` an existing folder is
    refused as every output is; with it, only a folder of such partitions (an earlier fleet
    score) is written into: the inputs' partitions are replaced, others already there stay,
    as a partitioned table's overwrite of the partitions it writes.
    """
    out = Path(out)
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        check_creatable(out, "the output folder", folder=out)
        return
    if not force:
        raise OutputExistsError(out)
    partitions = out.is_dir() and all(
        child.is_dir()
        and child.name.startswith("run=")
        and {f.name for f in child.iterdir()} <= {PARTITION_FILE}
        for child in out.iterdir()
    )
    if not partitions:
        raise AgrilogError(
            f"{out}: --force writes only into an earlier fleet score (run=*/{PARTITION_FILE} "
            "folders), and this is not one; nothing was removed"
        )


def _about_key(name: str) -> bytes:
    """The parquet metadata key of one entry of `write_table`'s `about`."""
    return f"agrilog.{name}".encode()


def scored_elsewhere(out: Path, about: dict[str, str]) -> list[str]:
    """The partitions of a fleet score that another model or rule (or one unrecorded) scored.

    `about` is what this scoring records (`score.scored_by`); the model's path may differ (a
    copy), its model.json and the rule may not.
    """
    same = ("model_sha256", "rule")
    out_of_step = []
    for part in sorted(out.glob(f"run=*/{PARTITION_FILE}")):
        try:
            meta = pq.read_schema(part).metadata or {}
        except (OSError, pa.ArrowException):
            continue
        if any(meta.get(_about_key(k), b"").decode() != about[k] for k in same):
            out_of_step.append(part.parent.name)
    return out_of_step


def write_table(
    parts: Iterable[pd.DataFrame], out: Path, fmt: str, about: dict[str, str] | None = None
) -> None:
    """Write tables of the same columns one after the other: parquet row groups, or csv.

    A parquet file carries agrilog's mark and `about` (the model and rule that scored it) in
    its metadata, so tables of two models side by side can be told apart.
    """
    writer: pq.ParquetWriter | None = None
    try:
        for i, part in enumerate(parts):
            if fmt == "csv":
                part.to_csv(out, index=False, mode="w" if i == 0 else "a", header=i == 0)
                continue
            table = pa.Table.from_pandas(
                part, schema=None if writer is None else writer.schema, preserve_index=False
            )
            if writer is None:
                schema = marked_schema(table.schema, SCORES_KIND)
                extra = {_about_key(k): v.encode() for k, v in (about or {}).items()}
                writer = pq.ParquetWriter(out, schema.with_metadata({**schema.metadata, **extra}))
            writer.write_table(table)
    finally:
        if writer is not None:
            writer.close()
