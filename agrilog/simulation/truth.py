"""truth.parquet's line per cloud: the true pose, the in-row state and the deviation from the row.

Every line also carries the conditions active at the cloud's stamp (`fault`, `obstacle`), so
that what the sensors saw can be lined up with what was really there, and how many of the
cloud's returns hit an obstacle (`obstacle_returns`) against how many would with nothing else in
their way (`obstacle_rays`): an obstacle hidden behind the canopy is there, but no LiDAR can see
it, and their ratio is the share of it in view.
"""

from __future__ import annotations

import numpy as np

from agrilog.simulation.conditions import Condition
from agrilog.simulation.lidar import KIND_OBSTACLE, Scan
from agrilog.simulation.scene import Vineyard
from agrilog.simulation.trajectory import SEG_APPROACH, SEG_EXIT, SEG_ROW, SEG_TURN

BASE_ALT_M = 160.0  # ellipsoidal height of the field's ground datum
SEGMENT_NAMES = {SEG_APPROACH: "approach", SEG_ROW: "row", SEG_TURN: "uturn", SEG_EXIT: "exit"}


def rotate(yaw: np.ndarray, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
    """A body-frame offset (x, y) turned by `yaw` into the frame yaw is measured in."""
    return np.cos(yaw) * x - np.sin(yaw) * y, np.sin(yaw) * x + np.cos(yaw) * y


def truth_row(
    vineyard: Vineyard,
    pose: dict[str, np.ndarray],
    scan: Scan,
    *,
    index: int,
    stamp_ns: int,
    origin: np.ndarray,
    lidar_lever: tuple[float, float, float],
    rows_by_index: dict[int, str],
    active: list[Condition],
    gnss_quality: str,
) -> dict[str, object]:
    """truth.parquet's line for one cloud: the true pose of base_link and of the sensor."""
    field_yaw = float(pose["yaw"][0])
    gx, gy = rotate(pose["grid_yaw"], lidar_lever[0], lidar_lever[1])
    segment = int(pose["segment"][0])
    row_index = int(pose["row_index"][0])
    returned = np.isfinite(scan.ranges)
    return {
        "cloud_index": index,
        "stamp_ns": stamp_ns,
        "x": float(pose["x"][0]),
        "y": float(pose["y"][0]),
        "z": BASE_ALT_M + float(pose["ground"][0]) + float(pose["plane"][0]),
        "yaw": float(pose["grid_yaw"][0]),
        "sensor_x": float(pose["x"][0] + gx[0]),
        "sensor_y": float(pose["y"][0] + gy[0]),
        "sensor_z": BASE_ALT_M + float(origin[2]) + float(pose["plane"][0]),
        "in_row": bool(pose["in_row"][0]),
        "segment": SEGMENT_NAMES[segment],
        "row_id": rows_by_index.get(row_index, ""),
        "u": float(pose["u"][0]),
        "v": float(pose["v"][0]),
        "returns": int(returned.sum()),
        "obstacle_returns": int((returned & (scan.kind == KIND_OBSTACLE)).sum()),
        "obstacle_rays": scan.obstacle_rays,
        "fault": ",".join(c.kind for c in active if c.category == "fault"),
        "obstacle": ",".join(c.kind for c in active if c.category == "obstacle"),
        "condition": ",".join(str(c.index) for c in active),
        "gnss_quality": gnss_quality,
        **row_deviation(vineyard, pose["u"][0], pose["v"][0], field_yaw),
    }


def row_deviation(vineyard: Vineyard, u: float, v: float, yaw: float) -> dict[str, object]:
    """The true deviation of base_link from the nearest worked row as planted (bend included).

    The row's direction is taken the way the robot faces; lateral is positive to its left.
    """
    lines = np.array([float(vineyard.row_v(r.v, u)) for r in vineyard.worked_rows])
    k = int(np.argmin(np.abs(v - lines)))
    beta = float(np.arctan(vineyard.bend.slope(u)))
    facing = np.cos(yaw - beta) >= 0
    sign = 1.0 if facing else -1.0
    return {
        "track_row": vineyard.worked_rows[k].row_id,
        "lateral_m": sign * (v - lines[k]) * np.cos(beta),
        "heading_dev_rad": float(np.angle(np.exp(1j * (yaw - beta - (0 if facing else np.pi))))),
    }
