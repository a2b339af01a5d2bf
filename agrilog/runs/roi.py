"""The region-of-interest crop of one cloud, in base_link axes with the origin at the sensor.

The rotation stays a numpy matmul (the same BLAS call as ever, so the same rounding); the box
test and the packing of the kept points are one compiled pass instead of a dozen temporaries.
"""

from __future__ import annotations

import numba
import numpy as np


def roi_points(
    points: np.ndarray, rotation: np.ndarray, range_m: float, z_range: tuple[float, float]
) -> np.ndarray:
    """Rotate (N, 4) x, y, z, intensity into base_link axes; keep |x|, |y| <= range and z in range.

    Bounds compare in float32, as numpy compares a float32 array with a Python float. The
    result is a view into an array with room for every input point (it is short-lived: the
    cloud writer copies it into its row group).
    """
    xyz = points[:, :3] @ rotation.T.astype(np.float32)
    z0, z1 = z_range
    return _pack_box(xyz, points[:, 3], np.float32(range_m), np.float32(z0), np.float32(z1))


@numba.njit(cache=True, nogil=True)
def _pack_box(xyz, intensity, r, z0, z1):
    # One pass into room for every point; the caller's writer copies the kept prefix anyway.
    out = np.empty((xyz.shape[0], 4), np.float32)
    j = 0
    for i in range(xyz.shape[0]):
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        if abs(x) <= r and abs(y) <= r and z0 <= z <= z1:
            out[j, 0] = x
            out[j, 1] = y
            out[j, 2] = z
            out[j, 3] = intensity[i]
            j += 1
    return out[:j]
