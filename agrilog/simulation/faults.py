"""What a fault does to one revolution, and casting a frame under the conditions active then.

The faults act where a real sensor's do: a blocked window removes returns in its sector, dust
adds returns just past the minimum range, rain removes a sparse random share and adds a few
drop returns, a drop-out leaves nothing, a knocked sensor casts its rays off the mount that
`/tf_static` still declares. Their randomness comes from the conditions' own stream; a frame
under a tilt is also cast untilted with the run's stream, which is thrown away, so the run's
noise after the fault is the same as without it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from agrilog.simulation.conditions import Condition
from agrilog.simulation.lidar import KIND_NONE, KIND_SPURIOUS, LidarModel, Scan, cast
from agrilog.simulation.scene import Vineyard


def tilt_matrix(params: dict[str, float]) -> np.ndarray:
    """The knock's rotation of the sensor (roll about x, then pitch about y; degrees)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(
        "xy", [params["roll_deg"], params["pitch_deg"]], degrees=True
    ).as_matrix()


def cast_frame(
    vineyard: Vineyard,
    model: LidarModel,
    origin: np.ndarray,
    yaw: float,
    *,
    directions: np.ndarray,
    local: np.ndarray,
    active: list[Condition],
    rng: np.random.Generator,
    condition_rng: np.random.Generator,
) -> Scan:
    """Cast one revolution with the obstacles present and the faults active at its time."""
    obstacles = tuple(c.obstacle for c in active if c.obstacle is not None)
    faults = [c for c in active if c.category == "fault"]
    tilt = next((c for c in faults if c.kind == "tilt"), None)
    scan = cast(vineyard, model, origin, yaw, rng, directions=directions, obstacles=obstacles)
    if tilt is not None:
        knocked = directions @ tilt_matrix(tilt.params).T
        scan = cast(
            vineyard, model, origin, yaw, condition_rng, directions=knocked, obstacles=obstacles
        )
        scan = replace(scan, directions=directions)
    for fault in faults:
        scan = apply_fault(scan, fault, local, model, condition_rng)
    return scan


def apply_fault(
    scan: Scan,
    fault: Condition,
    local: np.ndarray,
    model: LidarModel,
    rng: np.random.Generator,
) -> Scan:
    """The scan as the faulty sensor reports it (`local`: ray directions in the sensor frame)."""
    ranges, kind = scan.ranges.copy(), scan.kind.copy()
    p = fault.params
    if fault.kind == "occlusion":
        azimuth = np.degrees(np.arctan2(local[..., 1], local[..., 0]))
        off = np.abs((azimuth - p["centre_deg"] + 180.0) % 360.0 - 180.0)
        lost = off <= p["width_deg"] / 2
    elif fault.kind == "dropout":
        lost = np.ones(ranges.shape, bool)
    elif fault.kind == "rain":
        lost = rng.random(ranges.shape) < p["drop_fraction"]
        drops = rng.random(ranges.shape) < p["drop_returns"]
        near = rng.uniform(model.min_range, 10.0, ranges.shape)
        drops &= ~(ranges < near)  # a drop in front of what the ray hit
        ranges = np.where(drops, near, ranges)
        kind = np.where(drops, KIND_SPURIOUS, kind).astype(kind.dtype)
        lost &= ~drops
    elif fault.kind == "dust":
        hit = rng.random(ranges.shape) < p["fraction"]
        near = model.min_range + rng.exponential(p["mean_range_m"], ranges.shape)
        hit &= (near < 4.0) & ~(ranges < near)
        ranges = np.where(hit, near, ranges)
        kind = np.where(hit, KIND_SPURIOUS, kind).astype(kind.dtype)
        lost = np.zeros(ranges.shape, bool)
    else:  # tilt acts on the rays, in cast_frame
        return scan
    ranges[lost] = np.nan
    kind[lost] = KIND_NONE
    return replace(scan, ranges=ranges, kind=kind)
