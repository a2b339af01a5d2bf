"""How much of the robot's own lane ahead is blocked: the obstacle statistic of `runs.health`.

A person, a harvest bin or a parked vehicle in the row is not a sensor fault, and the Hough
image of the canopy hardly changes around it. What it changes is the lane the robot is about
to drive through. `health_lane_blocked_m` measures that lane's width, in metres, that holds
something standing above the ground within `LANE_AHEAD_M` ahead of the sensor, in one
compiled pass over the points once the health pass has fitted the ground:

- The corridor is the robot's swept lane: centred on the path the robot's base_link drove next
  (in the cloud's axes, after the mount's rotation), `LANE_HALF_WIDTH_M` either side, cut into
  `LANE_STRIP_M` strips across. The default half-width, 0.8 m, is half a 1.6 m wide robot: a
  straddle robot whose wheels run in the inter-rows either side of the vine row it straddles
  (1.0-1.5 m rows), and more than an inter-row robot sweeps. It is a property of the robot,
  not of a field: a different robot passes its own (`agrilog ingest --lane-half-width`).
- The path is known because the log is: ingest holds each cloud's lane until the poses of the
  next `LANE_AHEAD_M[1]` metres of driving have come (`lane_path`), so the lane bends with a
  bent row, and a robot a few centimetres off the row's centre, or heading a degree off it,
  does not sweep a straight lane into the canopy 8 m on. Where the path is not known (a cloud
  without a pose, the log's last metres, a robot that turned or reversed, or one that stood
  longer than `LANE_WAIT_FRAMES`), the lane goes on straight from the last point known. The
  path may wander `LANE_PATH_MARGIN_M` either side of the sensor's heading; beyond it, it goes
  straight on from there.
- Height is taken above the ground plane the health pass already fits (its lowest cells), so
  slopes and cross slopes, and a sensor that looks down on its mount, do not read as walls.
  A return counts from `LANE_LOW_M` above that plane (grass, weeds and clods below it) up to
  `LANE_HEADROOM_M` above the sensor's own height over it (what is higher passes over a robot
  that carries its sensor on top: branches, wires, an orchard's arch).
- A strip is blocked when a return stands in it and at least `LANE_MIN_RETURNS` stand in it and
  its two neighbours together, so one stray return (a raindrop, a midge) does not block it. A
  sparse sensor puts about one return per 0.1 m strip on a low obstacle 6-8 m ahead (an OS0-32's
  one beam across a 0.75 m bin's top quarter: 11-13 returns over its ten strips), which a count
  per strip alone would read as free.
- Forward, the corridor starts `LANE_AHEAD_M[0]` ahead of the sensor (the robot's own bonnet
  and the sensor's blind range) and stops at `LANE_AHEAD_M[1]` = 8 m: the paper's in-row zone
  stops 5 m inside the row ends, and a headland wide enough to turn in keeps its first 3 m past
  the row end free, so a clean in-row frame never sees the headland's clutter in its lane.

What must not trigger it, and why it does not:
- The canopy of the row a straddle robot straddles, its posts, and the neighbouring rows'
  canopy leaning into the lane are there in every normal frame. Each frame therefore also
  records which strips are blocked (`health_lane_strips`, a bit mask, bit 0 on the right). The
  detector (`agrilog.model.health`) learns from the training run's normal frames which strips
  the row itself keeps blocked and reads, beside the plain width, the width blocked outside
  them (`health_lane_unusual_m`): 0 m in a clean row whatever the robot and the field, the
  obstacle's own width when one stands in the free part of the lane. No spacing, canopy or
  robot kind is written into either number.
- Row ends seen ahead make the lane freer, never more blocked; the 8 m reach keeps the
  headland's clutter out of in-row frames (above).
- Slopes, cross slopes, a sensor pitched on its mount, uneven ground and weeds: height is
  taken above the fitted plane, and from 0.5 m up.
- Other sensors and clouds: it counts points, not beams or columns, so organised and
  unorganised clouds and every beam layout give a width in metres; a sparse sensor blocks fewer
  strips of a far obstacle, and the detector compares each sensor with its own training run.

What it cannot see: an obstacle lower than the sensor's lowest beam reaches at its distance (a
bin close in front of a tall straddle robot) or hidden behind the canopy from where the sensor
sits (a low bin beside the vine row, seen from above the row's centre), and an obstacle
beyond 8 m. The plane is fitted to the lowest 1 m cells within 2-12 m; a hollow or a ridge
under the lane deeper than about 0.5 m would read as blocked.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from agrilog.errors import ConfigError

LANE_HALF_WIDTH_M = 0.8
LANE_AHEAD_M = (1.0, 8.0)
LANE_STRIP_M = 0.1
LANE_LOW_M = 0.5
LANE_HEADROOM_M = 0.3
LANE_MIN_RETURNS = 2
LANE_PATH_MARGIN_M = 1.0  # how far sideways the driven path may take the lane within its reach
LANE_WAIT_FRAMES = 600  # clouds a lane waits for its path at most (a minute at 10 Hz)
LANE_TURNED_BACK_M = 0.5  # a path that comes this far back towards the sensor stops there
PATH_STEP_M = 0.05  # the centre line is read between its values this far apart
LANE_SUPPORT_STRIPS = 3  # the strips LANE_MIN_RETURNS are counted over: a strip and its neighbours
MAX_STRIPS = 52  # the bits a float64 holds exactly, for frames.parquet's mask column


def lane_manifest(half_width_m: float = LANE_HALF_WIDTH_M) -> dict[str, Any]:
    """What run.json records of the lane statistic's corridor (schemas/run.schema.json)."""
    return {
        "half_width_m": half_width_m,
        "ahead_m": list(LANE_AHEAD_M),
        "strip_m": LANE_STRIP_M,
        "low_m": LANE_LOW_M,
        "headroom_m": LANE_HEADROOM_M,
        "min_returns": LANE_MIN_RETURNS,
        "min_returns_over_strips": LANE_SUPPORT_STRIPS,
        "follows": "driven path",
        "path_margin_m": LANE_PATH_MARGIN_M,
    }


STRAIGHT = (np.zeros(1), np.zeros(1))  # a path straight on along the sensor's heading
NO_LANE = {"health_lane_blocked_m": float("nan"), "health_lane_strips": float("nan")}


def lane_statistics(
    xyz: np.ndarray,
    plane: tuple[float, ...] | None,
    half_width_m: float = LANE_HALF_WIDTH_M,
    path: tuple[np.ndarray, np.ndarray] = STRAIGHT,
) -> dict[str, float]:
    """The lane's blocked width (m) and which strips are blocked (a bit mask, bit 0 rightmost).

    `xyz` is (N, 3) float32 in base_link axes with the sensor at the origin; `plane` the
    ground's (a, b, c) of z = a x + b y + c in the same axes, or None (NaN: no evidence);
    `path` the lane's centre line as (forward x, sideways y) points, x increasing (`lane_path`).
    """
    if plane is None or not all(np.isfinite(v) for v in plane):
        return dict(NO_LANE)
    a, b, c = (float(v) for v in plane)
    n = lane_strip_count(half_width_m)
    # Scalars only: numba types a tuple argument in Python on every call.
    blocked, mask = _blocked_tally(
        xyz, a, b, c,
        float(LANE_AHEAD_M[0]), float(LANE_AHEAD_M[1]),
        n * LANE_STRIP_M / 2, n,  # whole strips of LANE_STRIP_M, centred on the path
        float(LANE_LOW_M), -c + LANE_HEADROOM_M,
        np.asarray(path[0], np.float64), np.asarray(path[1], np.float64),
    )  # fmt: skip
    return {
        "health_lane_blocked_m": float(blocked * LANE_STRIP_M),
        "health_lane_strips": float(mask),  # exact: at most MAX_STRIPS bits
    }


@numba.njit(cache=True, nogil=True)
def blocked_strips(counts: np.ndarray) -> np.ndarray:
    """Strips holding a return with at least LANE_MIN_RETURNS in them and their neighbours."""
    beside = counts.copy()  # LANE_SUPPORT_STRIPS: the strip and one neighbour either side
    beside[1:] += counts[:-1]
    beside[:-1] += counts[1:]
    return (counts >= 1) & (beside >= LANE_MIN_RETURNS)


def lane_strip_count(half_width_m: float) -> int:
    """Whole strips across a lane of that half-width, refused where a mask cannot hold them."""
    n = max(1, round(2 * half_width_m / LANE_STRIP_M))
    if not (half_width_m > 0 and n <= MAX_STRIPS):
        raise ConfigError(
            f"lane half-width {half_width_m} m: expected more than 0 and at most "
            f"{MAX_STRIPS * LANE_STRIP_M / 2:g} m"
        )
    return n


@numba.njit(cache=True, nogil=True)
def _blocked_tally(xyz, a, b, c, x0, x1, half, n, low, top, path_x, path_y):
    """(blocked strips, their bit mask): the returns standing in each strip, in one pass."""
    counts = np.zeros(n, np.int32)
    width = 2.0 * half / n  # the strip of a point: bit 0 on the right (y < 0), as base_link
    # The centre line every PATH_STEP_M forward, read linearly between (np.interp per point
    # would search the path for each return).
    steps = int(np.ceil((x1 - x0) / PATH_STEP_M)) + 1
    centre = np.interp(x0 + PATH_STEP_M * np.arange(steps + 1), path_x, path_y)
    for i in range(xyz.shape[0]):
        x = xyz[i, 0]
        if x < x0 or x >= x1:
            continue
        at = (x - x0) / PATH_STEP_M
        k = min(int(at), steps - 1)
        y = xyz[i, 1] - (centre[k] + (at - k) * (centre[k + 1] - centre[k]))  # across the lane
        if y <= -half or y >= half:
            continue
        h = xyz[i, 2] - (a * x + xyz[i, 1] * b + c)
        if low <= h <= top:
            counts[min(int((y + half) / width), n - 1)] += 1
    blocked = blocked_strips(counts)
    mask = 0
    for k in range(n):
        if blocked[k]:
            mask |= 1 << k
    return int(blocked.sum()), mask


def lane_path(
    forward: np.ndarray, sideways: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray], bool]:
    """The lane's centre line from the driven path, and whether it is known to the lane's end.

    `forward`, `sideways` are base_link's next positions in the cloud's axes, sensor at the
    origin, the robot's own position first. The line keeps the points that go further forward
    than every one before (a robot that stands still adds none) up to where the path comes
    `LANE_TURNED_BACK_M` back or leaves `LANE_PATH_MARGIN_M` sideways; past its last point the
    lane goes straight on. Known: it reaches `LANE_AHEAD_M[1]`, or it stopped where it did.
    """
    ahead = np.maximum.accumulate(forward)
    gone = (forward < ahead - LANE_TURNED_BACK_M) | (np.abs(sideways) > LANE_PATH_MARGIN_M)
    stop = int(np.argmax(gone)) if gone.any() else forward.size
    forward, sideways, ahead = forward[:stop], sideways[:stop], ahead[:stop]
    if forward.size == 0:
        return STRAIGHT, True
    new = np.concatenate([[True], forward[1:] > ahead[:-1]])
    line = (forward[new].astype(np.float64), sideways[new].astype(np.float64))
    return line, stop < gone.size or ahead[-1] >= LANE_AHEAD_M[1]
