"""One self-contained HTML page for a report: its own sections, then figures, provenance, warnings.

Images are embedded as data URIs and the report's JSON rides along in a script tag, so the file
opens on a laptop without a server and a script can read the numbers back out of it with
`JSON.parse(document.getElementById("report-data").textContent)`.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path
from typing import Any

STYLE = """body { font-family: system-ui, sans-serif; margin: 2rem auto; max-width: 1150px; color: #222; }
table { border-collapse: collapse; margin: 1rem 0; } td, th { border: 1px solid #ccc; padding: .3rem .6rem; text-align: right; }
th { background: #f0f0f0; } tr.smooth td { color: #6a3d9a; } img { max-width: 100%; }
code { font-size: .8em; } figure { margin: 1rem 0; }"""


def embed_image(path: Path) -> str:
    """A PNG as a data URI, so the HTML needs no files beside it."""
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def fmt_cell(value: Any, unit: str = "") -> str:
    """A report value for a table cell: a dash for none, % or a signed number with its unit."""
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.1%}" if unit == "%" else f"{value:+.2f}{unit}" if unit else f"{value:.3f}"
    return html.escape(str(value))


def script_json(data: Any) -> str:
    r"""JSON to place inside a <script> element, where HTML entities are not decoded.

    The element's text ends at the first `</script`, and `<!--` changes how it is parsed, so
    every `<` (which JSON allows only inside strings) is written as the escape `\u003c`:
    JSON.parse of the element's text gives `data` back unchanged.
    """
    return json.dumps(data).replace("<", "\\u003c")


def write_page(
    path: Path, *, title: str, body: str, report: dict[str, Any], images: dict[str, Path]
) -> None:
    """Write the page: `body` (trusted HTML built by the caller), figures, provenance, warnings."""
    provenance = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{html.escape(v['path'])}</td><td><code>{v['sha256']}</code></td></tr>"
        for k, v in report["inputs"].items()
    )
    warnings = "".join(f"<li>{html.escape(w)}</li>" for w in report["warnings"])
    figures = "".join(
        f"<figure><img src='{embed_image(p)}' alt='{html.escape(name)}'><figcaption>{html.escape(name)}</figcaption></figure>"
        for name, p in images.items()
    )
    document = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
{STYLE}
</style></head><body>
{body}
{figures}
<h2>Provenance</h2><table id="provenance">{provenance}</table>
<p>agrilog {html.escape(report["agrilog_version"])}, {html.escape(report["created"])}</p>
{f"<h2>Warnings</h2><ul>{warnings}</ul>" if warnings else ""}
<script type="application/json" id="report-data">{script_json(report)}</script>
</body></html>
"""
    path.write_text(document, encoding="utf-8")
