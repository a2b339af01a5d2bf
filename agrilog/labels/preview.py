"""`agrilog label --preview`: a sheet of Hough images beside their clouds, a label map, GeoJSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from agrilog.geo.field import Field
from agrilog.hough.transform import HoughParams, region_points
from agrilog.labels.zones import ANOMALOUS, LABELS, NORMAL, TRANSITION, row_zones
from agrilog.reports.figures import hide_overlapping, row_label
from agrilog.runs.run import Run

COLOURS = {NORMAL: "#1a9850", TRANSITION: "#fdae61", ANOMALOUS: "#d73027"}


def _sheet(
    path: Path,
    samples: pd.DataFrame,
    chosen: dict[int, tuple[np.ndarray, np.ndarray]],
    hough: HoughParams,
) -> None:
    rows = sorted(chosen, key=lambda i: (LABELS.index(samples.at[i, "label"]), i))
    fig = Figure(figsize=(3.2 * max(len(rows), 1), 6.4), layout="constrained")
    axes = fig.subplots(2, max(len(rows), 1), squeeze=False)
    for col, i in enumerate(rows):
        points, image = chosen[i]
        label = samples.at[i, "label"]
        top, bottom = axes[0, col], axes[1, col]
        xy = region_points(points, hough)
        top.scatter(points[:, 1], points[:, 0], s=0.2, c="0.75", rasterized=True)
        top.scatter(xy[:, 1], xy[:, 0], s=0.4, c=COLOURS[label], rasterized=True)
        top.set_xlim(hough.y_half_width * 1.6, -hough.y_half_width * 1.6)
        top.set_ylim(hough.x_range[0] - 3, hough.x_range[1] + 2)
        top.set_aspect("equal")
        top.set_title(
            f"{label}\nrow {samples.at[i, 'row_id']}, frame {samples.at[i, 'frame']}", fontsize=9
        )
        top.set_xlabel("y (m, left)")
        top.set_ylabel("x (m, ahead)")
        rho = hough.rho_limit
        bottom.imshow(
            image,
            origin="lower",
            aspect="auto",
            cmap="magma",
            vmin=0,
            vmax=1,
            extent=(0, 180, -rho, rho),
        )
        bottom.set_xlabel("theta (deg)")
        bottom.set_ylabel("rho (m)")
    fig.suptitle("Samples: region of interest (coloured) in the cloud, and its Hough image")
    fig.savefig(path, dpi=90)


def _map(
    path: Path, runs: list[Run], fields: list[Field], samples: pd.DataFrame, shift: float
) -> None:
    """One panel per run: rows, corridors, shifted end points and the labelled trajectory."""
    fig = Figure(figsize=(8 * len(runs), 7), layout="constrained")
    axes = fig.subplots(1, len(runs), squeeze=False)[0]
    labels = []  # each panel's row labels
    for ax, run, field in zip(axes, runs, fields, strict=True):
        texts = []
        labels.append(texts)
        for k, zone in enumerate(row_zones(field, shift)):
            xs, ys = zone.row.line.xy
            ax.plot(xs, ys, color="0.3", lw=1.2)
            ax.plot(*zone.corridor.exterior.xy, color="0.8", lw=0.6)
            if zone.shifted_ends is not None:
                (a, b), (c, d) = zone.shifted_ends
                ax.plot([a, c], [b, d], "k|", ms=10)
            texts.append(row_label(ax, k, zone.row.line, zone.row.row_id, color="0.3"))
        part = samples[samples["run"] == run.path.name]
        for label in LABELS:
            mine = part[part["label"] == label]
            ax.scatter(mine["x"], mine["y"], s=3, c=COLOURS[label], label=f"{label} ({len(mine)})")
        ax.set_aspect("equal", adjustable="datalim")
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_xlabel(f"easting (m, EPSG:{field.epsg})")
        ax.set_ylabel("northing (m)")
        ax.set_title(f"run {run.path.name}")
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"Labelled trajectory; | marks the end points shifted {shift:g} m inwards")
    for texts in labels:
        hide_overlapping(fig, texts)
    fig.savefig(path, dpi=90)


def _geojson(path: Path, runs: list[Run], samples: pd.DataFrame) -> None:
    features = []
    for run in runs:
        part = samples[samples["run"] == run.path.name]
        lon, lat = run.projection.to_lonlat(part["x"].to_numpy(), part["y"].to_numpy())
        for (_, s), a, b in zip(part.iterrows(), lon, lat, strict=True):
            features.append(
                {
                    "type": "Feature",
                    "geometry": {
                        "type": "Point",
                        "coordinates": [round(float(a), 9), round(float(b), 9)],
                    },
                    "properties": {
                        "run": s["run"],
                        "frame": int(s["frame"]),
                        "stamp_ns": int(s["stamp_ns"]),
                        "label": s["label"],
                        "split": s["split"],
                        "row_id": s["row_id"],
                    },
                }
            )
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}) + "\n")


def write_preview(
    out_dir: Path,
    runs: list[Run],
    *,
    fields: list[Field],
    samples: pd.DataFrame,
    chosen: dict[int, tuple[np.ndarray, np.ndarray]],
    hough: HoughParams,
    shift: float,
) -> None:
    """Write preview_samples.png, preview_map.png (a panel per run) and labels.geojson."""
    _sheet(out_dir / "preview_samples.png", samples, chosen, hough)
    _map(out_dir / "preview_map.png", runs, fields, samples, shift)
    _geojson(out_dir / "labels.geojson", runs, samples)
