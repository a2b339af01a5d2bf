"""The options several commands share, declared once, and parsers for 'LAT,LON', 'x,y,z', '60-100'.

Each alias is one option with one help text: a command that takes it names the alias, so the
option reads and checks the same wherever it appears. Values are checked here where click can
(`min`), so a bad one is a usage error (exit 2) before any work starts.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from .choices import RuleKind


def floats(text: str, count: int, what: str, option: str) -> tuple[float, ...]:
    """Parse `count` comma-separated finite numbers, or fail naming the option."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(
            f"{option} {text!r}: expected {count} comma-separated finite numbers ({what})"
        )
    return values


def more_than_zero(value: float | None) -> float | None:
    """A Typer callback for a value that must exceed 0, a bound `min=` cannot state (exit 2)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"{value:g}: expected a finite number more than 0")
    return value


def a_right_angle_at_most(value: float) -> float:
    """A Typer callback for an angle in (0, 90] degrees (exit 2 outside it)."""
    if not 0 < value <= 90:
        raise typer.BadParameter(f"{value:g}: expected more than 0 and at most 90 degrees")
    return value


def a_share(value: float) -> float:
    """A Typer callback for a share in (0, 1] (exit 2 outside it)."""
    if not 0 < value <= 1:
        raise typer.BadParameter(f"{value:g}: expected a finite share in (0, 1]")
    return value


@contextlib.contextmanager
def usage_errors() -> Iterator[None]:
    """The library's refusals of a value that name their option first, as usage errors (exit 2).

    `simulate` and `demo` take the same simulation values; out of range, either says so as
    click says it of a range it checks itself.
    """
    from agrilog.errors import ConfigError

    try:
        yield
    except ConfigError as err:
        option, _, what = str(err).partition(" ")
        if not option.startswith("--"):
            raise
        raise typer.BadParameter(what, param_hint=option) from None


def span(text: str, option: str) -> tuple[float, float]:
    """'25' or '60-100' as (min, max), or fail naming the option."""
    if text.strip().startswith("-"):
        raise typer.BadParameter(f"{option} {text!r}: a length is positive (m)")
    try:
        values = [float(p) for p in text.split("-")]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(
            f"{option} {text!r}: expected a finite length or a range such as 60-100"
        )
    if len(values) == 2 and values[0] > values[1]:
        raise typer.BadParameter(f"{option} {text!r}: the range's low end comes first")
    return values[0], values[-1]


Force = Annotated[bool, typer.Option("--force", help="Replace OUT if it exists.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]
RunDir = Annotated[Path, typer.Argument(help="Run directory written by `agrilog ingest`.")]


ModelDir = Annotated[Path, typer.Option("--model", "-m", help="Model directory.")]
ModelArg = Annotated[Path, typer.Argument(help="Model directory written by `agrilog train`.")]
FieldRows = Annotated[
    Path,
    typer.Option(
        "--field", "-f", help="The field's rows (GeoJSON, CSV, GeoPackage, Shapefile or KML)."
    ),
]
ReviewShift = Annotated[
    float | None,
    typer.Option(
        "--shift",
        min=0.0,
        help="Metres of transition zone at each row end. Default: the shift the model's "
        "dataset was labelled with (model.json labels); another is refused unless "
        "--allow-label-mismatch.",
    ),
]
MinEvent = Annotated[
    float,
    typer.Option(min=0.0, help="Shortest in-row stretch below delta 0.5 listed as an event (s)."),
]
AllowLabelMismatch = Annotated[
    bool,
    typer.Option(
        "--allow-label-mismatch",
        help="Review at a --shift other than the model's, with a warning instead of a refusal.",
    ),
]
Workers = Annotated[
    int, typer.Option(min=1, help="Local worker processes, one log or run each at a time.")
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
