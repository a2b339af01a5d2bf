"""RTK fixed, float and single-point episodes, reported as the common ROS GNSS drivers do.

A receiver's solution quality changes under trees, near buildings or when corrections drop:
`--rtk-episodes N` puts N episodes of RTK float (sigma 0.1-0.5 m, an estimate: unverified) and
single-point positioning (1-3 m) into the run, alternating, 4-10 s each. The error wanders
slowly (a receiver's float or autonomous solution drifts, it does not jump fix to fix).

What the NavSatFix says depends on the driver (../shared/reference/sensors-and-fields.md):
- `ublox` (KumarRobotics/ublox): carrier-phase fixed -> GBAS_FIX (2), float and single -> FIX
  (0); covariance diagonal (hAcc)^2, type DIAGONAL_KNOWN (2). The default, and what agrilog's
  simulator always wrote for RTK fixed.
- `septentrio` (septentrio_gnss_driver): RTK fixed and float -> GBAS_FIX (2), single -> FIX
  (0); covariance from the receiver, type KNOWN (3). Float is told from fixed only by its
  covariance here.
- `nmea` (nmea_navsat_driver): GGA quality 4 (fixed) and 5 (float) -> GBAS_FIX (2), 1 -> FIX
  (0); covariance (hdop * epe)^2 with epe 0.02 m fixed and 4.0 m otherwise, type APPROXIMATED
  (1).

Episodes draw from their own stream, so a run without them is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GNSS_DRIVERS: tuple[str, ...] = ("ublox", "septentrio", "nmea")
QUALITIES = ("fixed", "float", "single")
_SIGMA_RANGE = {"float": (0.1, 0.5), "single": (1.0, 3.0)}
_STATUS = {
    "ublox": {"fixed": 2, "float": 0, "single": 0},
    "septentrio": {"fixed": 2, "float": 2, "single": 0},
    "nmea": {"fixed": 2, "float": 2, "single": 0},
}
_NMEA_EPE = {"fixed": 0.02, "float": 4.0, "single": 4.0}


@dataclass(frozen=True)
class RtkEpisode:
    """A stretch of degraded solution: its quality, size of error and slow wander."""

    start_s: float
    end_s: float
    quality: str  # "float" or "single"
    sigma_m: float
    phase: float
    period_s: float

    def offset(self, t: float) -> tuple[float, float]:
        """The horizontal error (east, north) at run time t, a slow circle of radius sigma."""
        a = self.phase + 2 * np.pi * (t - self.start_s) / self.period_s
        return self.sigma_m * float(np.cos(a)), self.sigma_m * float(np.sin(a))

    def describe(self) -> dict[str, object]:
        """simulation.json's entry."""
        return {
            "start_s": round(self.start_s, 3),
            "end_s": round(self.end_s, 3),
            "quality": self.quality,
            "sigma_m": round(self.sigma_m, 3),
        }


def draw_episodes(rng: np.random.Generator, count: int, duration: float) -> list[RtkEpisode]:
    """`count` float / single episodes, alternating, spread over the run (never overlapping)."""
    if count == 0:
        return []
    edges = np.linspace(5.0, max(duration - 5.0, 6.0), count + 1)
    out = []
    for k in range(count):
        quality = "float" if k % 2 == 0 else "single"
        room = edges[k + 1] - edges[k]
        length = min(rng.uniform(4.0, 10.0), 0.8 * room)
        start = edges[k] + rng.uniform(0.0, room - length)
        out.append(
            RtkEpisode(
                float(start),
                float(start + length),
                quality,
                float(rng.uniform(*_SIGMA_RANGE[quality])),
                float(rng.uniform(0, 2 * np.pi)),
                float(rng.uniform(20.0, 60.0)),
            )
        )
    return out


def episode_at(episodes: list[RtkEpisode], t: float) -> RtkEpisode | None:
    """The episode holding at run time t, if any."""
    return next((e for e in episodes if e.start_s <= t <= e.end_s), None)


@dataclass(frozen=True)
class FixReport:
    """What the driver puts in the NavSatFix: status and the sigmas of its covariance."""

    status: int
    sigma_h: float
    sigma_v: float
    covariance_type: int


def driver_report(
    driver: str, quality: str, sigma_h: float, sigma_v: float, rng: np.random.Generator
) -> FixReport:
    """The driver's status and covariance for a solution of `quality` and true sigmas."""
    status = _STATUS[driver][quality]
    if driver == "nmea":
        hdop = float(rng.uniform(0.7, 1.3))
        epe = _NMEA_EPE[quality]
        return FixReport(status, hdop * epe, 2 * hdop * epe, 1)
    return FixReport(status, sigma_h, sigma_v, 2 if driver == "ublox" else 3)


def quality_at(
    t: float, episodes: list[RtkEpisode], outages: list[tuple[float, float, int]]
) -> str:
    """truth.parquet's `gnss_quality` at run time t: fixed, float, single, or none."""
    episode = episode_at(episodes, t)
    if episode is not None:
        return episode.quality
    for start, end, status in outages:
        if start <= t <= end:
            return "float" if status == 0 else "none"
    return "fixed"
