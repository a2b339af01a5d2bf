"""A spinning LiDAR (beam layout from `profiles.py`), ray cast against the simulated vineyard.

Every ray of a revolution is cast against the ground with grass, porous canopy slabs
(Beer-Lambert: a ray's depth of penetration is drawn from an exponential law, so rows hide what
lies behind them but not completely), trunks and posts at the row planes, and the headland
clutter. `cast` makes the random draws; the geometry runs in the compiled kernels of
`raycast.py`. The result is an organized beams x columns image of ranges with NaN where nothing
returned.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from agrilog.simulation.raycast import (  # noqa: F401  (the kind codes are lidar's vocabulary)
    KIND_BOX,
    KIND_CANOPY,
    KIND_FENCE,
    KIND_GRASS,
    KIND_GROUND,
    KIND_NONE,
    KIND_OBSTACLE,
    KIND_POST,
    KIND_SPURIOUS,
    KIND_TREE,
    KIND_TRUNK,
    OBSTACLE_BOX,
    OBSTACLE_CYLINDER,
    POST_RADIUS,
    TRUNK_RADIUS,
    nearest_hits,
    obstacle_rays,
    row_intervals,
    turned,
)
from agrilog.simulation.scene import Vineyard

if TYPE_CHECKING:
    from agrilog.simulation.conditions import Obstacle

# OS1-16 (gen 1) beam elevations, top to bottom, ~2.1 degree steps (ouster-sdk test metadata).
OS1_16_ELEVATIONS_DEG = np.linspace(14.8, -16.86, 16)
MIN_RANGE = 0.8
MAX_RANGE = 100.0
RANGE_SIGMA = 0.025
GRASS_DENSITY = 4.0  # 1/m
CROWN_DENSITY = 1.5

REFLECTIVITY = np.array([0, 22, 35, 60, 45, 140, 90, 50, 80, 60, 8], float)


@dataclass(frozen=True)
class LidarModel:
    """Beam layout, range limits and noise of the spinning sensor (OS1-16 by default)."""

    columns: int = 1024
    elevations_deg: tuple[float, ...] = tuple(OS1_16_ELEVATIONS_DEG)
    max_range: float = MAX_RANGE
    min_range: float = MIN_RANGE
    range_sigma: float = RANGE_SIGMA

    @property
    def beams(self) -> int:
        """Number of beams (rows of the organized cloud)."""
        return len(self.elevations_deg)

    def directions(self) -> np.ndarray:
        """Unit ray directions in the sensor frame, shape (beams, columns, 3).

        Column 0 looks backwards and the sweep turns clockwise seen from above, as an Ouster
        does, so that the forward view sits in the middle of the image.
        """
        el = np.radians(np.asarray(self.elevations_deg))[:, None]
        az = np.pi - 2 * np.pi * np.arange(self.columns) / self.columns
        az = az[None, :]
        return np.stack(
            np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)),
            axis=-1,
        )


@dataclass(frozen=True)
class Scan:
    """One revolution: ranges and what each ray hit."""

    ranges: np.ndarray  # (beams, columns) metres, NaN for no return
    kind: np.ndarray  # (beams, columns) KIND_* codes
    directions: np.ndarray  # (beams, columns, 3) in the sensor frame
    obstacle_rays: int = 0  # rays that would return from an obstacle were nothing in the way


@lru_cache(maxsize=8)
def _slope_turn(ku: float, kv: float) -> np.ndarray:
    """The robot's tilt on the plane of tangents (ku, kv), as a matrix (built once per slope)."""
    from scipy.spatial.transform import Rotation

    normal = np.array([-ku, -kv, 1.0]) / np.sqrt(ku * ku + kv * kv + 1.0)
    axis = np.cross([0.0, 0.0, 1.0], normal)
    turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.arccos(normal[2]))
    return turn.as_matrix()


def _on_slope(d: np.ndarray, slope: tuple[float, float]) -> np.ndarray:
    """Rays of a robot standing on the sloping plane, in the frame sheared by that plane.

    The robot tilts with the ground (its z along the plane's normal); in the sheared frame the
    plane is flat and everything on it stands as on level ground, while a ray's parameter is
    still its true range.
    """
    ku, kv = slope
    tilted = d @ _slope_turn(ku, kv).T
    tilted[:, 2] -= ku * tilted[:, 0] + kv * tilted[:, 1]
    return tilted


@dataclass(frozen=True)
class PackedScene:
    """The vineyard as flat arrays for the kernels (built once per vineyard)."""

    waves: np.ndarray  # (k, 4) amplitude, ku, kv, phase
    grass_cells: np.ndarray  # (nu, nv)
    grass_origin: np.ndarray  # (2,)
    rows: np.ndarray  # (R, 6) v, u_start, u_end, canopy_low, canopy_high, half thickness
    vines: np.ndarray  # all rows' trunk positions, row k at vine_at[k]:vine_at[k + 1]
    vine_at: np.ndarray
    posts: np.ndarray
    post_at: np.ndarray
    gap_starts: np.ndarray
    gap_ends: np.ndarray
    gap_at: np.ndarray
    bend: np.ndarray  # (4,) u0, length, a1, a2
    bent: bool
    reach: float  # the bend's largest possible excursion, |a1| + |a2|
    boxes: np.ndarray  # (B, 7) u, v, half_u, half_v, height, cos(-yaw), sin(-yaw)
    trees: np.ndarray  # (T, 5) u, v, trunk radius^2, crown z, crown radius^2
    fences: np.ndarray  # (F, 6) v, u_start, u_end, height, opacity, unused

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays in the order `nearest_hits` unpacks them."""
        return (
            self.waves,
            self.grass_cells,
            self.grass_origin,
            self.rows,
            self.vines,
            self.vine_at,
            self.posts,
            self.post_at,
            self.gap_starts,
            self.gap_ends,
            self.gap_at,
            self.bend,
            self.boxes,
            self.trees,
            self.fences,
        )


def _concat(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    at = np.zeros(len(parts) + 1, np.int64)
    at[1:] = np.cumsum([p.size for p in parts])
    flat = np.concatenate(parts) if parts else np.zeros(0)
    return np.ascontiguousarray(flat, float), at


_PACKED: list[tuple[Vineyard, PackedScene]] = []


def packed(vineyard: Vineyard) -> PackedScene:
    """The kernels' arrays for `vineyard` (the last one packed is kept)."""
    if _PACKED and _PACKED[0][0] is vineyard:
        return _PACKED[0][1]
    rows = vineyard.vine_rows
    gaps = [r.gaps.reshape(-1, 2) for r in rows]
    gap_starts, gap_at = _concat([g[:, 0] for g in gaps])
    vines, vine_at = _concat([np.asarray(r.vines_u, float) for r in rows])
    posts, post_at = _concat([np.asarray(r.posts_u, float) for r in rows])
    b = vineyard.bend
    scene = PackedScene(
        waves=np.ascontiguousarray(vineyard.ground_waves, float).reshape(-1, 4),
        grass_cells=np.ascontiguousarray(vineyard.grass_cells, float),
        grass_origin=np.array(vineyard.grass_origin, float),
        rows=np.array(
            [[r.v, r.u_start, r.u_end, r.canopy_low, r.canopy_high, r.thickness / 2] for r in rows],
            float,
        ).reshape(-1, 6),
        vines=vines,
        vine_at=vine_at,
        posts=posts,
        post_at=post_at,
        gap_starts=gap_starts,
        gap_ends=_concat([g[:, 1] for g in gaps])[0],
        gap_at=gap_at,
        bend=np.array([b.u0, b.length, b.a1, b.a2], float),
        bent=not b.straight,
        reach=abs(b.a1) + abs(b.a2),
        boxes=np.array(
            [
                [
                    x.u,
                    x.v,
                    x.half_u,
                    x.half_v,
                    x.height,
                    np.cos(-x.yaw),
                    np.sin(-x.yaw),
                ]
                for x in vineyard.boxes
            ],
            float,
        ).reshape(-1, 7),
        trees=np.array(
            [
                [
                    t.u,
                    t.v,
                    t.trunk_radius**2,
                    t.crown_z,
                    t.crown_radius**2,
                ]
                for t in vineyard.trees
            ],
            float,
        ).reshape(-1, 5),
        fences=np.array(
            [[f.v, f.u_start, f.u_end, f.height, f.opacity, 0.0] for f in vineyard.fences],
            float,
        ).reshape(-1, 6),
    )
    _PACKED[:] = [(vineyard, scene)]
    return scene


def _obstacle_array(obstacles: tuple[Obstacle, ...]) -> np.ndarray:
    """Obstacles for the kernel: [1, u, v, r^2, height, 0] cylinders, [0, u0, u1, v0, v1, h] boxes."""
    out = np.zeros((len(obstacles), 6))
    for j, ob in enumerate(obstacles):
        if ob.radius > 0:
            out[j] = (OBSTACLE_CYLINDER, ob.u, ob.v, ob.radius**2, ob.height, 0.0)
        else:
            out[j] = (
                OBSTACLE_BOX,
                ob.u - ob.half_u,
                ob.u + ob.half_u,
                ob.v - ob.half_v,
                ob.v + ob.half_v,
                ob.height,
            )
    return out


def cast(
    vineyard: Vineyard,
    model: LidarModel,
    origin: np.ndarray,
    yaw: float,
    rng: np.random.Generator,
    *,
    directions: np.ndarray | None = None,
    obstacles: tuple[Obstacle, ...] = (),
) -> Scan:
    """Cast one revolution from `origin` (field frame u, v, z) with the sensor's x at `yaw`.

    `obstacles` stand in the row for this revolution only (solid, opaque, on the ground). The
    random draws are made here, in a fixed order and with sizes that depend on the geometry only
    (grass, each vine row's entering rays, each tree's crown, each fence, the range noise); the
    compiled kernels of `raycast.py` do the geometry.
    """
    local = model.directions() if directions is None else directions
    flat = np.ascontiguousarray(local.reshape(-1, 3), float)
    rays = turned(flat, np.cos(yaw), np.sin(yaw))
    if vineyard.slope != (0.0, 0.0):
        rays = np.ascontiguousarray(_on_slope(rays.T, vineyard.slope).T)
    o = np.array([float(x) for x in origin])
    n = rays.shape[1]
    scene = packed(vineyard)
    g0 = float(vineyard.ground(np.array(o[0]), np.array(o[1])))
    t_in, t_out, counts = row_intervals(
        rays, o[0], o[1], o[2], scene.rows, scene.bend, scene.bent, scene.reach
    )
    # rng.exponential(1.0, size) and standard_exponential draw the same numbers.
    grass_depth = rng.standard_exponential(n) / GRASS_DENSITY
    row_at = np.zeros(len(counts) + 1, np.int64)
    row_at[1:] = np.cumsum(counts)
    row_depth = np.empty(row_at[-1])
    for k, row in enumerate(vineyard.vine_rows):
        if counts[k]:
            part = row_depth[row_at[k] : row_at[k + 1]]
            rng.standard_exponential(out=part)
            part /= row.density
    crown_depth = np.empty((len(vineyard.trees), n))
    for tree_draws in crown_depth:
        rng.standard_exponential(out=tree_draws)
    crown_depth /= CROWN_DENSITY
    fence_draw = np.empty((len(vineyard.fences), n))
    for fence_draws in fence_draw:
        rng.random(out=fence_draws)
    noise = rng.normal(0.0, model.range_sigma, n)
    obstacle_array = _obstacle_array(obstacles)
    ranges, kind = nearest_hits(
        rays,
        o,
        g0,
        scene.arrays(),
        scene.bent,
        t_in,
        t_out,
        row_depth,
        row_at,
        grass_depth,
        crown_depth,
        fence_draw,
        obstacle_array,
        noise,
        (float(model.min_range), float(model.max_range)),
    )
    shape = local.shape[:2]
    limits = (float(model.min_range), float(model.max_range))
    return Scan(
        ranges=ranges.reshape(shape),
        kind=kind.reshape(shape),
        directions=local,
        obstacle_rays=obstacle_rays(rays, o, obstacle_array, noise, limits) if obstacles else 0,
    )
