"""The paper's hybrid rule, equation (3): trust the LiDAR as much as delta says.

    d_l = delta * d_l,lidar + (1 - delta) * d_l,gnss, and the same for the angle d_g.

Where the LiDAR tracker gave nothing (lost), the fused value is the GNSS one, as delta = 0
would make it. `bridge_gaps` is applied before, so that a LiDAR that drops a frame or two inside
a row does not make the fused value jump onto the map's line and back: over a gap it carries
the last LiDAR-minus-GNSS offset (the map's error, which changes slowly) on the GNSS value,
fading it out with time constant `hold_s`, so a long gap ends on GNSS without a step. Angles are blended through their wrapped difference, so 179 and -179 degrees
average to 180, not 0.

Beside it, `variance_blend` gives the weight of an inverse-variance blend whose LiDAR variance
is the tracker's own measured spread, and the map's error as the confident LiDAR saw it, which
corrects the GNSS value where the LiDAR is not followed (see there); `fuse` then blends with
that weight in place of delta. `agrilog fuse --fusion paper|variance` picks one, and the report
gives both.
"""

from __future__ import annotations

from dataclasses import dataclass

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


PAPER = "paper"
VARIANCE = "variance"
FUSIONS = (PAPER, VARIANCE)


@dataclass(frozen=True)
class VarianceParams:
    """How the inverse-variance blend estimates the two signals' errors as it goes."""

    window_s: float = 2.0  # time constant of the running offset and residual spread
    min_frames: int = 5  # confident LiDAR frames before the LiDAR gets any weight
    min_delta: float = 0.5  # frames below this delta teach the estimates nothing
    # How far a row tracker's own steady bias plausibly reaches (an asymmetric canopy moves the
    # fitted line by centimetres); a LiDAR-minus-GNSS offset well beyond it is the map's error.
    tracker_bias_m: float = 0.05
    map_window_s: float = 5.0  # the map's error changes slowly: its own, longer running mean


@dataclass(frozen=True)
class VarianceBlend:
    """Per frame: the LiDAR's weight, and what to add to the GNSS value before blending."""

    weight: np.ndarray
    gnss_correction: np.ndarray

    def corrected(self, gnss: np.ndarray) -> np.ndarray:
        """The GNSS values with the map's error taken off."""
        return np.asarray(gnss, float) + self.gnss_correction

    def fused(self, lidar: np.ndarray, gnss: np.ndarray) -> np.ndarray:
        """The blend of a lateral deviation: the corrected GNSS, moved towards the LiDAR by w."""
        return fuse(self.weight, lidar, self.corrected(gnss))


def variance_blend(
    delta: np.ndarray,
    lidar: np.ndarray,
    gnss: np.ndarray,
    t_s: np.ndarray,
    *,
    gnss_sigma: np.ndarray | None = None,
    params: VarianceParams = VarianceParams(),
    angle: bool = False,
) -> VarianceBlend:
    """The LiDAR's weight in the inverse-variance blend, and the map's error to take off GNSS.

    Both see the robot's own motion, so their offset o = lidar - gnss holds only their errors:
    the map's (slow: a surveyed end point off) and the tracker's (its noise, and any steady
    bias). A causal running mean m of o over `window_s` is the map's error as the confident
    LiDAR sees it; the running spread of o around m holds the tracker's variance and the fix's,
    so the fix's own sigma squared is taken off it (down to a quarter of the spread, in case
    a receiver overstates its sigma). The GNSS variance is that sigma squared plus m squared,
    so a LiDAR that disagrees with a map on a steady offset is trusted and a noisy one that
    agrees with an accurate map is not:

        w = delta * var_gnss / (var_gnss + var_lidar)

    The GNSS side of the blend is corrected by the map's error, which counts where the LiDAR
    is not followed (delta low, or lost; `agrilog fuse` bridges the LiDAR's gaps towards the
    corrected value). M, the same offset's mean over the longer `map_window_s` (a map's error
    changes slowly, and a noisy tracker's mean settles), is held while no confident frame comes
    and added as M * M^2 / (M^2 + tracker_bias_m^2 + var(M)): in the measure it exceeds what a
    tracker's own bias and the mean's uncertainty could be. An offset of decimetres moves a
    badly surveyed line onto the row; one of a centimetre or two leaves an accurate map as it
    is. Angles get no correction (`angle=True`): a map's heading error is a fraction of a
    degree, no larger than a tracker's.

    Only frames with a LiDAR track and delta >= `min_delta` update the estimates; until
    `min_frames` have, w is delta (equation (3)) and there is no correction. Causal: what a
    robot could have steered by.
    """
    delta = np.clip(np.asarray(delta, float), 0.0, 1.0)
    lidar, gnss, t_s = (np.asarray(a, float) for a in (lidar, gnss, t_s))
    sigma2 = np.zeros(delta.size) if gnss_sigma is None else np.asarray(gnss_sigma, float) ** 2
    sigma2 = np.where(np.isfinite(sigma2), sigma2, 0.0)
    offset = lidar - gnss
    if angle:
        offset = wrap_angle(offset)
    weights = np.zeros(delta.size)
    correction = np.zeros(delta.size)
    bias2 = params.tracker_bias_m**2
    total = mean = spread = map_total = map_mean = 0.0
    count, last = 0, -np.inf
    for i in range(delta.size):
        if np.isfinite(offset[i]) and delta[i] >= params.min_delta:
            elapsed = max(t_s[i] - last, 0.0)
            decay = np.exp(-elapsed / params.window_s) if count else 0.0
            total = decay * total + 1.0
            step = offset[i] - mean
            mean += step / total
            spread = decay * spread + step * (offset[i] - mean)
            map_total = (np.exp(-elapsed / params.map_window_s) if count else 0.0) * map_total + 1
            map_mean += (offset[i] - map_mean) / map_total
            count, last = count + 1, t_s[i]
        if count >= params.min_frames:
            var_offset = spread / total
            var_lidar = max(var_offset - sigma2[i], var_offset / 4, TINY_VARIANCE)
            var_gnss = sigma2[i] + mean**2
            weights[i] = delta[i] * var_gnss / (var_gnss + var_lidar)
            if not angle:
                # the running mean's own uncertainty shrinks the correction too
                m2 = map_mean**2
                correction[i] = map_mean * m2 / (m2 + bias2 + var_offset / map_total)
        else:  # nothing measured yet: equation (3)
            weights[i] = delta[i]
    return VarianceBlend(weights, correction)


TINY_VARIANCE = 1e-8  # (0.1 mm)^2: a tracker never agrees with itself better than this
