"""Sensor faults and obstacles: how much of their time delta falls below 0.5, with and without
the sensor-health detector (agrilog/model/health.py).

    python benchmarks/health.py [--out bench-out] [--rows 4] [--row-length 30] [--columns 512]

The demo's narrow and wide vineyards are simulated, ingested, labelled and a quick model
trained on their train rows (its health envelope from the same frames). Then, on every pass
over a test row, the in-row core is cut into episodes: 4 s with a fault injected into each cloud,
4 s clean. The faults act on the clouds as the sensor would have returned them: a sector
occluded (a leaf: 60 degrees without returns), dust (a tenth of the returns ahead replaced by
returns 0.4-3 m out on the same ray), rain (a tenth of the returns dropped, a few near ones),
the sensor pitched 5 degrees after a bump, and obstacles in the lane ahead (a person, a bin, a
parked vehicle: every ray through the box stops on it). Their health statistics are recomputed
from the changed cloud, as ingest would have, and scored with the model's rule alone and with
min(rule, health). Per kind: share of fault time with delta < 0.5, share of episodes where
delta fell below 0.5 within 1 s of onset, and the clean core's share of delta >= 0.5.

    python benchmarks/health.py --simulated [--sensors os1-16,vlp-16] [--kinds narrow,wide]
    python benchmarks/health.py --simulated --sensors os1-16 --kinds narrow@1.0,wide@2.0

With `--simulated` the faults and obstacles are the simulator's own (`--faults all --obstacles
all --condition-rows all`: every kind once in every in-row pass, marked in truth.parquet), one
cell per sensor and field kind: a clean run of 4 rows of 30 m trains a `--quick` model (its
health envelope from the same frames), a second run of the same scene and drive carries the
conditions, and both are scored as `agrilog score` does. Per kind: share of its time with
delta < 0.5 (rule alone, rule + health without the lane statistic, rule + full health),
the share of its intervals with delta < 0.5 within 1 s of onset and the worst onset latency;
and the share of clean in-row core time (5 m inside the row ends, no condition active) with
delta >= 0.5, on the test row of the clean run and on every row of the conditions run.
A kind `K@S` sets the row spacing to S m (the tight cases: a straddler's wheel tracks in 1.0 m
rows, a neighbour's canopy at the lane's edge in 2.0 m rows). Finished steps (simulations,
runs, model) are read back from `--out`.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np
import pandas as pd

from agrilog.evaluation.passes import CORE, row_passes
from agrilog.geo.field import load_field
from agrilog.hough.transform import hough_image
from agrilog.model.score import score_run
from agrilog.model.store import load_model
from agrilog.pipeline import DemoConfig, run_demo
from agrilog.runs.cloud_pass import cloud_health
from agrilog.runs.health import HEALTH_COLUMNS
from agrilog.runs.run import load_run

FAULT_S, CLEAN_S = 4.0, 4.0
KINDS = ("occlusion", "dust", "rain", "tilt", "person", "bin", "vehicle")
OBSTACLES = {  # centre ahead (m), half sizes x, y (m), height (m)
    "person": (4.0, 0.25, 0.25, 1.7),
    "bin": (3.5, 0.5, 0.3, 1.0),
    "vehicle": (6.0, 1.0, 0.75, 1.8),
}


def _ground_z(xyz: np.ndarray) -> float:
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    near = xyz[(r > 2) & (r < 6), 2]
    return float(np.percentile(near, 5)) if near.size else -1.0


def inject(kind: str, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The cloud (N, 4: x, y, z, intensity at the sensor, base axes) as the fault leaves it."""
    pts = points.copy()
    xyz = pts[:, :3]
    azimuth = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    rng_m = np.linalg.norm(xyz, axis=1)
    if kind == "occlusion":
        centre = rng.uniform(-180, 180)
        off = np.abs((azimuth - centre + 180) % 360 - 180)
        return pts[off > 30]
    if kind == "dust":
        ahead = np.flatnonzero((np.abs(azimuth) < 60) & (rng.random(len(pts)) < 0.1))
        scale = rng.uniform(0.4, 3.0, ahead.size) / np.maximum(rng_m[ahead], 1e-6)
        pts[ahead, :3] *= scale[:, None].astype(np.float32)
        return pts
    if kind == "rain":
        keep = rng.random(len(pts)) >= 0.1
        drops = np.flatnonzero(rng.random(len(pts)) < 0.003)
        scale = rng.uniform(0.3, 2.0, drops.size) / np.maximum(rng_m[drops], 1e-6)
        pts[drops, :3] *= scale[:, None].astype(np.float32)
        return pts[keep]
    if kind == "tilt":
        a = np.radians(5.0)
        rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        pts[:, :3] = (xyz @ rot.T).astype(np.float32)
        return pts
    cx, hx, hy, height = OBSTACLES[kind]
    z0 = _ground_z(xyz)
    lo = np.array([cx - hx, -hy, z0])
    hi = np.array([cx + hx, hy, z0 + height])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = lo / xyz, hi / xyz
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_near <= t_far) & (t_near > 0) & (t_near < 1)
    pts[hit, :3] = (xyz[hit] * t_near[hit, None]).astype(np.float32)
    return pts


def measure(run_dir: Path, model_dir: Path, field_path: Path, seed: int) -> pd.DataFrame:
    """One row per (kind, fault frame) and per clean core frame: t, episode, both deltas."""
    run, model = load_run(run_dir), load_model(model_dir)
    field = load_field(field_path, run.projection)
    scored = score_run(run, model)
    frames = run.kept.set_index("frame")
    rows = [r for r in field.rows if r.role == "test"]
    core = []
    for row in rows:
        for p in row_passes(scored, field, row, shift=5.0):
            f = p.frames[p.frames["zone"] == CORE].copy()
            if f.empty:
                continue
            t = f["t_s"].to_numpy() - f["t_s"].iloc[0]
            period = FAULT_S + CLEAN_S
            f["episode"] = np.where(t % period < FAULT_S, (t // period).astype(int), -1)
            f["since_onset_s"] = t % period
            f["pass"] = f"{row.row_id}/{p.index}"
            core.append(f)
    core_frames = pd.concat(core, ignore_index=True)
    faulty = set(core_frames.loc[core_frames["episode"] >= 0, "frame"])
    rng = np.random.default_rng(seed)
    clouds = {frame: pts for frame, pts in run.iter_clouds() if frame in faulty}
    out = []
    clean = core_frames[core_frames["episode"] < 0]
    delta_svdd = model.rule.delta(clean["score"].to_numpy())
    out.append(clean.assign(kind="clean", delta_svdd=delta_svdd, delta_all=clean["delta"]))
    for kind in KINDS:
        part = core_frames[core_frames["episode"] >= 0].copy()
        images, health = [], []
        for frame in part["frame"]:
            pts = inject(kind, clouds[frame], rng)
            images.append(hough_image(pts, model.hough))
            # The stored cloud is the crop: points the fault removed count as missing on top
            # of what ingest found; the rest is as ingest computes it from the whole cloud.
            total = int(frames.loc[frame, "points_total"])
            stats = cloud_health(pts, total, np.eye(3))
            removed = len(clouds[frame]) - len(pts)
            stats["health_missing"] = frames.loc[frame, "health_missing"] + removed / total
            health.append(stats)
        d_svdd = model.rule.delta(model.score(np.stack(images)))
        d_health = model.health.delta(pd.DataFrame(health)) if model.health else 1.0
        out.append(
            part.assign(kind=kind, delta_svdd=d_svdd, delta_all=np.minimum(d_svdd, d_health))
        )
    return pd.concat(out, ignore_index=True)


def summary(m: pd.DataFrame) -> list[str]:
    """One markdown line per kind."""
    lines = []
    for kind, part in m.groupby("kind", sort=False):
        if kind == "clean":
            lines.append(
                f"| clean core (delta >= 0.5) | {(part['delta_svdd'] >= 0.5).mean():.1%} "
                f"| {(part['delta_all'] >= 0.5).mean():.1%} | | |"
            )
            continue
        cells = []
        for column in ("delta_svdd", "delta_all"):
            low = part[column] < 0.5
            episodes = part.groupby(["pass", "episode"])
            caught = episodes.apply(
                lambda e, c=column: bool(((e[c] < 0.5) & (e["since_onset_s"] <= 1.0)).any()),
                include_groups=False,
            )
            cells.append((low.mean(), caught.mean()))
        lines.append(
            f"| {kind} | {cells[0][0]:.0%} | {cells[1][0]:.0%} "
            f"| {cells[0][1]:.0%} | {cells[1][1]:.0%} |"
        )
    return lines


ONSET_S = 1.0
CONDITION_KINDS = ("occlusion", "dust", "rain", "dropout", "tilt", "person", "bin", "vehicle")


def simulated_cell(sensor: str, kind: str, out: Path, args: argparse.Namespace) -> pd.DataFrame:
    """Every scored frame of the conditions run and the clean run's test row, with truth."""
    from agrilog.labels.config import LabelConfig
    from agrilog.labels.label import label_frames, label_runs
    from agrilog.model.train import TrainConfig, quick, train_model
    from agrilog.runs.ingest import ingest
    from agrilog.simulation.conditions import FAULT_KINDS, OBSTACLE_KINDS
    from agrilog.simulation.profiles import sensor_profile
    from agrilog.simulation.simulate import SimulationConfig, simulate

    kind, _, spacing = kind.partition("@")  # "wide@2.0": a wide vineyard of 2.0 m rows
    base = SimulationConfig(
        vineyard=kind,  # type: ignore[arg-type]
        spacing_m=float(spacing) if spacing else None,
        rows=args.rows,
        row_length=(args.row_length, args.row_length),
        seed=args.seed,
        sensor=sensor,
        columns=min(sensor_profile(sensor).columns),
    )
    configs = {
        "clean": base,
        "cond": replace(base, faults=FAULT_KINDS, obstacles=OBSTACLE_KINDS, condition_rows="all"),
    }
    runs = {}
    for name, config in configs.items():
        sim_dir, run_dir = out / f"sim-{name}", out / f"run-{name}"
        if not (sim_dir / "simulation.json").is_file():
            simulate(config, sim_dir, force=True)
        if not (run_dir / "run.json").is_file():
            ingest([sim_dir / "run.mcap"], run_dir, force=True)
        runs[name] = run_dir
    model_dir = out / "model"
    if not (model_dir / "model.json").is_file():
        label_runs([runs["clean"]], [out / "sim-clean" / "field.geojson"], out / "ds", force=True)
        train = replace(quick(TrainConfig(seed=args.seed)), epochs=args.epochs)
        train_model(out / "ds", model_dir, config=train, force=True)
    model = load_model(model_dir)
    without_lane = None
    if model.health is not None:
        keep = [k for k in model.health.high if not k.startswith("health_lane")]
        without_lane = replace(
            model.health,
            median={k: model.health.median[k] for k in keep},
            high={k: model.health.high[k] for k in keep},
            scale={k: model.health.scale[k] for k in keep},
            lane_usual=None,
        )
    parts = []
    for name, run_dir in runs.items():
        run = load_run(run_dir)
        field = load_field(out / f"sim-{name}" / "field.geojson", run.projection)
        scored = score_run(run, model).sort_values("stamp_ns").reset_index(drop=True)
        health = [c for c in HEALTH_COLUMNS if c in run.kept and c not in scored]
        scored = scored.merge(run.kept[["frame", *health]], on="frame", how="left")
        # The model's own rule (steady by default) in time order, before the health detector.
        scored["delta_rule"] = 1.0 - model.rule.s_of(scored["score"].to_numpy())
        scored = scored.merge(
            label_frames(run, field, LabelConfig())[["frame", "label", "row_id"]], on="frame"
        )
        truth = pd.read_parquet(out / f"sim-{name}" / "truth.parquet")
        scored = scored.merge(truth[["stamp_ns", "fault", "obstacle"]], on="stamp_ns", how="left")
        scored["run_name"] = name
        scored["delta_no_lane"] = np.minimum(
            scored["delta_rule"],
            without_lane.delta(scored) if without_lane and without_lane.high else 1.0,
        )
        roles = {r.row_id: r.role for r in field.rows}
        scored["role"] = scored["row_id"].map(roles)
        parts.append(scored)
    return pd.concat(parts, ignore_index=True)


def simulated_summary(frames: pd.DataFrame, meta: dict) -> list[str]:
    """One markdown line per condition kind, then the clean in-row lines."""
    cond = frames[frames["run_name"] == "cond"].sort_values("stamp_ns")
    lines = []
    for kind in CONDITION_KINDS:
        column = "obstacle" if kind in OBSTACLES else "fault"
        mine = cond[cond[column].fillna("") == kind]
        if mine.empty:
            lines.append(f"| {kind} | 0 frames scored | | | | |")
            continue
        shares = [(mine[c] < 0.5).mean() for c in ("delta_rule", "delta_no_lane", "delta")]
        caught, latencies = [], []
        for c in meta["conditions"]:
            if c["kind"] != kind:
                continue
            inside = mine[mine["stamp_ns"].between(c["start_ns"], c["end_ns"])]
            if inside.empty:
                continue
            low = inside.loc[inside["delta"] < 0.5, "stamp_ns"]
            latency = (low.min() - c["start_ns"]) / 1e9 if len(low) else np.inf
            latencies.append(latency)
            caught.append(latency <= ONSET_S)
        worst = max(latencies) if latencies else np.nan
        lines.append(
            f"| {kind} | {shares[0]:.0%} | {shares[1]:.0%} | {shares[2]:.0%} "
            f"| {np.mean(caught):.0%} of {len(caught)} "
            f"| {'never' if np.isinf(worst) else f'{worst:.1f}'} |"
        )
    clean = (frames["fault"].fillna("") == "") & (frames["obstacle"].fillna("") == "")
    core = frames[clean & (frames["label"] == "normal")]
    for name, part, what in (
        ("clean", core[(core["run_name"] == "clean") & (core["role"] == "test")], "test row"),
        ("cond", core[core["run_name"] == "cond"], "every row, outside the intervals"),
    ):
        shares = [(part[c] >= 0.5).mean() for c in ("delta_rule", "delta_no_lane", "delta")]
        lines.append(
            f"| clean in-row core δ≥0.5 ({name} run, {what}, {len(part)} frames) "
            f"| {shares[0]:.1%} | {shares[1]:.1%} | {shares[2]:.1%} | | |"
        )
    return lines


def main_simulated(args: argparse.Namespace) -> None:
    """The --simulated benchmark: one table per sensor x field kind."""
    for sensor in args.sensors.split(","):
        for kind in args.kinds.split(","):
            out = args.out / "health-simulated" / f"{sensor}-{kind}"
            frames = simulated_cell(sensor, kind, out, args)
            meta = json.loads((out / "sim-cond" / "simulation.json").read_text())
            model = json.loads((out / "model" / "model.json").read_text())
            auc = model.get("validation", {}).get(
                "auc", model.get("rule", {}).get("validation_auc")
            )
            print(f"\n**{sensor}, {kind}** (spacing {meta['spacing_m']:.2f} m, val AUC {auc})\n")
            print(
                "| kind | time δ<0.5: rule | + health, no lane | + health with lane "
                "| intervals δ<0.5 within 1 s | worst onset latency (s) |"
            )
            print("|---|---|---|---|---|---|")
            print(*simulated_summary(frames, meta), sep="\n", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--rows", type=int, default=4)
    parser.add_argument("--row-length", type=float, default=30.0)
    parser.add_argument("--columns", type=int, default=512)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--simulated", action="store_true", help="the simulator's conditions")
    parser.add_argument("--sensors", default="os1-16,vlp-16")
    parser.add_argument("--kinds", default="narrow,wide")
    parser.add_argument("--epochs", type=int, default=12, help="--simulated: training epochs")
    args = parser.parse_args()
    if args.simulated:
        main_simulated(args)
        return
    out = args.out / "health-demo"
    config = DemoConfig(rows=args.rows, row_length_m=args.row_length, columns=args.columns)
    demo = run_demo(config, out, force=True)
    print(
        "| kind | fault time delta < 0.5: rule | rule + health "
        "| episodes caught within 1 s: rule | rule + health |"
    )
    print("|---|---|---|---|---|")
    for sim, run in zip(demo.simulations, demo.runs, strict=True):
        print(f"| **{sim.vineyard.kind}** | | | | |")
        m = measure(run.run_dir, demo.model.out_dir, sim.field, args.seed)
        for line in summary(m):
            print(line)


if __name__ == "__main__":
    main()
