"""`agrilog label`: label every kept frame of one or more runs and write a Hough dataset."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from dataclasses import field as dataclass_field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.datasets.dataset import DATASET_MANIFEST, FORMATS, SAMPLE_FILES
from agrilog.datasets.writers import parquet_to_npz, write_partitions
from agrilog.errors import AgrilogError, ConfigError, EmptyResultError
from agrilog.fleet import Outcome, failures_line
from agrilog.geo.field import Field, check_near, load_field
from agrilog.hough.transform import HoughParams, hough_image, hough_votes, region_points
from agrilog.labels.config import LabelConfig
from agrilog.labels.splits import Balance, assign_splits, default_roles, field_names
from agrilog.labels.summary import DatasetSummary, LeftOut
from agrilog.labels.zones import (
    ANOMALOUS,
    LABELS,
    NORMAL,
    TRANSITION,
    along_row,
    label_positions,
    owning_rows,
    row_zones,
    sight_shares,
)
from agrilog.manifest import atomic_output_dir, manifest_header, sha256_of, write_manifest
from agrilog.progress import ProgressFn
from agrilog.runs.run import RUN_MANIFEST, Run, load_run

SCALE_SAMPLE = 300  # training clouds used to derive the normalisation constant
SCALE_PERCENTILE = 99.9

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LabelResult:
    """What `label_runs` wrote and counted."""

    out_dir: Path
    manifest: dict[str, Any]
    samples: pd.DataFrame
    failures: list[Outcome] = dataclass_field(default_factory=list)  # runs left out, and why

    @property
    def summary(self) -> DatasetSummary:
        """The dataset's typed summary, what the CLI reports."""
        left_out = tuple(LeftOut(o.name, o.error or "") for o in self.failures)
        return DatasetSummary.from_manifest(self.out_dir, self.manifest, left_out)


def label_frames(
    run: Run, field: Field, config: LabelConfig, hough: HoughParams | None = None
) -> pd.DataFrame:
    """The label of every kept frame of a run against a field (no images).

    `hough` gives the region of interest the sight rule looks at (default: HoughParams()'s).
    `by_sight` marks the frames that rule made transition; the dataset's files do not carry it.
    """
    kept = run.kept
    prefix = "sensor_" if config.position == "sensor" else ""
    x, y = kept[f"{prefix}x"].to_numpy(), kept[f"{prefix}y"].to_numpy()
    check_near(field, x, y, str(run.path))
    zones = row_zones(field, config.shift_m, config.headland_margin_m)
    labels = label_positions(
        x, y, kept["yaw"].to_numpy(), zones, np.radians(config.heading_gate_deg)
    )
    by_sight = np.zeros(len(kept), bool)
    if config.sight_share > 0:
        region = hough or HoughParams()
        headland = np.flatnonzero(labels["label"].to_numpy() == ANOMALOUS)
        shares = sight_shares(
            kept["sensor_x"].to_numpy()[headland],
            kept["sensor_y"].to_numpy()[headland],
            kept["yaw"].to_numpy()[headland],
            zones,
            x_range=region.x_range,
        )
        by_sight[headland[shares >= config.sight_share]] = True
        labels.loc[by_sight, "label"] = TRANSITION
    owner = owning_rows(kept["stamp_ns"].to_numpy(), labels["row_index"].to_numpy())
    along = np.full(len(kept), np.nan)
    for k, zone in enumerate(zones):
        mine = owner == k
        along[mine] = along_row(x[mine], y[mine], zone.row)
    flag = kept["in_row_flag"].astype("boolean")
    return pd.DataFrame(
        {
            "run": run.path.name,
            "frame": kept["frame"].to_numpy(np.int64),
            "stamp_ns": kept["stamp_ns"].to_numpy(np.int64),
            "x": x,
            "y": y,
            "yaw": kept["yaw"].to_numpy(),
            "label": labels["label"].to_numpy(),
            "row_id": [zones[k].row.row_id if k >= 0 else "" for k in owner],
            "along_m": along,
            "in_row_flag": flag.astype("Int8"),
            "by_sight": by_sight,
        }
    )


def _why_empty(
    samples: pd.DataFrame, roles: dict[str, str], config: LabelConfig, fields: list[Field]
) -> str:
    rows = [r for f in fields for r in f.rows]
    if samples.empty:
        return "the runs hold no kept frame (ingest dropped every cloud: see their drop reasons)"
    train_rows = [r for r in rows if roles[r.row_id] == "train"]
    if not train_rows:
        return "the field has no train row"
    if all(r.length <= 2 * config.shift_m for r in train_rows):
        return f"every train row is shorter than twice the shift ({2 * config.shift_m:g} m)"
    on_train = samples[samples["row_id"].map(roles) == "train"]
    if on_train.empty:
        return (
            f"no frame of the runs lies on a train row of {', '.join(str(f.path) for f in fields)} "
            "(is it the runs' field?)" + "".join(f.datum_hint() for f in fields)
        )
    return (
        f"{len(on_train)} frames lie on train rows but none is normal: check the heading gate "
        f"(--heading-gate {config.heading_gate_deg:g}) and --position {config.position}"
    )


def _count_scale(
    runs: list[Run], samples: pd.DataFrame, hough: HoughParams
) -> tuple[float, list[Outcome]]:
    """The normalisation constant: a high percentile of the votes of some training clouds.

    A run whose clouds cannot be read is returned as a failure, to be left out.
    """
    train = samples[samples["split"] == "train"]
    pick = train.iloc[np.linspace(0, len(train) - 1, min(len(train), SCALE_SAMPLE)).astype(int)]
    wanted = {(r, f) for r, f in zip(pick["run"], pick["frame"], strict=True)}
    cells, failures = [], []
    for run in runs:
        mine = []
        try:
            for frame, points in run.iter_clouds():
                if (run.path.name, frame) in wanted:
                    xy = region_points(points, hough)
                    votes = hough_votes(xy[:, 0], xy[:, 1], hough)
                    mine.append(votes[votes > 0])
        except AgrilogError as err:
            failures.append(Outcome(str(run.path), error=str(err)))
            continue
        cells += mine
    values = np.concatenate(cells) if cells else np.zeros(0)
    scale = float(max(np.percentile(values, SCALE_PERCENTILE), 1.0)) if values.size else 1.0
    return scale, failures


def _load_fields(
    runs: list[Run], field_paths: Sequence[Path], min_length_m: float
) -> tuple[list[Field], list[Field]]:
    """The field of each run, and the distinct fields.

    One field serves every run, or there is one per run, in order. With several distinct field
    files, row ids become `<field name>/<id>` so that rows of different fields never merge.
    """
    paths = [Path(p) for p in field_paths]
    distinct = list(dict.fromkeys(p.resolve() for p in paths))
    names = dict(zip(distinct, field_names(distinct), strict=True))
    per_run = []
    for run, path in zip(runs, paths, strict=True):
        field = load_field(path, run.projection, min_length_m=min_length_m)
        if len(distinct) > 1:
            prefix = names[path.resolve()]
            field = replace(
                field,
                rows=tuple(replace(r, row_id=f"{prefix}/{r.row_id}") for r in field.rows),
            )
        per_run.append(field)
    unique = {f.path.resolve(): f for f in per_run}
    return per_run, list(unique.values())


def _roles(fields: list[Field], seed: int) -> dict[str, str]:
    """Each row's role; each field fills in the roles it leaves open on its own."""
    roles: dict[str, str] = {}
    for field in fields:
        ids = [r.row_id for r in field.rows]
        roles.update(default_roles(ids, [r.role for r in field.rows], seed))
    return roles


def check_roi_covers(
    run: Run, hough: HoughParams, *, whose: str, error: type[AgrilogError] = ConfigError
) -> None:
    """The run's cropped clouds must hold the whole Hough region (what ingest's --roi-range kept).

    Beyond it the images lack points the region asks for: a dataset labelled so makes a model
    that no command scores on the run, and a model scores such a run on half-empty images.
    """
    kept = float(run.manifest["config"]["roi_range_m"])
    needed = float(np.hypot(max(map(abs, hough.x_range)), hough.y_half_width))
    if kept + 1e-9 < needed:
        raise error(
            f"{run.path / RUN_MANIFEST}: roi_range_m {kept:g} keeps less than {whose} Hough "
            f"region needs ({needed:.1f} m): re-ingest with a larger --roi-range"
        )


def _load_labelled(
    run_paths: Sequence[Path],
    field_paths: Sequence[Path],
    config: LabelConfig,
    hough: HoughParams,
) -> tuple[list[Run], list[Field], list[Field], list[pd.DataFrame], list[Outcome]]:
    """Open and label each run; one that cannot be read is reported, not fatal to the others."""
    if len(field_paths) not in (1, len(run_paths)):
        raise ConfigError(
            f"{len(field_paths)} --field files for {len(run_paths)} runs: give one for all, or one per run"
        )
    if len(field_paths) == 1:
        field_paths = field_paths * len(run_paths)
    loaded, failures = [], []
    for run_path, field_path in zip(run_paths, field_paths, strict=True):
        try:
            loaded.append((load_run(Path(run_path)), Path(field_path)))
        except AgrilogError as err:
            failures.append(Outcome(str(run_path), error=str(err)))
    if not loaded:
        raise EmptyResultError(failures_line(failures) or "no run to label")
    runs = [r for r, _ in loaded]
    for run in runs:
        if not run.kept.empty:  # one without kept frames is said to be so, below
            check_roi_covers(run, hough, whose="the --roi-ahead and --roi-half-width")
    names = [r.path.name for r in runs]
    if len(set(names)) != len(names):
        raise ConfigError(f"runs must have distinct directory names, got {', '.join(names)}")
    bad = [n for n in names if "=" in n or n.startswith(".")]
    if bad:
        raise ConfigError(
            f"run directory names cannot hold '=' or start with '.': {', '.join(bad)}"
        )
    fields, distinct = _load_fields(runs, [f for _, f in loaded], 2 * config.shift_m)
    per_run = [label_frames(run, f, config, hough) for run, f in zip(runs, fields, strict=True)]
    return runs, fields, distinct, per_run, failures


def label_runs(
    run_paths: Sequence[Path],
    field_paths: Sequence[Path] | Path,
    out_dir: Path,
    *,
    config: LabelConfig | None = None,
    hough: HoughParams | None = None,
    fmt: str = "parquet",
    preview: bool = False,
    force: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    progress: ProgressFn | None = None,
) -> LabelResult:
    """Label the runs against the field and write the dataset directory (atomically).

    Each run's images are computed and written as its own partition, on `workers` processes or
    a Dask `scheduler`; a run that fails is left out and reported in `failures`.
    """
    config = config or LabelConfig()
    config.check()
    hough = hough or HoughParams()
    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected parquet or npz")
    if isinstance(field_paths, (str, Path)):
        field_paths = [Path(field_paths)]
    runs, fields, distinct, per_run, failures = _load_labelled(
        run_paths, list(field_paths), config, hough
    )
    samples = pd.concat(per_run, ignore_index=True) if per_run else pd.DataFrame()
    roles = _roles(distinct, config.seed)
    split, balance = assign_splits(samples, roles, config.seed)
    samples["split"] = split.to_numpy()
    _log_labels(samples, roles, config.seed)
    if not ((samples["split"] == "train") & (samples["label"] == NORMAL)).any():
        raise EmptyResultError(
            f"no normal sample on the train rows: {_why_empty(samples, roles, config, distinct)}"
        )

    scale, unreadable = _count_scale(runs, samples, hough)
    hough = hough.with_scale(scale if hough.count_scale is None else hough.count_scale)
    samples.insert(0, "sample", np.arange(len(samples), dtype=np.int64))
    with atomic_output_dir(out_dir, force=force, manifest=DATASET_MANIFEST) as staging:
        skip = {o.name for o in unreadable}
        outcomes = unreadable + write_partitions(
            [r for r in runs if str(r.path) not in skip],
            samples,
            hough,
            staging / SAMPLE_FILES["parquet"],
            workers=workers,
            scheduler=scheduler,
            progress=progress,
        )
        failures += [o for o in outcomes if not o.ok]
        lost = {Path(o.name).name for o in outcomes if not o.ok}
        if len(lost) == len(runs):
            raise EmptyResultError(failures_line(failures) or "no run could be labelled")
        if lost:
            # Runs whose clouds failed are left out; the rest keep their order and numbering.
            fields = [f for f, r in zip(fields, runs, strict=True) if r.path.name not in lost]
            runs = [r for r in runs if r.path.name not in lost]
            samples = samples[~samples["run"].isin(lost)].reset_index(drop=True)
        if fmt == "npz":
            parquet_to_npz(staging, hough)
        manifest = _manifest(
            runs,
            distinct,
            roles=roles,
            config=config,
            hough=hough,
            fmt=fmt,
            samples=samples,
            balance=balance,
        )
        manifest["warnings"] += [f"left out {o.name}: {o.error}" for o in failures]
        manifest["warnings"] += [
            f"{r.path}: no kept frame (ingest dropped every cloud: see its drop reasons); "
            "it adds no sample"
            for r in runs
            if r.kept.empty
        ]
        if preview:
            from agrilog.labels.preview import write_preview

            write_preview(
                staging,
                runs,
                fields=fields,
                samples=samples,
                chosen=_preview_images(runs, samples, hough),
                hough=hough,
                shift=config.shift_m,
            )
            manifest["files"]["preview"] = [
                "preview_samples.png",
                "preview_map.png",
                "labels.geojson",
            ]
        write_manifest(staging / DATASET_MANIFEST, manifest, "dataset")
    return LabelResult(out_dir=out_dir, manifest=manifest, samples=samples, failures=failures)


def _log_labels(samples: pd.DataFrame, roles: dict[str, str], seed: int) -> None:
    """Say (at -v) which role each row got and how each run's frames were labelled."""
    by_role: dict[str, list[str]] = {}
    for row, role in sorted(roles.items()):
        by_role.setdefault(role, []).append(row)
    log.info(
        "row roles (seed %d): %s",
        seed,
        "; ".join(f"{k} {', '.join(v)}" for k, v in by_role.items()),
    )
    if samples.empty:
        return
    for run, labels in samples.groupby("run", sort=False)["label"]:
        log.info("run %s: %s", run, _counted(labels))
    if log.isEnabledFor(logging.DEBUG):  # -vv: each row's labels and split, run by run
        by_row = samples.groupby(["run", "row_id", "split"], sort=False, dropna=False)["label"]
        for (run, row, split), labels in by_row:
            log.debug("run %s, row %s (%s): %s", run, row, split, _counted(labels))


def _counted(labels: pd.Series) -> str:
    """'12 normal, 3 anomalous': how many of each label, most first."""
    return ", ".join(f"{n} {label}" for label, n in labels.value_counts().items())


def _preview_images(
    runs: list[Run], samples: pd.DataFrame, hough: HoughParams
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The preview's few samples: their clouds read again, and their images."""
    chosen = _preview_choice(samples)
    wanted = {(samples["run"].iloc[k], int(samples["frame"].iloc[k])): k for k in chosen}
    out = {}
    for run in runs:
        if not any(name == run.path.name for name, _ in wanted):
            continue
        for frame, points in run.iter_clouds():
            k = wanted.get((run.path.name, frame))
            if k is not None:
                out[k] = (points, hough_image(points, hough))
    return out


def _preview_choice(samples: pd.DataFrame) -> set[int]:
    """Two samples per label, from the middle of their runs of frames."""
    out: set[int] = set()
    for label in LABELS:
        idx = np.flatnonzero(samples["label"].to_numpy() == label)
        if idx.size:
            out.update(int(idx[k]) for k in {idx.size // 3, (2 * idx.size) // 3})
    return out


def undriven_rows_warnings(fields: list[Field], samples: pd.DataFrame) -> list[str]:
    """A line per field that has rows no frame of any run lies on (in their corridors).

    Such a row adds no sample, and what it was given to (train, val, test) then lacks it: an
    empty split says so, but not why, when rows were surveyed elsewhere or belong to another
    block.
    """
    driven = set(samples["row_id"]) if "row_id" in samples else set()
    out = []
    for field in fields:
        ids = [r.row_id for r in field.rows if r.row_id not in driven]
        if ids:
            rows, them = ("rows", "them") if len(ids) > 1 else ("row", "it")
            out.append(
                f"{rows} {', '.join(ids)} of {field.path}: no frame of the runs lies on {them} "
                "(is it the runs' field?)"
            )
    return out


def _flagged_out(samples: pd.DataFrame) -> pd.Series:
    """Frames the log's in-row flag says are out of the rows (unknown flags are not)."""
    return samples["in_row_flag"].eq(0).fillna(False)


def unmapped_rows_warnings(
    fields: list[Field], samples: pd.DataFrame, config: LabelConfig
) -> list[str]:
    """A line per field that frames drive beside, outside every corridor: a row it lacks.

    A frame outside every corridor is labelled a U-turn. One between its row's shifted end
    points, heading along it, that the log does not flag out of the rows, drives a row the field
    does not map: its label is wrong, and such frames join the validation split's U-turns.
    """
    if samples.empty:
        return []
    gate = np.radians(config.heading_gate_deg)
    outside = samples[(samples["label"] == ANOMALOUS) & ~_flagged_out(samples)]
    out = []
    for field in fields:
        beside = 0
        for row in field.rows:
            mine = outside[outside["row_id"] == row.row_id]
            along = mine["along_m"].to_numpy()
            beside += int(
                (
                    (along > config.shift_m)
                    & (along < row.length - config.shift_m)
                    & (row.heading_off(*(mine[c].to_numpy() for c in ("yaw", "x", "y"))) <= gate)
                ).sum()
            )
        if beside:
            out.append(
                f"{beside} frames outside every row of {field.path} lie beside its rows, between "
                "their ends and heading along them: labelled anomalous (U-turn); is a row the "
                "runs drive missing from the field?"
            )
    return out


FLAG_DISAGREES_SHARE = 0.05  # past the odd late flag at a row's end: the field is not the log's
FLAG_MIN_FRAMES = 20


def flag_disagrees_warnings(samples: pd.DataFrame, config: LabelConfig) -> list[str]:
    """A line when the log's in-row flag says "out of the rows" for many normal frames.

    A normal frame lies `shift_m` inside a row's surveyed ends, where a robot's own in-row flag
    has long switched on. Many of them flagged out means the field's rows run past the rows
    the robot drove (surveyed long, or another season's): the headland's U-turns are then
    labelled normal, and a model learns them as rows.
    """
    if "in_row_flag" not in samples:
        return []
    flagged = samples["in_row_flag"].notna() & (samples["label"] == NORMAL)
    out = flagged & _flagged_out(samples)
    n, bad = int(flagged.sum()), int(out.sum())
    if n < FLAG_MIN_FRAMES or bad <= FLAG_DISAGREES_SHARE * n:
        return []
    return [
        f"{bad} of the {n} frames labelled normal (over {config.shift_m:g} m inside a row's "
        "ends) are out of the rows by the log's in-row flag: do the field's rows run past "
        "the rows the robot drove?"
    ]


def _manifest(
    runs: list[Run],
    fields: list[Field],
    *,
    roles: dict[str, str],
    config: LabelConfig,
    hough: HoughParams,
    fmt: str,
    samples: pd.DataFrame,
    balance: Balance,
) -> dict[str, Any]:
    counts = {
        split: {
            label: int(((samples["split"] == split) & (samples["label"] == label)).sum())
            for label in LABELS
        }
        for split in ("train", "val", "test", "unused")
    }
    warnings = [w for f in fields for w in f.warnings]
    warnings += undriven_rows_warnings(fields, samples)
    warnings += unmapped_rows_warnings(fields, samples, config)
    warnings += flag_disagrees_warnings(samples, config)
    if balance.kept_each == 0:
        warnings.append(
            "the validation split is empty: the field needs a val row and U-turns outside test rows"
        )
    return {
        **manifest_header("dataset", asdict(config)),
        "inputs": {
            "runs": [
                {
                    "path": str(r.path.resolve()),  # whatever directory train runs from
                    "sha256": sha256_of(r.path / RUN_MANIFEST),
                    "sources": [s["sha256"] for s in r.manifest["sources"]],
                    "epsg": r.projection.epsg,
                }
                for r in runs
            ],
            "fields": [
                {"path": str(Path(f.path).resolve()), "sha256": sha256_of(f.path)} for f in fields
            ],
        },
        "rows": [
            {
                "id": r.row_id,
                "role": roles[r.row_id],
                "length_m": round(r.length, 3),
                "spacing_m": round(f.spacing(r), 3),
            }
            for f in fields
            for r in f.rows
        ],
        "hough": hough.as_dict(),
        "format": fmt,
        "counts": counts,
        "sight_transitions": int(samples["by_sight"].sum()),
        "samples": len(samples),
        "balance": {
            "val_normal_before": balance.normal_before,
            "val_anomalous_before": balance.anomalous_before,
            "val_each": balance.kept_each,
        },
        "files": {"samples": SAMPLE_FILES[fmt]},
        "warnings": warnings,
    }
