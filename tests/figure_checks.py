"""What the figure tests share: rows too close for their labels, and labels that must not meet."""

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from shapely.geometry import LineString

from agrilog.geo.field import Row

X0, Y0 = 568720.0, 5434600.0  # UTM 31N, near the simulator's default origin


def close_rows() -> tuple[Row, ...]:
    """Three 82 m rows 1 m apart: labels at their start points would run into one another."""
    return tuple(
        Row(f"r0{k + 1}", None, None, LineString([(X0 + k, Y0), (X0 + k + 20, Y0 + 80)]))
        for k in range(3)
    )


def assert_labels_apart(fig: Figure, names: set[str]) -> None:
    """At least two of the named labels are drawn, and no two drawn ones overlap."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    labels = [t for ax in fig.axes for t in ax.texts if t.get_visible() and t.get_text() in names]
    assert len(labels) >= 2
    boxes = [t.get_window_extent(renderer) for t in labels]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not a.overlaps(b)
