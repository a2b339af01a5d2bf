"""What the figures of every stage share: row labels, and labels that would overlap left out."""

from __future__ import annotations

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.text import Text
from shapely.geometry import LineString


def row_label(
    ax: Axes,
    k: int,
    line: LineString,
    text: str,
    *,
    color: str,
    offset: tuple[float, float] = (0.0, 0.0),
) -> Text:
    """The k-th row's label at one of its ends, over the track (`offset`: the axes' origin).

    Even rows are labelled at their start and odd ones at their end, so that neighbouring
    rows' labels start apart; `hide_overlapping` then leaves out those that still meet.
    """
    x, y = line.coords[0] if k % 2 == 0 else line.coords[-1]
    return ax.text(
        x - offset[0],
        y - offset[1],
        text,
        fontsize=7,
        color=color,
        ha="center",
        va="top" if k % 2 == 0 else "bottom",
        zorder=5,  # over the track
        clip_on=True,
    )


def hide_overlapping(fig: Figure, texts: list) -> None:
    """Hide every label that would overlap one already kept (in drawing order)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()  # lays the figure out, so the extents are final
    renderer = canvas.get_renderer()
    kept = []
    for text in texts:
        box = text.get_window_extent(renderer).expanded(1.1, 1.2)
        if any(box.overlaps(other) for other in kept):
            text.set_visible(False)
        else:
            kept.append(box)
