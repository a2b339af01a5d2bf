"""The compiled ray caster against the numpy one it replaced, per revolution and end to end.

    nice python benchmarks/simulate.py [--out bench-out] [--revolutions 100] [--full]

1. Per revolution: `lidar.cast` and `reference_cast.cast_reference` on the same poses of a drive
   (OS1-16 at 512 and 1024 columns, a bent field, a sloping one with obstacles, an orchard, the
   other sensors), each with its own generator from the same seed. Reported: the time of each,
   the largest range difference, how many rays changed kind, and whether both generators end in
   the same state (the same draws, in the same order and sizes).
2. End to end: `simulate` of a 2-row x 20 m field and of a 3-row x 15 m bent field (0.15 m
   bend, 0.2 m survey error), once with the compiled caster and once with the reference swapped
   in, and the sha256 of both logs. Without --full both runs stop after 30 s of drive.
Times are CPU seconds of this process (the casters are single-threaded); wall seconds beside
the end-to-end ones. The reference runs second, so the compiled caster's numbers include
numba's start-up where the per-revolution part did not already pay it. Run it with `nice` on
a quiet machine; on a loaded one only the ratios mean something.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from reference_cast import cast_reference

from agrilog.simulation import faults
from agrilog.simulation.conditions import Obstacle
from agrilog.simulation.lidar import LidarModel, cast
from agrilog.simulation.profiles import sensor_profile
from agrilog.simulation.scene import FieldVariety, make_vineyard
from agrilog.simulation.simulate import SimulationConfig, simulate
from agrilog.simulation.trajectory import plan_trajectory

CASES = (
    # label, sensor, columns, kind, bend_m, slope_deg, obstacles
    ("os1-16 512", "os1-16", 512, "narrow", 0.0, 0.0, False),
    ("os1-16 1024", "os1-16", 1024, "narrow", 0.0, 0.0, False),
    ("os1-16 512 bent 0.15", "os1-16", 512, "narrow", 0.15, 0.0, False),
    ("os1-16 512 slope+obst.", "os1-16", 512, "wide", 0.0, 6.0, True),
    ("os1-16 512 orchard", "os1-16", 512, "orchard", 0.0, 0.0, False),
    ("os1-64 1024", "os1-64", 1024, "narrow", 0.0, 0.0, False),
    ("vlp-16 1800", "vlp-16", 1800, "wide", 0.0, 0.0, False),
)
OBSTACLES = (Obstacle(6.0, 0.4, 0.3, 0.3, 1.7, radius=0.25), Obstacle(9.0, -0.3, 0.5, 0.4, 0.9))


def compare_casts(case: tuple, revolutions: int) -> dict[str, float]:
    """Both casters on `revolutions` poses of one drive; times, differences, generator states."""
    sensor, columns, kind, bend_m, slope_deg, obstacles = case
    rng = np.random.default_rng(3)
    vineyard = make_vineyard(
        kind,  # type: ignore[arg-type]
        2,
        (20.0, 20.0),
        rng,
        (0.0, 0.0),
        bend_m=bend_m,
        bend_rng=np.random.default_rng([3, 1]),
        variety=FieldVariety(slope_deg=slope_deg, cross_slope_deg=slope_deg / 2),
    )
    pose = plan_trajectory(vineyard, rng)
    profile = sensor_profile(sensor)
    model = LidarModel(
        columns=columns,
        elevations_deg=profile.elevations_deg,
        max_range=profile.max_range_m,
        min_range=profile.min_range_m,
        range_sigma=profile.range_sigma_m,
    )
    directions = model.directions()
    p = pose.at(np.linspace(0.1, pose.duration - 0.2, revolutions))
    solids = OBSTACLES if obstacles else ()
    cast(vineyard, model, np.array([0.0, 0.0, 1.0]), 0.0, rng, directions=directions)  # compile
    out = {"fast_s": 0.0, "ref_s": 0.0, "max_diff_m": 0.0, "kind_changed": 0, "rays": 0}
    same_state = True
    for k in range(revolutions):
        u, v, yaw = float(p["u"][k]), float(p["v"][k]), float(p["yaw"][k])
        origin = np.array([u, v, float(vineyard.ground(np.array(u), np.array(v))) + 0.9])
        runs = []
        for caster, key in ((cast, "fast_s"), (cast_reference, "ref_s")):
            gen = np.random.default_rng([k, 9])
            t0 = time.perf_counter()
            scan = caster(
                vineyard, model, origin, yaw, gen, directions=directions, obstacles=solids
            )
            out[key] += time.perf_counter() - t0
            runs.append((scan, gen.bit_generator.state["state"]["state"]))
        (a, state_a), (b, state_b) = runs
        same_state &= state_a == state_b
        both = np.isfinite(a.ranges) & np.isfinite(b.ranges)
        if both.any():
            diff = float(np.abs(a.ranges[both] - b.ranges[both]).max())
            out["max_diff_m"] = max(out["max_diff_m"], diff)
        out["kind_changed"] += int((a.kind != b.kind).sum())
        out["rays"] += a.kind.size
    out["same_state"] = same_state
    return out


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def end_to_end(config: SimulationConfig, out: Path, label: str) -> dict[str, object]:
    """`simulate` with the compiled caster, then with the reference in its place."""
    result = {}
    for name, caster in (("fast", cast), ("reference", cast_reference)):
        faults.cast = caster  # the one place simulate's frames are cast from
        try:
            t0, w0 = time.process_time(), time.perf_counter()
            run = simulate(config, out / f"sim-{label}-{name}", force=True)
            result[f"{name}_s"] = time.process_time() - t0
            result[f"{name}_wall_s"] = time.perf_counter() - w0
        finally:
            faults.cast = cast
        result[f"{name}_sha"] = sha256(run.log)
        result["clouds"] = run.clouds
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--revolutions", type=int, default=100)
    parser.add_argument("--full", action="store_true", help="whole runs, not 30 s of them")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    print(f"\nPer revolution, {args.revolutions} poses of one drive (same seed for both)")
    print(
        f"{'case':<24} {'compiled ms':>11} {'numpy ms':>9} {'speed-up':>8} "
        f"{'max |dr| m':>10} {'kind changed':>12} {'same draws':>10}"
    )
    for label, *case in CASES:
        r = compare_casts(tuple(case), args.revolutions)
        fast, ref = r["fast_s"] / args.revolutions, r["ref_s"] / args.revolutions
        print(
            f"{label:<24} {fast * 1e3:>11.2f} {ref * 1e3:>9.2f} {ref / fast:>7.1f}x "
            f"{r['max_diff_m']:>10.2g} {r['kind_changed']:>5}/{r['rays']:<7} "
            f"{'yes' if r['same_state'] else 'NO':>9}"
        )

    limit = None if args.full else 30.0
    runs = {
        "2 rows x 20 m": SimulationConfig(
            rows=2, row_length=(20.0, 20.0), columns=512, layout="compact", seed=3
        ),
        "3 rows x 15 m, bent": SimulationConfig(
            rows=3, row_length=(15.0, 15.0), columns=512, bend_m=0.15, survey_error_m=0.2, seed=3
        ),
    }
    drive = "whole runs" if limit is None else f"first {limit:g} s of each run"
    print(f"\nEnd to end simulate, OS1-16 at 512 columns ({drive})")
    print(
        f"{'run':<22} {'clouds':>6} {'compiled s':>10} {'numpy s':>8} {'speed-up':>8} {'same log':>8}"
    )
    for label, full in runs.items():
        config = replace(full, max_duration_s=limit)
        r = end_to_end(config, args.out, label.split()[0] + ("b" if "bent" in label else ""))
        same = r["fast_sha"] == r["reference_sha"]
        print(
            f"{label:<22} {r['clouds']:>6} {r['fast_s']:>10.1f} {r['reference_s']:>8.1f} "
            f"{r['reference_s'] / r['fast_s']:>7.1f}x "
            f"{r['fast_wall_s']:>5.1f} / {r['reference_wall_s']:<5.1f} {'yes' if same else 'NO':>8}"
        )
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
