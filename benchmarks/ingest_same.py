"""Does this tree's ingest write what another tree's wrote? On any logs.

    python benchmarks/ingest_same.py --baseline /tmp/ingest-base LOG [LOG ...] [--out DIR]

Each log is ingested by both trees, in fresh processes; frames.parquet and clouds.parquet must be
equal byte for byte, or hold the same columns, values and row groups where only their encoding
changed (said so in the output), and run.json must be equal but for its creation time. A log
that one tree refuses must be refused by the other with the same message. Exits non-zero on any
difference.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pyarrow.parquet as pq

HERE = Path(__file__).resolve().parents[1]
PROBE = r"""
import sys
from pathlib import Path
from agrilog.errors import AgrilogError
from agrilog.runs.ingest import ingest
try:
    ingest([Path(sys.argv[1])], Path(sys.argv[2]), force=True)
except AgrilogError as err:
    print("REFUSED", err)
"""


def ingest_with(tree: Path, log: Path, out: Path) -> str:
    """Run `tree`'s ingest (-P and PYTHONPATH: neither the cwd nor the editable install wins)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(
        [sys.executable, "-P", "-c", PROBE, str(log), str(out)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    if done.returncode != 0:
        raise SystemExit(f"{tree}: ingest of {log} crashed:\n{done.stderr[-2000:]}")
    return done.stdout.strip()


def same_values(old: Path, new: Path) -> bool:
    """Two parquet files with the same columns, types, values and row groups, however encoded."""
    a, b = pq.ParquetFile(old), pq.ParquetFile(new)
    groups = [[f.metadata.row_group(i).num_rows for i in range(f.num_row_groups)] for f in (a, b)]
    ta, tb = a.read(), b.read()
    return (
        groups[0] == groups[1]
        and ta.column_names == tb.column_names
        and all(ta.column(c).equals(tb.column(c)) for c in ta.column_names)
    )


def differences(old: Path, new: Path, notes: list[str]) -> list[str]:
    """What differs between two run directories; `notes` gets what differs only in encoding."""
    found = []
    for name in ("frames.parquet", "clouds.parquet"):
        if filecmp.cmp(old / name, new / name, shallow=False):
            continue
        if same_values(old / name, new / name):
            notes.append(f"{name}: same values, encoded differently")
        else:
            found.append(f"{name} differs")
    a, b = (json.loads((d / "run.json").read_text()) for d in (old, new))
    for manifest in (a, b):
        manifest.pop("created", None)
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            found.append(f"run.json {key}: {a.get(key)!r} != {b.get(key)!r}")
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", nargs="+", type=Path)
    parser.add_argument("--baseline", type=Path, required=True, help="the other source tree")
    parser.add_argument("--out", type=Path, help="keep both runs here (default: a temp dir)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="ingest-same-"))
    failed = 0
    for i, log in enumerate(args.logs):
        runs = {side: out / f"{i}-{log.stem}-{side}" for side in ("old", "new")}
        said = {
            side: ingest_with(tree, log.resolve(), runs[side])
            for side, tree in (("old", args.baseline.resolve()), ("new", HERE))
        }
        notes: list[str] = []
        if said["old"] or said["new"]:
            same = said["old"] == said["new"]
            problems = [] if same else [f"old said {said['old']!r}, new said {said['new']!r}"]
        else:
            problems = differences(runs["old"], runs["new"], notes)
        counts = "" if said["old"] else json.loads((runs["new"] / "run.json").read_text())["counts"]
        print(f"{'SAME' if not problems else 'DIFF'}  {log}  {counts or said['old']}")
        for line in notes + problems:
            print(f"      {line}")
        failed += bool(problems)
    print(f"{len(args.logs) - failed} of {len(args.logs)} logs give the same outputs")
    raise SystemExit(1 if failed else 0)


if __name__ == "__main__":
    main()
