"""The two splits training reads, streamed from an on-disk cache or held in memory.

`open_training_data` checks the whole dataset as it goes (agrilog.datasets.stream) and puts
the train and val images in an exact compact cache (agrilog.datasets.cache), so memory does
not grow with the dataset. `in_memory=True` is the former path, every image loaded as
float32; the benchmark compares the two (benchmarks/train_scale.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from agrilog.datasets.cache import ArrayImages, ImageCache, Images, cache_images
from agrilog.datasets.dataset import load_dataset
from agrilog.datasets.stream import open_samples
from agrilog.hough.transform import HoughParams
from agrilog.labels.zones import ANOMALOUS
from agrilog.model.features import pooled
from agrilog.model.network import ScoringModule
from agrilog.model.store import baseline_scores, svdd_scores

SCORE_BATCH = 256  # images per scoring batch (svdd_scores' own batch)


@dataclass
class TrainingData:
    """A dataset's manifest and metadata, and its train and val images."""

    path: Path
    manifest: dict[str, Any]
    samples: pd.DataFrame  # every sample's metadata, in `sample` order
    train: Images
    val: Images
    val_anomalous: np.ndarray  # bool, one per val image
    cache: ImageCache | None = None

    @property
    def hough(self) -> HoughParams:
        """The Hough parameters every image was made with."""
        return HoughParams.from_dict(self.manifest["hough"])

    def close(self) -> None:
        """Delete the cache, if any."""
        if self.cache is not None:
            self.cache.close()

    def __enter__(self) -> TrainingData:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def open_training_data(path: Path, cache_dir: Path, *, in_memory: bool = False) -> TrainingData:
    """Check the dataset and make its train and val images readable batch by batch.

    The cache is an anonymous file in `cache_dir`; nothing stays there after training.
    """
    if in_memory:
        data = load_dataset(path)
        (_, train), (val, val_images) = data.split("train"), data.split("val")
        return TrainingData(
            data.path,
            data.manifest,
            data.samples,
            ArrayImages(train),
            ArrayImages(val_images),
            (val["label"] == ANOMALOUS).to_numpy(),
        )
    reader = open_samples(path)
    split = reader.samples["split"].to_numpy()
    groups = {name: np.flatnonzero(split == name) for name in ("train", "val")}
    try:
        cache, regions = cache_images(reader, groups, cache_dir)
    except OSError as err:  # a full disk: the cache's folder, where numpy names no file
        err.filename = err.filename or str(cache_dir)
        raise
    val_labels = reader.samples["label"].to_numpy()[groups["val"]]
    return TrainingData(
        reader.path,
        reader.manifest,
        reader.samples,
        regions["train"],
        regions["val"],
        val_labels == ANOMALOUS,
        cache,
    )


def batch_tensor(images: np.ndarray, device: torch.device) -> torch.Tensor:
    """(B, 1, H, W) float32 on the device."""
    return torch.from_numpy(np.require(images, np.float32, "CW")).unsqueeze(1).to(device)


def stream_scores(scorer: Any, images: Images) -> np.ndarray:
    """Scores of every image in batches (a ScoringModule, or a scikit-learn estimator)."""
    if isinstance(scorer, ScoringModule):
        parts = [svdd_scores(scorer, batch) for batch in images.batches(SCORE_BATCH)]
    else:
        parts = [baseline_scores(scorer, batch) for batch in images.batches(SCORE_BATCH)]
    return np.concatenate(parts) if parts else np.zeros(0)


def pooled_features(images: Images) -> np.ndarray:
    """The baselines' features of every image, in batches."""
    parts = [pooled(batch) for batch in images.batches(SCORE_BATCH)]
    return np.concatenate(parts) if parts else np.zeros((0, 0), np.float32)
