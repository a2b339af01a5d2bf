"""The ray caster's geometry, compiled: one pass per ray instead of whole-array temporaries.

`lidar.cast` draws the random numbers (the same draws, in the same order and sizes, as a
whole-array caster would) and hands them to two kernels:

- `row_intervals`: each ray's parameter interval inside each vine row's canopy slab (a bent row
  refined by a few fixed-point steps), and per row how many rays enter it; those counts size the
  row's penetration draws.
- `nearest_hits`: each ray in turn against the ground and grass, the rows' canopy, trunks and
  posts, the headland boxes, the obstacles, the trees and the fences, keeping the nearest.

The operations are the whole-array caster's, in its order, so the results match it up to the
last bits of the trigonometry (numba's `sin` against numpy's). NaN is carried as numpy's
`minimum` / `maximum` / `clip` carry it, so degenerate rays (exactly flat, exactly along a row)
end the same way.
"""

from __future__ import annotations

import numba
import numpy as np

# What a ray hit (lidar.py re-exports these codes with the rest of the scan's vocabulary).
KIND_NONE, KIND_GROUND, KIND_GRASS, KIND_CANOPY, KIND_TRUNK, KIND_POST = 0, 1, 2, 3, 4, 5
KIND_BOX, KIND_TREE, KIND_FENCE = 6, 7, 8
KIND_OBSTACLE, KIND_SPURIOUS = 9, 10  # obstacles in the row; dust, spray and rain returns
POST_RADIUS = 0.05
TRUNK_RADIUS = 0.04
OBSTACLE_CYLINDER, OBSTACLE_BOX = 1.0, 0.0

_jit = numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)


@_jit
def _max(a, b):
    """np.maximum: NaN wins."""
    return a if ((a > b) | np.isnan(a)) else b


@_jit
def _min(a, b):
    """np.minimum: NaN wins."""
    return a if ((a < b) | np.isnan(a)) else b


@_jit
def _interval(o, d, lo, hi):
    """Ray parameter interval where o + t d lies in [lo, hi] on one axis."""
    if d == 0:
        if lo <= o <= hi:
            return -np.inf, np.inf
        return np.inf, -np.inf
    a = (lo - o) / d
    b = (hi - o) / d
    return _min(a, b), _max(a, b)


@_jit
def _slab(o, d, lo, hi):
    """`_interval` without branches, so that a loop of it compiles to vector instructions."""
    a = (lo - o) / d
    b = (hi - o) / d
    t0, t1 = _min(a, b), _max(a, b)
    inside = (lo <= o) & (o <= hi)
    flat = d == 0
    t0 = (-np.inf if inside else np.inf) if flat else t0
    t1 = (np.inf if inside else -np.inf) if flat else t1
    return t0, t1


@_jit
def _offset(u, bend):
    """RowBend.offset at one u."""
    xi = (u - bend[0]) / bend[1]
    if not np.isnan(xi):  # np.clip keeps NaN
        xi = min(max(xi, 0.0), 1.0)
    return bend[2] * np.sin(np.pi * xi) + bend[3] * np.sin(2 * np.pi * xi)


@_jit
def _ground(waves, u, v):
    """Vineyard.ground at one point."""
    z = 0.0
    for k in range(waves.shape[0]):
        z += waves[k, 0] * np.sin(waves[k, 1] * u + waves[k, 2] * v + waves[k, 3])
    return z


@_jit
def _cell(x, size):
    """(x).astype(int64) clipped to [0, size - 1], NaN and out-of-range included."""
    if not x >= 1.0:
        return 0
    if x >= size - 1:
        return size - 1
    return int(x)


@_jit
def _first_at_least(marks, lo, hi, u, strictly):
    """np.searchsorted(marks[lo:hi], u, side="right" if strictly else "left") + lo."""
    while lo < hi:
        mid = (lo + hi) // 2
        if marks[mid] < u or (strictly and marks[mid] == u):
            lo = mid + 1
        else:
            hi = mid
    return lo


@_jit
def _near_any(u, marks, start, stop, radius):
    """True where u lies within `radius` of its neighbours among the sorted marks[start:stop]."""
    m = stop - start
    if m == 0:
        return False
    j = _first_at_least(marks, start, stop, u, False) - start
    j = min(max(j, 1), m - 1)  # one mark: j = 0 and its neighbour is itself
    lo = marks[start + j - 1] if j >= 1 else marks[start]
    return min(abs(u - lo), abs(u - marks[start + j])) < radius


@_jit
def _in_gaps(u, starts, ends, start, stop):
    """True where u lies inside one of the sorted, disjoint gaps start..stop."""
    if stop == start:
        return False
    j = _first_at_least(starts, start, stop, u, True) - 1
    return j >= start and u < ends[j]


@_jit
def _away(o, d, lo, hi):
    """True when the ray starts outside [lo, hi] on this axis and moves away from it."""
    return (d > 0 and o > hi) or (d < 0 and o < lo)


@_jit
def turned(flat, c, s):
    """Sensor rays (n, 3) turned by the yaw (cos c, sin c) about z, as rows x, y, z (3, n)."""
    n = flat.shape[0]
    rays = np.empty((3, n))
    for i in range(n):
        rays[0, i] = c * flat[i, 0] - s * flat[i, 1]
        rays[1, i] = s * flat[i, 0] + c * flat[i, 1]
        rays[2, i] = flat[i, 2]
    return rays


@_jit
def row_intervals(rays, ou, ov, oz, rows, bend, bent, reach):
    """Per vine row and ray, the parameter interval inside its canopy slab, and per-row counts.

    Returns (t_in, t_out), each (R, n), and counts (R,): how many rays have t_out > t_in.
    """
    n, nrows = rays.shape[1], rows.shape[0]
    dx, dy, dz = rays[0], rays[1], rays[2]
    t_in = np.empty((nrows, n))
    t_out = np.empty((nrows, n))
    counts = np.zeros(nrows, np.int64)
    for k in range(nrows):
        v, low, high, half = rows[k, 0], rows[k, 3], rows[k, 4], rows[k, 5]
        # The slab widened by the bend's reach (zero for straight rows); every ray at once.
        lo_v, hi_v = v - half - reach, v + half + reach
        row_in, row_out = t_in[k], t_out[k]
        entering = 0
        for i in range(n):
            z0, z1 = _slab(oz, dz[i], low, high)
            v0, v1 = _slab(ov, dy[i], lo_v, hi_v)
            a, b = _max(_max(v0, z0), 0.0), _min(v1, z1)
            row_in[i], row_out[i] = a, b
            entering += 1 if b > a else 0
        if bent:
            # The rays that may meet the bent slab, refined by a few fixed-point steps.
            entering = 0
            for i in range(n):
                if not row_out[i] > row_in[i]:
                    continue
                z0, z1 = _slab(oz, dz[i], low, high)
                lo, hi = _interval(ov, dy[i], v - half, v + half)
                for _ in range(3):
                    a, b = _max(_max(lo, z0), 0.0), _min(hi, z1)
                    mid = 0.5 * (a + b) if b > a else (a if np.isfinite(a) else 0.0)
                    centre = v + _offset(ou + mid * dx[i], bend)
                    lo, hi = _interval(ov, dy[i], centre - half, centre + half)
                a, b = _max(_max(lo, z0), 0.0), _min(hi, z1)
                row_in[i], row_out[i] = a, b
                entering += 1 if b > a else 0
        counts[k] = entering
    return t_in, t_out, counts


@_jit
def _box_entry(lu, lv, oz, du, dv, dz, half_u, half_v, height):
    """Entry parameter of a ray into a box in its own frame (u, v centred), or -1: a miss."""
    return _block_entry(lu, lv, oz, du, dv, dz, -half_u, half_u, -half_v, half_v, height)


@_jit
def _block_entry(ou, ov, oz, du, dv, dz, u0, u1, v0, v1, height):
    """Entry parameter of a ray into [u0, u1] x [v0, v1] x [0, height], or -1: a miss."""
    a0, a1 = _slab(ou, du, u0, u1)
    b0, b1 = _slab(ov, dv, v0, v1)
    c0, c1 = _slab(oz, dz, 0.0, height)
    t0 = _max(_max(a0, b0), c0)
    t1 = _min(_min(a1, b1), c1)
    return t0 if ((t1 > t0) & (t0 > 0)) else -1.0


@_jit
def _cylinder_entry(pu, pv, oz, dx, dy, dz, r2, height):
    """Entry parameter into a vertical cylinder standing on the ground, or -1: a miss."""
    a = dx * dx + dy * dy
    b = 2 * (pu * dx + pv * dy)
    disc = b * b - 4 * a * (pu * pu + pv * pv - r2)
    tt = (-b - np.sqrt(disc)) / (2 * a)
    zt = oz + tt * dz
    return tt if ((disc > 0) & (zt >= 0) & (zt <= height)) else -1.0


@_jit
def obstacle_rays(rays, origin, obstacles, noise, range_limits):
    """How many rays would return from an obstacle if nothing else stood in their way.

    The obstacles' own count, against which truth.parquet's `obstacle_returns` says how much of
    an obstacle the canopy, the posts or another obstacle hid from the sensor. A ray's range
    takes the same `noise` as in `nearest_hits`, so the sensor's limits cut both alike.
    """
    ou, ov, oz = origin[0], origin[1], origin[2]
    rx, ry, rz = rays[0], rays[1], rays[2]
    count = 0
    for i in range(rays.shape[1]):
        best = np.inf
        for j in range(obstacles.shape[0]):
            ob = obstacles[j]
            if ob[0] == OBSTACLE_CYLINDER:
                t = _cylinder_entry(ou - ob[1], ov - ob[2], oz, rx[i], ry[i], rz[i], ob[3], ob[4])
            else:
                t = _block_entry(ou, ov, oz, rx[i], ry[i], rz[i], ob[1], ob[2], ob[3], ob[4], ob[5])
            if t > 0 and t < best:
                best = t
        r = best + noise[i]
        if np.isfinite(best) and r >= range_limits[0] and r <= range_limits[1]:
            count += 1
    return count


@_jit
def nearest_hits(
    rays,
    origin,
    g0,
    scene_arrays,
    bent,
    t_in,
    t_out,
    row_depth,
    row_at,
    grass_depth,
    crown_depth,
    fence_draw,
    obstacles,
    noise,
    range_limits,
):
    """Every ray's range (its nearest hit plus `noise`; NaN for none or out of range), and kind."""
    (
        waves,
        cells,
        grass_origin,
        rows,
        vines,
        vine_at,
        posts,
        post_at,
        gap_starts,
        gap_ends,
        gap_at,
        bend,
        boxes,
        trees,
        fences,
    ) = scene_arrays
    ou, ov, oz = origin[0], origin[1], origin[2]
    n, nrows = rays.shape[1], rows.shape[0]
    nu, nv = cells.shape
    best = np.full(n, np.inf)
    kind = np.zeros(n, np.int8)
    rx, ry, rz = rays[0], rays[1], rays[2]
    # Ground, iterated on the uneven surface, and the porous grass above it.
    for i in range(n):
        dx, dy, dz = rx[i], ry[i], rz[i]
        if dz < -1e-6:
            t = (g0 - oz) / dz
            for _ in range(2):
                t = (_ground(waves, ou + t * dx, ov + t * dy) - oz) / dz
            if t > 0:
                best[i], kind[i] = t, KIND_GROUND  # best is still inf
            hu, hv = ou + t * dx, ov + t * dy
            grass = cells[_cell(hu - grass_origin[0], nu), _cell(hv - grass_origin[1], nv)]
            path = grass / -dz
            tg = t - path + grass_depth[i]
            if grass_depth[i] < path and tg > 0 and tg < best[i]:
                best[i], kind[i] = tg, KIND_GRASS
    # The vine rows in turn: the canopy slab, then the trunks and posts at the row plane.
    tcs = np.empty(n)
    for k in range(nrows):
        v, u_start, u_end = rows[k, 0], rows[k, 1], rows[k, 2]
        low, high = rows[k, 3], rows[k, 4]
        row_in, row_out = t_in[k], t_out[k]
        drawn = row_at[k]  # the row's draws go to its entering rays in turn
        for i in range(n):
            a, b = row_in[i], row_out[i]
            if not b > a:
                continue
            depth = row_depth[drawn]
            drawn += 1
            th = a + depth
            uh = ou + th * rx[i]
            if (
                depth < b - a
                and uh >= u_start
                and uh <= u_end
                and not _in_gaps(uh, gap_starts, gap_ends, gap_at[k], gap_at[k + 1])
                and th > 0
                and th < best[i]
            ):
                best[i], kind[i] = th, KIND_CANOPY
        for i in range(n):
            tcs[i] = (v - ov) / ry[i]
        if bent:
            # Only rays that cross the plane near the trunks' and posts' heights, before
            # anything nearer, can hit them (the bend moves the crossing a little).
            for i in range(n):
                tc = tcs[i]
                zx = oz + tc * rz[i]
                if tc > 0 and tc < best[i] + 1.0 and zx >= -0.5 and zx <= high + 0.6:
                    for _ in range(2):
                        tc = (v + _offset(ou + tc * rx[i], bend) - ov) / ry[i]
                    tcs[i] = tc
        for i in range(n):
            tc = tcs[i]
            zc = oz + tc * rz[i]
            if not ((tc > 0) & (tc < best[i]) & (zc >= 0) & (zc <= high + 0.1)):
                continue
            uc = ou + tc * rx[i]
            if _near_any(uc, posts, post_at[k], post_at[k + 1], POST_RADIUS):
                best[i], kind[i] = tc, KIND_POST
            elif zc <= low and _near_any(uc, vines, vine_at[k], vine_at[k + 1], TRUNK_RADIUS):
                best[i], kind[i] = tc, KIND_TRUNK
    # Headland clutter, the obstacles in the row, the trees and the fences: one pass per object
    # over every ray, without branches (compiled to vector instructions).
    for j in range(boxes.shape[0]):
        bu, bv, cb, sb = boxes[j, 0], boxes[j, 1], boxes[j, 5], boxes[j, 6]
        lu = cb * (ou - bu) - sb * (ov - bv)
        lv = sb * (ou - bu) + cb * (ov - bv)
        for i in range(n):
            du, dv = cb * rx[i] - sb * ry[i], sb * rx[i] + cb * ry[i]
            t = _box_entry(lu, lv, oz, du, dv, rz[i], boxes[j, 2], boxes[j, 3], boxes[j, 4])
            hit = (t > 0) & (t < best[i])
            best[i], kind[i] = (t, KIND_BOX) if hit else (best[i], kind[i])
    for j in range(obstacles.shape[0]):
        ob = obstacles[j]
        cylinder = ob[0] == OBSTACLE_CYLINDER
        for i in range(n):
            if cylinder:
                t = _cylinder_entry(ou - ob[1], ov - ob[2], oz, rx[i], ry[i], rz[i], ob[3], ob[4])
            else:
                t = _block_entry(ou, ov, oz, rx[i], ry[i], rz[i], ob[1], ob[2], ob[3], ob[4], ob[5])
            hit = (t > 0) & (t < best[i])
            best[i], kind[i] = (t, KIND_OBSTACLE) if hit else (best[i], kind[i])
    for j in range(trees.shape[0]):
        pu, pv, pz = ou - trees[j, 0], ov - trees[j, 1], oz - trees[j, 3]
        cs = pu * pu + pv * pv + pz * pz - trees[j, 4]
        for i in range(n):
            t = _cylinder_entry(pu, pv, oz, rx[i], ry[i], rz[i], trees[j, 2], trees[j, 3])
            hit = (t > 0) & (t < best[i])
            best[i], kind[i] = (t, KIND_TREE) if hit else (best[i], kind[i])
            # The crown: a porous sphere.
            bs = pu * rx[i] + pv * ry[i] + pz * rz[i]
            disc = bs * bs - cs
            root = np.sqrt(_max(disc, 0.0))
            t0, t1 = _max(-bs - root, 0.0), -bs + root
            depth = crown_depth[j, i]
            t = t0 + depth
            hit = (disc > 0) & (t1 > 0) & (depth < t1 - t0) & (t > 0) & (t < best[i])
            best[i], kind[i] = (t, KIND_TREE) if hit else (best[i], kind[i])
    for j in range(fences.shape[0]):
        fv, u0, u1, height, opacity = (
            fences[j, 0],
            fences[j, 1],
            fences[j, 2],
            fences[j, 3],
            fences[j, 4],
        )
        for i in range(n):
            t = (fv - ov) / ry[i]
            uf, zf = ou + t * rx[i], oz + t * rz[i]
            hit = (
                np.isfinite(t)
                & (uf >= u0)
                & (uf <= u1)
                & (zf >= 0)
                & (zf <= height)
                & (fence_draw[j, i] < opacity)
                & (t > 0)
                & (t < best[i])
            )
            best[i], kind[i] = (t, KIND_FENCE) if hit else (best[i], kind[i])
    # The range noise, and what the sensor reports as no return.
    for i in range(n):
        r = best[i] + noise[i]
        if not np.isfinite(best[i]) or r < range_limits[0] or r > range_limits[1]:
            best[i], kind[i] = np.nan, KIND_NONE
        else:
            best[i] = r
    return best, kind
