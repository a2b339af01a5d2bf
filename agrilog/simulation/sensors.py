"""When the simulated sensors fire, and how the simulated GNSS errs.

Every draw comes from the simulation's one generator, in a fixed order, so a seed fixes the log.
"""

from __future__ import annotations

import numpy as np

RTK_SIGMA_H, RTK_SIGMA_V = 0.01, 0.02  # RTK fixed: about 1 cm (u-blox F9P class)


class Clock:
    """Sensor stamps in ns: a rate, a phase, a little jitter, and a delivery latency."""

    def __init__(
        self, rng: np.random.Generator, rate: float, phase: float, duration: float, latency: float
    ) -> None:
        n = int((duration - phase) * rate)
        self.t = phase + np.arange(max(n, 0)) / rate + rng.normal(0, 2e-4, max(n, 0))
        self.latency = latency + np.abs(rng.normal(0, latency / 5, self.t.size))


def outage_episodes(
    rng: np.random.Generator, count: int, duration: float
) -> list[tuple[float, float, int]]:
    """(start, end, status) episodes: RTK float (status 0) or no fix (status -1)."""
    if count == 0:
        return []
    starts = np.sort(rng.uniform(10.0, max(duration - 15.0, 11.0), count))
    return [
        (float(s), float(s + rng.uniform(4.0, 8.0)), 0 if k % 2 == 0 else -1)
        for k, s in enumerate(starts)
    ]


def event_order(ns, lidar: Clock, gnss: Clock, heading: Clock) -> list[tuple[int, str, int]]:
    """(log time, kind, index) of every message: written in log-time order, as a recorder would."""
    return sorted(
        [(0, "tf", 0)]
        + [
            (ns(t + lat), "cloud", i)
            for i, (t, lat) in enumerate(zip(lidar.t, lidar.latency, strict=True))
        ]
        + [
            (ns(t + lat), "fix", i)
            for i, (t, lat) in enumerate(zip(gnss.t, gnss.latency, strict=True))
        ]
        + [
            (ns(t + lat), "flag", i)
            for i, (t, lat) in enumerate(zip(gnss.t, gnss.latency, strict=True))
        ]
        + [
            (ns(t + lat), "heading", i)
            for i, (t, lat) in enumerate(zip(heading.t, heading.latency, strict=True))
        ]
    )


def gnss_reading(
    rng: np.random.Generator,
    t: float,
    *,
    east: float,
    north: float,
    outages: list,
    float_walk: np.ndarray,
) -> tuple[int, float, float, float, float]:
    """Fix status, sigmas and the noisy antenna position at time t: RTK, or an outage's quality."""
    status, sigma_h, sigma_v = 2, RTK_SIGMA_H, RTK_SIGMA_V
    east, north = east + rng.normal(0, sigma_h), north + rng.normal(0, sigma_h)
    for start, end, episode in outages:
        if start <= t <= end:
            status = episode
            if episode == 0:
                sigma_h, sigma_v = 0.3, 0.6
                east, north = (
                    east + 0.3 * float_walk[0] / 0.1,
                    north + 0.3 * float_walk[1] / 0.1,
                )
            else:
                sigma_h, sigma_v = 5.0, 10.0
                east, north = east + rng.normal(0, 3.0), north + rng.normal(0, 3.0)
    return status, sigma_h, sigma_v, east, north
