"""What every command shares: one way to report errors, a progress bar, and the JSON output.

Only cheap modules are imported here: every command imports this module before it parses.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from rich.console import Console, ConsoleDimensions

from agrilog.errors import AgrilogError, system_error_line

if TYPE_CHECKING:
    from agrilog.fleet import Outcome
    from agrilog.progress import ProgressFn

log = logging.getLogger(__name__)  # records what the console said, for --log-file
PIPED_WIDTH = 10_000
"""Width of stdout when it is not a terminal: a piped table keeps its cells whole."""


class OutputConsole(Console):
    """A console that is as wide as the terminal, or practically unbounded when piped.

    Piped, even an exported COLUMNS (which rich would honour) does not cut the cells: what reads
    a pipe is a program or a file, not a terminal of that width. A width set in code still wins.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._width_in_code: int | None = kwargs.get("width")

    @property
    def size(self) -> ConsoleDimensions:
        dims = super().size
        if self._width_in_code is None and not self.is_terminal:
            return ConsoleDimensions(PIPED_WIDTH, dims.height)
        return dims

    @size.setter
    def size(self, new_size: tuple[int, int]) -> None:
        self._width, self._height = new_size
        self._width_in_code = new_size[0]


JsonFlag = Annotated[
    bool,
    typer.Option(
        "--json",
        help="Print the summary as one JSON object on stdout (its JSON Schema: "
        "schemas/cli-<this command>.schema.json).",
    ),
]

console = OutputConsole()
err_console = Console(stderr=True)

EXIT_FAILED = 1
"""Exit code of a refusal or a failed input (the error line names it)."""
EXIT_EMPTY = 3
"""Exit code of a command that ran to its end but produced nothing usable (no cloud kept, no
sample written, no frame scored): its output is written, whole, so the reasons can be read."""


def exit_empty(what: str) -> None:
    """Say on stderr that the command produced nothing usable, and exit with EXIT_EMPTY."""
    err_console.print(f"[bold yellow]empty:[/] {what}", highlight=False, soft_wrap=True)
    log.warning("empty: %s", what)
    raise typer.Exit(code=EXIT_EMPTY)


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn an AgrilogError into one line on stderr and exit code 1, never a traceback."""
    try:
        yield
    except AgrilogError as err:
        err_console.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        log.error("error: %s", err)
        raise typer.Exit(code=EXIT_FAILED) from None


@contextlib.contextmanager
def reported_interrupts() -> Iterator[None]:
    """Turn Ctrl-C or SIGTERM, wherever it lands, into one line that says what was kept.

    The root command wraps everything in it, imports and printing included. What a command
    finished before the interrupt is whole and kept (outputs are renamed into place only when
    complete); the line names it, so that "nothing was written" is never said of a run on disk.
    """
    from agrilog.errors import Interrupted, caused_by_interrupt

    before = len(_published())
    try:
        yield
    except Interrupted as err:
        report_interrupt(str(err))
    except KeyboardInterrupt:
        report_interrupt(_what_was_kept(_published()[before:]))
    except typer.Exit:  # raised while handling an interrupt, whose line it has printed
        raise
    except Exception as err:
        # Ctrl-C inside a numba kernel (a SystemError over it), or inside a library that raised
        # its own error while the interrupt was unwinding it: torch's ONNX exporter, stopped in
        # its lazy imports, says "module 'torch._dynamo' has no attribute 'exc'" over it.
        if not caused_by_interrupt(err):
            raise
        report_interrupt(_what_was_kept(_published()[before:]))


@contextlib.contextmanager
def reported_system_errors() -> Iterator[None]:
    """Turn an OSError no check foresaw into one line that says what was kept, and exit 1.

    A full disk, a read-only mount, a lost network share. Every output is staged and renamed
    into place only when whole, so the staging is gone by the time the error arrives here; the
    traceback goes to the log (-vv, --log-file) only.
    """
    before = len(_published())
    try:
        yield
    except BrokenPipeError:  # `agrilog inspect LOG | head`: click's own quiet exit, as ever
        raise
    except OSError as err:
        line, kept = system_error_line(err), _what_was_kept(_published()[before:])
        err_console.print(f"[bold red]error:[/] {line}; {kept}", highlight=False, soft_wrap=True)
        log.error("error: %s; %s", line, kept)
        log.debug("the system error", exc_info=True)
        raise typer.Exit(code=EXIT_FAILED) from None


def _published() -> Sequence[Path]:
    """What this process has finished writing (none before the library's manifest is loaded)."""
    manifest = sys.modules.get("agrilog.manifest")
    return manifest.published_outputs() if manifest is not None else ()


def _what_was_kept(written: Sequence[Path]) -> str:
    if not written:
        return "nothing was written"
    verb = "is" if len(written) == 1 else "are"
    return (
        f"{', '.join(map(str, written))} had been written whole and {verb} kept; nothing else was"
    )


def report_interrupt(what: str) -> NoReturn:
    """Say on stderr that Ctrl-C or SIGTERM stopped the command and what was kept (`what`)."""
    from agrilog.errors import EXIT_INTERRUPTED, EXIT_TERMINATED, was_terminated

    word, code = (
        ("terminated", EXIT_TERMINATED) if was_terminated() else ("interrupted", EXIT_INTERRUPTED)
    )
    err_console.print(f"[bold red]{word}:[/] {what}", highlight=False, soft_wrap=True)
    log.error("%s: %s", word, what)
    raise typer.Exit(code=code) from None


def refuse_bad_output(out: Path, *, force: bool) -> None:
    """The library's `check_output_dir`, before a command imports torch and the rest of it.

    The library checks again (for its own callers); here a wrong `--out` costs a fraction of a
    second instead of the seconds the imports take.
    """
    from agrilog.manifest import check_output_dir

    with reported_errors():
        check_output_dir(out, force=force)


def refuse_bad_input(paths: Path | Sequence[Path], kind: str) -> None:
    """The library's first check of a run, dataset or model directory, before the imports.

    A mistyped model or dataset (or a run given in its place) is refused in a fraction of a
    second instead of after the seconds torch takes to load; the loader checks again.
    """
    from agrilog.manifest import read_input_manifest

    with reported_errors():
        for path in [paths] if isinstance(paths, Path) else paths:
            read_input_manifest(path, kind)


@contextlib.contextmanager
def progress_bar(description: str, *, enabled: bool = True) -> Iterator[ProgressFn]:
    """A rich progress bar driven by the library's callbacks (agrilog.progress.ProgressFn).

    Drawn only on a terminal: redirected to a file or a pipe, a bar is noise (and rich leaves
    an empty line where it stood, right above any error line).
    """
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    if not enabled or not err_console.is_terminal:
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
    from agrilog.fleet import failures_line

    line = failures_line(outcomes)
    if line is None:
        return
    for o in outcomes:
        if not o.ok:
            # Most errors start with the path they are about: the name once is enough.
            said = str(o.error)
            line_of = said if said.startswith(f"{o.name}:") else f"{o.name}: {said}"
            err_console.print(f"[bold red]failed:[/] {line_of}", highlight=False, soft_wrap=True)
    err_console.print(f"[bold red]error:[/] {line.split(':')[0]}", highlight=False)
    raise typer.Exit(code=EXIT_FAILED)


def print_warnings(warnings: Sequence[str]) -> None:
    """Each warning of a result on its own line on stderr, after the summary."""
    for warning in warnings:
        err_console.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)


def print_json(summary: dict[str, Any]) -> None:
    """The command's summary as one JSON object on stdout (`--json`): nothing else goes there.

    Its warnings, wherever the object holds them (a run's, a report's), are also said on
    stderr, as without --json: a script that keeps stdout still shows them to its user.
    """
    typer.echo(json.dumps(summary, indent=2, default=str))
    print_warnings(list(dict.fromkeys(_warnings_in(summary))))


def _warnings_in(value: Any) -> list[str]:
    if isinstance(value, dict):
        own = value.get("warnings")
        found = [w for w in own if isinstance(w, str)] if isinstance(own, list) else []
        return found + [w for k, v in value.items() if k != "warnings" for w in _warnings_in(v)]
    if isinstance(value, list):
        return [w for v in value for w in _warnings_in(v)]
    return []
