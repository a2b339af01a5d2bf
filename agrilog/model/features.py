"""Hand-crafted inputs of the scikit-learn baselines: Hough images average-pooled to 16 x 16.

Pooling keeps the position of the peaks (the rows' angle and offset) at 1/8 of the resolution
and gives 256 features, few enough for a kernel method on thousands of samples.
"""

from __future__ import annotations

from typing import Any

import numpy as np

POOLED = 16
OCSVM_MAX_TRAIN = 4000  # kernel methods grow quadratically; a seeded subsample beyond this


def pooled(images: np.ndarray) -> np.ndarray:
    """(N, H, W) images to (N, 256) block means."""
    n, h, w = images.shape
    return (
        images.reshape(n, POOLED, h // POOLED, POOLED, w // POOLED)
        .mean(axis=(2, 4))
        .reshape(n, POOLED * POOLED)
    )


def fit_baseline(features: np.ndarray, method: str, *, nu: float, trees: int, seed: int) -> Any:
    """A fitted one-class SVM (`ocsvm`) or isolation forest (`iforest`) of pooled features."""
    from sklearn.ensemble import IsolationForest
    from sklearn.svm import OneClassSVM

    if method == "ocsvm":
        if len(features) > OCSVM_MAX_TRAIN:
            rng = np.random.default_rng(seed)
            features = features[np.sort(rng.choice(len(features), OCSVM_MAX_TRAIN, replace=False))]
        return OneClassSVM(kernel="rbf", gamma="scale", nu=nu).fit(features)
    return IsolationForest(n_estimators=trees, random_state=seed).fit(features)
