"""Parsers for the option values that are more than a number: 'LAT,LON', 'x,y,z', '60-100'."""

from __future__ import annotations

from typing import Annotated

import typer

from .choices import RuleKind


def floats(text: str, count: int, what: str) -> tuple[float, ...]:
    """Parse `count` comma-separated numbers, or fail naming the option."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise typer.BadParameter(
            f"{text!r}: expected {count} comma-separated numbers ({what})"
        ) from None
    if len(values) != count:
        raise typer.BadParameter(f"{text!r}: expected {count} comma-separated numbers ({what})")
    return values


def span(text: str) -> tuple[float, float]:
    """'25' or '60-100' as (min, max)."""
    parts = text.split("-")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise typer.BadParameter(f"{text!r}: expected a length or a range such as 60-100") from None
    if len(values) == 1:
        return values[0], values[0]
    if len(values) != 2 or values[0] > values[1]:
        raise typer.BadParameter(f"{text!r}: expected a length or a range such as 60-100")
    return values[0], values[1]


Workers = Annotated[
    int, typer.Option(help="Local worker processes, one log or run each at a time.")
]
Scheduler = Annotated[
    str | None,
    typer.Option(
        help="Run on a Dask cluster instead (tcp://host:8786; needs agrilog[distributed] and "
        "paths every worker sees)."
    ),
]
Rule = Annotated[
    RuleKind | None,
    typer.Option(
        "--rule",
        help="Decision rule turning scores into delta: steady (log-score band with hysteresis, "
        "agrilog's default) or paper (Nehme et al.'s); default: the one the model names.",
        show_default=False,
    ),
]
