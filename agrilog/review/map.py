"""The whole-run map: every frame coloured by delta, rows labelled, events numbered.

Axes are local metres from the field's origin (the south-west corner of the rows' bounding
box, whole metres), with a scale bar, so a reader measures distances instead of decoding UTM
ticks. cividis reads the same to the common forms of colour blindness.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from agrilog.geo.field import Field
from agrilog.reports.figures import hide_overlapping, row_label
from agrilog.review.eventlist import Event

PALETTE = "cividis"


def field_origin(field: Field) -> tuple[float, float]:
    """The field's origin in the run's CRS: south-west corner of the rows, floored to 1 m."""
    bounds = np.array([row.line.bounds for row in field.rows])
    return float(math.floor(bounds[:, 0].min())), float(math.floor(bounds[:, 1].min()))


def nice_length(extent_m: float) -> float:
    """A round scale-bar length near a fifth of the extent: 1, 2 or 5 times a power of ten."""
    target = max(extent_m / 5, 1e-3)
    power = 10 ** math.floor(math.log10(target))
    return next(m * power for m in (5, 2, 1) if m * power <= target)


def write_map(
    path: Path, timeline: pd.DataFrame, field: Field, events: list[Event], *, title: str
) -> dict[str, object]:
    """Draw the map; returns the origin and which row labels were drawn (for the report)."""
    ox, oy = field_origin(field)
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    ax = fig.subplots()
    for row in field.rows:
        xs, ys = row.line.xy
        ax.plot(np.asarray(xs) - ox, np.asarray(ys) - oy, color="0.6", lw=0.8, zorder=1)
    points = ax.scatter(
        timeline["x"] - ox,
        timeline["y"] - oy,
        c=timeline["delta"],
        cmap=PALETTE,
        norm=Normalize(0, 1),
        s=4,
        zorder=2,
        linewidths=0,
    )
    fig.colorbar(points, ax=ax, label="confidence delta (>= 0.5: tracking trusted)", shrink=0.8)
    for e in events:
        ax.scatter(
            e.x - ox, e.y - oy, s=90, facecolor="white", edgecolor="#d62728", lw=1.5, zorder=3
        )
        ax.annotate(
            str(e.number), (e.x - ox, e.y - oy), ha="center", va="center", fontsize=6, zorder=4
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    texts = []
    for k, row in enumerate(field.rows):
        texts.append(row_label(ax, k, row.line, row.row_id, color="0.25", offset=(ox, oy)))
    hide_overlapping(fig, texts)  # draws the figure: the limits are final after it
    xmin, xmax = ax.get_xlim()
    length = nice_length(xmax - xmin)
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData, length, f"{length:g} m", "lower right", frameon=True, size_vertical=0
        )
    )
    ax.set_xlabel("east of the field's origin (m)")
    ax.set_ylabel("north of the field's origin (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.2)
    fig.savefig(path, dpi=100)
    return {
        "origin_x": ox,
        "origin_y": oy,
        "scale_bar_m": length,
        "labelled_rows": [t.get_text() for t in texts if t.get_visible()],
    }
