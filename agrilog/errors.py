"""One exception tree for everything agrilog refuses.

Every message names the file, topic or value at fault, so that the CLI can print it as a single
line and exit non-zero without a traceback.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn


class AgrilogError(Exception):
    """Root of every error agrilog raises on purpose."""


class LogReadError(AgrilogError):
    """A log file is missing, unreadable, damaged or of an unknown format."""

    def __init__(self, path: Path | str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason


class TopicNotFoundError(AgrilogError):
    """No topic of the message type a stage needs, or a named topic that is not in the log."""


class StampError(AgrilogError):
    """Timestamps that cannot be trusted (near 1970, going backwards)."""


class MessageDecodeError(AgrilogError):
    """A message whose content does not match its own description (e.g. PointCloud2 sizes)."""


class SchemaValidationError(AgrilogError):
    """A manifest, field file or config that does not follow its JSON Schema or version."""


class GeometryError(AgrilogError):
    """A field whose geometry cannot be used with the run (far away, crossing rows, ...)."""


class OutputExistsError(AgrilogError):
    """The output directory exists and replacing it was not asked for."""

    def __init__(self, path: Path | str) -> None:
        super().__init__(f"{path}: output exists already; pass --force to replace it")
        self.path = Path(path)


class ConfigError(AgrilogError):
    """An option value that makes no sense (negative rate, unknown format, ...)."""


class EmptyResultError(AgrilogError):
    """A stage that would produce nothing usable, with the reason why."""


__all__ = [
    "AgrilogError",
    "ConcurrentOutputError",
    "ConfigError",
    "EmptyResultError",
    "GeometryError",
    "LogReadError",
    "MessageDecodeError",
    "ModelFileError",
    "ModelMismatchError",
    "OutputExistsError",
    "SchemaValidationError",
    "StampError",
    "TopicNotFoundError",
    "TrainingError",
]


class TrainingError(AgrilogError):
    """Training cannot give a usable model (collapsed features, a single score value)."""


class ModelMismatchError(AgrilogError):
    """A model meets data made with other Hough parameters, or a model file is unusable."""


class ConcurrentOutputError(OutputExistsError):
    """Another process wrote the output while this one ran; this one's result is discarded."""

    def __init__(self, path: Path | str) -> None:
        AgrilogError.__init__(
            self,
            f"{path}: another agrilog process wrote it while this one ran; "
            "pass --force to replace it",
        )
        self.path = Path(path)


class ModelFileError(ModelMismatchError):
    """A model directory whose files are damaged, tampered with, or disagree with each other."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with a message that says truly what was kept and what was not written."""


EXIT_INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT), once the staging is cleaned up."""
EXIT_TERMINATED = 143
"""Exit code after SIGTERM (128 + SIGTERM): `kill`, `timeout`, a supervisor's stop."""

_TERMINATED: list[int] = []  # set by the handler: a plain list, as a handler takes no lock


# Extensions whose import runs Python from C++ (pybind11): an exception raised there, as a
# Ctrl-C is, ends in std::terminate (exit 134, "pybind11::error_already_set"): no line, no
# clean-up. An interrupt during their import waits for it to finish.
IMPORTS_NOT_TO_INTERRUPT = ("torch",)
RECHECK_S = 0.05


def _importing_uninterruptibly() -> bool:
    """Whether one of IMPORTS_NOT_TO_INTERRUPT is being imported (its module not yet run)."""
    for name in IMPORTS_NOT_TO_INTERRUPT:
        spec = getattr(sys.modules.get(name), "__spec__", None)
        if getattr(spec, "_initializing", False):
            return True
    return False


def _raise_interrupt(signum: int, frame: Any) -> None:
    """Ctrl-C or SIGTERM (`kill`, `timeout`, a supervisor's stop), raised as KeyboardInterrupt.

    SIGTERM is noted, for exit 143. Inside an import that must not be interrupted the signal is
    held, and looked at again every RECHECK_S from a timer, until that import is done.
    """
    if signum == getattr(signal, "SIGTERM", None):
        _TERMINATED.append(signum)
    if _importing_uninterruptibly() and hasattr(signal, "setitimer"):
        signal.signal(signal.SIGALRM, _raise_interrupt)
        signal.setitimer(signal.ITIMER_REAL, RECHECK_S)
        return
    raise KeyboardInterrupt


def stop_cleanly_on_signals() -> None:
    """Have Ctrl-C and SIGTERM end the command wherever they land: staging removed, one line.

    By default SIGTERM kills Python where it stands, leaving a half-written `.partial` staging
    folder beside every output (`timeout 60 agrilog demo` did); here it is raised as Ctrl-C and
    noted, for exit 143. An interrupt that lands in a callback from compiled code (numba's
    cache, through llvmlite) would be swallowed there and the work go on to replace the output
    the user meant to keep; it is raised again. A process started with the two signals blocked
    (a mask survives exec: a parent's thread that had them blocked when it started the command)
    would never see them, and run on to replace the output: they are unblocked. Either signal
    waits for the end of an import it would abort the process in (`IMPORTS_NOT_TO_INTERRUPT`).
    """
    signal.signal(signal.SIGINT, _raise_interrupt)
    if hasattr(signal, "SIGTERM"):
        signal.signal(signal.SIGTERM, _raise_interrupt)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    raise_swallowed_interrupts(_raise_interrupt)


def was_terminated() -> bool:
    """Whether this process's interrupt came from SIGTERM (exit 143) rather than Ctrl-C (130)."""
    return bool(_TERMINATED)


def ignore_signals_while_exiting() -> None:
    """The command is over: a Ctrl-C or SIGTERM now has nothing left to stop or clean up.

    Python's own teardown (torch, numba, pyarrow) takes about half a second after the last
    line; a signal then killed the process, and a shell read the finished command, its output
    whole on disk, as interrupted (130 or 143) with nothing said.
    """
    if hasattr(signal, "setitimer"):  # an interrupt held or raised again is moot now
        signal.setitimer(signal.ITIMER_REAL, 0)
    for name in ("SIGINT", "SIGTERM", "SIGALRM"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_IGN)


def exit_after_interrupt(code: int) -> NoReturn:
    """End the process with `code` now that an interrupt has been cleaned up after.

    CPython (3.11 to 3.13) notes an interrupt that once passed through an `exec` of a string,
    caught or not, and at exit kills the process with SIGINT instead of returning its code.
    rosbags builds its message decoders so, and `kill -TERM` then read as a Ctrl-C to whoever
    waited (-2, not 143). The output streams and the log file are flushed first; everything
    staged was already removed by the command's own clean-up.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def system_error_line(err: OSError) -> str:
    """An OSError as one line: the file, what the system said, and for a full disk what to do."""
    where = f"{err.filename}: " if err.filename else ""
    what = " ".join((err.strerror or str(err) or type(err).__name__).split())
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        what += " (free some space, or write the output elsewhere)"
    return where + what


def undecodable_name(path: str | Path) -> str | None:
    """A path whose name is not UTF-8, as `ls -b` shows its bytes; None for a UTF-8 name.

    run.json, manifests and parquet metadata are UTF-8 and cannot hold such a name (a byte a
    shell or a copy passed through), so it is refused before any work starts.
    """
    try:
        str(path).encode("utf-8")
    except UnicodeEncodeError:
        return os.fsencode(str(path)).decode("utf-8", "backslashreplace")
    return None


def caused_by_interrupt(err: BaseException) -> bool:
    """Whether a KeyboardInterrupt is behind `err`.

    Ctrl-C inside a compiled (numba) kernel surfaces as a SystemError ("returned a result with
    an exception set") whose context is the interrupt.
    """
    seen: set[int] = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False


def raise_swallowed_interrupts(handler: Callable[[int, Any], None]) -> None:
    """Have a Ctrl-C that a finalizer swallowed raised again, by `handler`, and printed nowhere.

    An interrupt that lands in a `__del__` (a parquet writer's) is lost there, with "Exception
    ignored" and a traceback on stderr, and the work goes on. The hook set here prints nothing
    and calls `handler` 10 ms later from a timer (an exception raised in the hook itself is
    swallowed too), so that the command sees the interrupt and stops as for any other.
    """

    def hook(unraisable: Any) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt) and hasattr(signal, "setitimer"):
            signal.signal(signal.SIGALRM, handler)
            signal.setitimer(signal.ITIMER_REAL, 0.01)
            return
        sys.__unraisablehook__(unraisable)

    sys.unraisablehook = hook
