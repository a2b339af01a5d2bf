"""Issue 14's generality matrix: sensors x field kinds x clean / faults / obstacles.

    python benchmarks/generality.py [--quick] [--out bench-generality]
        [--sensors os1-16,vlp-16,...] [--kinds narrow,wide,bent] [--held-out vlp-16]

Field kinds: `narrow` and `wide` are the simulator's two vineyards (`--vineyard`); `bent` is
the wide vineyard with rows bent up to 0.3 m and surveyed end points 0.2 m off
(`--bend 0.3 --survey-error 0.2`), the one kind where GNSS alone misses the true row.

Each cell (sensor x kind) simulates one small seeded run (4 rows of 20 m, the sensor's fewest
columns), ingests and labels it (default roles: one test row, one val row, the rest train) and
trains the paper's network with the `--quick` settings. Its test rows are reviewed clean (the
training run itself: training never saw them) and under conditions: a second run, on a field of
the same kind and seed with `--conditions-row-count` rows of `--conditions-row-length` m
(default 2 of 50 m: the test row leaves clean in-row time between the conditions, past each
one's 1 s of grace), with every fault kind and every obstacle kind once in the test pass, each
in its own interval. One conditions run rather than one per category keeps a cell at two
simulations; faults and obstacles are scored apart on truth.parquet's `fault` and `obstacle`
intervals. Clean: with the raw delta of the default (steady) rule and of the paper's rule side
by side, in-row core time with delta >= 0.5, U-turn time with delta < 0.5, extra crossings per
pass (evaluate's report.json per pass, pooled by frames). Faults / obstacles: the share of their
time with delta < 0.5, the worst latency from an onset to the first delta < 0.5, and the run's
in-row core time outside every condition (and past its grace) with delta >= 0.5. The clean run
is replayed (`replay`, truth given) for the in-row lateral RMS of LiDAR, GNSS and both fusions,
and for the in-row core frames the default rule doubts, how the LiDAR tracker did there against
the frames it trusts (its error against the truth, rows lost).

A general model is trained on the clean runs of the first `--general-cells` cells whose sensor
is not `--held-out` (cells run in a diagonal order, so that is a mix of profiles and kinds),
and scored on every cell's clean test rows: ROC-AUC of the raw score, in-row core frames
against U-turn frames (the validation AUC's question; evaluate's per-pass `auc` against the
flag, transitions included, is shown beside it) and the default rule's delta shares. Then,
for each cell, the general model is calibrated on the cell's clean train and val rows (`agrilog
calibrate --row all-train --row all-val`: the rules refitted, the network kept) and its test
rows reviewed again, beside the cell's own model trained from scratch.

Every step's output is kept under --out (a cell is skipped when its cell.json is there);
nothing is cached elsewhere. A markdown table per section and a line per goal are printed, and
written to --out/generality.md and --out/generality.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import traceback
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score

from agrilog.evaluation.evaluate import evaluate
from agrilog.geo.field import ALL_TEST
from agrilog.labels.label import label_runs
from agrilog.model.recalibrate import calibrate_model
from agrilog.model.train import TrainConfig, quick, train_model
from agrilog.navigation.replay import replay
from agrilog.runs.ingest import ingest
from agrilog.simulation.conditions import FAULT_KINDS, OBSTACLE_KINDS
from agrilog.simulation.profiles import sensor_profile
from agrilog.simulation.simulate import SimulationConfig, simulate

SENSORS = ("os1-16", "vlp-16", "os0-32", "pandar-xt32")
QUICK_SENSORS = ("os1-16", "vlp-16")
KINDS = {  # name: (vineyard, bend_m, survey_error_m)
    "narrow": ("narrow", 0.0, 0.0),
    "wide": ("wide", 0.0, 0.0),
    "bent": ("wide", 0.3, 0.2),
}
QUICK_KINDS = ("narrow", "wide")
CONDITIONS = ("clean", "faults", "obstacles")
RULES = ("steady", "paper")
FUSION_NAMES = ("lidar", "gnss", "paper", "variance")
ONSET_S = 1.0  # the goal: delta < 0.5 within this long of a condition's onset
# An obstacle is in view in a frame whose cloud returns at least this share of the rays that
# would reach it with nothing else in the way (truth.parquet's obstacle_returns / obstacle_rays):
# the upper edge of nuScenes' lowest visibility bin (0-40 %). An obstacle the canopy hides is
# in the robot's way all the same, and the plain figures count its time; the in-view figures
# ask what the detector does with what the sensor can see.
IN_VIEW_SHARE = 0.4


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1, default=float))


def _sim_config(sensor: str, kind: str, seed: int, args: argparse.Namespace) -> SimulationConfig:
    vineyard, bend, survey = KINDS[kind]
    return SimulationConfig(
        vineyard=vineyard,  # type: ignore[arg-type]
        rows=args.rows,
        row_length=(args.row_length, args.row_length),
        seed=seed,
        sensor=sensor,
        columns=min(sensor_profile(sensor).columns),
        bend_m=bend,
        survey_error_m=survey,
    )


def _pooled(report: dict[str, Any], rule: str) -> dict[str, float | None]:
    """A report's per-pass rule metrics pooled over passes, weighted by frames."""
    rows = [(p["frames"], p["rules"].get(rule) or p["metrics"]) for p in report["passes"]]

    def mean(key: str) -> float | None:
        pairs = [(n, m[key]) for n, m in rows if m.get(key) is not None]
        total = sum(n for n, _ in pairs)
        return sum(n * v for n, v in pairs) / total if total else None

    crossings = [m["extra_crossings"] for _, m in rows]
    return {
        "in_row_confident": mean("in_row_confident"),
        "uturn_unconfident": mean("uturn_unconfident"),
        "extra_crossings": float(np.mean(crossings)) if crossings else None,
        "max_extra_crossings": float(max(crossings)) if crossings else None,
        "auc": mean("auc"),
        "min_auc": min((m["auc"] for _, m in rows if m.get("auc") is not None), default=None),
    }


def _active(truth: pd.DataFrame, column: str) -> np.ndarray:
    values = truth[column].fillna("").astype(str).str.strip()
    return (values != "").to_numpy() & (values != "none").to_numpy()


def _in_view(truth: pd.DataFrame) -> np.ndarray | None:
    """Per truth line: an obstacle stands there and the sensor sees IN_VIEW_SHARE of it."""
    if "obstacle_rays" not in truth:
        return None  # a run simulated before the column existed
    rays = truth["obstacle_rays"].to_numpy(float)
    returns = truth["obstacle_returns"].to_numpy(float)
    return _active(truth, "obstacle") & (rays > 0) & (returns >= IN_VIEW_SHARE * rays)


def _latency_s(t: np.ndarray, low: np.ndarray, start: int, end: int) -> float:
    """From `start` to the first frame of [start, end] with delta < 0.5 (inf: none)."""
    hit = low & (t >= start) & (t <= end)
    return (t[hit].min() - start) / 1e9 if hit.any() else (end - start) / 1e9 + np.inf


def _condition_numbers(report_dir: Path, truth_path: Path, column: str) -> dict[str, Any]:
    """Condition time with delta < 0.5, latency from onsets, clean core time confident."""
    frames = pd.read_parquet(report_dir / "passes.parquet")
    truth = pd.read_parquet(truth_path).sort_values("stamp_ns").reset_index(drop=True)
    active = _active(truth, column)
    edges = np.flatnonzero(np.diff(np.r_[0, active.astype(int), 0]))
    stamps = truth["stamp_ns"].to_numpy()
    intervals = [(stamps[a], stamps[b - 1]) for a, b in zip(edges[::2], edges[1::2], strict=True)]
    on = pd.Series(active, index=stamps)
    frames = frames[frames["stamp_ns"].isin(on.index)].copy()
    frames["active"] = on.loc[frames["stamp_ns"]].to_numpy()
    seen = _in_view(truth) if column == "obstacle" else None
    if seen is not None:
        frames["in_view"] = pd.Series(seen, index=stamps).loc[frames["stamp_ns"]].to_numpy()
    # "clean" in-row time: outside every condition, fault or obstacle, of this run, and past
    # the ONSET_S after each one's end (the grace an onset gets: the lane's hold lasts a metre
    # of driving, and the simulator clears an obstacle before the robot reaches it)
    any_active = _active(truth, "fault") | _active(truth, "obstacle")
    ends = stamps[np.flatnonzero(any_active[:-1] & ~any_active[1:])]
    after = np.zeros(len(stamps), bool)
    for end in ends:
        after |= (stamps > end) & (stamps <= end + ONSET_S * 1e9)
    frames["any"] = pd.Series(any_active, index=stamps).loc[frames["stamp_ns"]].to_numpy()
    frames["after"] = pd.Series(after, index=stamps).loc[frames["stamp_ns"]].to_numpy()
    core = (
        (frames["zone"] == "in_row_core").to_numpy()
        if "zone" in frames
        else np.ones(len(frames), bool)
    )
    out: dict[str, Any] = {
        "intervals": len(intervals),
        "each": _each_interval(frames, truth, intervals, column),
    }
    if seen is not None:  # of the intervals the reviewed passes hold, as the latencies
        reviewed = [frames["stamp_ns"].between(a, b) for a, b in intervals]
        out["never_in_view"] = sum(
            inside.any() and not frames["in_view"][inside].any() for inside in reviewed
        )
    for rule in RULES:
        delta = frames[f"delta_{rule}"].to_numpy()
        t = frames["stamp_ns"].to_numpy()
        cond = frames["active"].to_numpy()
        low = delta < 0.5
        latencies, in_view_latencies = [], []
        for start, end in intervals:
            inside = (t >= start) & (t <= end)
            if not inside.any():
                continue  # an interval outside the reviewed passes
            latencies.append(_latency_s(t, low, start, end))
            if seen is not None and (view := inside & frames["in_view"].to_numpy()).any():
                hidden_s = (t[view].min() - start) / 1e9  # caught while hidden: no latency
                in_view_latencies.append(max(0.0, latencies[-1] - hidden_s))
        outside = core & ~frames["any"].to_numpy()
        clean_core = outside & ~frames["after"].to_numpy()
        out[rule] = {
            "unconfident": float((delta[cond] < 0.5).mean()) if cond.any() else None,
            "max_latency_s": float(max(latencies)) if latencies else None,
            "clean_in_row_confident": float((delta[clean_core] >= 0.5).mean())
            if clean_core.any()
            else None,
            "clean_core_frames": int(clean_core.sum()),
            "outside_confident": float((delta[outside] >= 0.5).mean()) if outside.any() else None,
        }
        if seen is not None:
            view = frames["in_view"].to_numpy()
            out[rule] |= {
                "in_view_unconfident": float(low[view].mean()) if view.any() else None,
                "max_in_view_latency_s": max(in_view_latencies, default=None),
                "in_view_frames": int(view.sum()),
            }
    return out


def _each_interval(
    frames: pd.DataFrame, truth: pd.DataFrame, intervals: list[tuple[int, int]], column: str
) -> list[dict[str, Any]]:
    """Per interval: its kind, the default rule's share below 0.5, and what the sensor saw.

    `returns`: the median of truth.parquet's `obstacle_returns` over the interval (how many of
    the cloud's returns hit the obstacle: the canopy can hide one that stands in the lane);
    `lane_blocked_m`: the median width ingest found blocked in the robot's lane; `in_view_s`:
    from the onset to the first frame with the obstacle in view (`IN_VIEW_SHARE`), None if never.
    """
    out = []
    for start, end in intervals:
        inside = frames[(frames["stamp_ns"] >= start) & (frames["stamp_ns"] <= end)]
        seen = truth[(truth["stamp_ns"] >= start) & (truth["stamp_ns"] <= end)]
        if inside.empty:
            continue
        returns = seen["obstacle_returns"] if "obstacle_returns" in seen else pd.Series([])
        blocked = inside.get("health_lane_blocked_m", pd.Series([], dtype=float))
        out.append(
            {
                "kind": str(seen[column].iloc[0]),
                "frames": len(inside),
                "unconfident": float((inside["delta_steady"] < 0.5).mean()),
                "returns": float(returns.median()) if len(returns) else None,
                "lane_blocked_m": float(blocked.median()) if blocked.notna().any() else None,
                "in_view_s": _first_in_view_s(inside, start),
            }
        )
    return out


def _first_in_view_s(inside: pd.DataFrame, start: int) -> float | None:
    if "in_view" not in inside or not inside["in_view"].any():
        return None
    return float((inside.loc[inside["in_view"], "stamp_ns"].min() - start) / 1e9)


def core_auc(report_dir: Path) -> float | None:
    """ROC-AUC of the raw score, in-row core frames against U-turn frames (U-turn positive).

    The validation AUC's question asked of the test rows; the per-pass `auc` of report.json
    asks it against the flag, transitions included, and is lower for every model.
    """
    frames = pd.read_parquet(report_dir / "passes.parquet", columns=["zone", "score"])
    picked = frames[frames["zone"].isin(["in_row_core", "uturn"])]
    if picked["zone"].nunique() < 2:
        return None
    return float(roc_auc_score(picked["zone"] == "uturn", picked["score"]))


def doubted_frames(fusion_dir: Path) -> dict[str, float | int | None]:
    """How the LiDAR tracker did on the clean test rows' in-row core: trusted against doubted.

    The in-row goal counts every core frame with delta < 0.5 as a miss; this says whether the
    frames the default rule doubts are those where the tracker really erred (its lateral error
    against the simulator's truth) or lost the rows.
    """
    columns = ["zone", "delta", "lidar_lateral_m", "truth_lateral_m", "lidar_mode"]
    frames = pd.read_parquet(fusion_dir / "fusion.parquet", columns=columns)
    core = frames[frames["zone"] == "in_row_core"]
    error = (core["lidar_lateral_m"] - core["truth_lateral_m"]).abs()
    doubted = core["delta"] < 0.5
    lost = core["lidar_mode"] == "lost"

    def q(values: pd.Series, quantile: float) -> float | None:
        values = values.dropna()
        return float(values.quantile(quantile)) if len(values) else None

    return {
        "core": len(core),
        "doubted": int(doubted.sum()),
        "trusted_error_median_m": q(error[~doubted], 0.5),
        "trusted_error_p95_m": q(error[~doubted], 0.95),
        "doubted_error_median_m": q(error[doubted], 0.5),
        "trusted_lost": int((lost & ~doubted).sum()),
        "doubted_lost": int((lost & doubted).sum()),
    }


def _fusion_numbers(report: dict[str, Any]) -> dict[str, float | None]:
    """In-row lateral RMS per signal, pooled over passes (tracked frames as weights)."""
    sums = dict.fromkeys(FUSION_NAMES, 0.0)
    counts = dict.fromkeys(FUSION_NAMES, 0)
    for p in report["passes"]:
        errors = p.get("errors", {}).get("in_row")
        if not errors:
            continue
        n = errors["tracked"]
        for name in FUSION_NAMES:
            rms = errors["rms_lateral_m"].get(name)
            if rms is not None and n:
                sums[name] += n * rms**2
                counts[name] += n
    return {k: float(np.sqrt(sums[k] / counts[k])) if counts[k] else None for k in FUSION_NAMES}


def _train_config(seed: int, args: argparse.Namespace) -> TrainConfig:
    """The `--quick` settings (the paper's network), `--epochs` where given."""
    config = quick(TrainConfig(seed=seed))
    return replace(config, epochs=args.epochs) if args.epochs else config


def run_cell(sensor: str, kind: str, seed: int, out: Path, args: argparse.Namespace) -> dict:
    """Simulate, ingest, label, train one cell, and review it under every condition."""
    done = out / "cell.json"
    if done.exists():
        return json.loads(done.read_text())
    t0 = time.perf_counter()
    base = _sim_config(sensor, kind, seed, args)
    configs = {
        "clean": base,
        # its own field of the same kind: a long test row leaves clean in-row time between
        # the conditions, past each one's grace (a 20 m row packed them 0.2-0.5 s apart)
        "conditions": replace(
            base,
            rows=args.conditions_row_count,
            row_length=(args.conditions_row_length, args.conditions_row_length),
            faults=FAULT_KINDS,
            obstacles=OBSTACLE_KINDS,
        ),
    }
    sims, runs = {}, {}
    for name, config in configs.items():
        sims[name] = simulate(config, out / f"sim-{name}", force=True)
        runs[name] = ingest([sims[name].log], out / f"run-{name}", force=True)
    dataset = label_runs(
        [runs["clean"].run_dir], [sims["clean"].field], out / "dataset", force=True
    )
    model = train_model(
        dataset.out_dir, out / "model", config=_train_config(seed, args), force=True
    )
    t_train = time.perf_counter() - t0
    cell: dict[str, Any] = {"sensor": sensor, "kind": kind, "seed": seed, "conditions": {}}
    reports = {
        name: evaluate(
            runs[name].run_dir,
            model.out_dir,
            sims[name].field,
            [ALL_TEST],
            out / f"report-{name}",
            force=True,
        )
        for name in configs
    }
    cell["validation_auc"] = reports["clean"].report["model"]["validation_auc"]
    cell["conditions"]["clean"] = {r: _pooled(reports["clean"].report, r) for r in RULES}
    for condition, column in (("faults", "fault"), ("obstacles", "obstacle")):
        cell["conditions"][condition] = {
            "condition": _condition_numbers(
                out / "report-conditions", sims["conditions"].truth, column
            )
        }
    fusion = replay(
        runs["clean"].run_dir,
        model.out_dir,
        sims["clean"].field,
        [ALL_TEST],
        out / "fusion-clean",
        truth_path=sims["clean"].truth,
        force=True,
    )
    cell["fusion"] = _fusion_numbers(fusion.report)
    cell["seconds"] = {"build": t_train, "total": time.perf_counter() - t0}
    cell["run_dirs"] = {c: str(runs[c].run_dir) for c in configs}
    cell["fields"] = {c: str(sims[c].field) for c in configs}
    _write_json(done, cell)
    return cell


def run_general(cells: list[dict], out: Path, held_out: str, args: argparse.Namespace) -> dict:
    """Train on every cell but the held-out sensor's; score every cell's clean test rows."""
    done = out / "general.json"
    if done.exists():
        return json.loads(done.read_text())
    t0 = time.perf_counter()
    # A mix of profiles and kinds, at most --general-cells of them (the cells run in an order
    # that varies both), so that its training stays as cheap as a few cells'.
    train_cells = [c for c in cells if c["sensor"] != held_out][: args.general_cells]
    # label needs distinct run directory names: each cell's clean run under its cell's name
    links = out / "runs"
    links.mkdir(parents=True, exist_ok=True)
    named = []
    for c in train_cells:
        link = links / f"{c['sensor']}-{c['kind']}"
        if not link.exists():
            link.symlink_to(Path(c["run_dirs"]["clean"]).resolve(), target_is_directory=True)
        named.append(link)
    dataset = label_runs(
        named,
        [Path(c["fields"]["clean"]) for c in train_cells],
        out / "dataset",
        force=True,
    )
    model = train_model(
        dataset.out_dir,
        out / "model",
        config=_train_config(0, args),
        force=True,
    )
    scored: dict[str, Any] = {}
    for c in cells:
        name = f"{c['sensor']}/{c['kind']}"
        report = evaluate(
            Path(c["run_dirs"]["clean"]),
            model.out_dir,
            Path(c["fields"]["clean"]),
            [ALL_TEST],
            out / f"report-{c['sensor']}-{c['kind']}",
            force=True,
        )
        scored[name] = {rule: _pooled(report.report, rule) for rule in RULES}
        scored[name]["held_out"] = c["sensor"] == held_out
    general = {
        "held_out": held_out,
        "trained_on": [f"{c['sensor']}/{c['kind']}" for c in train_cells],
        "validation_auc": model.manifest["validation"]["auc"],
        "cells": scored,
        "seconds": time.perf_counter() - t0,
    }
    _write_json(done, general)
    return general


CALIBRATION_ROWS = ("all-train", "all-val")


def run_calibrated(cells: list[dict], general: dict, out: Path) -> dict:
    """The general model calibrated on each cell's train and val rows, its test rows reviewed.

    `agrilog calibrate --row all-train --row all-val` refits the rules on the cell's clean run,
    leaving its test rows unseen: what a user with a new sensor or field gets without training,
    beside the cell's own model trained from scratch.
    """
    done = out / "calibrated.json"
    if done.exists() and done.stat().st_mtime >= (out / "general.json").stat().st_mtime:
        return json.loads(done.read_text())  # kept unless the general model was trained since
    scored: dict[str, Any] = {}
    for c in cells:
        name, tag = f"{c['sensor']}/{c['kind']}", f"{c['sensor']}-{c['kind']}"
        run, field = Path(c["run_dirs"]["clean"]), Path(c["fields"]["clean"])
        t0 = time.perf_counter()
        model = calibrate_model(
            out / "model", [run], field, out / f"model-{tag}", rows=CALIBRATION_ROWS, force=True
        )
        seconds = time.perf_counter() - t0
        report = evaluate(
            run, model.out_dir, field, [ALL_TEST], out / f"report-calibrated-{tag}", force=True
        )
        scored[name] = {rule: _pooled(report.report, rule) for rule in RULES}
        scored[name]["held_out"] = c["sensor"] == general["held_out"]
        scored[name]["seconds"] = seconds
    calibrated = {"rows": list(CALIBRATION_ROWS), "cells": scored}
    _write_json(done, calibrated)
    return calibrated


def _f(value: float | None, digits: int = 3) -> str:
    if value is None:
        return "-"
    if not np.isfinite(value):
        return "never"
    return f"{value:.{digits}f}"


def _tables(cells: list[dict], general: dict | None) -> list[str]:
    lines = ["## Per cell: validation ROC-AUC and time", ""]
    lines += [
        "| sensor | kind | val AUC | test core AUC | build s | total s |",
        "|---|---|---|---|---|---|",
    ]
    for c in cells:
        s = c["seconds"]
        lines.append(
            f"| {c['sensor']} | {c['kind']} | {_f(c['validation_auc'], 4)} "
            f"| {_f(c.get('test_core_auc'), 4)} | {s['build']:.0f} | {s['total']:.0f} |"
        )
    lines += ["", "## Clean test rows, raw delta: steady (default) / paper", ""]
    lines += [
        "| sensor | kind | in-row δ≥0.5 | U-turn δ<0.5 | extra crossings/pass (max) |",
        "|---|---|---|---|---|",
    ]
    for c in cells:
        s, p = c["conditions"]["clean"]["steady"], c["conditions"]["clean"]["paper"]
        lines.append(
            f"| {c['sensor']} | {c['kind']} "
            f"| {_f(s['in_row_confident'])} / {_f(p['in_row_confident'])} "
            f"| {_f(s['uturn_unconfident'])} / {_f(p['uturn_unconfident'])} "
            f"| {_f(s['extra_crossings'], 2)} ({_f(s['max_extra_crossings'], 0)}) / "
            f"{_f(p['extra_crossings'], 2)} ({_f(p['max_extra_crossings'], 0)}) |"
        )
    lines += [
        "",
        "## Clean in-row core: the LiDAR tracker where the default rule trusts it and doubts it",
        "",
        "Lateral error of the LiDAR tracker against the simulator's truth (m), and its frames "
        "without a row fit (lost).",
        "",
        "| sensor | kind | core frames | doubted | error trusted, median / 95th "
        "| error doubted, median | lost trusted / doubted |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        d = c["doubted"]
        lines.append(
            f"| {c['sensor']} | {c['kind']} | {d['core']} | {d['doubted']} "
            f"| {_f(d['trusted_error_median_m'])} / {_f(d['trusted_error_p95_m'])} "
            f"| {_f(d['doubted_error_median_m'])} | {d['trusted_lost']} / {d['doubted_lost']} |"
        )
    lines += ["", "## Faults and obstacles: steady (default) / paper", ""]
    lines += [
        "Clean in-row: the run's in-row core frames outside every condition and more than 1 s "
        "after each one's end (how many: frames); beside it, the same without the second.",
        "",
        "| sensor | kind | condition | intervals | condition time δ<0.5 | worst latency s "
        "| clean in-row δ≥0.5 (frames) | outside conditions δ≥0.5 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        for condition in ("faults", "obstacles"):
            k = c["conditions"][condition]["condition"]
            s, p = k["steady"], k["paper"]
            lines.append(
                f"| {c['sensor']} | {c['kind']} | {condition} | {k['intervals']} "
                f"| {_f(s['unconfident'])} / {_f(p['unconfident'])} "
                f"| {_f(s['max_latency_s'], 1)} / {_f(p['max_latency_s'], 1)} "
                f"| {_f(s['clean_in_row_confident'])} / {_f(p['clean_in_row_confident'])} "
                f"({s.get('clean_core_frames', '-')}) "
                f"| {_f(s.get('outside_confident'))} / {_f(p.get('outside_confident'))} |"
            )
    lines += [
        "",
        "## Obstacles in view: steady (default) / paper",
        "",
        f"In view: the frames whose cloud returns at least {IN_VIEW_SHARE:.0%} of the rays that "
        "would reach the obstacle with nothing else in the way (truth.parquet's "
        "`obstacle_returns` / `obstacle_rays`); latency from the first such frame of each "
        "interval.",
        "",
        "| sensor | kind | in-view frames | in-view time δ<0.5 | worst latency from in view s "
        "| intervals never in view |",
        "|---|---|---|---|---|---|",
    ]
    for c in cells:
        k = c["conditions"]["obstacles"]["condition"]
        s, p = k["steady"], k["paper"]
        if "in_view_frames" not in s:
            continue  # a cell simulated before truth.parquet had obstacle_rays
        lines.append(
            f"| {c['sensor']} | {c['kind']} | {s['in_view_frames']} "
            f"| {_f(s['in_view_unconfident'])} / {_f(p['in_view_unconfident'])} "
            f"| {_f(s['max_in_view_latency_s'], 1)} / {_f(p['max_in_view_latency_s'], 1)} "
            f"| {k['never_in_view']} |"
        )
    lines += [
        "",
        "## Obstacles one by one (default rule)",
        "",
        "Returns: the median per frame of the cloud's returns that hit the obstacle "
        "(truth.parquet's `obstacle_returns`); lane blocked: the median width ingest found "
        "blocked in the robot's lane; in view after: from the onset to the first frame with "
        f"{IN_VIEW_SHARE:.0%} of the obstacle in view.",
        "",
        "| sensor | kind | obstacle | frames | time δ<0.5 | returns | lane blocked m "
        "| in view after s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        for e in c["conditions"]["obstacles"]["condition"].get("each", []):
            lines.append(
                f"| {c['sensor']} | {c['kind']} | {e['kind']} | {e['frames']} "
                f"| {_f(e['unconfident'])} | {_f(e['returns'], 0)} "
                f"| {_f(e['lane_blocked_m'], 2)} | {_f(e.get('in_view_s'), 1)} |"
            )
    lines += ["", "## Fusion: in-row lateral RMS (m), clean test rows", ""]
    lines += [
        "| sensor | kind | LiDAR | GNSS | paper eq. (3) | variance |",
        "|---|---|---|---|---|---|",
    ]
    for c in cells:
        f = c["fusion"]
        lines.append(
            f"| {c['sensor']} | {c['kind']} | {_f(f['lidar'], 4)} | {_f(f['gnss'], 4)} "
            f"| {_f(f['paper'], 4)} | {_f(f['variance'], 4)} |"
        )
    if general:
        lines += [
            "",
            f"## General model (held out: {general['held_out']}; trained on "
            f"{', '.join(general['trained_on'])}; {general['seconds']:.0f} s)",
            "",
            "| cell | held out | core AUC | pass AUC vs flag | in-row δ≥0.5 | U-turn δ<0.5 "
            "| extra/pass |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, g in general["cells"].items():
            s = g["steady"]
            lines.append(
                f"| {name} | {'yes' if g['held_out'] else ''} | {_f(g.get('core_auc'), 4)} "
                f"| {_f(s['auc'], 4)} | {_f(s['in_row_confident'])} "
                f"| {_f(s['uturn_unconfident'])} | {_f(s['extra_crossings'], 2)} |"
            )
    if general and general.get("calibrated"):
        lines += [
            "",
            "## General model calibrated on each cell's train and val rows (`agrilog calibrate "
            "--row all-train --row all-val`), against the cell's own model",
            "",
            "Test rows, raw delta of the default rule: calibrated general model / the cell's "
            "model trained from scratch.",
            "",
            "| cell | held out | calibrate s | in-row δ≥0.5 | U-turn δ<0.5 | extra/pass |",
            "|---|---|---|---|---|---|",
        ]
        own = {f"{c['sensor']}/{c['kind']}": c["conditions"]["clean"]["steady"] for c in cells}
        for name, g in general["calibrated"]["cells"].items():
            s, o = g["steady"], own[name]
            lines.append(
                f"| {name} | {'yes' if g['held_out'] else ''} | {g['seconds']:.0f} "
                f"| {_f(s['in_row_confident'])} / {_f(o['in_row_confident'])} "
                f"| {_f(s['uturn_unconfident'])} / {_f(o['uturn_unconfident'])} "
                f"| {_f(s['extra_crossings'], 2)} / {_f(o['extra_crossings'], 2)} |"
            )
    return lines


def _goals(cells: list[dict], general: dict | None) -> list[str]:
    """One line per goal: met / not met, in how many cells, the worst value."""

    def line(name: str, oks: list[bool], worst: str) -> str:
        if not oks:
            return f"- {name}: not measured (no cell of that kind ran)"
        verdict = "met" if all(oks) else "NOT met"
        return f"- {name}: **{verdict}** ({sum(oks)}/{len(oks)} cells; worst {worst})"

    def ge(v: float | None, floor: float) -> bool:
        return v is not None and v >= floor

    out = ["## Goals (default rule, raw delta)", ""]
    aucs = [c["validation_auc"] for c in cells]
    core = [c.get("test_core_auc") for c in cells]
    out.append(line("validation ROC-AUC ≥ 0.99", [ge(a, 0.99) for a in aucs], _f(min(aucs), 4)))
    out.append(
        line(
            "(beside it) test rows' core AUC ≥ 0.99",
            [ge(a, 0.99) for a in core],
            _f(min((a for a in core if a is not None), default=None), 4),
        )
    )
    clean = [c["conditions"]["clean"]["steady"] for c in cells]
    ir = [m["in_row_confident"] for m in clean]
    ut = [m["uturn_unconfident"] for m in clean]
    xc = [m["extra_crossings"] for m in clean]
    out.append(
        line("in-row core δ≥0.5 ≥ 98%", [ge(v, 0.98) for v in ir], _f(min(ir, default=None)))
    )
    out.append(line("U-turn δ<0.5 ≥ 98%", [ge(v, 0.98) for v in ut], _f(min(ut, default=None))))
    out.append(
        line("≤ 1 extra crossing per pass", [v is not None and v <= 1 for v in xc], _f(max(xc), 2))
    )

    def share_and_latency(
        share_name: str, latency_name: str, share: list, latency: list
    ) -> list[str]:
        """The lines of a share of condition time below 0.5 and of its worst latency."""
        return [
            line(
                share_name,
                [ge(v, 0.9) for v in share],
                _f(min((v for v in share if v is not None), default=None)),
            ),
            line(
                latency_name,
                [v is not None and v <= ONSET_S for v in latency],
                _f(max((v for v in latency if v is not None), default=None), 1),
            ),
        ]

    for condition in ("faults", "obstacles"):
        k = [c["conditions"][condition]["condition"]["steady"] for c in cells]
        keep = [m["clean_in_row_confident"] for m in k]
        out += share_and_latency(
            f"{condition}: δ<0.5 for ≥ 90% of the time",
            f"{condition}: δ<0.5 within {ONSET_S:g} s of every onset",
            [m["unconfident"] for m in k],
            [m["max_latency_s"] for m in k],
        )
        name = f"{condition} runs: clean in-row δ≥0.5 ≥ 98%"
        if all(v is None for v in keep):
            out.append(
                f"- {name}: not measurable here (no in-row core frame lies more than "
                f"{ONSET_S:g} s past a condition's end; the clean runs answer it above)"
            )
        else:
            out.append(
                line(
                    name,
                    [ge(v, 0.98) for v in keep],
                    _f(min((v for v in keep if v is not None), default=None)),
                )
            )
        if condition == "obstacles" and all("in_view_frames" in m for m in k):
            out += share_and_latency(
                "(beside it) obstacles in view: δ<0.5 for ≥ 90% of the time in view",
                f"(beside it) obstacles in view: δ<0.5 within {ONSET_S:g} s of coming in view",
                [m["in_view_unconfident"] for m in k],
                [m["max_in_view_latency_s"] for m in k],
            )
        outside = [m.get("outside_confident") for m in k]
        out.append(
            line(
                f"(beside it) {condition} runs, every core frame outside the conditions: "
                "δ≥0.5 ≥ 98%",
                [ge(v, 0.98) for v in outside],
                _f(min((v for v in outside if v is not None), default=None)),
            )
        )
    ratios = []
    for c in cells:
        f = c["fusion"]
        best = min(v for v in (f["lidar"], f["gnss"]) if v is not None) if f["gnss"] else None
        ratios.append(f["variance"] / best if best and f["variance"] is not None else None)
    out.append(
        line(
            "fused (variance) ≤ 1.1 × min(LiDAR, GNSS)",
            [r is not None and r <= 1.1 for r in ratios],
            _f(max((r for r in ratios if r is not None), default=None), 2) + "×",
        )
    )
    surveyed = [c for c in cells if KINDS[c["kind"]][2] >= 0.2]
    gains = [
        1 - c["fusion"]["variance"] / c["fusion"]["gnss"]
        for c in surveyed
        if c["fusion"]["variance"] is not None and c["fusion"]["gnss"]
    ]
    out.append(
        line(
            "fused ≥ 30% below GNSS where the survey is 0.2 m off",
            [g >= 0.3 for g in gains],
            _f(min(gains, default=None), 2),
        )
    )
    if general:
        g = [(n, v.get("core_auc")) for n, v in general["cells"].items()]
        out.append(
            line(
                "general model: core AUC ≥ 0.98 in every cell",
                [ge(a, 0.98) for _, a in g],
                _f(min((a for _, a in g if a is not None), default=None), 4),
            )
        )
    if general and general.get("calibrated"):
        shares = [v["steady"]["in_row_confident"] for v in general["calibrated"]["cells"].values()]
        out.append(
            line(
                "(beside it) general model calibrated on train and val rows: in-row δ≥0.5 ≥ 98%",
                [ge(v, 0.98) for v in shares],
                _f(min((v for v in shares if v is not None), default=None)),
            )
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-generality"))
    parser.add_argument("--quick", action="store_true", help="2 sensors x 2 kinds, to try it")
    parser.add_argument(
        "--sensors", help="comma-separated profiles (default: 4, or 2 with --quick)"
    )
    parser.add_argument("--kinds", help="comma-separated of narrow, wide, bent")
    parser.add_argument("--held-out", default="vlp-16", help="sensor the general model never sees")
    parser.add_argument("--rows", type=int, default=4)
    parser.add_argument("--row-length", type=float, default=20.0)
    parser.add_argument(
        "--conditions-row-count", type=int, default=2, help="rows of the conditions run's field"
    )
    parser.add_argument(
        "--conditions-row-length", type=float, default=50.0, help="m, the conditions run's rows"
    )
    parser.add_argument("--epochs", type=int, default=None, help="default: --quick's")
    parser.add_argument("--no-general", action="store_true")
    parser.add_argument("--general-cells", type=int, default=4, help="cells the general trains on")
    parser.add_argument(
        "--budget-min", type=float, default=None, help="start no new cell after this many minutes"
    )
    args = parser.parse_args()
    sensors = (
        args.sensors.split(",") if args.sensors else (QUICK_SENSORS if args.quick else SENSORS)
    )
    kinds = args.kinds.split(",") if args.kinds else (QUICK_KINDS if args.quick else tuple(KINDS))
    args.out.mkdir(parents=True, exist_ok=True)
    # Diagonal order: the first cells differ in both sensor and kind, so that a run cut short
    # by --budget-min (and the general model's mix) still covers both.
    order = sorted(
        ((i, j) for i in range(len(sensors)) for j in range(len(kinds))),
        key=lambda ij: ((ij[1] - ij[0]) % len(kinds), ij[0]),
    )
    cells, started = [], time.perf_counter()
    for i, j in order:
        sensor, kind = sensors[i], kinds[j]
        spent = time.perf_counter() - started > 60 * (args.budget_min or 0)
        cached = (args.out / f"{sensor}-{kind}" / "cell.json").exists()
        if args.budget_min is not None and spent and not cached:
            print(f"budget spent: cell {sensor}/{kind} not run", flush=True)
            continue
        seed = 100 + 10 * SENSORS.index(sensor) if sensor in SENSORS else 190
        seed += list(KINDS).index(kind)
        t = time.perf_counter()
        try:
            cells.append(run_cell(sensor, kind, seed, args.out / f"{sensor}-{kind}", args))
        except Exception:  # one cell's crash is reported, the others still run
            traceback.print_exc()
            print(f"cell {sensor}/{kind}: FAILED", flush=True)
            continue
        load = os.getloadavg()[0]
        print(f"cell {sensor}/{kind}: {time.perf_counter() - t:.0f} s, load {load:.1f}", flush=True)
    general = None
    if not args.no_general and any(c["sensor"] != args.held_out for c in cells):
        general = run_general(cells, args.out / "general", args.held_out, args)
        general["calibrated"] = run_calibrated(cells, general, args.out / "general")
    for c in cells:
        cell_dir = args.out / f"{c['sensor']}-{c['kind']}"
        c["test_core_auc"] = core_auc(cell_dir / "report-clean")
        c["doubted"] = doubted_frames(cell_dir / "fusion-clean")
    if general:
        for name, g in general["cells"].items():
            g["core_auc"] = core_auc(args.out / "general" / f"report-{name.replace('/', '-')}")
    lines = [*_tables(cells, general), "", *_goals(cells, general)]
    text = "\n".join(lines)
    print(text)
    (args.out / "generality.md").write_text(text + "\n")
    _write_json(args.out / "generality.json", {"cells": cells, "general": general})


if __name__ == "__main__":
    main()
