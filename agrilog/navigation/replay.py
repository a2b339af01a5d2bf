"""`agrilog fuse`: replay the hybrid navigation of a run over its row passes.

For every frame of every pass over the chosen rows: the LiDAR row tracker's deviation, the GNSS
deviation from the row's georeferenced line, delta from the model, and their fusion: by
`fusion`, the inverse-variance blend (the default) or equation (3); report.html describes the
one used. Where the run has a ground truth (`--truth`, parquet or CSV, see `navigation.truth`; simulated
runs: the `truth.parquet` beside the log), each signal's error against it.

Scopes of the numbers, per pass: *pass* is all of it, *row* the row and `shift` metres beyond
each end point (zones in-row core and transition), *in_row* the core alone; in each, only frames
where the robot heads within 45 degrees of the row count (a deviation from a row steers a robot
that runs along it, not one in the middle of its U-turn). RMS values of the three signals are
over the same frames: those with a truth and a LiDAR track; `all` compares fused and GNSS over every frame with a truth, where fused falls
back to GNSS on frames the LiDAR lost. The handover step is the largest jump the blend itself
adds between consecutive frames in the transition zones: the change of delta times the gap
between the inputs, |delta[i+1] - delta[i]| * |lidar[i] - gnss[i]| (the rest of the fused
value's change is the inputs' own: the robot's motion and their noise). With a truth, the
largest change of the fused error between consecutive frames there is reported beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from agrilog.errors import ConfigError
from agrilog.evaluation.evaluate import check_smooth_tau, review_inputs
from agrilog.evaluation.opening import open_scored_run
from agrilog.evaluation.passes import CORE, TRANSITION, UTURN, causal_smooth, cloudless_after
from agrilog.geo.field import Field
from agrilog.manifest import (
    atomic_output_dir,
    check_output_dir,
    manifest_header,
    sha256_of,
    write_manifest,
)
from agrilog.navigation.fusion import (
    FUSIONS,
    PAPER,
    VARIANCE,
    VarianceParams,
    bridge_gaps,
    fuse,
    fuse_angle,
    variance_blend,
)
from agrilog.navigation.gnss import gnss_deviation, wrap_angle
from agrilog.navigation.passes import FusionPass, ScopeErrors
from agrilog.navigation.tracking import RowTrack, TrackerParams, track_rows
from agrilog.navigation.truth import check_truth_matches, find_truth, load_truth
from agrilog.progress import ProgressFn
from agrilog.runs.run import Run, load_run

SIGNALS = ("lidar", "gnss", "fused")
DEFAULT_FUSION = VARIANCE
ALONG_ROW_DEG = 45.0  # errors count where the robot heads within this of the row
TRACK_BATCH = 256


@dataclass(frozen=True)
class FusionSummary:
    """What the CLI prints around the passes: the run, the blend, which delta, warnings."""

    run: str
    fusion: str
    delta: str  # raw, or how it was smoothed
    warnings: tuple[str, ...]

    @classmethod
    def from_report(cls, report: dict[str, Any]) -> FusionSummary:
        """From the fusion report.json."""
        return cls(
            run=str(report["run"]),
            fusion=str(report["config"]["fusion"]),
            delta=str(report["delta"]),
            warnings=tuple(report["warnings"]),
        )


@dataclass(frozen=True)
class FusionResult:
    """What `replay` wrote."""

    out_dir: Path
    report: dict[str, Any]
    passes: list[FusionPass]

    @property
    def summary(self) -> FusionSummary:
        """The report's typed heading, what the CLI prints with the passes."""
        return FusionSummary.from_report(self.report)


def track_run(
    run: Run,
    spacing_of: dict[int, float],
    params: TrackerParams,
    progress: ProgressFn | None = None,
) -> dict[int, RowTrack]:
    """LiDAR tracks of the frames in `spacing_of` (frame -> row spacing), on two threads."""
    tx, ty = run.manifest["mounts"]["lidar"]["translation"][:2]
    base = (-float(tx), -float(ty))
    out: dict[int, RowTrack] = {}
    pending: dict[int, Future] = {}

    def collect() -> None:
        for frame, job in pending.items():
            out[frame] = job.result()
        pending.clear()
        if progress is not None:
            progress(len(out), len(spacing_of))

    # Batches bound the clouds held in memory; the numba kernel releases the GIL.
    with ThreadPoolExecutor(max_workers=2) as pool:
        for frame, points in run.iter_clouds():
            if frame in spacing_of:
                pending[frame] = pool.submit(track_rows, points, spacing_of[frame], base, params)
                if len(pending) >= TRACK_BATCH:
                    collect()
        collect()
    return out


def _rms(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if values.size else None


def _scope_errors(f: pd.DataFrame, scope: np.ndarray) -> ScopeErrors:
    # A deviation from the row is a row follower's input only while the robot runs along it.
    along = np.abs(f["truth_heading_rad"].to_numpy()) <= np.radians(ALONG_ROW_DEG)
    known = scope & along & np.isfinite(f["truth_lateral_m"].to_numpy())
    tracked = known & np.isfinite(f["lidar_lateral_m"].to_numpy())
    lateral, heading, everywhere = {}, {}, {}
    for name in (*SIGNALS, *FUSIONS):
        err = (f[f"{name}_lateral_m"] - f["truth_lateral_m"]).to_numpy()
        head = np.degrees(wrap_angle(f[f"{name}_heading_rad"] - f["truth_heading_rad"]))
        lateral[name] = _rms(err[tracked])
        heading[name] = _rms(np.asarray(head)[tracked])
        if name != "lidar":
            everywhere[name] = _rms(err[known])
    return ScopeErrors(int(known.sum()), int(tracked.sum()), lateral, heading, everywhere)


def _pass_numbers(row_id: str, index: int, f: pd.DataFrame, has_truth: bool) -> FusionPass:
    zone = f["zone"].to_numpy()
    row_scope, core = zone != UTURN, zone == CORE
    tracked = np.isfinite(f["lidar_lateral_m"].to_numpy())
    coverage = float(tracked[row_scope].mean()) if row_scope.any() else None
    offset = (f["lidar_lateral_m"] - f["gnss_lateral_m"]).to_numpy()[core & tracked]
    gap = np.nan_to_num((f["lidar_bridged_lateral_m"] - f["gnss_lateral_m"]).to_numpy())
    steps = np.abs(np.diff(f["lidar_weight"].to_numpy())) * np.abs(gap[:-1])
    # A step across time without clouds (an outage, a recorder paused) joins two moments the
    # robot drove apart unseen: no handover of the blend, so no jump it adds.
    seen = ~cloudless_after(f["t_s"].to_numpy(float))
    at_ends = ((zone[1:] == TRANSITION) | (zone[:-1] == TRANSITION)) & seen
    error_steps, errors = np.zeros(0), {}
    if has_truth:
        change = np.abs(np.diff((f["fused_lateral_m"] - f["truth_lateral_m"]).to_numpy()))
        error_steps = change[at_ends & np.isfinite(change)]
        errors = {
            "pass": _scope_errors(f, np.ones(len(f), bool)),
            "row": _scope_errors(f, row_scope),
            "in_row": _scope_errors(f, core),
        }
    return FusionPass(
        row_id=row_id,
        index=index,
        frames=f,
        lidar_coverage=coverage,
        lidar_minus_gnss_m=float(np.median(offset)) if offset.size else None,
        handover_step_m=float(steps[at_ends].max()) if at_ends.any() else None,
        fused_error_step_m=float(error_steps.max()) if error_steps.size else None,
        errors=errors,
    )


def replay(
    run_path: Path,
    model_path: Path,
    field_path: Path,
    rows: Sequence[str],
    out_dir: Path,
    *,
    shift: float | None = None,
    allow_label_mismatch: bool = False,
    smooth_tau: float | None = None,
    truth_path: Path | None = None,
    hold_s: float = 1.0,
    tracker: TrackerParams | None = None,
    rule: str | None = None,
    fusion: str = DEFAULT_FUSION,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> FusionResult:
    """Replay LiDAR, GNSS and fused row tracking over the passes of the chosen rows.

    No rows: every row of the field that the run drives. `shift` None: the model's labelling
    shift (evaluation.opening). The tracker works over the model's Hough region (`tracker`'s
    other settings, default TrackerParams()). `smooth_tau` fuses with a causally smoothed
    delta instead of the raw one; LiDAR gaps up to `hold_s` are bridged (`fusion`).
    `fusion` picks the blend of fused_*: equation (3) (paper) or the inverse-variance one
    (variance); both are computed and reported.
    """
    check_smooth_tau(smooth_tau)
    if fusion not in FUSIONS:
        raise ConfigError(f"--fusion {fusion!r}: expected one of {', '.join(FUSIONS)}")
    if hold_s < 0:
        raise ConfigError(f"--hold {hold_s}: expected 0 (no bridging) or more seconds")
    check_output_dir(out_dir, force=force, manifest="report.json", kind="fusion")
    run = load_run(run_path)
    if truth_path is None:
        truth_path = find_truth([Path(s["path"]) for s in run.manifest.get("sources", [])])
    # The truth is checked before the scoring, so that a wrong file is refused at once: its
    # columns and span here, that it meets the run's passes once they are found (opening).
    time = run.manifest["time"]
    truth = None if truth_path is None else load_truth(truth_path, time["start_ns"], time["end_ns"])
    opened = open_scored_run(
        run,
        [model_path],
        field_path,
        rows=rows,
        shift=shift,
        allow_label_mismatch=allow_label_mismatch,
        rule=rule,
        what="replay",
        check_passes=None if truth is None else partial(check_truth_matches, truth_path, truth),
        progress=progress,
    )
    field, shift = opened.field, opened.shift
    assert field is not None  # a field path was given
    tracker = (tracker or TrackerParams()).for_region(opened.models[0].hough)
    passes = opened.chosen_passes()
    spacing_of = {}
    for p in passes:
        spacing = field.spacing(field.row(p.row_id))
        spacing_of.update(dict.fromkeys(p.frames["frame"].tolist(), spacing))
    tracks = track_run(run, spacing_of, tracker, progress)
    notes = [*field.warnings, *opened.warnings]
    replayed = []
    for p in passes:
        f = _signals(
            p.frames,
            field,
            p.row_id,
            tracks=tracks,
            smooth_tau=smooth_tau,
            hold_s=hold_s,
            fusion=fusion,
        )
        has_truth = False
        if truth is not None:
            f, has_truth = _with_truth(f, truth, p.row_id)
            if not has_truth:
                notes.append(f"{truth_path}: no truth for the frames of row {p.row_id}")
        replayed.append(_pass_numbers(p.row_id, p.index, f, has_truth))
    with atomic_output_dir(out_dir, force=force, manifest="report.json", kind="fusion") as staging:
        report = _report(
            run,
            model_path,
            field,
            replayed,
            truth_path if truth is not None else None,
            shift=shift,
            smooth_tau=smooth_tau,
            hold_s=hold_s,
            fusion=fusion,
            tracker=tracker,
            notes=notes,
        )
        from agrilog.navigation.figures import write_fusion_html, write_fusion_plot

        write_fusion_plot(staging / "fusion.png", replayed, f"run {run.path.name}")
        pd.concat(
            [r.frames.assign(row_id=r.row_id, pass_index=r.index) for r in replayed],
            ignore_index=True,
        ).to_parquet(staging / "fusion.parquet", index=False)
        write_manifest(staging / "report.json", report, "fusion")
        write_fusion_html(staging / "report.html", report, {"fusion": staging / "fusion.png"})
    return FusionResult(out_dir, report, replayed)


def _signals(
    frames: pd.DataFrame,
    field: Field,
    row_id: str,
    *,
    tracks: dict[int, RowTrack],
    smooth_tau: float | None,
    hold_s: float,
    fusion: str = DEFAULT_FUSION,
) -> pd.DataFrame:
    f = frames.copy()
    track = [tracks[int(k)] for k in f["frame"]]
    f["lidar_lateral_m"] = [t.lateral_m for t in track]
    f["lidar_heading_rad"] = [t.heading_rad for t in track]
    f["lidar_mode"] = [t.mode for t in track]
    f["lidar_lines"] = np.array([t.lines for t in track], np.int32)
    f["lidar_reason"] = [t.reason for t in track]
    lateral, heading = gnss_deviation(f["x"], f["y"], f["yaw"], field.row(row_id))
    f["gnss_lateral_m"], f["gnss_heading_rad"] = lateral, heading
    delta = f["delta"].to_numpy()
    if smooth_tau is not None:
        delta = causal_smooth(delta, f["t_s"].to_numpy(), smooth_tau)
        f["delta_smooth"] = delta
    t = f["t_s"].to_numpy()
    f["delta_used"] = delta
    lidar = bridge_gaps(f["lidar_lateral_m"], lateral, t, hold_s)
    f["lidar_bridged_lateral_m"] = lidar
    lidar_heading = bridge_gaps(f["lidar_heading_rad"], heading, t, hold_s, angle=True)
    f["paper_lateral_m"] = fuse(delta, lidar, lateral)
    f["paper_heading_rad"] = fuse_angle(delta, lidar_heading, heading)
    # The inverse-variance blend learns from the tracker's own frames, not the bridged ones.
    sigma = f["fix_sigma_m"].to_numpy() if "fix_sigma_m" in f else None
    on_lateral = variance_blend(delta, f["lidar_lateral_m"], lateral, t, gnss_sigma=sigma)
    on_heading = variance_blend(delta, f["lidar_heading_rad"], heading, t, angle=True)
    f["variance_weight"] = on_lateral.weight
    f["map_correction_m"] = on_lateral.gnss_correction
    # its LiDAR gaps are bridged towards the corrected GNSS, not the map's line
    bridged = bridge_gaps(f["lidar_lateral_m"], on_lateral.corrected(lateral), t, hold_s)
    f["variance_lateral_m"] = on_lateral.fused(bridged, lateral)
    f["variance_heading_rad"] = fuse_angle(on_heading.weight, lidar_heading, heading)
    f["lidar_weight"] = delta if fusion == PAPER else on_lateral.weight
    f["fused_lateral_m"] = f[f"{fusion}_lateral_m"]
    f["fused_heading_rad"] = f[f"{fusion}_heading_rad"]
    return f


def _with_truth(f: pd.DataFrame, truth: pd.DataFrame, row_id: str) -> tuple[pd.DataFrame, bool]:
    """The truth's deviations where it refers to this row (the row nearest the robot)."""
    t = truth.rename(
        columns={"lateral_m": "truth_lateral_m", "heading_dev_rad": "truth_heading_rad"}
    )
    merged = f.merge(t, on="stamp_ns", how="left")
    # A row id in a multi-field dataset is "<field>/<id>"; the truth knows the bare id.
    mine = merged["track_row"].astype(str) == row_id.rsplit("/", 1)[-1]
    for column in ("truth_lateral_m", "truth_heading_rad"):
        merged[column] = merged[column].where(mine)
    merged = merged.drop(columns=["track_row"])
    return merged, bool(mine.any())


def _report(
    run: Run,
    model_path: Path,
    field: Field,
    passes: list[FusionPass],
    truth_path: Path | None,
    *,
    shift: float,
    smooth_tau: float | None,
    hold_s: float,
    fusion: str,
    tracker: TrackerParams,
    notes: list[str],
) -> dict[str, Any]:
    inputs = review_inputs(run, model_path, field)
    if truth_path is not None:
        inputs["truth"] = {"path": str(truth_path), "sha256": sha256_of(truth_path)}
    tracker_config = asdict(tracker)
    tracker_config["x_range"], tracker_config["z_band"] = (
        list(tracker.x_range),
        list(tracker.z_band),
    )
    return {
        **manifest_header(
            "fusion",
            {
                "shift_m": shift,
                "smooth_tau_s": smooth_tau,
                "hold_s": hold_s,
                "fusion": fusion,
                "variance": asdict(VarianceParams()),
                "tracker": tracker_config,
            },
        ),
        "run": run.path.name,
        "delta": "raw" if smooth_tau is None else f"causally smoothed, tau {smooth_tau:g} s",
        "inputs": inputs,
        "passes": [p.as_dict() for p in passes],
        "warnings": notes,
        "files": ["report.html", "fusion.png", "fusion.parquet"],
    }
