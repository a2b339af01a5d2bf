"""The Hough transform of a cloud: crop, height band, votes rho = x cos(theta) + y sin(theta).

The accumulator has `n_rho` rows (rho from -rho_max to rho_max) and `n_theta` columns (theta
in [0, pi), bin j at j * pi / n_theta). A point votes once per theta column, into the rho bin
floor((rho + rho_max) * n_rho / (2 rho_max)); votes outside the range are dropped.

`hough_votes` is the hot loop of the toolkit, compiled with numba. `hough_votes_reference` is
the straightforward numpy version (an N x n_theta index array and one bincount); both compute
rho with the same float64 operations in the same order, so their accumulators are identical,
points on bin edges included.

Normalisation keeps absolute density: with one `count_scale` for a whole dataset (a high
percentile of its training clouds' cell votes), image = min(log(1 + votes) / log(1 + count_scale), 1)
(`scaling="log"`, the default), min(sqrt(votes / count_scale), 1) (`"sqrt"`) or
min(votes / count_scale, 1) (`"linear"`). An almost empty cloud
at a row end thus stays dark instead of being stretched to look like a full row, as a per-image
maximum would do. The log keeps fields of very different densities in one dataset usable: a
LiDAR driving between two canopy walls puts several times more votes in a cell than one
straddling a row, and a linear scale set by the first leaves the second almost black.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numba
import numpy as np

from agrilog.errors import ConfigError

SCALINGS = ("log", "sqrt", "linear")


@dataclass(frozen=True)
class HoughParams:
    """Everything that defines a Hough image; stored with datasets and models, and checked."""

    n_theta: int = 128
    n_rho: int = 128
    x_range: tuple[float, float] = (0.0, 10.0)  # metres ahead of the sensor, base_link axes
    y_half_width: float = 5.0
    z_band: tuple[float, float] = (0.4, 2.2)  # metres above the local ground (canopy, not ground)
    rho_max: float | None = None  # default: the farthest corner of the region of interest
    count_scale: float | None = None  # None until derived from a dataset's training clouds
    scaling: str = "log"  # one of SCALINGS, see the module docstring

    def __post_init__(self) -> None:
        if self.n_theta < 8 or self.n_rho < 8:
            raise ConfigError(f"Hough image {self.n_rho}x{self.n_theta}: at least 8x8")
        if (
            self.x_range[0] >= self.x_range[1]
            or self.y_half_width <= 0
            or self.z_band[0] >= self.z_band[1]
        ):
            raise ConfigError(
                f"Hough region x {self.x_range}, |y| <= {self.y_half_width}, z {self.z_band} is empty"
            )
        if self.scaling not in SCALINGS:
            raise ConfigError(
                f"Hough scaling {self.scaling!r}: expected one of {', '.join(SCALINGS)}"
            )

    @property
    def rho_limit(self) -> float:
        """rho_max, or the distance to the farthest corner of the region."""
        if self.rho_max is not None:
            return float(self.rho_max)
        return float(np.hypot(max(abs(self.x_range[0]), abs(self.x_range[1])), self.y_half_width))

    def thetas(self) -> np.ndarray:
        """Theta of each column, radians."""
        return np.arange(self.n_theta) * (np.pi / self.n_theta)

    def as_dict(self) -> dict[str, Any]:
        """JSON form (tuples as lists, rho_max resolved)."""
        out = asdict(self)
        out["x_range"], out["z_band"] = list(self.x_range), list(self.z_band)
        out["rho_max"] = self.rho_limit
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> HoughParams:
        """Inverse of `as_dict`."""
        return cls(
            n_theta=int(data["n_theta"]),
            n_rho=int(data["n_rho"]),
            x_range=tuple(data["x_range"]),
            y_half_width=float(data["y_half_width"]),
            z_band=tuple(data["z_band"]),
            rho_max=float(data["rho_max"]),
            count_scale=None if data.get("count_scale") is None else float(data["count_scale"]),
            scaling=str(data.get("scaling", "log")),
        )

    def with_scale(self, count_scale: float) -> HoughParams:
        """The same parameters with the dataset's normalisation constant."""
        return replace(self, rho_max=self.rho_limit, count_scale=float(count_scale))

    def differences(self, other: HoughParams) -> list[str]:
        """Names and values of the parameters that differ (for refusing mismatched data)."""
        a, b = self.as_dict(), other.as_dict()
        out = []
        for key in a:
            va, vb = a[key], b[key]
            if isinstance(va, float) and isinstance(vb, float):
                same = abs(va - vb) <= 1e-9 * max(1.0, abs(va))
            else:
                same = va == vb
            if not same:
                out.append(f"{key} {va} != {vb}")
        return out


def _tables(params: HoughParams) -> tuple[np.ndarray, np.ndarray, float, float]:
    theta = params.thetas()
    rho_max = params.rho_limit
    return np.cos(theta), np.sin(theta), rho_max, params.n_rho / (2.0 * rho_max)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _votes_kernel(x, y, cos_t, sin_t, rho_max, scale, n_rho, acc_t, bins):  # pragma: no cover
    # Theta-major, so one accumulator column stays in L1 cache (acc_t is n_theta x (n_rho + 1)).
    # First every point's bin (a loop the compiler vectorizes; out-of-range votes go to the
    # spare bin n_rho), then the increments: no branch and no floor in the scatter loop.
    for j in range(cos_t.size):
        c = cos_t[j]
        s = sin_t[j]
        for i in range(x.size):
            v = (x[i] * c + y[i] * s + rho_max) * scale
            # v >= 0 here, so truncation equals the reference's np.floor of the same value.
            bins[i] = np.int32(v) if (v >= 0.0 and v < n_rho) else n_rho
        column = acc_t[j]
        for i in range(x.size):
            column[bins[i]] += 1


def hough_votes(x: np.ndarray, y: np.ndarray, params: HoughParams) -> np.ndarray:
    """Vote every point into an (n_rho, n_theta) int32 accumulator (compiled kernel)."""
    cos_t, sin_t, rho_max, scale = _tables(params)
    x = np.ascontiguousarray(x, np.float64)
    y = np.ascontiguousarray(y, np.float64)
    # 16-bit counters halve the cache footprint; a cell cannot exceed the number of points.
    dtype = np.uint16 if x.size < np.iinfo(np.uint16).max else np.int32
    acc_t = np.zeros((params.n_theta, params.n_rho + 1), dtype)
    _votes_kernel(
        x, y, cos_t, sin_t, rho_max, scale, params.n_rho, acc_t, np.empty(x.size, np.int32)
    )
    return acc_t[:, : params.n_rho].T.astype(np.int32)


def hough_votes_reference(x: np.ndarray, y: np.ndarray, params: HoughParams) -> np.ndarray:
    """The naive numpy accumulator: an N x n_theta index array and one bincount."""
    cos_t, sin_t, rho_max, scale = _tables(params)
    x = np.asarray(x, np.float64)[:, None]
    y = np.asarray(y, np.float64)[:, None]
    rho = x * cos_t[None, :] + y * sin_t[None, :]
    k = np.floor((rho + rho_max) * scale)
    cols = np.broadcast_to(np.arange(params.n_theta), k.shape)
    inside = (k >= 0) & (k < params.n_rho)
    flat = k[inside].astype(np.int64) * params.n_theta + cols[inside]
    counts = np.bincount(flat, minlength=params.n_rho * params.n_theta)
    return counts.reshape(params.n_rho, params.n_theta).astype(np.int32)


GROUND_RADIUS = 8.0
GROUND_PERCENTILE = 5.0


def region_points(points: np.ndarray, params: HoughParams) -> np.ndarray:
    """The (M, 2) x, y of the points in the region of interest and the height band.

    Heights are taken above the local ground, estimated per cloud as a low percentile of the
    heights of points near the sensor: the band then holds whatever the LiDAR's mounting height.
    """
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    near = (x * x + y * y) < GROUND_RADIUS**2
    ground = (
        float(np.percentile(z[near], GROUND_PERCENTILE))
        if near.sum() >= 20
        else float(np.min(z, initial=0.0))
    )
    h = z - ground
    keep = (
        (x >= params.x_range[0])
        & (x <= params.x_range[1])
        & (np.abs(y) <= params.y_half_width)
        & (h >= params.z_band[0])
        & (h <= params.z_band[1])
    )
    return np.column_stack([x[keep], y[keep]])


def normalise(votes: np.ndarray, count_scale: float, scaling: str = "log") -> np.ndarray:
    """Votes to [0, 1] float32 with one scale for a whole dataset (module docstring)."""
    if scaling == "log":
        image = np.log1p(votes.astype(np.float32)) * np.float32(1.0 / np.log1p(count_scale))
    elif scaling == "sqrt":
        image = np.sqrt(votes.astype(np.float32) * np.float32(1.0 / count_scale))
    else:
        image = votes.astype(np.float32) * np.float32(1.0 / count_scale)
    return np.minimum(image, np.float32(1.0))


def hough_image(points: np.ndarray, params: HoughParams) -> np.ndarray:
    """The normalised Hough image of one cloud's (N, >=3) points; needs `count_scale`."""
    if params.count_scale is None:
        raise ConfigError("Hough parameters without count_scale: derive it from a dataset first")
    xy = region_points(points, params)
    return normalise(hough_votes(xy[:, 0], xy[:, 1], params), params.count_scale, params.scaling)
