"""Training and scoring at season scale: peak memory and speed, streamed against in-memory.

    python benchmarks/train_scale.py [--out bench-out/scale] [--sizes 10000 50000 200000]
                                     [--batches 40] [--in-memory-max 50000]

Each size is a real agrilog dataset on disk (parquet, 10 runs), of synthetic Hough images:
integer votes of simulated row clouds, shifted and normalised as `agrilog label` does, so the
cache meets the same values it meets in agrilog's own datasets. 80 % train, 10 % val (half
anomalous), 10 % test.

Every measurement runs in its own process, and its peak memory is that process's ru_maxrss
(torch and pyarrow allocate outside Python's tracemalloc). `train` reads the whole dataset
(checks, cache, the c-centre passes) and then trains `--batches` batches of 64 only, to keep
the 200k case affordable on a shared machine: samples/s is measured over those batches after
8 warm-up batches. `score` scores the whole dataset. The in-memory path (every image a float32
array, as before streaming) runs up to `--in-memory-max` samples; beyond, it needs more memory
than the machine has (its estimate is printed).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from agrilog.datasets.dataset import SampleWriter, partition_file
from agrilog.hough.transform import HoughParams, hough_votes, normalise
from agrilog.manifest import manifest_header, write_manifest

RUNS = 10
POOL = 256
BATCH = 64
WARM_UP = 8
COUNT_SCALE = 40.0


class _StopTimingError(Exception):
    """Enough batches were timed."""


def _pool(hough: HoughParams, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Votes of simulated clouds: two rows of posts and canopy (normal) or a headland turn."""
    votes, anomalous = [], []
    for k in range(POOL):
        turn = k % 4 == 3
        n = int(rng.integers(1500, 4000))
        x = rng.uniform(0.5, 9.5, n)
        if turn:
            angle = rng.uniform(0.4, 1.4)
            side = rng.choice([-1.0, 1.0], n) * rng.uniform(0.5, 4.0, n)
            x, y = (
                x * np.cos(angle) - side * np.sin(angle),
                x * np.sin(angle) + side * np.cos(angle),
            )
        else:
            offset = rng.normal(0.0, 0.15)
            y = rng.choice([-1.1, 1.1], n) + offset + rng.normal(0.0, 0.12, n)
        keep = (np.abs(y) <= hough.y_half_width) & (x >= 0) & (x <= 10)
        votes.append(hough_votes(x[keep], y[keep], hough))
        anomalous.append(turn)
    return np.stack(votes), np.array(anomalous)


def make_dataset(path: Path, size: int, seed: int = 0) -> Path:
    """A parquet dataset of `size` synthetic samples, written in batches (bounded memory)."""
    if (path / "dataset.json").is_file():
        return path
    rng = np.random.default_rng(seed)
    hough = HoughParams().with_scale(COUNT_SCALE)
    votes, turns = _pool(hough, rng)
    n_train, n_val = int(size * 0.8), size // 10
    split = np.array(["train"] * n_train + ["val"] * n_val + ["test"] * (size - n_train - n_val))
    normal_pool, turn_pool = np.flatnonzero(~turns), np.flatnonzero(turns)
    pick = rng.choice(normal_pool, size)
    val_turn = np.arange(size) % 2 == 1
    val_turn &= split == "val"
    test_turn = (np.arange(size) % 5 == 0) & (split == "test")
    pick[val_turn | test_turn] = rng.choice(turn_pool, int((val_turn | test_turn).sum()))
    label = np.where(turns[pick], "anomalous", "normal")
    run = np.arange(size) * RUNS // size
    meta = pd.DataFrame(
        {
            "sample": np.arange(size),
            "run": [f"r{r}" for r in run],
            "frame": np.arange(size) - np.searchsorted(run, run),
            "stamp_ns": np.arange(size) * 100_000_000,
            "x": rng.uniform(0, 100, size),
            "y": rng.uniform(0, 100, size),
            "yaw": rng.uniform(-np.pi, np.pi, size),
            "label": label,
            "row_id": [f"row{r}" for r in run],
            "split": split,
            "along_m": rng.uniform(0, 100, size),
            "in_row_flag": pd.array(np.where(label == "normal", 1, 0), dtype="Int8"),
        }
    )
    shifts = rng.integers(-3, 4, size)
    staging = path.with_name(path.name + ".writing")
    for r in range(RUNS):
        rows = np.flatnonzero(run == r)
        writer = SampleWriter(partition_file(staging / "samples", f"r{r}"), "parquet", (128, 128))
        for start in range(0, len(rows), 256):
            chunk = rows[start : start + 256]
            images = np.stack([np.roll(votes[pick[i]], shifts[i], axis=0) for i in chunk])
            writer.add(meta.iloc[chunk], normalise(images, COUNT_SCALE))
        writer.close()
    counts = {
        s: {
            lab: int(((split == s) & (label == lab)).sum())
            for lab in ("normal", "transition", "anomalous")
        }
        for s in ("train", "val", "test", "unused")
    }
    document = {
        **manifest_header("dataset", {"seed": seed, "synthetic": True}),
        "inputs": {"runs": [], "fields": [{"path": "synthetic", "sha256": "0" * 64}]},
        "rows": [],
        "hough": hough.as_dict(),
        "format": "parquet",
        "counts": counts,
        "samples": size,
        "balance": {
            "val_normal_before": counts["val"]["normal"],
            "val_anomalous_before": counts["val"]["anomalous"],
            "val_each": counts["val"]["anomalous"],
        },
        "files": {"samples": "samples"},
        "warnings": [],
    }
    write_manifest(staging / "dataset.json", document, "dataset")
    staging.rename(path)
    return path


def _peak_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kB on Linux


def child_train(dataset: Path, out: Path, mode: str, batches: int) -> dict:
    """One training, stopped after `batches` timed batches (0: train one whole epoch)."""
    from agrilog.model.train import TrainConfig, train_model

    marks: dict[str, float] = {}
    t0 = time.perf_counter()

    def progress(done: int, total: int, note: str) -> None:
        marks.setdefault("first", time.perf_counter())
        if batches and done >= WARM_UP and "start" not in marks:
            marks["start"], marks["from"] = time.perf_counter(), done
        if batches and "start" in marks and done >= marks["from"] + batches:
            marks["end"], marks["to"] = time.perf_counter(), done
            raise _StopTimingError

    config = TrainConfig(epochs=1, lr=1e-4, batch_size=BATCH)
    result = {"mode": mode}
    try:
        trained = train_model(
            dataset, out, config=config, progress=progress, in_memory=mode == "memory", force=True
        )
        result["val_auc"] = trained.manifest["validation"]["auc"]
        result["seconds"] = time.perf_counter() - t0
    except _StopTimingError:
        timed = (marks["to"] - marks["from"]) * BATCH
        result["samples_per_s"] = timed / (marks["end"] - marks["start"])
    result["setup_s"] = marks["first"] - t0  # checks, cache or load, c-centre passes
    result["peak_gib"] = _peak_gib()
    return result


def child_read(dataset: Path, mode: str, batches: int) -> dict:
    """The data path alone, no network: open and cache (or load) the dataset, then read
    `batches` shuffled training batches and the val split, as training reads them."""
    from agrilog.model.data import open_training_data

    t0 = time.perf_counter()
    with open_training_data(dataset, dataset.parent, in_memory=mode == "memory") as data:
        setup = time.perf_counter() - t0
        order = np.random.default_rng(0).permutation(len(data.train))
        t1 = time.perf_counter()
        for b in range(batches):
            data.train.take(order[b * BATCH : (b + 1) * BATCH]).sum()
        rate = batches * BATCH / (time.perf_counter() - t1)
        for batch in data.val.batches(256):
            batch.sum()
    return {"mode": mode, "setup_s": setup, "read_samples_per_s": rate, "peak_gib": _peak_gib()}


def child_score(dataset: Path, model_dir: Path, mode: str) -> dict:
    """Score a whole dataset: streamed (`agrilog score`'s path) or loaded whole (the former)."""
    from agrilog.datasets.dataset import load_dataset
    from agrilog.model.score import score_path
    from agrilog.model.store import load_model

    model = load_model(model_dir)
    t0 = time.perf_counter()
    if mode == "memory":
        data = load_dataset(dataset)
        frames = len(model.score(data.images))
    else:
        frames = len(score_path(dataset, model).frames)
    seconds = time.perf_counter() - t0
    return {"mode": mode, "frames_per_s": frames / seconds, "peak_gib": _peak_gib()}


def _run_child(*args: str) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "_child", *args], capture_output=True, text=True, check=False
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-3000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("bench-out/scale"))
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 50_000, 200_000])
    parser.add_argument("--batches", type=int, default=40)
    parser.add_argument("--in-memory-max", type=int, default=50_000)
    parser.add_argument(
        "--network-max", type=int, default=200_000, help="train/score with the network up to"
    )
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    model = args.out / "model"
    rows = []
    for size in sorted(args.sizes):
        t0 = time.perf_counter()
        dataset = make_dataset(args.out / f"ds-{size}", size)
        print(f"dataset {size}: {time.perf_counter() - t0:.0f} s", flush=True)
        if not (model / "model.json").is_file():
            whole = _run_child("train", str(dataset), str(model), "stream", "0")
            print(f"model: one epoch on {size} samples, val AUC {whole['val_auc']:.3f}", flush=True)
        for mode in ["stream"] + (["memory"] if size <= args.in_memory_max else []):
            row = {"size": size, "mode": mode}
            row["read"] = _run_child("read", str(dataset), mode, str(args.batches * 4))
            if size <= args.network_max:
                row["train"] = _run_child(
                    "train", str(dataset), str(args.out / "m-tmp"), mode, str(args.batches)
                )
                row["score"] = _run_child("score", str(dataset), str(model), mode)
            rows.append(row)
            print(json.dumps(row), flush=True)
            (args.out / "train_scale.json").write_text(json.dumps(rows, indent=1))
    _table(rows)
    for size in args.sizes:
        if size > args.in_memory_max:
            need = size * 128 * 128 * 4 * 1.9 / 2**30
            print(f"in-memory at {size}: not run, about {need:.0f} GiB of images alone")


def _table(rows: list[dict]) -> None:
    print(
        "\n| samples | path | data path: peak, setup s, batches/s | train: peak, samples/s "
        "| score: peak, frames/s |"
    )
    print("|---|---|---|---|---|")
    for row in rows:
        r, t, s = row["read"], row.get("train"), row.get("score")
        train = f"{t['peak_gib']:.2f} GiB, {t.get('samples_per_s', 0):.0f}" if t else "-"
        score = f"{s['peak_gib']:.2f} GiB, {s['frames_per_s']:.0f}" if s else "-"
        print(
            f"| {row['size']} | {row['mode']} | {r['peak_gib']:.2f} GiB, {r['setup_s']:.0f}, "
            f"{r['read_samples_per_s'] / BATCH:.0f} | {train} | {score} |"
        )


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_child":
        kind, *rest = sys.argv[2:]
        import torch

        torch.set_num_threads(1)  # steadier on a shared machine; the same for both paths
        if kind == "train":
            print(json.dumps(child_train(Path(rest[0]), Path(rest[1]), rest[2], int(rest[3]))))
        elif kind == "read":
            print(json.dumps(child_read(Path(rest[0]), rest[1], int(rest[2]))))
        else:
            print(json.dumps(child_score(Path(rest[0]), Path(rest[1]), rest[2])))
    else:
        main()
