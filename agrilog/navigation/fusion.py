"""The paper's hybrid rule, equation (3): trust the LiDAR as much as delta says.

    d_l = delta * d_l,lidar + (1 - delta) * d_l,gnss, and the same for the angle d_g.

Where the LiDAR tracker gave nothing (lost), the fused value is the GNSS one, as delta = 0
would make it. `bridge_gaps` is applied before, so that a LiDAR that drops a frame or two inside
a row does not make the fused value jump onto the map's line and back: over a gap it carries
the last LiDAR-minus-GNSS offset (the map's error, which changes slowly) on the GNSS value,
fading it out with time constant `hold_s`, so a long gap ends on GNSS without a step. Angles are blended through their wrapped difference, so 179 and -179 degrees
average to 180, not 0.
"""

from __future__ import annotations

import numpy as np

from agrilog.navigation.gnss import wrap_angle


def fuse(delta: np.ndarray, lidar: np.ndarray, gnss: np.ndarray) -> np.ndarray:
    """Equation (3) for a lateral deviation (or any linear quantity), frame by frame."""
    delta = np.clip(np.asarray(delta, float), 0.0, 1.0)
    lidar, gnss = np.asarray(lidar, float), np.asarray(gnss, float)
    return np.where(np.isfinite(lidar), gnss + delta * (lidar - gnss), gnss)


def fuse_angle(delta: np.ndarray, lidar: np.ndarray, gnss: np.ndarray) -> np.ndarray:
    """Equation (3) for an angular deviation (radians)."""
    gnss = np.asarray(gnss, float)
    towards = wrap_angle(np.asarray(lidar, float) - gnss)
    return wrap_angle(fuse(delta, gnss + towards, gnss))


def bridge_gaps(
    lidar: np.ndarray, gnss: np.ndarray, t_s: np.ndarray, hold_s: float, *, angle: bool = False
) -> np.ndarray:
    """LiDAR values with their gaps filled as GNSS + the last offset, fading over `hold_s`."""
    lidar, gnss, t_s = (np.asarray(a, float) for a in (lidar, gnss, t_s))
    out = lidar.copy()
    if hold_s <= 0:
        return out
    offset, since = np.nan, -np.inf
    for i in range(out.size):
        if np.isfinite(lidar[i]):
            offset = lidar[i] - gnss[i]
            offset, since = (wrap_angle(offset) if angle else offset), t_s[i]
        elif np.isfinite(offset):
            out[i] = gnss[i] + offset * np.exp(-(t_s[i] - since) / hold_s)
    return wrap_angle(out) if angle else out
