"""Compare two `agrilog demo` output directories: the same numbers, apart from paths and times.

A restructuring must not move a single number. Run the same demo command before and after it
and compare:

    agrilog demo --out /tmp/before --force --rows 4 --row-length 20 --columns 512 -q
    # ... change the code ...
    agrilog demo --out /tmp/after --force --rows 4 --row-length 20 --columns 512 -q
    python benchmarks/compare_demo.py /tmp/before /tmp/after

Where a whole second demo costs too much, AFTER may hold only the review stages rerun by the
new code over BEFORE's runs and model (`report-*`, `fusion-*`, `review-*` named as the demo
names them), e.g. `agrilog evaluate /tmp/before/run-narrow -m /tmp/before/model -f
/tmp/before/sim-narrow/field.geojson -r all-test --smooth 1 -o /tmp/after/report-narrow`.

Every report.json of the demo (evaluation, fusion, run review) is read, each output directory's
own path replaced by `<out>`, and the values that carry a clock dropped: `created`, training
`seconds`, and the `sha256` of input manifests (which hold their own `created`). What is left
must be equal, value for value; the per-frame tables beside them (passes.parquet,
fusion.parquet) must be equal too. Exit 0 when all are, 1 with the differences listed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pandas as pd

REPORTS = [
    "report-narrow/report.json",
    "report-wide/report.json",
    "fusion-narrow/report.json",
    "fusion-wide/report.json",
    "review-narrow/report.json",
    "review-wide/report.json",
]
TABLES = [
    "report-narrow/passes.parquet",
    "report-wide/passes.parquet",
    "fusion-narrow/fusion.parquet",
    "fusion-wide/fusion.parquet",
]
CLOCK_KEYS = {"created", "seconds", "sha256", "samples_sha256"}


def normalised(value: Any, *outs: Path) -> Any:
    """The document with the output directories' paths replaced and clock-bound values dropped.

    Both directories are replaced in both documents: a stage rerun after the change over the
    inputs the first demo wrote names those inputs by their first path.
    """
    if isinstance(value, dict):
        return {k: normalised(v, *outs) for k, v in value.items() if k not in CLOCK_KEYS}
    if isinstance(value, list):
        return [normalised(v, *outs) for v in value]
    if isinstance(value, str):
        for out in outs:
            value = value.replace(str(out.resolve()), "<out>").replace(str(out), "<out>")
    return value


def differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Every place where two JSON documents differ, as 'path: a != b'."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                out.append(f"{where}.{key}: only in {'after' if key in b else 'before'}")
            else:
                out += differences(a[key], b[key], f"{where}.{key}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} items != {len(b)}"]
        return [
            d
            for k, (x, y) in enumerate(zip(a, b, strict=True))
            for d in differences(x, y, f"{where}[{k}]")
        ]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def compare(before: Path, after: Path) -> list[str]:
    """The differences between two demo directories (empty when they agree)."""
    found = []
    for name in REPORTS:
        a = normalised(json.loads((before / name).read_text()), before, after)
        b = normalised(json.loads((after / name).read_text()), before, after)
        found += [f"{name}{d}" for d in differences(a, b)]
    for name in TABLES:
        a, b = pd.read_parquet(before / name), pd.read_parquet(after / name)
        try:
            pd.testing.assert_frame_equal(a, b, check_exact=True)
        except AssertionError as err:
            found.append(f"{name}: {' '.join(str(err).split())[:300]}")
    return found


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: compare_demo.py BEFORE AFTER", file=sys.stderr)
        return 2
    before, after = Path(argv[0]), Path(argv[1])
    found = compare(before, after)
    for line in found:
        print(line)
    checked = len(REPORTS) + len(TABLES)
    print(f"{checked} files compared: " + ("equal" if not found else f"{len(found)} differences"))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
