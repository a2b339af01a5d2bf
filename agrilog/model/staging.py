"""Where a training writes while it runs, and how `--resume` finds an interrupted one.

Each training stages in its own `.<name>.partial-<pid>-*/` (agrilog.manifest), so two trainings
of the same model never touch each other's files. A checkpoint after every finished epoch marks a
staging directory worth keeping: Ctrl-C keeps it, a kill leaves it, and `--resume` adopts the
newest one a dead process left. Without a finished epoch there is nothing to resume, and the
interruption says so.
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import torch

from agrilog.errors import ConfigError, OutputExistsError
from agrilog.manifest import (
    adopt_staging_dir,
    name_the_output,
    new_staging_dir,
    publish_dir,
    running_stagings,
)
from agrilog.model.store import MODEL_MANIFEST

CHECKPOINT = "checkpoint.pt"


def prepare(out_dir: Path, *, force: bool, resume: bool) -> Path:
    """The staging directory of this process (`.<name>.partial-<pid>-*`), new or adopted."""
    if not resume:
        return new_staging_dir(out_dir, force=force, manifest=MODEL_MANIFEST)
    if out_dir.exists() and not force:
        raise OutputExistsError(out_dir)
    adopted = adopt_staging_dir(out_dir, CHECKPOINT)
    if adopted is not None:
        return adopted
    running = running_stagings(out_dir, CHECKPOINT)
    if running:
        raise ConfigError(
            f"--resume: the training of {out_dir} is still running (process {running[0]}); "
            "wait for it, or stop it first"
        )
    raise ConfigError(
        f"--resume: no interrupted training of {out_dir} to resume (no "
        f".{out_dir.name}.partial-*/{CHECKPOINT} beside it: no epoch of an earlier training "
        "finished, or it was replaced)"
    )


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training; its message says truly whether --resume can continue it."""

    def __init__(self, message: str, *, resumable: bool) -> None:
        super().__init__(message)
        self.resumable = resumable


def interrupted(staging: Path, epochs: int) -> TrainingInterrupted:
    """Keep the staging directory if it holds a finished epoch, else remove it; say which."""
    try:
        epoch = int(torch.load(staging / CHECKPOINT, weights_only=True)["epoch"])
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError, KeyError, TypeError):
        epoch = 0
    if epoch < 1:
        shutil.rmtree(staging, ignore_errors=True)
        return TrainingInterrupted(
            "no epoch had finished, so nothing is kept and there is nothing to resume; "
            "rerun the command to start again",
            resumable=False,
        )
    return TrainingInterrupted(
        f"epoch {epoch} of {epochs}, the last finished, is kept for --resume", resumable=True
    )


def failed(staging: Path, out_dir: Path, err: BaseException) -> None:
    """After a failure, remove the staging, unless it is a checkpoint --resume refused to use.

    Refused settings (a typo in the options) should not cost the finished epochs: the checkpoint
    stays, and a resume with the right options adopts it again.
    """
    if not (isinstance(err, ConfigError) and (staging / CHECKPOINT).is_file()):
        shutil.rmtree(staging, ignore_errors=True)
    name_the_output(err, staging, out_dir)


def finish(partial: Path, out_dir: Path, *, force: bool) -> None:
    """Drop the checkpoint and move the finished model into place."""
    (partial / CHECKPOINT).unlink(missing_ok=True)
    publish_dir(partial, out_dir, force=force)
