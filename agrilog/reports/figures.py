"""What the figures of every stage share: labels that would overlap left out."""

from __future__ import annotations

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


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
