"""Streamed datasets: exact compact cache, training equal to the in-memory path, bounded batches."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from agrilog.datasets.cache import cache_images, vote_table
from agrilog.datasets.dataset import load_dataset
from agrilog.datasets.stream import open_samples
from agrilog.model.train import train_model

from . import handwritten
from .conftest import FAST


def test_streamed_training_equals_the_in_memory_one(small_trained, tmp_path):
    dataset, streamed = small_trained
    held = train_model(dataset, tmp_path / "held", config=FAST, in_memory=True)
    a = load_file(str(streamed.out_dir / "weights.safetensors"))
    b = load_file(str(held.out_dir / "weights.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    np.testing.assert_array_equal(streamed.val_scores, held.val_scores)
    assert [h.loss for h in streamed.history] == [h.loss for h in held.history]
    assert [h.val_auc for h in streamed.history] == [h.val_auc for h in held.history]
    assert [p.name for p in tmp_path.iterdir()] == ["held"]  # the cache left nothing behind


def test_cache_holds_agrilog_images_exactly_in_one_byte(labelled, tmp_path):
    _, result = labelled
    reader = open_samples(result.out_dir)
    images = load_dataset(result.out_dir).images
    split = reader.samples["split"].to_numpy()
    groups = {"train": np.flatnonzero(split == "train"), "val": np.flatnonzero(split == "val")}
    cache, regions = cache_images(reader, groups, tmp_path)
    try:
        assert cache.dtype == np.uint8 and len(vote_table(reader.hough)) <= 256
        rows = np.random.default_rng(0).permutation(len(groups["train"]))[:50]
        np.testing.assert_array_equal(regions["train"].take(rows), images[groups["train"][rows]])
        streamed = np.concatenate(list(regions["val"].batches(7)))
        assert streamed.dtype == np.float32
        np.testing.assert_array_equal(streamed, images[groups["val"]])
    finally:
        cache.close()
    assert not list(tmp_path.iterdir())  # an anonymous file: nothing to clean up


@pytest.mark.parametrize("fmt", ["parquet", "npz"])
def test_images_that_are_not_votes_are_cached_as_float32(tmp_path, fmt):
    meta = handwritten.samples_table()
    pixels = np.random.default_rng(1).random((len(meta), 32, 32), dtype=np.float32)
    reader = open_samples(handwritten.write(tmp_path / "ds", fmt, meta, pixels))
    cache, regions = cache_images(reader, {"all": np.arange(len(meta))[::-1].copy()}, tmp_path)
    try:
        assert cache.dtype == np.float32
        np.testing.assert_array_equal(regions["all"].take(np.arange(len(meta))), pixels[::-1])
    finally:
        cache.close()


def test_batches_are_bounded_and_in_sample_order(tmp_path):
    meta = handwritten.samples_table()
    reader = open_samples(handwritten.write(tmp_path / "ds", "parquet", meta))
    seen = []
    for positions, images in reader.image_batches(5):
        assert len(images) <= 5 and len(positions) == len(images)
        seen.extend(positions)
    assert sorted(seen) == list(range(len(meta)))
    assert reader.samples[
        "sample" if "sample" in reader.samples else "frame"
    ].is_monotonic_increasing


def test_npz_is_written_slice_by_slice_in_sample_order(tmp_path, monkeypatch):
    from agrilog.datasets import npz
    from agrilog.datasets.dataset import SampleWriter
    from agrilog.datasets.writers import parquet_to_npz

    meta = handwritten.samples_table()  # runs a and b interleaved: each partition has gaps
    pixels = handwritten.images(meta)
    staging = handwritten.write(tmp_path / "ds", "parquet", meta, pixels)
    monkeypatch.setattr(npz, "COPY_ROWS", 5)  # many slices, the last one short
    parquet_to_npz(staging, open_samples(staging).hough)
    assert sorted(p.name for p in staging.iterdir()) == ["dataset.json", "samples.npz"]
    with np.load(staging / "samples.npz", allow_pickle=False) as arrays:
        np.testing.assert_array_equal(arrays["images"], pixels)
        assert arrays["images"].dtype == np.float32
        assert list(arrays["run"]) == list(meta["run"])
        np.testing.assert_array_equal(arrays["in_row_flag"], np.ones(len(meta), np.int8))
    # The writer fed batch by batch gives the same file's arrays, and nothing else behind.
    out = tmp_path / "direct" / "samples.npz"
    writer = SampleWriter(out, "npz", pixels.shape[1:])
    for start in range(0, len(meta), 7):
        writer.add(meta.iloc[start : start + 7], pixels[start : start + 7])
    writer.close()
    assert [p.name for p in out.parent.iterdir()] == ["samples.npz"]
    with np.load(out, allow_pickle=False) as a, np.load(staging / "samples.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for name in a.files:
            np.testing.assert_array_equal(a[name], b[name])
