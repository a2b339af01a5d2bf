"""The review of a test row: timeline (the paper's Fig. 10), map, and one self-contained HTML."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from agrilog.evaluation.passes import CORE, TRANSITION, UTURN, PassReport, broken_at_gaps
from agrilog.geo.field import Field
from agrilog.reports.figures import hide_overlapping, row_label
from agrilog.reports.html import fmt_cell, write_page

ZONE_COLOURS = {CORE: "#d9f0d3", TRANSITION: "#fee8c8", UTURN: "#f4f4f4"}


def zone_spans(ax, t: np.ndarray, zones: np.ndarray) -> None:
    """Shade the transition zones of a time axis."""
    change = np.flatnonzero(zones[1:] != zones[:-1]) + 1
    starts, ends = np.r_[0, change], np.r_[change, len(zones)]
    for a, b in zip(starts, ends, strict=True):
        if zones[a] == TRANSITION:
            ax.axvspan(t[a], t[min(b, len(t) - 1)], color=ZONE_COLOURS[TRANSITION], lw=0)


def write_timeline(path: Path, passes: list[PassReport], title: str) -> None:
    """`timeline_figure` as a PNG."""
    timeline_figure(passes, title).savefig(path, dpi=100)


def timeline_figure(passes: list[PassReport], title: str) -> Figure:
    """Delta, the in-row flag and the scaled raw score against time, one panel per pass."""
    fig = Figure(figsize=(11, 3.4 * len(passes) + 0.6), layout="constrained")
    axes = fig.subplots(len(passes), 1, squeeze=False)[:, 0]
    for ax, p in zip(axes, passes, strict=True):
        f = p.frames
        t = f["t_s"].to_numpy() - f["t_s"].iloc[0]
        zone_spans(ax, t, f["zone"].to_numpy())
        score = f["score"].to_numpy()
        upper = p.rule_upper if p.rule_upper > 0 else max(float(np.max(score)), 1e-9)
        # The lines stop where the clouds stopped: nothing was scored across an outage.
        smooth = f["delta_smooth"] if "delta_smooth" in f else np.zeros(len(f))
        t_lines, score_line, delta_line, smooth_line = broken_at_gaps(
            t, np.clip(score / upper, 0, 1.5), f["delta"], smooth
        )
        ax.plot(
            t_lines,
            score_line,
            color="0.55",
            lw=1,
            label="raw score / the score where the rule is sure of an anomaly",
        )
        ax.step(
            t,
            f["flag"].astype(float),
            where="post",
            color="#2c7bb6",
            lw=2,
            label=f"in-row flag ({p.flag_source})",
        )
        ax.plot(t_lines, delta_line, color="#d7191c", lw=2, label="confidence delta")
        if "delta_smooth" in f:
            ax.plot(
                t_lines,
                smooth_line,
                color="#7b3294",
                lw=1.5,
                ls="--",
                label=f"delta, smoothed (tau {p.smooth_tau:g} s)",
            )
        ax.axhline(0.5, color="k", lw=0.6, ls=":")
        for shifted in p.shifted_end_times:
            ax.axvline(shifted - f["t_s"].iloc[0], color="0.3", lw=0.8, ls="--")
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(-0.05, 1.55)
        ax.set_xlabel("time since the start of the pass (s)")
        ax.set_ylabel("delta, flag, score")
        m = p.metrics
        ax.set_title(
            f"row {p.row_id}, pass {p.index + 1}: {_rise_words(m.rise_lead_s)}; "
            f"{_pct(m.in_row_confident)} of in-row core time confident, {_pct(m.uturn_unconfident)} of "
            f"U-turn time not; {m.extra_crossings} extra crossing(s)",
            fontsize=9,
        )
        ax.legend(loc="upper right", fontsize=7, ncols=2)
        ax.grid(alpha=0.25)
    fig.suptitle(f"{title}   (shaded: transition zones; dashed: end points shifted inwards)")
    return fig


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:.1%}"


def map_figure(passes: list[PassReport], field: Field, epsg: int) -> Figure:
    """The passes' trajectory over the rows, coloured by delta."""
    fig = Figure(figsize=(9, 7), layout="constrained")
    ax = fig.subplots()
    texts = []
    for k, row in enumerate(field.rows):
        xs, ys = row.line.xy
        ax.plot(xs, ys, color="0.35", lw=1)
        texts.append(row_label(ax, k, row.line, row.row_id, color="0.35"))
    norm, cmap = Normalize(0, 1), colormaps["RdYlGn"]
    points = None
    for p in passes:
        f = p.frames
        points = ax.scatter(f["x"], f["y"], c=f["delta"], cmap=cmap, norm=norm, s=6)
    if points is not None:
        fig.colorbar(points, ax=ax, label="confidence delta")
    ax.set_aspect("equal", adjustable="datalim")
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.set_xlabel(f"easting (m, EPSG:{epsg})")
    ax.set_ylabel("northing (m)")
    ax.set_title("Row passes coloured by the confidence delta")
    hide_overlapping(fig, texts)
    return fig


def write_map(path: Path, passes: list[PassReport], field: Field, epsg: int) -> None:
    """Draw `map_figure` into `path`."""
    map_figure(passes, field, epsg).savefig(path, dpi=100)


def write_html(path: Path, report: dict[str, Any], images: dict[str, Path]) -> None:
    """One file, images embedded: opens on a laptop without a server."""
    rows = []
    for p in report["passes"]:
        m = p["metrics"]
        rows.append(
            "<tr>"
            + "".join(
                f"<td>{cell}</td>"
                for cell in (
                    html.escape(p["row"]),
                    p["index"] + 1,
                    fmt_cell(m["rise_lead_s"], " s"),
                    fmt_cell(m["rise_lead_m"], " m"),
                    fmt_cell(m["fall_lead_s"], " s"),
                    fmt_cell(m["in_row_confident"], "%"),
                    fmt_cell(m["uturn_unconfident"], "%"),
                    m["extra_crossings"],
                    fmt_cell(m.get("soft_share"), "%"),
                    fmt_cell(m["auc"]),
                )
            )
            + "</tr>"
        )
        for kind, r in p.get("rules", {}).items():
            rows.append(
                f"<tr class='rule'><td colspan='2'>raw delta, {html.escape(kind)} rule</td>"
                f"<td>{fmt_cell(r['rise_lead_s'], ' s')}</td><td>{fmt_cell(r['rise_lead_m'], ' m')}</td>"
                f"<td>{fmt_cell(r['fall_lead_s'], ' s')}</td><td>{fmt_cell(r['in_row_confident'], '%')}</td>"
                f"<td>{fmt_cell(r['uturn_unconfident'], '%')}</td><td>{r['extra_crossings']}</td>"
                f"<td>{fmt_cell(r.get('soft_share'), '%')}</td><td></td></tr>"
            )
        if p.get("smoothed"):
            s = p["smoothed"]
            rows.append(
                f"<tr class='smooth'><td colspan='2'>smoothed, tau {p['smooth_tau_s']:g} s</td>"
                f"<td>{fmt_cell(s['rise_lead_s'], ' s')}</td><td>{fmt_cell(s['rise_lead_m'], ' m')}</td>"
                f"<td>{fmt_cell(s['fall_lead_s'], ' s')}</td><td>{fmt_cell(s['in_row_confident'], '%')}</td>"
                f"<td>{fmt_cell(s['uturn_unconfident'], '%')}</td><td>{s['extra_crossings']}</td>"
                f"<td>{fmt_cell(s.get('soft_share'), '%')}</td><td></td></tr>"
            )
    body = f"""<h1>Confidence in the LiDAR row tracking</h1>
<p>Run <b>{html.escape(report["run"])}</b>, model <b>{html.escape(report["model"]["method"])}</b>
(validation ROC-AUC {fmt_cell(report["model"]["validation_auc"])}), delta by the {html.escape(str(report["model"].get("rule_used", "paper")))} rule, in-row flag from {html.escape(report["flag_source"])}.
delta &ge; 0.5 means the LiDAR tracking can be trusted.</p>
<table id="metrics"><tr><th>row</th><th>pass</th><th>delta rose before flag</th><th>(distance)</th>
<th>delta fell before flag</th><th>in-row core time confident</th><th>U-turn time not confident</th>
<th>extra crossings</th><th>soft band (0.1 &lt; delta &lt; 0.9)</th><th>ROC-AUC</th></tr>{"".join(rows)}</table>"""
    write_page(
        path, title=f"agrilog review: {report['run']}", body=body, report=report, images=images
    )


def _rise_words(lead_s: float | None) -> str:
    """When delta rose against the in-row flag, in words that need no sign convention."""
    if lead_s is None:
        return "no rise of delta and of the flag to compare"
    if abs(lead_s) < 0.05:
        return "delta rose with the flag"
    return f"delta rose {abs(lead_s):.1f} s {'before' if lead_s > 0 else 'after'} the flag"
