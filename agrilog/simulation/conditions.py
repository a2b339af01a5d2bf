"""Sensor faults and obstacles in the row: what they are, and where and when a run meets them.

Each condition is an interval of run time inside an in-row pass (the robot between the row's
end points), so that it can be measured against the confidence the model gives the LiDAR:
- faults: `occlusion` (a leaf or mud on the window: a sector returns nothing), `dust` (dust or
  spray: spurious returns close to the sensor), `rain` (sparse drop-outs and a few drop
  returns), `dropout` (the sensor returns nothing at all), `tilt` (a bump knocked the sensor:
  it looks a few degrees off its calibrated mount);
- obstacles: a `person`, a harvest `bin`, a parked `vehicle`, standing in the robot's way. An
  obstacle appears at the interval's start 5.5-8 m ahead of the sensor (where a 16-beam sensor
  on a straddle robot sees the ground) and is cleared at its end, at least a metre before the
  robot reaches it (the simulated robot does not stop).

Placement draws from its own seeded stream: a run with and without conditions has the same
scene, drive and sensor noise outside the intervals.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from agrilog.errors import ConfigError
from agrilog.simulation.scene import Vineyard
from agrilog.simulation.trajectory import SEG_ROW, Trajectory

FAULT_KINDS: tuple[str, ...] = ("occlusion", "dust", "rain", "dropout", "tilt")
OBSTACLE_KINDS: tuple[str, ...] = ("person", "bin", "vehicle")
CONDITION_ROWS: tuple[str, ...] = ("test", "all")
MARGIN_S = 1.0  # kept clear at each end of a pass
MIN_SLOT_S = 1.5  # the shortest share of a pass one condition may get
APPEAR_M = (5.5, 8.0)  # sensor to obstacle when it appears


@dataclass(frozen=True)
class Obstacle:
    """An obstacle's solid: a vertical cylinder (radius > 0) or a box, in the field frame."""

    u: float
    v: float
    half_u: float
    half_v: float
    height: float
    radius: float = 0.0


@dataclass(frozen=True)
class Condition:
    """One fault or obstacle interval, with what it does (`params`) and, for obstacles, where."""

    index: int
    category: str  # "fault" or "obstacle"
    kind: str
    start_s: float
    end_s: float
    row_id: str
    role: str
    params: dict[str, float] = field(default_factory=dict)
    obstacle: Obstacle | None = None

    def active(self, t: float) -> bool:
        """Whether the condition holds at run time t (seconds)."""
        return self.start_s <= t <= self.end_s

    def describe(self, ns) -> dict[str, object]:
        """simulation.json's entry (schemas/simulation.schema.json); `ns` maps run s to stamps."""
        out: dict[str, object] = {
            "index": self.index,
            "category": self.category,
            "kind": self.kind,
            "start_ns": int(ns(self.start_s)),
            "end_ns": int(ns(self.end_s)),
            "duration_s": round(self.end_s - self.start_s, 3),
            "row_id": self.row_id,
            "role": self.role,
            "params": {k: round(float(v), 4) for k, v in self.params.items()},
        }
        if self.obstacle is not None:
            o = self.obstacle
            out["obstacle"] = {
                "u": round(o.u, 3),
                "v": round(o.v, 3),
                "half_u": o.half_u,
                "half_v": o.half_v,
                "height": o.height,
                "radius": o.radius,
            }
        return out


def parse_kinds(text: str | None, known: tuple[str, ...], option: str) -> tuple[str, ...]:
    """`a,b` or `all` into kinds, refusing unknown ones in one line."""
    if not text:
        return ()
    names = [t.strip() for t in text.split(",") if t.strip()]
    if names == ["all"]:
        return known
    for name in names:
        if name not in known:
            raise ConfigError(f"{option} {name!r}: expected all or any of {', '.join(known)}")
    return tuple(names)


def in_row_passes(trajectory: Trajectory) -> list[tuple[int, float, float]]:
    """(row index, start s, end s) of every stretch the robot drives a row between its ends."""
    inside = trajectory.in_row & (trajectory.segment == SEG_ROW)
    passes = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        passes.append(
            (int(trajectory.row_index[a]), float(trajectory.t[a]), float(trajectory.t[b - 1]))
        )
    return passes


def _fault_params(rng: np.random.Generator, kind: str) -> dict[str, float]:
    if kind == "occlusion":
        return {"centre_deg": rng.uniform(-50, 50), "width_deg": rng.uniform(50, 110)}
    if kind == "dust":
        return {"fraction": rng.uniform(0.15, 0.4), "mean_range_m": rng.uniform(0.4, 1.0)}
    if kind == "rain":
        return {"drop_fraction": rng.uniform(0.1, 0.25), "drop_returns": rng.uniform(0.001, 0.004)}
    if kind == "tilt":
        angle, towards = rng.uniform(4.0, 10.0), rng.uniform(-np.pi, np.pi)
        return {"roll_deg": angle * np.sin(towards), "pitch_deg": angle * np.cos(towards)}
    return {}


def _obstacle(
    rng: np.random.Generator,
    kind: str,
    *,
    vineyard: Vineyard,
    trajectory: Trajectory,
    row_index: int,
    start_s: float,
    lidar_x: float,
) -> Obstacle:
    pose = trajectory.at(np.array([start_s]))
    u, yaw = float(pose["u"][0]), float(pose["yaw"][0])
    ahead = 1.0 if np.cos(yaw) >= 0 else -1.0
    row = vineyard.worked_rows[row_index]
    if kind == "person":
        half_u = half_v = radius = 0.22
        height = 1.75
    elif kind == "bin":
        half_u, half_v, radius, height = 0.6, 0.5, 0.0, 0.75
    else:
        half_u, half_v, radius, height = 1.6, 0.75, 0.0, 1.7
    centre_u = u + ahead * (lidar_x + rng.uniform(*APPEAR_M) + half_u)
    line = float(vineyard.row_v(row.v, np.array(centre_u)))
    if vineyard.kind == "narrow":
        # A straddle robot's wheels run in the inter-rows: that is where a person or a bin
        # stands in its way; a parked straddle tractor sits over the same vine row.
        if kind == "vehicle":
            half_v, height, v = 0.45 * vineyard.spacing, 2.3, line
        else:
            half_v = min(half_v, 0.5 * vineyard.spacing - 0.25) if radius == 0 else half_v
            v = line + rng.choice([-0.5, 0.5]) * vineyard.spacing
    else:
        v = line + rng.normal(0.0, 0.1)
    return Obstacle(centre_u, v, half_u, max(half_v, 0.15), height, radius)


def place_conditions(
    rng: np.random.Generator,
    vineyard: Vineyard,
    trajectory: Trajectory,
    *,
    faults: tuple[str, ...],
    obstacles: tuple[str, ...],
    rows: str,
    lidar_x: float,
    duration: float,
) -> list[Condition]:
    """Every condition once in each in-row pass of the chosen rows (`test` or `all`)."""
    kinds = [("fault", k) for k in faults] + [("obstacle", k) for k in obstacles]
    if not kinds:
        return []
    roles = {k: r.role for k, r in enumerate(vineyard.worked_rows)}
    passes = [p for p in in_row_passes(trajectory) if p[2] <= duration]
    chosen = [p for p in passes if rows == "all" or roles[p[0]] == "test"]
    if not chosen:
        raise ConfigError(
            "--faults/--obstacles: the run has no complete in-row pass of a "
            + ("row" if rows == "all" else "test row")
            + " to place them in (more --rows, or --condition-rows all)"
        )
    out: list[Condition] = []
    for row_index, t0, t1 in chosen:
        row = vineyard.worked_rows[row_index]
        window = (t0 + MARGIN_S, t1 - MARGIN_S)
        slot = (window[1] - window[0]) / len(kinds)
        if slot < MIN_SLOT_S:
            raise ConfigError(
                f"--faults/--obstacles: {len(kinds)} conditions do not fit in the "
                f"{t1 - t0:.0f} s in-row pass of row {row.row_id} (longer --row-length)"
            )
        order = rng.permutation(len(kinds))
        for place, k in enumerate(order):
            category, kind = kinds[k]
            length = min(rng.uniform(2.5, 4.5), slot - 0.5)
            start = window[0] + place * slot + rng.uniform(0.0, slot - length)
            end = start + length
            out.append(
                Condition(
                    index=len(out),
                    category=category,
                    kind=kind,
                    start_s=float(start),
                    end_s=float(end),
                    row_id=row.row_id,
                    role=row.role,
                    params=_fault_params(rng, kind) if category == "fault" else {},
                    obstacle=(
                        _obstacle(
                            rng,
                            kind,
                            vineyard=vineyard,
                            trajectory=trajectory,
                            row_index=row_index,
                            start_s=start,
                            lidar_x=lidar_x,
                        )
                        if category == "obstacle"
                        else None
                    ),
                )
            )
    ordered = sorted(out, key=lambda c: c.start_s)
    return [replace(c, index=k) for k, c in enumerate(ordered)]
