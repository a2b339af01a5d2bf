"""Hand-crafted inputs of the scikit-learn baselines: Hough images average-pooled to 16 x 16.

Pooling keeps the position of the peaks (the rows' angle and offset) at 1/8 of the resolution
and gives 256 features, few enough for a kernel method on thousands of samples.
"""

from __future__ import annotations

import numpy as np

POOLED = 16


def pooled(images: np.ndarray) -> np.ndarray:
    """(N, H, W) images to (N, 256) block means."""
    n, h, w = images.shape
    return (
        images.reshape(n, POOLED, h // POOLED, POOLED, w // POOLED)
        .mean(axis=(2, 4))
        .reshape(n, POOLED * POOLED)
    )
