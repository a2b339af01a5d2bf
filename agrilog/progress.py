"""The one progress callback every stage takes: `progress(done, total)` or with a note.

The library never prints; a stage that has progress to report calls this with the units done so
far and the total, and may add a short note (training says its epoch and loss). The CLI's
progress bar accepts both forms, so a callback passes through every stage unchanged.
"""

from __future__ import annotations

from typing import Protocol

__all__ = ["ProgressFn", "staged"]


class ProgressFn(Protocol):
    """Told `done` of `total` units, and optionally a note on where the work stands."""

    def __call__(self, done: int, total: int, note: str | None = None, /) -> None:
        """Report progress; the note is optional."""


def staged(progress: ProgressFn | None, stage: str) -> ProgressFn | None:
    """`progress` with every report noted as part of `stage` (a pipeline of several stages).

    One bar over a pipeline restarts at each stage; the stage's name says which it is, and the
    stage's own note (training's epoch) follows it.
    """
    if progress is None:
        return None

    def report(done: int, total: int, note: str | None = None, /) -> None:
        progress(done, total, stage if note is None else f"{stage}: {note}")

    return report
