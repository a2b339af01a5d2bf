"""`-v/--verbose` and `--log-file`: the library's loggers, shown on stderr or kept in a file.

The library logs through `logging.getLogger(__name__)` (topic choices, drop counts, epochs);
nothing is shown unless asked, since the summaries already say what a person needs. A log file
records at least the steps, with times, so that a field engineer can send what happened.
"""

from __future__ import annotations

import logging
import re
import sys
from pathlib import Path

from agrilog import __version__
from agrilog.errors import ConfigError

_OWN = "_agrilog_cli_handler"  # marks the handlers installed here, so a rerun replaces them
LEVELS = {0: logging.WARNING, 1: logging.INFO}


class _LogFile(logging.FileHandler):
    """--log-file: a write that fails (a full disk) is said once, on stderr, not per record."""

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 (logging's name)
        error = sys.exc_info()[1]
        if not getattr(self, "failed", False):
            self.failed = True
            sys.stderr.write(f"warning: --log-file {self.baseFilename}: {error}; not logged\n")


LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
# How a line LOG_FORMAT writes begins: the time, the level, one of agrilog's loggers.
LOG_LINE = re.compile(rb"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} [A-Z]+ agrilog")


def check_log_file(path: Path) -> None:
    """Refuse to append to a file that is not empty and not an earlier --log-file.

    A wrong path would otherwise add text lines to the end of a log, a field file or a table
    (an MCAP with lines after its footer no longer opens).
    """
    try:
        with path.open("rb") as stream:
            head = stream.read(64)
    except OSError:
        return  # a new file, or one whose problem opening it for the log will name
    if head and not LOG_LINE.match(head):
        raise ConfigError(
            f"--log-file {path}: the file exists and is not an agrilog log; name a new file, "
            "or one an earlier --log-file wrote"
        )


def configure_logging(verbose: int, log_file: Path | None) -> None:
    """Route the `agrilog` loggers to stderr at the level -v asks, and to LOG_FILE if given."""
    logger = logging.getLogger("agrilog")
    for handler in [h for h in logger.handlers if getattr(h, _OWN, False)]:
        logger.removeHandler(handler)
        handler.close()
    shown = LEVELS.get(verbose, logging.DEBUG)
    handlers: list[logging.Handler] = []
    if verbose:
        from ._common import err_console

        stderr: logging.Handler
        if err_console.is_terminal:
            from rich.logging import RichHandler

            stderr = RichHandler(console=err_console, show_path=False, show_time=False)
        else:  # a file or a pipe: one unwrapped line per message, to grep
            stderr = logging.StreamHandler(sys.stderr)
            stderr.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
        stderr.setLevel(shown)
        stderr.addFilter(lambda record: not record.name.startswith(__package__))  # shown already
        handlers.append(stderr)
    if log_file is not None:
        check_log_file(log_file)
        try:
            to_file = _LogFile(log_file, encoding="utf-8")
        except OSError as err:
            raise ConfigError(f"--log-file {log_file}: {err.strerror}") from None
        to_file.setLevel(min(shown, logging.INFO))
        to_file.setFormatter(logging.Formatter(LOG_FORMAT))
        handlers.append(to_file)
    for handler in handlers:
        setattr(handler, _OWN, True)
        logger.addHandler(handler)
    logger.setLevel(min([h.level for h in handlers], default=logging.WARNING))
    if log_file is not None:
        logging.getLogger(__name__).info("agrilog %s: %s", __version__, " ".join(sys.argv))
