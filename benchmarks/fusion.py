"""The hybrid-navigation replay: tracking speed, and the fusion's errors on simulated fields.

    python benchmarks/fusion.py [--out bench-out] [--survey-error 0.2] [--bend 0.15]

1. Speed, on one simulated run: the LiDAR row tracker per cloud (its 180 x 0.05 m Hough and the
   parallel-line fit) against the model's Hough image of the same cloud, both on one thread;
   then `agrilog fuse` end to end against `agrilog evaluate` on the same run and model.
2. Quality: the demo's narrow and wide vineyards (4 rows of 40 m, rows bending by `--bend`,
   end points surveyed `--survey-error` off), a quick model trained on their train rows, and
   every pass over every row replayed with the raw delta and with delta smoothed over 1 s. Per
   pass, in the in-row core: lateral RMS of LiDAR, GNSS, equation (3) (paper) and the
   inverse-variance blend (variance) over the same frames, each blend against 1.1 x the better
   input, its share below GNSS over every core frame, and the largest handover step. Run it
   with --survey-error 0 for a well-surveyed field and 0.2 for end points 0.2 m off.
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
    """One line per pass: in-row RMS of LiDAR, GNSS and each blend, and the issue's two goals.

    In-row core, the frames with a truth and a LiDAR track (the same frames for every signal);
    goal 1: the blend <= 1.1 x min(LiDAR, GNSS); goal 2: the blend >= 30 % below GNSS over every
    core frame (where the map's end points are off).
    """
    lines = []
    for p in result.passes:
        inside = p.errors["in_row"]
        rms, every = inside.rms_lateral_m, inside.all_rms_lateral_m
        best = min(v for v in (rms["lidar"], rms["gnss"]) if v is not None)
        cells = []
        for blend in ("paper", "variance"):
            below = 1 - every[blend] / every["gnss"]
            cells.append(
                f"{_cm(rms[blend])} ({'yes' if rms[blend] <= 1.1 * best else 'no'}) "
                f"| {below:.0%} ({'yes' if below >= 0.3 else 'no'})"
            )
        lines.append(
            f"| {result.report['run']} | {p.row_id} | {_cm(rms['lidar'])} / {_cm(rms['gnss'])} "
            f"| {cells[0]} | {cells[1]} | {_cm(p.handover_step_m)} |"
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
        "\n| run | row | in-row RMS L / G (cm) | paper (<= 1.1 min) | paper below G "
        "| variance (<= 1.1 min) | variance below G | handover (cm) |"
    )
    print("|---|---|---|---|---|---|---|---|")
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
