"""On-disk contracts shared by every stage: atomic output directories, sha256, JSON manifests.

Each stage writes a directory with a JSON manifest (`run.json`, `dataset.json`, ...) that carries
`schema_version`, the agrilog version, the config that made it and the sha256 of its inputs, and
is validated against the JSON Schema of the same name in `agrilog.schemas`.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from datetime import datetime, timezone
from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Any

import jsonschema

from agrilog import __version__
from agrilog.errors import AgrilogError, OutputExistsError, SchemaValidationError

SCHEMA_VERSION = 1


def sha256_of(path: Path) -> str:
    """Return the sha256 of a file, or of a directory's files in name order (rosbag2 dirs)."""
    digest = hashlib.sha256()
    paths = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for file in paths:
        if path.is_dir():
            digest.update(file.relative_to(path).as_posix().encode())
        with file.open("rb") as stream:
            for block in iter(lambda s=stream: s.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def fresh_output_dir(target: Path, *, force: bool = False) -> Path:
    """Create `target` empty (replacing it only with `force`), for multi-stage outputs.

    Each stage inside then writes its own directory atomically, so every path a manifest records
    is final, and an interruption leaves whole stages behind, never a half-written one.
    """
    target = Path(target)
    if target.exists() and not force:
        raise OutputExistsError(target)
    try:
        if target.exists():
            shutil.rmtree(target)
        target.mkdir(parents=True)
    except OSError as err:
        raise AgrilogError(
            f"{target}: cannot create the output directory ({err.strerror})"
        ) from err
    return target


def _remove_orphans(parent: Path, name: str) -> None:
    """Staging and trash directories left by killed processes (their pid is in the name)."""
    for kind in ("partial", "old"):
        for leftover in parent.glob(f".{glob.escape(name)}.{kind}-*"):
            pid = leftover.name[len(f".{name}.{kind}-") :].split("-")[0]
            if pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(leftover, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextlib.contextmanager
def atomic_output_dir(target: Path, *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling directory that replaces `target` only if the block succeeds.

    An interrupted or failing stage therefore leaves the previous output, or none, never a
    half-written one.
    """
    target = Path(target)
    if target.exists() and not force:
        raise OutputExistsError(target)
    parent = target.parent if str(target.parent) else Path()
    try:
        parent.mkdir(parents=True, exist_ok=True)
        _remove_orphans(parent, target.name)
        staging = Path(
            tempfile.mkdtemp(prefix=f".{target.name}.partial-{os.getpid()}-", dir=parent)
        )
        staging.chmod(0o755)
    except OSError as err:
        raise AgrilogError(
            f"{target}: cannot create the output directory ({err.strerror})"
        ) from err
    try:
        yield staging
        if target.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-{os.getpid()}-", dir=parent))
            target.rename(trash / target.name)
            staging.rename(target)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            staging.rename(target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def manifest_header(kind: str, config: dict[str, Any]) -> dict[str, Any]:
    """Return the fields every manifest starts with."""
    return {
        "kind": kind,
        "schema_version": SCHEMA_VERSION,
        "agrilog_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "config": config,
    }


@cache
def load_schema(name: str) -> dict[str, Any]:
    """Load `schemas/<name>.schema.json` from the installed package."""
    text = files("agrilog.schemas").joinpath(f"{name}.schema.json").read_text(encoding="utf-8")
    return json.loads(text)


def validate(document: Any, schema_name: str, *, where: str) -> None:
    """Validate a document against a bundled schema; the error names `where` and the field."""
    validator = jsonschema.Draft202012Validator(load_schema(schema_name))
    error = jsonschema.exceptions.best_match(validator.iter_errors(document))
    if error is not None:
        location = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise SchemaValidationError(f"{where}: {location}: {error.message}")


def write_manifest(path: Path, document: dict[str, Any], schema_name: str) -> None:
    """Validate, then write a manifest as indented JSON."""
    validate(document, schema_name, where=str(path))
    path.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def read_manifest(path: Path, schema_name: str) -> dict[str, Any]:
    """Read a manifest, refusing another schema version before anything else is checked."""
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise SchemaValidationError(f"{path}: not found") from err
    except (OSError, json.JSONDecodeError) as err:
        raise SchemaValidationError(f"{path}: not readable JSON ({err})") from err
    if not isinstance(document, dict):
        raise SchemaValidationError(f"{path}: not a JSON object ({_json_kind(document)})")
    version = document.get("schema_version")
    if version != SCHEMA_VERSION:
        raise SchemaValidationError(
            f"{path}: schema_version {version!r} is not {SCHEMA_VERSION}, the version this "
            f"agrilog {__version__} reads; re-create it with this version"
        )
    validate(document, schema_name, where=str(path))
    return document


def _json_kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    return {list: "a list", str: "a string"}.get(type(value), "null")


@contextlib.contextmanager
def atomic_output_file(target: Path) -> Iterator[Path]:
    """Yield a temporary sibling path that replaces `target` only if the block succeeds."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        handle, name = tempfile.mkstemp(
            prefix=f".{target.name}.partial-{os.getpid()}-", dir=target.parent
        )
        os.close(handle)
        Path(name).chmod(0o644)  # mkstemp's 0600 would hide the output from the user's tools
    except OSError as err:
        raise AgrilogError(f"{target}: cannot write here ({err.strerror})") from err
    staging = Path(name)
    try:
        yield staging
        staging.replace(target)
    except BaseException:
        staging.unlink(missing_ok=True)
        raise
