"""A dataset written by hand, the way another program would: the schema and the two layouts.

Small (32 x 32 images, 48 samples) and seeded, so its counts are known exactly and the
bad-input corpus (tests/bad_inputs/datasets.json) can name them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

SIZE = 32
SPLITS = ["train"] * 24 + ["val"] * 16 + ["test"] * 8
LABELS = ["normal"] * 24 + ["normal", "anomalous"] * 8 + ["normal", "transition"] * 4


def samples_table() -> pd.DataFrame:
    """Metadata of the 48 samples, in two runs `a` and `b`."""
    n = len(SPLITS)
    return pd.DataFrame(
        {
            "sample": np.arange(n, dtype=np.int64),
            "run": ["a" if i % 2 == 0 else "b" for i in range(n)],
            "frame": np.arange(n, dtype=np.int64) * 10,
            "stamp_ns": np.arange(n, dtype=np.int64) * 100_000_000,
            "x": np.linspace(0.0, 20.0, n),
            "y": np.zeros(n),
            "yaw": np.zeros(n),
            "label": LABELS,
            "row_id": ["r1"] * n,
            "split": SPLITS,
            "along_m": np.linspace(0.0, 20.0, n),
            "in_row_flag": pd.array([1] * n, dtype="Int8"),
        }
    )


def images(meta: pd.DataFrame) -> np.ndarray:
    """Votes-like images: two bright rho bands for normal rows, a scattered pattern otherwise."""
    rng = np.random.default_rng(7)
    out = rng.integers(0, 3, (len(meta), SIZE, SIZE)).astype(np.float32) / 8
    for i, label in enumerate(meta["label"]):
        if label == "normal":
            out[i, 10 + i % 3, :] = 1.0
            out[i, 22 - i % 2, :] = 1.0
        else:
            out[i, rng.integers(0, SIZE, 40), rng.integers(0, SIZE, 40)] = 1.0
    return out


def manifest(meta: pd.DataFrame, fmt: str) -> dict:
    """A dataset.json that follows schemas/dataset.schema.json."""
    counts = {
        split: {
            label: int(((meta["split"] == split) & (meta["label"] == label)).sum())
            for label in ("normal", "transition", "anomalous")
        }
        for split in ("train", "val", "test", "unused")
    }
    return {
        "kind": "dataset",
        "schema_version": 1,
        "agrilog_version": "hand-written",
        "created": "2026-01-01T00:00:00+00:00",
        "config": {"seed": 0},
        "inputs": {"runs": [], "fields": [{"path": "field.geojson", "sha256": "0" * 64}]},
        "rows": [{"id": "r1", "role": "train"}],
        "hough": {
            "n_theta": SIZE,
            "n_rho": SIZE,
            "x_range": [0.0, 10.0],
            "y_half_width": 5.0,
            "z_band": [0.4, 2.2],
            "rho_max": 11.18,
            "count_scale": 8.0,
            "scaling": "linear",
        },
        "format": fmt,
        "counts": counts,
        "samples": len(meta),
        "balance": {"val_normal_before": 8, "val_anomalous_before": 8, "val_each": 8},
        "files": {"samples": "samples" if fmt == "parquet" else "samples.npz"},
        "warnings": [],
    }


def write(path: Path, fmt: str = "parquet", meta=None, pixels=None, document=None) -> Path:
    """Write the dataset (or a variant of it) with plain pyarrow / numpy, not agrilog."""
    meta = samples_table() if meta is None else meta
    pixels = images(meta) if pixels is None else pixels
    document = manifest(meta, fmt) if document is None else document
    path.mkdir(parents=True)
    (path / "dataset.json").write_text(json.dumps(document, indent=1))
    if fmt == "parquet":
        for run, part in meta.groupby("run"):
            table = pa.Table.from_pandas(part.drop(columns="run"), preserve_index=False)
            flat = pixels[part.index.to_numpy()].reshape(len(part), -1)
            column = pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), SIZE * SIZE)
            out = path / "samples" / f"run={run}" / "part-0.parquet"
            out.parent.mkdir(parents=True)
            pq.write_table(table.append_column("image", column), out)
    else:
        arrays = {"images": pixels}
        for name in meta.columns.drop("sample"):
            column = meta[name]
            if name == "in_row_flag":
                arrays[name] = column.fillna(-1).to_numpy(np.int8)
            elif not pd.api.types.is_numeric_dtype(column):
                arrays[name] = column.astype(str).to_numpy(dtype=str)
            else:
                arrays[name] = column.to_numpy()
        np.savez(path / "samples.npz", **arrays)
    return path
