"""The whole-array numpy ray caster that `agrilog.simulation.lidar.cast` replaced (reference).

Kept verbatim (only renamed `cast_reference`) so that `benchmarks/simulate.py` can time the
compiled caster against it in the same run and `tests/test_raycast.py` can check that both give
the same scan: the same random draws in the same order, the same ranges up to rounding.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agrilog.simulation.lidar import (
    CROWN_DENSITY,
    GRASS_DENSITY,
    KIND_BOX,
    KIND_CANOPY,
    KIND_FENCE,
    KIND_GRASS,
    KIND_GROUND,
    KIND_NONE,
    KIND_OBSTACLE,
    KIND_POST,
    KIND_TREE,
    KIND_TRUNK,
    POST_RADIUS,
    TRUNK_RADIUS,
    LidarModel,
    Scan,
)
from agrilog.simulation.scene import Vineyard

if TYPE_CHECKING:
    from agrilog.simulation.conditions import Obstacle


def _exp_depth(
    rng: np.random.Generator, density: float | np.ndarray, shape: tuple[int, ...]
) -> np.ndarray:
    return rng.exponential(1.0, size=shape) / density


def _interval(
    o: float, d: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter interval where o + t d lies in [lo, hi] (one axis; bounds per ray or one)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (lo - o) / d
        b = (hi - o) / d
    t0, t1 = np.minimum(a, b), np.maximum(a, b)
    flat = d == 0
    inside = (lo <= o) & (o <= hi)
    t0 = np.where(flat, np.where(inside, -np.inf, np.inf), t0)
    t1 = np.where(flat, np.where(inside, np.inf, -np.inf), t1)
    return t0, t1


def _in_gaps(u: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    if gaps.size == 0:
        return np.zeros(u.shape, bool)
    idx = np.searchsorted(gaps[:, 0], u, side="right") - 1
    return (idx >= 0) & (u < gaps[np.maximum(idx, 0), 1])


def _near_any(u: np.ndarray, marks: np.ndarray, radius: float) -> np.ndarray:
    if marks.size == 0:
        return np.zeros(u.shape, bool)
    idx = np.clip(np.searchsorted(marks, u), 1, marks.size - 1)
    return np.minimum(np.abs(u - marks[idx - 1]), np.abs(u - marks[idx])) < radius


def _vertical_cylinder(
    pu: float, pv: float, oz: float, d: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entry parameter, its height and the discriminant of rays against a vertical cylinder."""
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (pu * d[:, 0] + pv * d[:, 1])
    disc = b * b - 4 * a * (pu * pu + pv * pv - radius**2)
    with np.errstate(invalid="ignore", divide="ignore"):
        tt = (-b - np.sqrt(disc)) / (2 * a)
    return tt, oz + tt * d[:, 2], disc


def _on_slope(d: np.ndarray, slope: tuple[float, float]) -> np.ndarray:
    """Rays of a robot standing on the sloping plane, in the frame sheared by that plane.

    The robot tilts with the ground (its z along the plane's normal); in the sheared frame the
    plane is flat and everything on it stands as on level ground, while a ray's parameter is
    still its true range.
    """
    from scipy.spatial.transform import Rotation

    ku, kv = slope
    normal = np.array([-ku, -kv, 1.0]) / np.sqrt(ku * ku + kv * kv + 1.0)
    axis = np.cross([0.0, 0.0, 1.0], normal)
    turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.arccos(normal[2]))
    tilted = d @ turn.as_matrix().T
    tilted[:, 2] -= ku * tilted[:, 0] + kv * tilted[:, 1]
    return tilted


def cast_reference(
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

    `obstacles` stand in the row for this revolution only (solid, opaque, on the ground).
    """
    local = model.directions() if directions is None else directions
    c, s = np.cos(yaw), np.sin(yaw)
    flat = local.reshape(-1, 3)
    d = np.column_stack(
        [c * flat[:, 0] - s * flat[:, 1], s * flat[:, 0] + c * flat[:, 1], flat[:, 2]]
    )
    if vineyard.slope != (0.0, 0.0):
        d = _on_slope(d, vineyard.slope)
    ou, ov, oz = (float(x) for x in origin)
    n = d.shape[0]
    best = np.full(n, np.inf)
    kind = np.zeros(n, np.int8)

    def offer(t: np.ndarray, hit: np.ndarray, code: int) -> None:
        better = hit & (t > 0) & (t < best)
        best[better] = t[better]
        kind[better] = code

    # Ground (iterated on the uneven surface) and the porous grass layer above it.
    down = d[:, 2] < -1e-6
    g0 = float(vineyard.ground(np.array(ou), np.array(ov)))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(down, (g0 - oz) / d[:, 2], np.inf)
        for _ in range(2):
            hu, hv = ou + t * d[:, 0], ov + t * d[:, 1]
            g = vineyard.ground(np.where(down, hu, ou), np.where(down, hv, ov))
            t = np.where(down, (g - oz) / d[:, 2], np.inf)
    offer(t, down, KIND_GROUND)
    hu, hv = ou + np.where(down, t, 0) * d[:, 0], ov + np.where(down, t, 0) * d[:, 1]
    grass = vineyard.grass_height(hu, hv)
    with np.errstate(divide="ignore", invalid="ignore"):
        path = np.where(down, grass / -d[:, 2], 0.0)
    depth = _exp_depth(rng, GRASS_DENSITY, (n,))
    offer(t - path + depth, down & (depth < path), KIND_GRASS)

    # Vine rows: canopy slabs, then trunks and posts at the row planes. A bent row is cast as
    # straight, shifted by its offset where the ray meets it (a few fixed-point steps: the bend
    # is gentle).
    bent = not vineyard.bend.straight
    reach = abs(vineyard.bend.a1) + abs(vineyard.bend.a2)
    for row in vineyard.vine_rows:
        z0, z1 = _interval(oz, d[:, 2], row.canopy_low, row.canopy_high)
        half = row.thickness / 2
        # Bent rows: the rays that may meet the slab within its largest excursion, refined.
        v0, v1 = _interval(ov, d[:, 1], row.v - half - reach, row.v + half + reach)
        t_in, t_out = np.maximum(np.maximum(v0, z0), 0.0), np.minimum(v1, z1)
        if bent:
            near = np.flatnonzero(t_out > t_in)
            t_in, t_out = np.full(n, np.inf), np.full(n, -np.inf)
            dn = d[near]
            lo, hi = _interval(ov, dn[:, 1], row.v - half, row.v + half)
            for _ in range(3):
                a = np.maximum(np.maximum(lo, z0[near]), 0.0)
                b = np.minimum(hi, z1[near])
                mid = np.where(b > a, 0.5 * (a + b), np.where(np.isfinite(a), a, 0.0))
                centre = vineyard.row_v(row.v, ou + mid * dn[:, 0])
                lo, hi = _interval(ov, dn[:, 1], centre - half, centre + half)
            t_in[near] = np.maximum(np.maximum(lo, z0[near]), 0.0)
            t_out[near] = np.minimum(hi, z1[near])
        idx = np.flatnonzero(t_out > t_in)
        if idx.size:
            depth = _exp_depth(rng, row.density, (idx.size,))
            t_hit = t_in[idx] + depth
            u_hit = ou + t_hit * d[idx, 0]
            hit = (
                (depth < t_out[idx] - t_in[idx])
                & (u_hit >= row.u_start)
                & (u_hit <= row.u_end)
                & ~_in_gaps(u_hit, row.gaps)
            )
            t_full = np.full(n, np.inf)
            t_full[idx[hit]] = t_hit[hit]
            offer(t_full, np.isfinite(t_full), KIND_CANOPY)
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = (row.v - ov) / d[:, 1]
            if bent:
                # Only rays that cross the plane near the trunks' and posts' heights, before
                # anything nearer, can hit them (the bend moves the crossing a little).
                z_cross = oz + tc * d[:, 2]
                ahead = np.flatnonzero(
                    (tc > 0)
                    & (tc < best + 1.0)
                    & (z_cross >= -0.5)
                    & (z_cross <= row.canopy_high + 0.6)
                )
                for _ in range(2):
                    uc = ou + tc[ahead] * d[ahead, 0]
                    tc[ahead] = (vineyard.row_v(row.v, uc) - ov) / d[ahead, 1]
        zc = oz + tc * d[:, 2]
        idx = np.flatnonzero((tc > 0) & (tc < best) & (zc >= 0) & (zc <= row.canopy_high + 0.1))
        if idx.size:
            uc = ou + tc[idx] * d[idx, 0]
            on_post = _near_any(uc, row.posts_u, POST_RADIUS)
            on_trunk = (zc[idx] <= row.canopy_low) & _near_any(uc, row.vines_u, TRUNK_RADIUS)
            kind[idx[on_trunk]] = KIND_TRUNK
            kind[idx[on_post]] = KIND_POST
            best[idx[on_trunk | on_post]] = tc[idx[on_trunk | on_post]]

    # Headland clutter.
    for box in vineyard.boxes:
        cb, sb = np.cos(-box.yaw), np.sin(-box.yaw)
        lu, lv = cb * (ou - box.u) - sb * (ov - box.v), sb * (ou - box.u) + cb * (ov - box.v)
        du, dv = cb * d[:, 0] - sb * d[:, 1], sb * d[:, 0] + cb * d[:, 1]
        a0, a1 = _interval(lu, du, -box.half_u, box.half_u)
        b0, b1 = _interval(lv, dv, -box.half_v, box.half_v)
        c0, c1 = _interval(oz, d[:, 2], 0.0, box.height)
        t0 = np.maximum(np.maximum(a0, b0), c0)
        t1 = np.minimum(np.minimum(a1, b1), c1)
        offer(t0, (t1 > t0) & (t0 > 0), KIND_BOX)
    for ob in obstacles:
        if ob.radius > 0:
            tt, zt, disc = _vertical_cylinder(ou - ob.u, ov - ob.v, oz, d, ob.radius)
            offer(tt, (disc > 0) & (zt >= 0) & (zt <= ob.height), KIND_OBSTACLE)
        else:
            a0, a1 = _interval(ou, d[:, 0], ob.u - ob.half_u, ob.u + ob.half_u)
            b0, b1 = _interval(ov, d[:, 1], ob.v - ob.half_v, ob.v + ob.half_v)
            c0, c1 = _interval(oz, d[:, 2], 0.0, ob.height)
            t0 = np.maximum(np.maximum(a0, b0), c0)
            t1 = np.minimum(np.minimum(a1, b1), c1)
            offer(t0, (t1 > t0) & (t0 > 0), KIND_OBSTACLE)
    for tree in vineyard.trees:
        # Trunk: a vertical cylinder, solved in the horizontal plane.
        pu, pv = ou - tree.u, ov - tree.v
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (pu * d[:, 0] + pv * d[:, 1])
        disc = b * b - 4 * a * (pu * pu + pv * pv - tree.trunk_radius**2)
        with np.errstate(invalid="ignore", divide="ignore"):
            tt = (-b - np.sqrt(disc)) / (2 * a)
        zt = oz + tt * d[:, 2]
        offer(tt, (disc > 0) & (zt >= 0) & (zt <= tree.crown_z), KIND_TREE)
        # Crown: a porous sphere.
        pz = oz - tree.crown_z
        bs = pu * d[:, 0] + pv * d[:, 1] + pz * d[:, 2]
        cs = pu * pu + pv * pv + pz * pz - tree.crown_radius**2
        disc = bs * bs - cs
        root = np.sqrt(np.maximum(disc, 0))
        t0, t1 = np.maximum(-bs - root, 0), -bs + root
        depth = _exp_depth(rng, CROWN_DENSITY, (n,))
        offer(t0 + depth, (disc > 0) & (t1 > 0) & (depth < t1 - t0), KIND_TREE)
    for fence in vineyard.fences:
        with np.errstate(divide="ignore", invalid="ignore"):
            tf = (fence.v - ov) / d[:, 1]
        uf, zf = ou + tf * d[:, 0], oz + tf * d[:, 2]
        hit = (
            np.isfinite(tf)
            & (uf >= fence.u_start)
            & (uf <= fence.u_end)
            & (zf >= 0)
            & (zf <= fence.height)
            & (rng.random(n) < fence.opacity)
        )
        offer(tf, hit, KIND_FENCE)

    ranges = best + rng.normal(0.0, model.range_sigma, n)
    lost = ~np.isfinite(best) | (ranges < model.min_range) | (ranges > model.max_range)
    ranges[lost] = np.nan
    kind[lost] = KIND_NONE
    shape = local.shape[:2]
    return Scan(ranges=ranges.reshape(shape), kind=kind.reshape(shape), directions=local)
