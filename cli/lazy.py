"""The root group loads a command only when it runs: the listing comes from a table.

Building a Typer command reads its function's signature and builds every parameter, and the
command's module must be imported first; doing that for every command on every start was most
of `agrilog --help`. `LazyGroup` knows each command by a `CommandEntry` (name, where its
function lives, its one-line summary, an example). The root help and the completion of command
names list the entries; `agrilog X ...` imports X's module alone and builds X alone, with the
same conventions (`AgrilogCommand`, the example as epilog) as an eager group would.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, NamedTuple

import typer
from typer.core import TyperCommand

from .conventions import AgrilogCommand, AgrilogGroup

_LISTING = "agrilog.listing"  # ctx.meta key: set while help or completion only list commands


class CommandEntry(NamedTuple):
    """One command of the table: what the listing shows and where the command lives."""

    name: str
    target: str
    """`module:function`, imported only when the command runs or shows its own help."""
    summary: str
    """The first paragraph of the function's docstring (a test keeps them equal)."""
    example: str

    def function(self) -> Any:
        """The command's function, its module imported now."""
        module, _, attribute = self.target.partition(":")
        return getattr(importlib.import_module(module), attribute)


def build_command(entry: CommandEntry, rich_markup_mode: Any) -> TyperCommand:
    """The click command Typer builds for the entry's function, as the eager group built it."""
    single = typer.Typer(
        add_completion=False, rich_markup_mode=rich_markup_mode, pretty_exceptions_enable=False
    )
    single.command(entry.name, cls=AgrilogCommand, epilog=example_epilog(entry.example))(
        entry.function()
    )
    command = typer.main.get_command(single)
    assert isinstance(command, TyperCommand)
    return command


def example_epilog(example: str) -> str:
    """The epilog every command shows: one example that runs on the previous one's output."""
    return f"Example:\n\n  {example}"


def listed_command(entry: CommandEntry, rich_markup_mode: Any) -> AgrilogCommand:
    """What a listing needs of a command, its name and summary, without its parameters."""
    return AgrilogCommand(name=entry.name, help=entry.summary, rich_markup_mode=rich_markup_mode)


class LazyGroup(AgrilogGroup):
    """A root group over `entries`: lists them from the table, builds one when it is called.

    `commands` holds the listing's stand-ins (name and summary only), so that what reads it
    (the list of names, the "did you mean" of a mistyped command) needs no import;
    `get_command` builds the real command, except while the help or completion only lists.
    """

    entries: tuple[CommandEntry, ...] = ()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._by_name = {entry.name: entry for entry in self.entries}
        self._built: dict[str, TyperCommand] = {}
        for entry in self.entries:
            self.commands[entry.name] = listed_command(entry, self.rich_markup_mode)

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        """The command to run (built on first use), or its stand-in while only listing."""
        entry = self._by_name.get(cmd_name)
        if entry is None or ctx.meta.get(_LISTING):
            return self.commands.get(cmd_name)
        if cmd_name not in self._built:
            self._built[cmd_name] = build_command(entry, self.rich_markup_mode)
        return self._built[cmd_name]

    def format_help(self, ctx: Any, formatter: Any) -> None:
        """The root help, its commands listed from the table."""
        with listing(ctx):
            super().format_help(ctx, formatter)

    def shell_complete(self, ctx: Any, incomplete: str) -> list[Any]:
        """Command names (with their summaries) and root options that start with `incomplete`."""
        with listing(ctx):
            return super().shell_complete(ctx, incomplete)


@contextmanager
def listing(ctx: Any) -> Iterator[None]:
    """While inside, the group's `get_command` gives stand-ins, not built commands."""
    previous = ctx.meta.get(_LISTING, False)
    ctx.meta[_LISTING] = True
    try:
        yield
    finally:
        ctx.meta[_LISTING] = previous
