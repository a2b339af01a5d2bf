"""The simulated vineyard: rows of porous canopy with posts, trunks and gaps, headland clutter.

Everything lives in the *field frame*: u along the rows, v across them, z up from the nominal
ground, metres. `Vineyard.to_grid` places that frame on the UTM grid. The worked rows are the
lines the robot follows: the vine rows themselves in a narrow vineyard (the robot straddles
them), the centre lines between vine rows in a wide one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

VineyardKind = Literal["narrow", "wide", "orchard"]
VINEYARD_KINDS: tuple[str, ...] = ("narrow", "wide", "orchard")

HEADLAND_WIDTH_M = 9.0


@dataclass(frozen=True)
class RowBend:
    """A slight, smooth bend shared by every row of the block, zero at the rows' end points.

    offset(u) = a1 sin(pi xi) + a2 sin(2 pi xi), xi = (u - u0) / length clipped to [0, 1]: a
    bow and an S, as rows planted along a contour or by a drifting planter come out. The
    surveyed end points lie on the rows, so a straight line between them misses the middle.
    """

    u0: float = 0.0
    length: float = 1.0
    a1: float = 0.0
    a2: float = 0.0

    def offset(self, u: np.ndarray) -> np.ndarray:
        """Lateral offset (m, +v) of the rows at `u` from the straight line between their ends."""
        xi = np.clip((np.asarray(u, float) - self.u0) / self.length, 0.0, 1.0)
        return self.a1 * np.sin(np.pi * xi) + self.a2 * np.sin(2 * np.pi * xi)

    def slope(self, u: np.ndarray) -> np.ndarray:
        """The offset's derivative along u (zero beyond the ends)."""
        u = np.asarray(u, float)
        xi = (u - self.u0) / self.length
        inside = (xi > 0.0) & (xi < 1.0)
        k = np.pi / self.length
        return np.where(
            inside, self.a1 * k * np.cos(np.pi * xi) + 2 * self.a2 * k * np.cos(2 * np.pi * xi), 0.0
        )

    @property
    def straight(self) -> bool:
        """True when the rows do not bend at all."""
        return self.a1 == 0.0 and self.a2 == 0.0


@dataclass(frozen=True)
class VineRow:
    """One trellised vine row: a canopy slab along u at v, with gaps where vines are missing."""

    v: float
    u_start: float
    u_end: float
    vines_u: np.ndarray  # trunk positions (sorted); missing vines removed
    posts_u: np.ndarray  # trellis posts (sorted)
    gaps: np.ndarray  # (n, 2) intervals of u without canopy, sorted
    canopy_low: float
    canopy_high: float
    thickness: float
    density: float  # Beer-Lambert extinction of the foliage, 1/m


@dataclass(frozen=True)
class Box:
    """A solid box (building, vehicle) standing on the ground, rotated by `yaw` about z."""

    u: float
    v: float
    half_u: float
    half_v: float
    height: float
    yaw: float
    reflectivity: float


@dataclass(frozen=True)
class Tree:
    """A headland tree: trunk cylinder and a porous spherical crown."""

    u: float
    v: float
    trunk_radius: float
    crown_z: float
    crown_radius: float


@dataclass(frozen=True)
class Fence:
    """A wire-mesh fence along u at v between u_start and u_end, semi-transparent."""

    v: float
    u_start: float
    u_end: float
    height: float
    opacity: float


@dataclass(frozen=True)
class WorkedRow:
    """A row the robot drives: the georeferenced line from start to end point."""

    row_id: str
    v: float
    u_start: float
    u_end: float
    role: str


@dataclass(frozen=True)
class Vineyard:
    """The whole simulated scene in the field frame, and its placement on the UTM grid."""

    kind: VineyardKind
    spacing: float
    vine_rows: tuple[VineRow, ...]
    worked_rows: tuple[WorkedRow, ...]
    boxes: tuple[Box, ...]
    trees: tuple[Tree, ...]
    fences: tuple[Fence, ...]
    ground_waves: np.ndarray  # (k, 4): amplitude, wavenumber u, wavenumber v, phase
    grass_cells: np.ndarray  # (nu, nv) grass height on a 1 m grid
    grass_origin: tuple[float, float]
    origin_xy: tuple[float, float]  # UTM easting/northing of the field frame origin
    bearing: float  # grid yaw of the +u axis, radians
    bend: RowBend = field(default_factory=RowBend)
    slope: tuple[float, float] = (0.0, 0.0)  # tangent of the ground plane along u and along v

    def plane(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Height of the sloping ground plane (m) under which `ground` adds the terrain's waves.

        The ray caster works in a frame sheared by this plane (everything stands on it), so
        `ground` and the scene's heights are above the plane; altitudes add it back.
        """
        return self.slope[0] * np.asarray(u, float) + self.slope[1] * np.asarray(v, float)

    def row_v(self, row_v: float, u: np.ndarray) -> np.ndarray:
        """Where a row planted at nominal `row_v` really runs at `u` (rows bend together)."""
        return row_v + self.bend.offset(u)

    def ground(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Ground height (uneven terrain) at field coordinates."""
        w = self.ground_waves
        z = np.zeros(np.broadcast(u, v).shape)
        for amp, ku, kv, phase in w:
            z += amp * np.sin(ku * u + kv * v + phase)
        return z

    def grass_height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Height of grass and weeds above the ground (nearest 1 m cell)."""
        nu, nv = self.grass_cells.shape
        iu = np.clip((u - self.grass_origin[0]).astype(np.int64), 0, nu - 1)
        iv = np.clip((v - self.grass_origin[1]).astype(np.int64), 0, nv - 1)
        return self.grass_cells[iu, iv]

    def to_grid(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field frame to UTM easting/northing."""
        c, s = np.cos(self.bearing), np.sin(self.bearing)
        return self.origin_xy[0] + c * u - s * v, self.origin_xy[1] + s * u + c * v

    def to_field(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """UTM easting/northing to the field frame."""
        c, s = np.cos(self.bearing), np.sin(self.bearing)
        dx, dy = np.asarray(x) - self.origin_xy[0], np.asarray(y) - self.origin_xy[1]
        return c * dx + s * dy, -s * dx + c * dy


WINTER_DENSITY, WINTER_TOP, WINTER_THICKNESS = 0.6, 1.15, 0.12  # bare canes on the cordon


@dataclass(frozen=True)
class FieldVariety:
    """What `agrilog simulate` may set instead of drawing: None / 0 keep the drawn field."""

    spacing_m: float | None = None  # row spacing, 1.0-3.5 m
    canopy: float | None = None  # 0 leafless winter vines .. 1 full summer canopy
    missing: float | None = None  # share of missing vines, each leaving a vine-wide hole
    long_gaps: int = 0  # per vine row: stretches of 2-6 m without vines (dead or replanted)
    slope_deg: float = 0.0  # ground slope along the rows
    cross_slope_deg: float = 0.0  # and across them


def _inside(u: np.ndarray, gaps: np.ndarray) -> np.ndarray:
    if gaps.size == 0:
        return np.zeros(u.shape, bool)
    return ((u[:, None] >= gaps[None, :, 0]) & (u[:, None] <= gaps[None, :, 1])).any(axis=1)


def _long_gaps(
    rng: np.random.Generator, gaps: np.ndarray, u0: float, u1: float, count: int
) -> np.ndarray:
    """The row's gaps with `count` long ones added, merged so that they stay disjoint."""
    starts = rng.uniform(u0 + 2.0, max(u1 - 8.0, u0 + 2.5), count)
    extra = np.column_stack([starts, starts + rng.uniform(2.0, 6.0, count)])
    merged: list[list[float]] = []
    for a, b in sorted(np.concatenate([gaps.reshape(-1, 2), extra]).tolist()):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    return np.array(merged, float).reshape(-1, 2)


def _gaps_and_vines(
    rng: np.random.Generator, u0: float, u1: float, vine_step: float, missing: float
) -> tuple[np.ndarray, np.ndarray]:
    vines = np.arange(u0 + vine_step / 2, u1, vine_step)
    gone = rng.random(vines.size) < missing
    # A missing vine leaves a hole in the canopy about one vine wide.
    half = vine_step * rng.uniform(0.45, 0.6, size=int(gone.sum()))
    centres = vines[gone]
    gaps = np.column_stack([centres - half, centres + half]) if centres.size else np.zeros((0, 2))
    return vines[~gone], gaps


def make_vineyard(
    kind: VineyardKind,
    n_rows: int,
    row_length: tuple[float, float],
    rng: np.random.Generator,
    origin_xy: tuple[float, float],
    *,
    bend_m: float = 0.0,
    bend_rng: np.random.Generator | None = None,
    variety: FieldVariety | None = None,
) -> Vineyard:
    """Draw a vineyard: spacing, row lengths, canopy, clutter, terrain; all from `rng`.

    `bend_m` is the largest lateral excursion of the rows from straight; the bend's shape comes
    from `bend_rng`, so a straight and a bent field are otherwise the same scene. `variety`
    overrides what was drawn (spacing, canopy, missing vines, long gaps, slope), drawing what
    it needs from `bend_rng` too.
    """
    variety = variety or FieldVariety()
    if kind == "orchard":
        spacing = rng.uniform(3.0, 3.5)
        vine_vs = np.arange(-2, n_rows + 3) * spacing
        worked_vs = (np.arange(n_rows) + 0.5) * spacing
    elif kind == "narrow":
        spacing = rng.uniform(1.0, 1.5)
        # The robot straddles vine row k; the block carries two more rows on each side.
        vine_vs = np.arange(-2, n_rows + 2) * spacing
        worked_vs = np.arange(n_rows) * spacing
    else:
        spacing = rng.uniform(2.0, 3.0)
    if variety.spacing_m is not None:
        spacing = variety.spacing_m
    if kind != "narrow":
        vine_vs = np.arange(-2, n_rows + 3) * spacing
        worked_vs = (np.arange(n_rows) + 0.5) * spacing
    else:
        vine_vs = np.arange(-2, n_rows + 2) * spacing
        worked_vs = np.arange(n_rows) * spacing
    length = rng.uniform(*row_length)
    # Row ends are staggered a little, as in a real block whose headland is not square.
    starts = rng.uniform(-0.6, 0.6, size=vine_vs.size)
    ends = length + rng.uniform(-0.6, 0.6, size=vine_vs.size)
    vine_step = rng.uniform(0.9, 1.3)
    canopy_low = rng.uniform(0.45, 0.6)
    canopy_high = rng.uniform(1.6, 1.9)
    thickness = rng.uniform(0.3, 0.4)
    if kind == "orchard":  # a trellised fruit wall: taller, thicker, trees closer
        vine_step, canopy_high, thickness = 0.6 * vine_step, 1.6 * canopy_high, 2.8 * thickness
    rows = []
    for v, u0, u1 in zip(vine_vs, starts, ends, strict=True):
        missing = rng.uniform(0.03, 0.08)
        if variety.missing is not None:
            missing = variety.missing
        vines, gaps = _gaps_and_vines(rng, u0, u1, vine_step, missing=missing)
        if variety.long_gaps and bend_rng is not None:
            gaps = _long_gaps(bend_rng, gaps, u0, u1, variety.long_gaps)
            vines = vines[~_inside(vines, gaps)]
        post_step = rng.uniform(5.0, 6.0) * (1.8 if kind == "orchard" else 1.0)
        posts = np.concatenate([[u0], np.arange(u0 + post_step, u1 - 1.0, post_step), [u1]])
        density = rng.uniform(5.0, 9.0) * (0.5 if kind == "orchard" else 1.0)
        low, high, thick = canopy_low, canopy_high, thickness
        if variety.canopy is not None:
            # 0: leafless winter vines (cordon and bare canes), 1: full summer canopy.
            c = variety.canopy
            density = WINTER_DENSITY + c * (density - WINTER_DENSITY)
            high = WINTER_TOP + c * (canopy_high - WINTER_TOP)
            thick = WINTER_THICKNESS + c * (thickness - WINTER_THICKNESS)
        rows.append(
            VineRow(
                v=float(v),
                u_start=float(u0),
                u_end=float(u1),
                vines_u=vines,
                posts_u=posts,
                gaps=gaps,
                canopy_low=low,
                canopy_high=high,
                thickness=thick,
                density=density,
            )
        )
    vine_row_at = {round(r.v, 6): r for r in rows}
    worked = []
    for k, v in enumerate(worked_vs):
        if kind == "narrow":
            row = vine_row_at[round(float(v), 6)]
            u0, u1 = row.u_start, row.u_end
        else:
            left, right = (
                vine_row_at[round(v - spacing / 2, 6)],
                vine_row_at[round(v + spacing / 2, 6)],
            )
            u0, u1 = max(left.u_start, right.u_start), min(left.u_end, right.u_end)
        worked.append(
            WorkedRow(row_id=f"r{k + 1:02d}", v=float(v), u_start=u0, u_end=u1, role="train")
        )
    worked = _assign_roles(worked)

    v_lo, v_hi = float(vine_vs[0]), float(vine_vs[-1])
    far = length + HEADLAND_WIDTH_M
    boxes = [
        # a farm building beyond the far headland, and a parked vehicle in the near one
        Box(
            far + rng.uniform(4, 8),
            rng.uniform(v_lo, v_hi),
            4.0,
            6.0,
            4.5,
            rng.uniform(-0.2, 0.2),
            90.0,
        ),
        Box(
            -HEADLAND_WIDTH_M - rng.uniform(2, 4),
            rng.uniform(v_lo, v_hi),
            2.2,
            0.9,
            1.8,
            rng.uniform(-0.3, 0.3),
            120.0,
        ),
    ]
    trees = [
        Tree(u, v, rng.uniform(0.15, 0.3), rng.uniform(3.0, 5.0), rng.uniform(1.8, 3.0))
        for u, v in zip(
            np.concatenate(
                [
                    rng.uniform(far + 2, far + 12, 3),
                    rng.uniform(-HEADLAND_WIDTH_M - 12, -HEADLAND_WIDTH_M - 3, 3),
                ]
            ),
            rng.uniform(v_lo - 5, v_hi + 5, 6),
            strict=True,
        )
    ]
    fences = [Fence(v_lo - 4.0, -HEADLAND_WIDTH_M - 2, far + 2, 1.2, 0.35)]
    waves = np.column_stack(
        [
            rng.uniform(0.02, 0.06, 3),
            rng.uniform(0.05, 0.3, 3),
            rng.uniform(0.05, 0.5, 3),
            rng.uniform(0, 2 * np.pi, 3),
        ]
    )
    gu0, gv0 = -HEADLAND_WIDTH_M - 40.0, v_lo - 40.0
    nu, nv = int(length + 2 * HEADLAND_WIDTH_M + 80), int(v_hi - v_lo + 80)
    patches = rng.gamma(2.0, 0.06, size=(nu, nv))
    grass = np.clip(patches, 0.0, 0.45)
    return Vineyard(
        kind=kind,
        spacing=float(spacing),
        vine_rows=tuple(rows),
        worked_rows=tuple(worked),
        boxes=tuple(boxes),
        trees=tuple(trees),
        fences=tuple(fences),
        ground_waves=waves,
        grass_cells=grass,
        grass_origin=(gu0, gv0),
        origin_xy=origin_xy,
        bearing=float(rng.uniform(-np.pi, np.pi)),
        bend=_draw_bend(bend_rng, bend_m, float(np.mean(starts)), float(np.mean(ends))),
        slope=(
            float(np.tan(np.radians(variety.slope_deg))),
            float(np.tan(np.radians(variety.cross_slope_deg))),
        ),
    )


def _draw_bend(rng: np.random.Generator | None, bend_m: float, u0: float, u1: float) -> RowBend:
    if bend_m <= 0 or rng is None:
        return RowBend(u0, u1 - u0)
    # The bow takes most of the excursion; the S-shape adds up to a third of it.
    weights = rng.uniform(0.2, 1.0, 2) * rng.choice([-1.0, 1.0], 2) * np.array([1.0, 0.35])
    xi = np.linspace(0, 1, 201)
    shape = weights[0] * np.sin(np.pi * xi) + weights[1] * np.sin(2 * np.pi * xi)
    a1, a2 = weights * bend_m / np.abs(shape).max()
    return RowBend(u0, u1 - u0, float(a1), float(a2))


def _assign_roles(rows: list[WorkedRow]) -> list[WorkedRow]:
    """Most rows train, the second-to-last validates, the last is the test row."""
    roles = ["train"] * len(rows)
    if len(rows) >= 3:
        roles[-2], roles[-1] = "val", "test"
    elif len(rows) == 2:
        roles[-1] = "test"
    return [
        WorkedRow(r.row_id, r.v, r.u_start, r.u_end, role)
        for r, role in zip(rows, roles, strict=True)
    ]
