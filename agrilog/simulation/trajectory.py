"""The robot's drive: rows in serpentine order, U-turns in the headlands, with small noise.

The path is built in the field frame as a dense polyline, then walked in time with a speed
profile (about 1 m/s in the rows, slower in the turns); smooth lateral and heading noise is laid
over it. `Trajectory.at` gives the true base_link pose at any time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrilog.simulation.scene import Vineyard

ROW_SPEED = 1.0  # m/s
TURN_SPEED = 0.7
STEP = 0.02  # m between path samples
OUT_OF_ROW = 1.5  # straight run into the headland before turning, m
TURN_RADIUS = 2.0  # tightest turn of the robot, m
APPROACH = 8.0  # straight approach before the first row and exit after the last, m

# Segment codes of the dense path.
SEG_APPROACH, SEG_ROW, SEG_TURN, SEG_EXIT = 0, 1, 2, 3


@dataclass(frozen=True)
class Trajectory:
    """The robot's true base_link motion, sampled densely in time (field frame)."""

    t: np.ndarray  # seconds from the start of the run
    u: np.ndarray
    v: np.ndarray
    yaw: np.ndarray  # field-frame yaw of base_link, unwrapped
    segment: np.ndarray  # SEG_* code
    row_index: np.ndarray  # worked row driven (ROW), or left (TURN), -1 otherwise
    in_row: np.ndarray  # base centre between the end points of a worked row

    @property
    def duration(self) -> float:
        """Length of the run in seconds."""
        return float(self.t[-1])

    def at(self, times: np.ndarray) -> dict[str, np.ndarray]:
        """Interpolate the pose at `times` (seconds); discrete fields take the nearest sample."""
        times = np.asarray(times, float)
        nearest = np.clip(np.searchsorted(self.t, times), 0, self.t.size - 1)
        return {
            "u": np.interp(times, self.t, self.u),
            "v": np.interp(times, self.t, self.v),
            "yaw": np.interp(times, self.t, self.yaw),
            "segment": self.segment[nearest],
            "row_index": self.row_index[nearest],
            "in_row": self.in_row[nearest],
        }


def _line(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    n = max(int(np.ceil(np.linalg.norm(p1 - p0) / STEP)), 1)
    s = np.linspace(0.0, 1.0, n, endpoint=False)
    return p0 + s[:, None] * (p1 - p0)


def _arc(center: np.ndarray, radius: float, a0: float, a1: float) -> np.ndarray:
    n = max(int(np.ceil(abs(a1 - a0) * radius / STEP)), 2)
    a = np.linspace(a0, a1, n, endpoint=False)
    return center + radius * np.column_stack([np.cos(a), np.sin(a)])


def _u_turn(p0: np.ndarray, p1: np.ndarray, direction: float) -> np.ndarray:
    """A U-turn of minimum radius TURN_RADIUS from p0 (heading `direction` along u) to p1.

    Rows closer than two radii get a bulb (omega) turn: swing away from the next row, round a
    circle in the headland, and swing back in; wider rows get a plain semicircle.
    """
    r = TURN_RADIUS
    side = 1.0 if p1[1] >= p0[1] else -1.0
    w = abs(p1[1] - p0[1])
    reach = direction * (p1[0] - p0[0])  # how much further out the entry point lies
    lead = max(reach, 0.0)
    if w >= 2 * r:
        local = _arc(np.array([lead, w / 2]), w / 2, -np.pi / 2, np.pi / 2)
    else:
        a = np.sqrt(4 * r * r - (w / 2 + r) ** 2)
        c1, c, c2 = np.array([lead, -r]), np.array([lead + a, w / 2]), np.array([lead, w + r])
        t1 = np.arctan2(c[1] - c1[1], c[0] - c1[0])
        big0 = np.arctan2(c1[1] - c[1], c1[0] - c[0])
        big1 = np.arctan2(c2[1] - c[1], c2[0] - c[0])
        t2 = np.arctan2(c[1] - c2[1], c[0] - c2[0])
        local = np.concatenate(
            [
                _arc(c1, r, np.pi / 2, t1),
                _arc(c, r, big0, big1 + (2 * np.pi if big1 < big0 else 0.0)),
                _arc(c2, r, t2, -np.pi / 2),
            ]
        )
    start = _line(np.zeros(2), np.array([lead, 0.0])) if lead > 0 else np.zeros((0, 2))
    back = lead - reach  # straight run from the turn's end to the entry point
    end = _line(np.array([lead, w]), np.array([lead - back, w])) if back > 0 else np.zeros((0, 2))
    local = np.concatenate([start, local, end])
    return np.column_stack([p0[0] + direction * local[:, 0], p0[1] + side * local[:, 1]])


def _smooth_noise(
    rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float
) -> np.ndarray:
    """First-order Gauss-Markov noise with standard deviation `sigma` and time constant `tau`."""
    a = np.exp(-dt / tau)
    drive = rng.normal(0.0, sigma * np.sqrt(1 - a * a), n)
    out = np.empty(n)
    out[0] = rng.normal(0.0, sigma)
    for i in range(1, n):
        out[i] = a * out[i - 1] + drive[i]
    return out


def plan_trajectory(
    vineyard: Vineyard,
    rng: np.random.Generator,
    *,
    lateral_sigma: float = 0.03,
    heading_sigma_deg: float = 0.5,
    rate_hz: float = 100.0,
) -> Trajectory:
    """Drive every worked row in serpentine order, starting in the near headland."""
    pieces: list[np.ndarray] = []
    codes: list[np.ndarray] = []
    rows_of: list[np.ndarray] = []
    rows = vineyard.worked_rows

    def add(points: np.ndarray, code: int, row: int) -> None:
        pieces.append(points)
        codes.append(np.full(len(points), code))
        rows_of.append(np.full(len(points), row))

    first = rows[0]
    add(
        _line(np.array([first.u_start - APPROACH, first.v]), np.array([first.u_start, first.v])),
        SEG_APPROACH,
        -1,
    )
    for k, row in enumerate(rows):
        forward = k % 2 == 0
        direction = 1.0 if forward else -1.0
        u_in, u_out = (row.u_start, row.u_end) if forward else (row.u_end, row.u_start)
        add(_line(np.array([u_in, row.v]), np.array([u_out, row.v])), SEG_ROW, k)
        exit_point = np.array([u_out + direction * OUT_OF_ROW, row.v])
        add(_line(np.array([u_out, row.v]), exit_point), SEG_TURN, k)
        if k + 1 < len(rows):
            nxt = rows[k + 1]
            u_next = nxt.u_end if forward else nxt.u_start
            entry = np.array([u_next + direction * OUT_OF_ROW, nxt.v])
            add(_u_turn(exit_point, entry, direction), SEG_TURN, k)
            add(_line(entry, np.array([u_next, nxt.v])), SEG_TURN, k)
        else:
            add(_line(exit_point, exit_point + np.array([direction * APPROACH, 0.0])), SEG_EXIT, -1)
    path = np.concatenate(pieces)
    path[:, 1] += vineyard.bend.offset(path[:, 0])  # rows that bend are followed as they bend
    segment = np.concatenate(codes)
    row_index = np.concatenate(rows_of)

    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    heading = np.unwrap(np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0])))

    # Walk the path in time with a speed that varies slowly and drops in the turns.
    speed_at = np.where(segment == SEG_ROW, ROW_SPEED, TURN_SPEED)
    speed_at = np.convolve(speed_at, np.ones(101) / 101, mode="same")  # ease in/out over 2 m
    dt = 1.0 / rate_hz
    wobble = 1.0 + _smooth_noise(rng, int(arc[-1] / (TURN_SPEED * dt)) + 10, dt, 0.04, 5.0)
    s_of_t = [0.0]
    i = 0
    while s_of_t[-1] < arc[-1]:
        idx = min(np.searchsorted(arc, s_of_t[-1]), arc.size - 1)
        s_of_t.append(s_of_t[-1] + speed_at[idx] * wobble[min(i, wobble.size - 1)] * dt)
        i += 1
    s = np.minimum(np.asarray(s_of_t), arc[-1])
    t = np.arange(s.size) * dt
    idx = np.clip(np.searchsorted(arc, s), 0, arc.size - 1)

    u = np.interp(s, arc, path[:, 0])
    v = np.interp(s, arc, path[:, 1])
    yaw = np.interp(s, arc, heading)
    lateral = _smooth_noise(rng, s.size, dt, lateral_sigma, 3.0)
    u = u - np.sin(yaw) * lateral
    v = v + np.cos(yaw) * lateral
    yaw = yaw + _smooth_noise(rng, s.size, dt, np.radians(heading_sigma_deg), 1.5)

    seg_t = segment[idx]
    row_t = row_index[idx]
    in_row = np.zeros(s.size, bool)
    for k, row in enumerate(rows):
        in_row |= (row_t == k) & (seg_t == SEG_ROW) & (u >= row.u_start) & (u <= row.u_end)
    return Trajectory(t=t, u=u, v=v, yaw=yaw, segment=seg_t, row_index=row_t, in_row=in_row)
