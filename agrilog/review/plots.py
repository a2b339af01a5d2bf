"""Timelines against clock time (delta, fix quality, dropped clouds) and event thumbnails."""

from __future__ import annotations

import base64
import io

import matplotlib.dates as mdates
import numpy as np
import pandas as pd
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from agrilog.evaluation.passes import CORE, broken_at_gaps
from agrilog.review.causes import FixLimits
from agrilog.review.eventlist import Event
from agrilog.review.timeline import model_suffix

FIX_CLASSES = ("rtk_fixed", "rtk_float", "single", "none")
"""RTK fixed: status GBAS within ingest's sigma limit; RTK float: GBAS but a larger sigma (some
drivers report float as GBAS), or a plain fix (status 0 or SBAS) within `FLOAT_SIGMA_M` (the
u-blox driver reports float as a plain fix, its sigma from the receiver's hAcc); single: any
other plain fix; none: no fix."""
FLOAT_SIGMA_M = 0.5
"""A plain fix this precise is a carrier-phase (float) solution: RTK float reaches decimetres,
a single or SBAS fix a metre or more (docs/architecture.md, GNSS)."""
FIX_COLOURS = {
    "rtk_fixed": "#1a9850",
    "rtk_float": "#fdae61",
    "single": "#d73027",
    "none": "#222222",
}
MODEL_COLOURS = ("#0072b2", "#e69f00", "#009e73", "#cc79a7")  # Okabe-Ito: colour-blind safe
DROP_BIN_S = 5.0


def fix_class(frames: pd.DataFrame, limits: FixLimits) -> np.ndarray:
    """The fix quality class of each cloud of frames.parquet."""
    status = frames["fix_status"].to_numpy(float)
    sigma = frames["fix_sigma_m"].to_numpy(float)
    out = np.full(len(frames), "none", dtype=object)
    out[status >= 0] = "single"
    out[(status >= 0) & (sigma <= FLOAT_SIGMA_M)] = "rtk_float"  # NaN sigma: single
    rtk = status >= 2
    out[rtk] = "rtk_fixed"
    out[rtk & (sigma > limits.max_sigma_m)] = "rtk_float"
    return out


def _clock(stamps_ns: np.ndarray) -> np.ndarray:
    return np.asarray(stamps_ns, np.int64).astype("datetime64[ns]").astype("datetime64[us]")


def _bands(ax, clock: np.ndarray, classes: np.ndarray, colours: dict[str, str]) -> None:
    change = np.flatnonzero(classes[1:] != classes[:-1]) + 1
    starts, ends = np.r_[0, change], np.r_[change, len(classes)]
    for a, b in zip(starts, ends, strict=True):
        ax.axvspan(clock[a], clock[min(b, len(clock) - 1)], color=colours[classes[a]], lw=0)


def gap_broken(stamps_ns: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The series with a NaN one frame period after each time without clouds (`broken_at_gaps`).

    A line drawn through it stops where the clouds stopped: no delta is drawn across a gap, which
    holds no tracking at all.
    """
    stamps = np.asarray(stamps_ns, np.int64)
    if stamps.size < 2:
        return stamps, np.asarray(values, float)
    t_s, broken = broken_at_gaps((stamps - stamps[0]) / 1e9, values)
    return stamps[0] + np.round(t_s * 1e9).astype(np.int64), broken


def timeline_figure(
    timeline: pd.DataFrame,
    frames: pd.DataFrame,
    events: list[Event],
    *,
    limits: FixLimits,
    model_names: list[str],
    title: str,
) -> Figure:
    """Three panels on one UTC clock axis: delta of every model, fix quality, dropped clouds."""
    fig = Figure(figsize=(11, 6.2), layout="constrained")
    ax_d, ax_fix, ax_drop = fig.subplots(
        3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 0.6, 1.4]}
    )
    clock = _clock(timeline["stamp_ns"].to_numpy())
    core = (timeline["zone"] == CORE).to_numpy()
    change = np.flatnonzero(core[1:] != core[:-1]) + 1
    for a, b in zip(np.r_[0, change], np.r_[change, len(core)], strict=True):
        if core[a]:
            ax_d.axvspan(clock[a], clock[min(b, len(clock) - 1)], color="#e5f5e0", lw=0)
    for e in events:
        ax_d.axvspan(*_clock(np.array([e.start_ns, e.end_ns])), color="#fcbba1", lw=0)
        ax_d.annotate(str(e.number), (_clock(np.array([e.start_ns]))[0], 1.08), fontsize=7)
    for k, name in enumerate(model_names):
        stamps, delta = gap_broken(
            timeline["stamp_ns"].to_numpy(), timeline[f"delta{model_suffix(k)}"].to_numpy(float)
        )
        ax_d.plot(
            _clock(stamps),
            delta,
            color=MODEL_COLOURS[k % len(MODEL_COLOURS)],
            lw=1.2,
            label=f"delta, {name}",
        )
    ax_d.axhline(0.5, color="k", lw=0.6, ls=":")
    ax_d.set_ylim(-0.05, 1.18)
    ax_d.set_ylabel("delta")
    # Beside the panel, as the fix strip's: inside it, it hid the delta of the last headland.
    ax_d.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    marked = "red: events, numbered" if events else "no event"
    ax_d.set_title(f"{title}   (green: in-row core; {marked})", fontsize=10)
    all_clock = _clock(frames["stamp_ns"].to_numpy())
    _bands(ax_fix, all_clock, fix_class(frames, limits), FIX_COLOURS)
    ax_fix.set_yticks([])
    ax_fix.set_ylabel("fix", rotation=0, ha="right", va="center")
    for name, colour in FIX_COLOURS.items():
        ax_fix.plot([], [], color=colour, lw=6, label=name.replace("_", " "))
    ax_fix.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)
    dropped = frames[frames["status"] != "kept"]
    t0 = int(frames["stamp_ns"].min())
    edges = np.arange(0, (int(frames["stamp_ns"].max()) - t0) / 1e9 + DROP_BIN_S, DROP_BIN_S)
    bottom = np.zeros(max(len(edges) - 1, 0))
    centres = _clock(t0 + ((edges[:-1] + DROP_BIN_S / 2) * 1e9).astype(np.int64))
    for reason, part in dropped.groupby("reason"):
        counts, _ = np.histogram((part["stamp_ns"].to_numpy() - t0) / 1e9, edges)
        ax_drop.bar(centres, counts, width=DROP_BIN_S / 86400, bottom=bottom, label=str(reason))
        bottom += counts
    ax_drop.set_ylabel(f"clouds dropped\nper {DROP_BIN_S:g} s")
    if len(dropped):
        ax_drop.legend(loc="upper right", fontsize=7)
    else:
        ax_drop.text(0.5, 0.5, "no cloud dropped", transform=ax_drop.transAxes, ha="center")
    ax_drop.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M:%S"))
    ax_drop.set_xlabel("clock time (UTC)")
    for ax in (ax_d, ax_fix, ax_drop):
        ax.grid(alpha=0.25)
    return fig


def _png(fig: Figure) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=60)
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode()


def hough_thumbnail(image: np.ndarray) -> str:
    """The Hough image (rho down, theta across) as a small PNG data URI."""
    fig = Figure(figsize=(1.6, 1.6))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(image, cmap="viridis", vmin=0, vmax=1, aspect="auto")
    ax.set_axis_off()
    return _png(fig)


def cloud_thumbnail(points: np.ndarray, reach_m: float = 10.0) -> str:
    """The cloud seen from above (x forward = up), coloured by height, as a small PNG data URI."""
    fig = Figure(figsize=(1.6, 1.6))
    ax = fig.add_axes((0, 0, 1, 1))
    near = np.hypot(points[:, 0], points[:, 1]) <= reach_m
    p = points[near]
    z = p[:, 2]
    low, high = np.percentile(z, [2, 98]) if z.size else (0.0, 1.0)
    ax.scatter(-p[:, 1], p[:, 0], c=z, cmap="viridis", norm=Normalize(low, high), s=1.5, lw=0)
    ax.plot([0], [0], marker="^", color="#d62728", ms=5)
    ax.set_xlim(-reach_m, reach_m)
    ax.set_ylim(-reach_m, reach_m)
    ax.set_aspect("equal")
    ax.set_axis_off()
    return _png(fig)
