"""How the help screens and usage errors read: conventional metavars, help as written, `-h`.

Typer renders types as `<path>`, `<bool>` or `<list[str]>` and reads help text as rich markup,
which swallows anything in brackets (`[paper: 100]`, `agrilog[distributed]`). Every command is
built with `AgrilogCommand`, which gives its parameters the metavars click users know (PATH, N,
FLOAT, TEXT, a choice's values, none for a flag) and escapes the text it shows. A usage error
(an unknown option, a value out of range) is one line on stderr, as every other error is.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any, get_args, get_origin

import typer
from rich.markup import escape
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from agrilog.errors import undecodable_name

CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"]}
PYDANTIC_PREFIX = "Value error, "  # how Typer's pydantic coercion words a ValueError
LARGEST_QUANTITY = 1e9  # metres, seconds or degrees: a value past it is a typo or a probe

# click's usage error, or the copy of it that Typer carries since 0.2x (the one it raises).
_USAGE_ERROR = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")

_TYPE_NAMES = {int: "N", float: "FLOAT", str: "TEXT", Path: "PATH"}


def type_label(param: TyperArgument | TyperOption) -> str | None:
    """PATH, N, FLOAT, TEXT or [a|b|c]; None for a flag, which takes no value."""
    if isinstance(param, TyperOption) and (param.is_flag or param.count):
        return None
    desc = param.type_descriptor
    if desc.is_choice:
        values = (str(getattr(c, "value", c)) for c in desc.choices or ())
        return f"[{'|'.join(values)}]"
    if desc.is_path:
        return "PATH"
    annotation: Any = desc.annotation
    if get_origin(annotation) in (list, tuple):
        annotation = get_args(annotation)[0]
    return _TYPE_NAMES.get(annotation, "VALUE")


class ConventionalArgument(TyperArgument):
    """A positional shown as its name in capitals (LOG... for many), its type beside it."""

    @property
    def display_name_raw(self) -> str:
        """NAME, or NAME without its plural s when it takes many."""
        name = self.name.upper()
        return name.removesuffix("S") if self.nargs != 1 else name

    def _name(self) -> str:
        return self.display_name_raw + ("..." if self.nargs != 1 else "")

    def _rich_display_name(self) -> str:
        return self._name()

    def _usage_display_name(self) -> str:
        return self._name() if self.required else f"[{self._name()}]"

    def make_metavar(self, *args: Any, **kwargs: Any) -> str:
        """The name in usage lines and error messages."""
        return self._name()

    def display_type_rich(self, ctx: Any) -> str | None:
        """The type column of the help screen."""
        return type_label(self)


class ConventionalOption(TyperOption):
    """An option shown with a click-style metavar, or none when it is a flag."""

    def display_type_rich(self, ctx: Any) -> str | None:
        """The type column of the help screen."""
        return type_label(self)

    def process_value(self, ctx: Any, value: Any) -> Any:
        """Typer's value check, its message without the "Value error, " of pydantic's wording.

        A range check words nan as out of range ("should be greater than or equal to 0"): it
        is said to be no finite number, as an option without a range says it.
        """
        try:
            return super().process_value(ctx, value)
        except typer.BadParameter as err:
            if _not_finite(value):
                err.message = f"{value} is not a finite number."
            else:
                err.message = err.message.removeprefix(PYDANTIC_PREFIX)
            raise

    def make_metavar(self, *args: Any, **kwargs: Any) -> str:
        """The metavar in usage lines and error messages."""
        return type_label(self) or ""


def _not_finite(value: Any) -> bool:
    """Whether `value` (an option's text as given) is a number that is nan or infinite."""
    try:
        return not math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def escape_texts(command: TyperCommand | TyperGroup) -> None:
    """Show the command's help as written: brackets are text, not rich markup."""
    for param in command.params:
        if param.help:
            param.help = escape(param.help)
    for text in ("help", "short_help", "epilog"):
        if getattr(command, text):
            setattr(command, text, escape(getattr(command, text)))


def conventional(params: list[Any]) -> list[Any]:
    """The parameters, each shown with a conventional metavar unless it names its own."""
    for param in params:
        if param.metavar is None and type(param) is TyperArgument:
            param.__class__ = ConventionalArgument
        elif param.metavar is None and type(param) is TyperOption:
            param.__class__ = ConventionalOption
    return params


class AgrilogCommand(TyperCommand):
    """A Typer command whose help shows what its source says."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        escape_texts(self)

    def get_params(self, ctx: Any) -> list[Any]:
        """The parameters, help and completion options included, conventionally shown."""
        return conventional(super().get_params(ctx))

    def invoke(self, ctx: Any) -> Any:
        """Run the command once every value can be used (a usage error otherwise)."""
        refuse_unusable_values(ctx, self.params)
        return super().invoke(ctx)


def refuse_unusable_values(ctx: Any, params: list[Any]) -> None:
    """Values no option means anything with, which Typer's own checks let through.

    nan and inf pass every range check (a comparison with nan is false), and a finite 1e308
    overflows where metres become nanoseconds or geometry; no option's metres, seconds, degrees
    or shares come near `LARGEST_QUANTITY`. A path whose name is
    not UTF-8 (a byte the shell passed through) cannot be stored in a manifest or a parquet
    file's metadata, which are UTF-8: it is refused here rather than half-way through the work.
    """
    for param in params:
        value = ctx.params.get(param.name)
        for item in value if isinstance(value, list | tuple) else [value]:
            if isinstance(item, float) and not math.isfinite(item):
                raise typer.BadParameter(f"{item} is not a finite number.", ctx=ctx, param=param)
            if isinstance(item, float) and abs(item) > LARGEST_QUANTITY:
                raise typer.BadParameter(
                    f"{item:g} is beyond any quantity agrilog takes (at most {LARGEST_QUANTITY:g}).",
                    ctx=ctx,
                    param=param,
                )
            shown = undecodable_name(item) if isinstance(item, str | Path) else None
            if shown is not None:
                raise typer.BadParameter(
                    f"{shown} is not valid UTF-8; use a UTF-8 name.", ctx=ctx, param=param
                )


@contextlib.contextmanager
def one_line_usage_errors() -> Iterator[None]:
    """A usage error as one line that names the option or value and where help is, exit 2.

    Typer draws click's usage errors in a box under the usage line; every other refusal of
    agrilog is one `error:` line, and a script that reads stderr should not tell them apart.
    """
    try:
        yield
    except _USAGE_ERROR as err:
        if type(err).__name__ == "NoArgsIsHelpError":  # a bare command shows its help, as ever
            raise
        from ._common import err_console

        where = err.ctx.command_path if err.ctx is not None else "agrilog"
        line = f"{err.format_message().rstrip('.')}; see '{where} -h'"
        err_console.print(f"[bold red]error:[/] {escape(line)}", highlight=False, soft_wrap=True)
        logging.getLogger("agrilog.cli").error("error: %s", line)  # --log-file keeps it too
        raise typer.Exit(err.exit_code) from None


class AgrilogGroup(TyperGroup):
    """The root `agrilog` group, shown by the same conventions as its commands."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        escape_texts(self)

    def get_params(self, ctx: Any) -> list[Any]:
        """The parameters, help and completion options included, conventionally shown."""
        return conventional(super().get_params(ctx))

    def make_context(self, *args: Any, **kwargs: Any) -> Any:
        """The root's own options parsed (`agrilog --bogus`: one line)."""
        with one_line_usage_errors():
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx: Any) -> Any:
        """The command named and its options parsed and run (usage errors: one line)."""
        with one_line_usage_errors():
            return super().invoke(ctx)
