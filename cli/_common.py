"""What every command shares: one way to report errors, and a progress bar."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from agrilog.errors import AgrilogError
from agrilog.fleet import Outcome, failures_line

console = Console()
err_console = Console(stderr=True)

EXIT_FAILED = 1
"""Exit code of a refusal or a failed input (the error line names it)."""
EXIT_EMPTY = 3
"""Exit code of a command that ran to its end but produced nothing usable (no cloud kept, no
sample written, no frame scored): its output is written, whole, so the reasons can be read."""


def exit_empty(what: str) -> None:
    """Say on stderr that the command produced nothing usable, and exit with EXIT_EMPTY."""
    err_console.print(f"[bold yellow]empty:[/] {what}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=EXIT_EMPTY)


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn an AgrilogError into one line on stderr and exit code 1, never a traceback."""
    try:
        yield
    except AgrilogError as err:
        err_console.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        raise typer.Exit(code=EXIT_FAILED) from None
    except KeyboardInterrupt:
        err_console.print("[bold red]interrupted:[/] nothing was written", highlight=False)
        raise typer.Exit(code=130) from None


@contextlib.contextmanager
def progress_bar(description: str, *, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar driven by the library's (done, total) callbacks."""
    if not enabled:
        yield lambda done, total, note=None: None
        return
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=err_console, transient=True) as bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int, note: str | None = None) -> None:
            if note is None:
                bar.update(task, completed=done, total=total)
            else:
                bar.update(task, completed=done, total=total, description=f"{description}  {note}")

        yield update


def exit_on_failures(outcomes: Sequence[Outcome]) -> None:
    """Name every failed log or run and why, one per line, and exit 1 if any failed."""
    line = failures_line(outcomes)
    if line is None:
        return
    for o in outcomes:
        if not o.ok:
            err_console.print(
                f"[bold red]failed:[/] {o.name}: {o.error}", highlight=False, soft_wrap=True
            )
    err_console.print(f"[bold red]error:[/] {line.split(':')[0]}", highlight=False)
    raise typer.Exit(code=EXIT_FAILED)
