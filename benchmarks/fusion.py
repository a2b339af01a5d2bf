"""The hybrid-navigation replay: tracking speed, and the fusion's errors on simulated fields.

    python benchmarks/fusion.py [--out bench-out] [--survey-error 0.2] [--bend 0.15]

1. Speed, on one simulated run: the LiDAR row tracker per cloud (its 180 x 0.05 m Hough and the
   parallel-line fit) against the model's Hough image of the same cloud, both on one thread;
   then `agrilog fuse` end to end against `agrilog evaluate` on the same run and model.
2. Quality: the demo's narrow and wide vineyards (4 rows of 40 m, rows bending by `--bend`,
   end points surveyed `--survey-error` off), a quick model trained on their train rows, and
   every pass over every row replayed with the raw delta and with delta smoothed over 1 s. Per
   pass: lateral RMS errors of LiDAR, GNSS and fused (pass scope, same frames), in-row GNSS and
   fused over every frame, and the largest handover step; then the issue's three goals.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from agrilog.evaluation.evaluate import evaluate
from agrilog.hough.transform import hough_image
from agrilog.navigation.replay import FusionResult, replay
from agrilog.navigation.tracking import track_rows
from agrilog.pipeline import DemoConfig, run_demo
from agrilog.runs.run import load_run


def per_frame_ms(run_dir: Path, model_dir: Path, spacing: float) -> tuple[float, float]:
    """Median ms per cloud of the tracker and of the model's Hough image, on 400 clouds."""
    from agrilog.model.store import load_model

    run = load_run(run_dir)
    hough = load_model(model_dir).hough
    tx, ty = run.manifest["mounts"]["lidar"]["translation"][:2]
    tracker, image = [], []
    for k, (_, points) in enumerate(run.iter_clouds()):
        if k >= 400:
            break
        t0 = time.perf_counter()
        track_rows(points, spacing, (-tx, -ty))
        t1 = time.perf_counter()
        hough_image(points, hough)
        image.append(time.perf_counter() - t1)
        tracker.append(t1 - t0)
    return 1e3 * statistics.median(tracker[5:]), 1e3 * statistics.median(image[5:])


def _cm(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def goals(result: FusionResult) -> list[str]:
    """One line per pass with its numbers and which of the three goals it meets."""
    lines = []
    for p in result.passes:
        whole, inside = p.errors["pass"], p.errors["in_row"]
        lidar, gnss, fused = (whole.rms_lateral_m[s] for s in ("lidar", "gnss", "fused"))
        better = min(v for v in (lidar, gnss) if v is not None)
        g_in, f_in = inside.all_rms_lateral_m["gnss"], inside.all_rms_lateral_m["fused"]
        lines.append(
            f"| {result.report['run']} | {p.row_id} | {_cm(lidar)} / {_cm(gnss)} / {_cm(fused)} "
            f"| {'yes' if fused <= better else 'no'} | {_cm(g_in)} -> {_cm(f_in)} "
            f"({1 - f_in / g_in:.0%} below) | {_cm(p.handover_step_m)} "
            f"| {'yes' if p.handover_step_m <= 0.05 else 'no'} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out"))
    parser.add_argument("--survey-error", type=float, default=0.2)
    parser.add_argument("--bend", type=float, default=0.15)
    args = parser.parse_args()
    out = args.out / "fusion-demo"
    config = DemoConfig(bend_m=args.bend, survey_error_m=args.survey_error)
    t0 = time.perf_counter()
    demo = run_demo(config, out, force=True)
    print(f"demo pipeline: {time.perf_counter() - t0:.0f} s")

    narrow_run, narrow_sim = demo.runs[0].run_dir, demo.simulations[0]
    model = demo.model.out_dir
    tracker_ms, image_ms = per_frame_ms(narrow_run, model, narrow_sim.vineyard.spacing)
    print(
        f"per cloud, one thread: tracker {tracker_ms:.2f} ms, model's Hough image "
        f"{image_ms:.2f} ms ({tracker_ms / image_ms:.2f}x)"
    )
    t0 = time.perf_counter()
    evaluate(narrow_run, model, narrow_sim.field, ["all-test"], out / "bench-eval", force=True)
    t_eval = time.perf_counter() - t0
    t0 = time.perf_counter()
    replay(narrow_run, model, narrow_sim.field, ["all-test"], out / "bench-fuse", force=True)
    t_fuse = time.perf_counter() - t0
    print(
        f"fuse {t_fuse:.1f} s vs evaluate {t_eval:.1f} s on the same run ({t_fuse / t_eval:.2f}x)"
    )

    print(
        "\n| run | row | pass RMS L / G / F (cm) | F <= better | in-row G -> F (cm) "
        "| handover (cm) | <= 5 cm |"
    )
    print("|---|---|---|---|---|---|---|")
    for tau in (None, 1.0):
        for sim, run in zip(demo.simulations, demo.runs, strict=True):
            result = replay(
                run.run_dir,
                model,
                sim.field,
                [],
                out / f"fuse-{sim.vineyard.kind}-{'raw' if tau is None else 'smooth'}",
                smooth_tau=tau,
                force=True,
            )
            label = "raw delta" if tau is None else "delta, tau 1 s"
            for line in goals(result):
                print(
                    line.replace(
                        f"| {result.report['run']} |", f"| {result.report['run']}, {label} |"
                    )
                )


if __name__ == "__main__":
    main()
