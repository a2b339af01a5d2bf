"""The replay of the hybrid navigation: the three signals per pass, and one self-contained HTML."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from agrilog.evaluation.figures import zone_spans
from agrilog.evaluation.passes import broken_at_gaps
from agrilog.navigation.fusion import PAPER, VARIANCE
from agrilog.navigation.passes import FusionPass
from agrilog.reports.html import fmt_cell, write_page

COLOURS = {"lidar": "#1a9641", "gnss": "#2c7bb6", "fused": "#d7191c", "truth": "k"}


def write_fusion_plot(path: Path, passes: list[FusionPass], title: str) -> None:
    """Per pass: lateral and angular deviation of the three signals (and the truth), and delta."""
    fig = Figure(figsize=(11, 6.4 * len(passes) + 0.6), layout="constrained")
    panels = fig.subfigures(len(passes), 1, squeeze=False)[:, 0]
    for panel, p in zip(panels, passes, strict=True):
        f = p.frames
        t = f["t_s"].to_numpy() - f["t_s"].iloc[0]
        lateral_ax, heading_ax, delta_ax = panel.subplots(
            3, 1, sharex=True, height_ratios=[3, 2, 1.2]
        )
        for ax, kind, scale, unit in (
            (lateral_ax, "lateral_m", 100.0, "cm"),
            (heading_ax, "heading_rad", np.degrees(1.0), "deg"),
        ):
            zone_spans(ax, t, f["zone"].to_numpy())
            # Lines stop where the clouds stopped: no signal is drawn across a time without any.
            ax.plot(
                *broken_at_gaps(t, scale * f[f"gnss_{kind}"]),
                color=COLOURS["gnss"],
                lw=1.2,
                label="GNSS",
            )
            ax.plot(
                t, scale * f[f"lidar_{kind}"], ".", ms=2.5, color=COLOURS["lidar"], label="LiDAR"
            )
            ax.plot(
                *broken_at_gaps(t, scale * f[f"fused_{kind}"]),
                color=COLOURS["fused"],
                lw=1.6,
                label="fused",
            )
            truth = f"truth_{kind}"
            if truth in f and f[truth].notna().any():
                ax.plot(
                    *broken_at_gaps(t, scale * f[truth]),
                    "--",
                    color=COLOURS["truth"],
                    lw=1,
                    label="truth",
                )
            ax.set_ylabel(f"{kind.split('_')[0]} ({unit})")
            ax.grid(alpha=0.25)
            # Scaled to the rows' core: the turns' deviations would flatten the centimetres.
            core = f["zone"].to_numpy() == "in_row_core"
            if core.any():
                values = scale * f.loc[core, [f"fused_{kind}", f"gnss_{kind}"]].to_numpy()
                span = max(float(np.nanmax(np.abs(values))) * 2.5, 30.0 if unit == "cm" else 5.0)
                ax.set_ylim(-span, span)
        lateral_ax.legend(loc="upper right", fontsize=7, ncols=4)
        delta = f["delta_smooth"] if "delta_smooth" in f else f["delta"]
        zone_spans(delta_ax, t, f["zone"].to_numpy())
        delta_ax.plot(*broken_at_gaps(t, delta), color="#7b3294", lw=1.5, label="delta used")
        delta_ax.step(t, f["flag"].astype(float), where="post", color="0.4", lw=1, label="flag")
        delta_ax.set_ylim(-0.05, 1.05)
        delta_ax.set_ylabel("delta")
        delta_ax.set_xlabel("time since the start of the pass (s)")
        delta_ax.legend(loc="upper right", fontsize=7, ncols=2)
        delta_ax.grid(alpha=0.25)
        summary = ""
        row = p.errors.get("in_row")
        if row is not None and row.all_rms_lateral_m.get("gnss"):
            summary = (
                f": in-row lateral RMS fused {100 * (row.all_rms_lateral_m['fused'] or 0):.1f} cm,"
                f" GNSS {100 * row.all_rms_lateral_m['gnss']:.1f} cm"
            )
        panel.suptitle(f"row {p.row_id}, pass {p.index + 1}{summary}", fontsize=9)
    fig.suptitle(f"{title}   (shaded: transition zones)")
    fig.savefig(path, dpi=90)


# What "fused" means on the page, by `agrilog fuse --fusion`: the blend that made its numbers.
BLENDS = {
    PAPER: "the paper's equation (3), d = delta &middot; LiDAR + (1 &minus; delta) &middot; GNSS",
    VARIANCE: "the inverse-variance blend, d = w &middot; LiDAR + (1 &minus; w) &middot; "
    "(GNSS + c), w = delta &middot; var<sub>GNSS</sub> / (var<sub>GNSS</sub> + "
    "var<sub>LiDAR</sub>), the LiDAR's variance from the tracker's recent spread against GNSS "
    "and c the map's error as the confident LiDAR saw it, lateral only (<code>--fusion "
    "paper</code>: equation (3), weight delta; fusion.parquet holds both)",
}


def _cm(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def write_fusion_html(path: Path, report: dict[str, Any], images: dict[str, Path]) -> None:
    """One file, images embedded: the per-pass numbers, the plots, provenance."""
    rows = []
    for p in report["passes"]:
        errors = p["errors"]
        cells = [html.escape(p["row"]), p["index"] + 1, fmt_cell(p["lidar_coverage"], "%")]
        for scope in ("row", "in_row"):
            e = errors.get(scope)
            lateral = e["rms_lateral_m"] if e else {}
            cells += [_cm(lateral.get(name)) for name in ("lidar", "gnss", "fused")]
        e = errors.get("in_row")
        cells += [
            _cm(e["all_rms_lateral_m"]["gnss"]) if e else "–",
            _cm(e["all_rms_lateral_m"]["fused"]) if e else "–",
            _cm(p["lidar_minus_gnss_m"]),
            _cm(p["handover_step_m"]),
        ]
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    body = f"""<h1>Hybrid row following, replayed</h1>
<p>Run <b>{html.escape(report["run"])}</b>. Lateral deviation from the row as the LiDAR tracker, the
GNSS pose against the mapped row line, and their fusion, {BLENDS[report["config"]["fusion"]]}
(delta {html.escape(report["delta"])}). Errors against the truth in cm (RMS over the frames the LiDAR tracked;
"all": every frame, fused falling back to GNSS where the LiDAR lost the row).</p>
<table id="fusion"><tr><th rowspan="2">row</th><th rowspan="2">pass</th><th rowspan="2">LiDAR tracked</th>
<th colspan="3">row and ends: LiDAR / GNSS / fused</th><th colspan="3">in-row core: LiDAR / GNSS / fused</th>
<th colspan="2">in-row, all frames: GNSS / fused</th><th rowspan="2">LiDAR &minus; map (cm)</th><th rowspan="2">largest handover step (cm)</th></tr>
<tr><th>L</th><th>G</th><th>F</th><th>L</th><th>G</th><th>F</th><th>G</th><th>F</th></tr>{"".join(rows)}</table>"""
    write_page(
        path, title=f"agrilog fusion: {report['run']}", body=body, report=report, images=images
    )
