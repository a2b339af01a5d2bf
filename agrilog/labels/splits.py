"""Splits that follow the rows' roles, so that no test row leaks into training.

- train: normal samples of train rows (training never sees an anomalous sample);
- val: normal samples of val rows, and anomalous samples of every U-turn that belongs to no test
  row, balanced 50/50 by seeded subsampling of the larger side (as in the paper);
- test: every frame of the test rows and of their U-turns;
- unused: the rest (transitions outside test rows, the surplus of the balancing).

Rows without a role: when no row of the field has one, a seeded shuffle makes one row test, one
val (with three rows or more) and the rest train; when some rows have roles, the others train.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.labels.zones import ANOMALOUS, NORMAL

SPLITS = ("train", "val", "test", "unused")


def default_roles(row_ids: list[str], roles: list[str | None], seed: int) -> dict[str, str]:
    """Each row's role, filling in those the field leaves open (see the module docstring)."""
    if any(roles):
        return {r: (role or "train") for r, role in zip(row_ids, roles, strict=True)}
    order = list(np.random.default_rng(seed).permutation(len(row_ids)))
    out = dict.fromkeys(row_ids, "train")
    if len(row_ids) >= 2:
        out[row_ids[order[0]]] = "test"
    if len(row_ids) >= 3:
        out[row_ids[order[1]]] = "val"
    return out


@dataclass(frozen=True)
class Balance:
    """What the 50/50 balancing of the validation split did."""

    normal_before: int
    anomalous_before: int
    kept_each: int


def assign_splits(
    samples: pd.DataFrame, roles: dict[str, str], seed: int
) -> tuple[pd.Series, Balance]:
    """Split of every sample (needs `label` and `row_id` columns)."""
    role = samples["row_id"].map(roles).fillna("train")
    split = pd.Series("unused", index=samples.index, dtype=object)
    split[(role == "train") & (samples["label"] == NORMAL)] = "train"
    split[role == "test"] = "test"
    val_normal = samples.index[(role == "val") & (samples["label"] == NORMAL)]
    val_anomalous = samples.index[(role != "test") & (samples["label"] == ANOMALOUS)]
    keep = min(len(val_normal), len(val_anomalous))
    rng = np.random.default_rng(seed)
    for group in (val_normal, val_anomalous):
        if len(group) == 0:
            continue
        chosen = (
            np.sort(rng.choice(len(group), size=keep, replace=False)) if keep else np.array([], int)
        )
        split[group[chosen]] = "val"
    return split, Balance(len(val_normal), len(val_anomalous), keep)


def roles_by_field(dataset_manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """Each field file's sha256 and the role every row of it had in the dataset (model.json).

    A field without roles gets them from `label` (`default_roles`); a model keeps them, so that
    `--row all-test` later finds the rows it never saw in the same file. With several fields,
    dataset.json's row ids are '<field name>/<id>', in the fields' order.
    """
    fields = dataset_manifest.get("inputs", {}).get("fields", [])
    rows = dataset_manifest.get("rows", [])
    if len(fields) == 1:
        groups = [{r["id"]: r["role"] for r in rows}]
    else:
        by_name: dict[str, dict[str, str]] = {}
        for r in rows:
            name, _, row_id = str(r["id"]).partition("/")
            by_name.setdefault(name, {})[row_id] = r["role"]
        groups = list(by_name.values())
    if len(groups) != len(fields):
        return []
    return [{"sha256": f["sha256"], "roles": g} for f, g in zip(fields, groups, strict=True)]


def field_names(paths: list[Path]) -> list[str]:
    """Short distinct names of field files: their stems, with as many parent folders as it takes.

    With several fields, a dataset's row ids are `<field name>/<id>` (`agrilog label`).
    """
    for depth in range(1, max(len(p.parts) for p in paths) + 1):
        names = ["/".join((*p.parent.parts, p.stem)[-depth:]) for p in paths]
        if len(set(names)) == len(names):
            return names
    return [str(p) for p in paths]


def rows_seen(dataset_manifest: dict[str, Any], samples: pd.DataFrame) -> list[dict[str, Any]]:
    """Each run of the dataset, by its run.json sha256, with the rows it gave train or val frames.

    A model keeps them (model.json `seen_rows`), so that a review of one of those runs (or of
    its logs ingested again: their sha256 too) knows the frames of those rows were trained or
    validated on, whatever roles the field file given then says. Row ids are the field's own,
    without the `<field name>/` of a dataset of several.
    """
    inputs = dataset_manifest.get("inputs", {})
    of_name = {Path(r["path"]).name: r for r in inputs.get("runs", [])}
    fields = [Path(f["path"]) for f in inputs.get("fields", [])]
    prefixes = [f"{name}/" for name in field_names(fields)] if len(fields) > 1 else []
    used = samples[samples["split"].isin(["train", "val"]) & samples["row_id"].notna()]
    out = []
    for name, part in used.groupby("run", sort=True):
        if name in of_name:
            run = of_name[name]
            ids = {str(i) for i in part["row_id"].unique()}
            own = {next((i.removeprefix(p) for p in prefixes if i.startswith(p)), i) for i in ids}
            sources = sorted(run.get("sources", []))  # its logs: the same run ingested again
            out.append({"run_sha256": run["sha256"], "sources": sources, "rows": sorted(own)})
    return out
