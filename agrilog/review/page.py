r"""report.html: one self-contained page for the field engineer, the report's JSON inside it.

The JSON sits in `<script type="application/json">` with every `<` written `\\u003c`, which
JSON.parse reads back as `<` and no HTML parser can take for the end of the script.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

from agrilog.reports.html import STYLE, embed_image

HOW_TO_READ = """<h2>How to read this</h2>
<p>The model's confidence <b>delta</b> says, for each LiDAR cloud, whether the scene looks like the
inside of a row the model was trained on: <b>delta &ge; 0.5</b> means the LiDAR row tracking can be
trusted there, below 0.5 it should not be (headlands, U-turns, and anything odd inside a row).
Inside the rows' core (more than the shift from either end) delta should stay high, so every
stretch there where it stays below 0.5 for at least the minimum time is an <b>event</b>. Events are
numbered in time order, the same number on the map, the timeline and in the list. The likely
cause is given only where a measured quantity supports it (the fix, dropped clouds, the cloud's
points against the run's own confident in-row clouds); a blank cause means the data does not say
why. Times are UTC clock time and seconds since the run's first cloud; positions along a row are
metres from its start point.</p>"""

EXTRA_STYLE = """td.left, th.left { text-align: left; } td img { display: block; width: 96px; height: 96px; }
.summary td { text-align: left; } .cause { color: #b30000; }"""


def _num(value: Any, digits: int = 1, unit: str = "") -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return html.escape(str(value)) + unit


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{value:.0%}"


def html_table(table_id: str, header: list[str], rows: list[list[str]]) -> str:
    """A table of trusted cells (escaped by the caller) with an id a test or script can find."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table id='{table_id}'><tr>{head}</tr>{body}</table>"


def embedded_json(report: dict[str, Any]) -> str:
    """The report's JSON, safe inside a script element."""
    return json.dumps(report, allow_nan=False).replace("<", "\\u003c")


def write_review_page(
    path: Path,
    report: dict[str, Any],
    *,
    map_png: Path,
    timelines: dict[str, Path],
    thumbnails: dict[int, tuple[str, str]],
) -> None:
    """Write the page; `thumbnails` maps an event number to its Hough and cloud data URIs."""
    esc = html.escape
    runs = report["runs"]
    summary = html_table(
        "summary",
        ["run", "logs", "date", "start (UTC)", "duration", "distance"],
        [
            [
                esc(r["name"]),
                "<br>".join(esc(s) for s in r["logs"]),
                esc(r["start_utc"][:10]),
                esc(r["start_utc"][11:19]),
                f"{r['duration_s'] / 60:.1f} min",
                f"{r['distance_m']:.0f} m",
            ]
            for r in runs
        ],
    )
    # With two models or more, a confident column each (the events are the first model's).
    names = [str(m["name"]) for m in report.get("models", [])]
    by_model = len(names) > 1
    rows = html_table(
        "rows",
        [
            "row",
            "role",
            "passes",
            "metres driven",
            "in-row time",
            *(
                [f"core time confident, {n}" for n in names]
                if by_model
                else ["core time confident"]
            ),
            "events",
            "event time",
        ],
        [
            [
                esc(r["row"]),
                esc(r["role"] or "–"),
                str(r["passes"]),
                f"{r['metres_driven']:.0f} m",
                f"{r['in_row_s']:.0f} s",
                *(
                    [_pct(v) for v in r.get("confident_share_by_model") or [r["confident_share"]]]
                    if by_model
                    else [_pct(r["confident_share"])]
                ),
                str(r["events"]),
                f"{r['event_s']:.1f} s",
            ]
            for r in report["rows"]
        ],
    )
    event_rows = []
    for e in report["events"]:
        hough, cloud = thumbnails.get(e["number"], ("", ""))
        event_rows.append(
            [
                f"<b>{e['number']}</b>",
                esc(e["run"]),
                esc(e["row"]),
                f"{esc(e['start_utc'][11:23])}<br>{e['start_run_s']:.1f} s",
                f"{e['duration_s']:.1f} s",
                f"{e['along_start_m']:.1f} m",
                f"{e['lat']:.6f}, {e['lon']:.6f}",
                _num(e["min_delta"], 2),
                _num(e["peak_score"], 3),
                f"<span class='cause'>{esc('; '.join(e['causes']))}</span>",
                f"<img src='{hough}' alt='Hough image of event {e['number']}'>" if hough else "",
                f"<img src='{cloud}' alt='cloud of event {e['number']}'>" if cloud else "",
            ]
        )
    events = html_table(
        "events",
        [
            "#",
            "run",
            "row",
            "start (UTC, run time)",
            "duration",
            "along row",
            "lat, lon",
            "min delta",
            "peak score",
            "likely cause",
            "Hough image",
            "cloud from above",
        ],
        event_rows,
    )
    coverage = html_table(
        "coverage",
        ["run", "row", "role", "pass", "start (UTC)", "direction", "metres", "confident", "events"],
        [
            [
                esc(c["run"]),
                esc(c["row"]),
                esc(c["role"] or "–"),
                str(c["pass"]),
                esc(c["start_utc"][11:19]),
                esc(c["direction"] or "–"),
                f"{c['metres_in_row']:.0f} m",
                _pct(c["confident_share"]),
                str(c["events"]),
            ]
            for c in report["coverage"]
        ],
    )
    models = ", ".join(
        f"<b>{esc(m['name'])}</b> ({esc(m['method'])}, validation ROC-AUC {_num(m['validation_auc'], 3)})"
        for m in report["models"]
    )
    compare = ""
    if report.get("disagreements") is not None:
        names = [m["name"] for m in report["models"]]
        compare = (
            "<h2>Where the models disagree</h2>"
            + html_table(
                "disagreements",
                ["run", "row", "start (UTC)", "duration", "along row", "trusted by"],
                [
                    [
                        esc(d["run"]),
                        esc(d["row"] or "–"),
                        esc(d["start_utc"][11:23]),
                        f"{d['duration_s']:.1f} s",
                        _num(d["along_start_m"], 1, " m"),
                        esc(d["trusted_by"]),
                    ]
                    for d in report["disagreements"]
                ],
            )
            + f"<p>In-row core time where {esc(names[0])} and {esc(names[1])} agree: {_pct(report['agreement_share'])}.</p>"
        )
    figures = "".join(
        f"<figure><img src='{embed_image(p)}' alt='timeline of {esc(name)}'><figcaption>timeline of {esc(name)}</figcaption></figure>"
        for name, p in timelines.items()
    )
    provenance = "".join(
        f"<tr><th>{esc(k)}</th><td class='left'>{esc(v['path'])}</td><td><code>{v['sha256']}</code></td></tr>"
        for k, v in report["inputs"].items()
    )
    warnings = "".join(f"<li>{esc(w)}</li>" for w in report["warnings"])
    body = f"""<h1>Review: where could the row tracking not be trusted?</h1>
{summary}
<p>Model {models}; field <b>{esc(report["field"]["name"])}</b> ({report["field"]["rows"]} rows).
{len(report["events"])} event(s) of at least {report["config"]["min_event_s"]:g} s below delta 0.5 in the rows' core.</p>
{HOW_TO_READ}
<h2>Map</h2>
<figure id="map"><img src='{embed_image(map_png)}' alt='map of the run coloured by delta'>
<figcaption>Every cloud coloured by delta (cividis: dark = not trusted, yellow = trusted); white
circles ringed in red are the events, numbered as in the list. Metres from the field's origin
({report["field"]["origin"]["lat"]:.6f}, {report["field"]["origin"]["lon"]:.6f}).</figcaption></figure>
<h2>Rows</h2>{rows}
<h2>Events</h2>{events if report["events"] else "<p id='events'>No event: delta stayed at or above 0.5 in every row's core.</p>"}
{compare}
<h2>Timelines</h2>{figures}
<h2>Every pass</h2>{coverage}
<h2>Provenance</h2><table id="provenance">{provenance}</table>
<p>agrilog {esc(report["agrilog_version"])}, {esc(report["created"])}</p>
{f"<h2>Warnings</h2><ul>{warnings}</ul>" if warnings else ""}"""
    document = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>agrilog review: {esc(", ".join(r["name"] for r in runs))}</title>
<style>
{STYLE}
{EXTRA_STYLE}
</style></head><body>
{body}
<script type="application/json" id="report-data">{embedded_json(report)}</script>
</body></html>
"""
    path.write_text(document, encoding="utf-8")
