"""On-disk contracts shared by every stage: atomic output directories, sha256, JSON manifests.

Each stage writes a directory with a JSON manifest (`run.json`, `dataset.json`, ...) that carries
`schema_version`, the agrilog version, the config that made it and the sha256 of its inputs, and
is validated against the JSON Schema of the same name in `agrilog.schemas`.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import glob
import hashlib
import json
import os
import secrets
import shutil
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from functools import cache
from importlib.resources import files
from pathlib import Path
from typing import Any

import jsonschema
from referencing import Registry, Resource

from agrilog import __version__
from agrilog.errors import (
    AgrilogError,
    ConcurrentOutputError,
    ConfigError,
    OutputExistsError,
    SchemaValidationError,
)

SCHEMA_VERSION = 1


_PUBLISHED: list[Path] = []


def published_outputs() -> tuple[Path, ...]:
    """Every output this process has moved into place, whole, in order: what Ctrl-C keeps."""
    return tuple(_PUBLISHED)


def sha256_of(path: Path, stop: threading.Event | None = None) -> str:
    """Return the sha256 of a file, or of a directory's files in name order (rosbag2 dirs).

    Once `stop` is set, hashing gives up and returns "" (its caller no longer wants it).
    """
    digest = hashlib.sha256()
    paths = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for file in paths:
        if path.is_dir():
            digest.update(file.relative_to(path).as_posix().encode())
        with file.open("rb") as stream:
            for block in iter(lambda s=stream: s.read(1 << 20), b""):
                if stop is not None and stop.is_set():
                    return ""
                digest.update(block)
    return digest.hexdigest()


@contextlib.contextmanager
def sha256_in_background(paths: Sequence[Path]) -> Iterator[Callable[[Path], str]]:
    """Hash input files on a thread while the caller reads them (hashlib releases the GIL).

    Yields `digest(path)`, which waits for that file's hash; leaving the block early stops the
    hashing instead of finishing a gigabyte nobody will record.
    """
    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sha256")
    futures = {Path(p): pool.submit(sha256_of, Path(p), stop) for p in paths}
    try:
        yield lambda path: futures[Path(path)].result()
    finally:
        stop.set()
        pool.shutdown(wait=True)


def fresh_output_dir(
    target: Path, *, force: bool = False, manifest: str, config: dict[str, Any] | None = None
) -> Path:
    """Create `target` empty for a multi-stage output, and mark it with `manifest` at once.

    Each stage inside then writes its own directory atomically, so every path a manifest records
    is final, and an interruption leaves whole stages behind, never a half-written one. The
    rules are `check_output_dir`'s: an empty folder is taken, and `force` replaces only an
    earlier output of the same kind (the mark written here), never a folder of the user's.
    """
    target = Path(target)
    check_output_dir(target, force=force, manifest=manifest)
    try:
        if target.exists():
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.mkdir()
    except FileExistsError as err:  # another process created it since the check above
        raise ConcurrentOutputError(target) from err
    except OSError as err:
        raise AgrilogError(
            f"{target}: cannot create the output directory ({err.strerror})"
        ) from err
    header = manifest_header(manifest.removesuffix(".json"), config or {})
    (target / manifest).write_text(json.dumps(header, indent=2) + "\n")
    return target


STAGING = "partial"
TRASH = "old"


# The manifests agrilog writes at the top of its output directories.
OUTPUT_MANIFESTS = (
    "run.json", "dataset.json", "model.json", "report.json", "season.json", "simulation.json",
    "demo.json",
)  # fmt: skip


def refuse_output_in_place(out: Path, source: Path, what: str) -> None:
    """Refuse an output that is the command's own input: `--force` would not make it right."""
    if Path(out).resolve() == Path(source).resolve():
        raise ConfigError(
            f"--out {out}: is {what}; write to a new directory (the original stays the "
            "reference it is measured against)"
        )


def check_output_dir(
    target: Path, *, force: bool = False, manifest: str | None = None, kind: str | None = None
) -> None:
    """Give at once the refusals `atomic_output_dir` would give once the work is done.

    A command that scores a run for a minute should not learn only then that its `--out`
    exists (without `force`) or lies under a file or an unwritable directory. An empty
    directory there now is no output: it is removed, no `force` needed (one that appears while
    the command runs is still refused, `publish_dir`). `force` replaces an earlier output of
    the same kind, a directory whose `manifest` (any of OUTPUT_MANIFESTS where None) agrilog
    wrote, and whose `kind` is `kind` where given (evaluate, fuse and review each write a
    report.json). Anything else (a log, a field file, a folder of the user's, an output of another
    kind that holds the inputs) is refused: `--force` never deletes what agrilog did not write.
    """
    target = Path(target)
    if _empty_dir(target):  # no output: removed, so that the output's rename can take its place
        with contextlib.suppress(OSError):
            target.rmdir()
    if os.path.lexists(target):  # a dangling link too: it is in the way
        if not force:
            raise OutputExistsError(target)
        _check_replaceable(target, manifest, kind)
    check_creatable(target, "the output directory")


def check_creatable(target: Path, what: str, *, folder: Path | None = None) -> None:
    """Refuse a `target` that cannot be made: its folder is a file or is not writable.

    `folder` (the target's parent unless given) or the nearest of its parents that exists.
    """
    folder = Path(target).parent if folder is None else Path(folder)
    ancestor = next(p for p in (folder, *folder.parents) if os.path.lexists(p))
    problem = None
    if not ancestor.is_dir():  # a file, or a link to nothing
        problem = f"{ancestor} is not a directory"
    elif not os.access(ancestor, os.W_OK | os.X_OK):
        problem = f"{ancestor} is not writable"
    if problem:
        raise AgrilogError(f"{target}: cannot create {what} ({problem})")


def _empty_dir(path: Path) -> bool:
    """An empty directory (not a link): an output's place with nothing in it to lose."""
    try:
        return path.is_dir() and not path.is_symlink() and not any(path.iterdir())
    except OSError:
        return False


# The commands whose outputs share a manifest's name, by the manifest's kind.
_KIND_COMMANDS = {"report": "evaluate", "fusion": "fuse", "review": "review"}


def _check_replaceable(target: Path, manifest: str | None, kind: str | None = None) -> None:
    """Refuse, in one line, a `--force` target that is not an earlier output of this kind."""
    if target.is_dir() and not target.is_symlink():
        names = (manifest,) if manifest else OUTPUT_MANIFESTS
        found = [_manifest_kind(target / name) for name in names]
        if any(k is not None and (kind is None or k == kind) for k in found):
            return
        other = next((k for k in found if k is not None), None)
        if other is not None:
            whose = f"`agrilog {_KIND_COMMANDS[other]}`'s" if other in _KIND_COMMANDS else "another"
            raise AgrilogError(
                f"{target}: --force replaces only an earlier output of this command, and this "
                f"directory holds {whose} output (its {manifest} is of kind '{other}', not "
                f"'{kind}'); nothing was removed: choose another --out"
            )
        holds = f"no {manifest}" if manifest else "no agrilog manifest"
        raise AgrilogError(
            f"{target}: --force replaces only an earlier output of this command, and this "
            f"directory holds {holds} of agrilog's; nothing was removed: choose another --out"
        )
    what = "a link" if target.is_symlink() else "a file"
    raise AgrilogError(
        f"{target}: --force replaces only an earlier output directory of this command, and "
        f"this is {what}; nothing was removed: choose another --out"
    )


def json_keys(path: Path) -> set[str]:
    """The keys of the JSON object in `path`; none where it is missing, unreadable or no object.

    Enough to tell whether agrilog wrote a file, before `--force` replaces it.
    """
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    return set(document) if isinstance(document, dict) else set()


def _manifest_kind(path: Path) -> str | None:
    """The `kind` of the JSON manifest with agrilog's header (`manifest_header`) in `path`.

    "" for one of agrilog's without a kind; None where `path` is no manifest of agrilog's.
    """
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(document, dict) or "agrilog_version" not in document:
        return None
    return str(document.get("kind", ""))


def _owner(leftover: Path, name: str, kind: str) -> int | None:
    """The pid in a staging or trash name `.<name>.<kind>-<pid>-<random>`, if it has one."""
    pid = leftover.name[len(f".{name}.{kind}-") :].split("-")[0]
    return int(pid) if pid.isdigit() else None


def _remove_orphans(parent: Path, name: str) -> None:
    """Staging and trash directories or files left by killed processes (their pid is in the name)."""
    for kind in (STAGING, TRASH):
        for leftover in parent.glob(f".{glob.escape(name)}.{kind}-*"):
            pid = _owner(leftover, name, kind)
            if pid is not None and not _alive(pid):
                if leftover.is_dir() and not leftover.is_symlink():
                    shutil.rmtree(leftover, ignore_errors=True)
                else:
                    leftover.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _libc_renameat2() -> Any:
    if sys.platform != "linux":
        return None
    try:
        return getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    except OSError:
        return None


_RENAMEAT2 = _libc_renameat2()
_AT_FDCWD, _RENAME_NOREPLACE = -100, 1


def rename_noreplace(source: Path, target: Path) -> None:
    """Rename `source` to `target`, raising FileExistsError if anything is at `target`.

    A plain rename replaces an empty directory (and, for files, anything), so two processes
    finishing together could swap or mix outputs. Linux's renameat2(RENAME_NOREPLACE) makes the
    check and the rename one step; elsewhere, or on a filesystem without it, the check comes just
    before the rename, and a non-empty directory that wins the race still fails the rename.
    """
    if _RENAMEAT2 is not None:
        if (
            _RENAMEAT2(
                _AT_FDCWD, os.fsencode(source), _AT_FDCWD, os.fsencode(target), _RENAME_NOREPLACE
            )
            == 0
        ):
            return
        code = ctypes.get_errno()
        if code == errno.EEXIST:
            raise FileExistsError(code, os.strerror(code), str(target))
        if code not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
            raise OSError(code, os.strerror(code), str(source))
    if os.path.lexists(target):
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(target))
    try:
        Path(source).rename(target)
    except OSError as err:
        if err.errno in (errno.EEXIST, errno.ENOTEMPTY):
            raise FileExistsError(err.errno, err.strerror, str(target)) from err
        raise


def new_staging_dir(
    target: Path, *, force: bool = False, manifest: str | None = None, kind: str | None = None
) -> Path:
    """A fresh staging directory `.<name>.partial-<pid>-<random>` beside `target`.

    Refuses an existing `target` without `force` (`check_output_dir`), and first removes what
    dead processes left.
    """
    target = Path(target)
    check_output_dir(target, force=force, manifest=manifest, kind=kind)
    parent = target.parent if str(target.parent) else Path()
    try:
        parent.mkdir(parents=True, exist_ok=True)
        _remove_orphans(parent, target.name)
        staging = Path(
            tempfile.mkdtemp(prefix=f".{target.name}.{STAGING}-{os.getpid()}-", dir=parent)
        )
        staging.chmod(0o755)
    except OSError as err:
        raise AgrilogError(
            f"{target}: cannot create the output directory ({err.strerror})"
        ) from err
    return staging


def adopt_staging_dir(target: Path, marker: str) -> Path | None:
    """Take over the newest staging directory of a dead process that holds `marker` (--resume).

    This process's own count as dead: a library caller may resume what it interrupted.

    It is renamed to this process's name, so a second resume started at the same time cannot
    take it too, and a later cleanup does not remove it while this process lives. The other
    leftovers of dead processes are removed. None when there is nothing to adopt.
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path()
    candidates = []
    for leftover in parent.glob(f".{glob.escape(target.name)}.{STAGING}-*"):
        pid = _owner(leftover, target.name, STAGING)
        finished = pid is not None and (pid == os.getpid() or not _alive(pid))
        if finished and (leftover / marker).is_file():
            candidates.append(((leftover / marker).stat().st_mtime, leftover))
    adopted = None
    for _, leftover in sorted(candidates, reverse=True):
        mine = parent / f".{target.name}.{STAGING}-{os.getpid()}-{secrets.token_hex(4)}"
        try:
            rename_noreplace(leftover, mine)
        except FileNotFoundError:
            continue  # another resume took it first
        adopted = mine
        break
    _remove_orphans(parent, target.name)
    return adopted


def running_stagings(target: Path, marker: str) -> list[int]:
    """Pids of live processes whose staging of `target` holds `marker` (a training under way)."""
    target = Path(target)
    parent = target.parent if str(target.parent) else Path()
    pids = []
    for leftover in parent.glob(f".{glob.escape(target.name)}.{STAGING}-*"):
        pid = _owner(leftover, target.name, STAGING)
        if pid is not None and pid != os.getpid() and _alive(pid) and (leftover / marker).exists():
            pids.append(pid)
    return sorted(pids)


def publish_dir(staging: Path, target: Path, *, force: bool = False) -> None:
    """Rename a finished staging directory to `target`; never into or over another output.

    Without `force`, a `target` that exists now appeared while this command ran (it was checked
    at the start): another process finished first, and this one refuses rather than replace it.
    With `force`, whatever is there is moved to a trash directory first, then removed.
    """
    parent = target.parent if str(target.parent) else Path()
    for _ in range(10):
        trash = None
        try:
            if force and os.path.lexists(target):
                trash = Path(
                    tempfile.mkdtemp(prefix=f".{target.name}.{TRASH}-{os.getpid()}-", dir=parent)
                )
                with contextlib.suppress(FileNotFoundError):  # another --force moved it first
                    target.rename(trash / target.name)
            rename_noreplace(staging, target)
            _PUBLISHED.append(target)
            return
        except FileExistsError:
            if not force:
                raise ConcurrentOutputError(target) from None
        except OSError as err:
            raise AgrilogError(
                f"{target}: cannot move the output into place ({err.strerror})"
            ) from err
        finally:
            if trash is not None:
                shutil.rmtree(trash, ignore_errors=True)
    raise ConcurrentOutputError(target)


@contextlib.contextmanager
def atomic_output_dir(
    target: Path, *, force: bool = False, manifest: str | None = None, kind: str | None = None
) -> Iterator[Path]:
    """Yield a staging directory of this process that replaces `target` only if the block succeeds.

    An interrupted or failing stage therefore leaves the previous output, or none, never a
    half-written one; two processes writing the same `target` never mix (see `publish_dir`).
    `manifest` names what an earlier output of the kind holds, and `kind` its manifest's kind
    (`check_output_dir`).
    """
    target = Path(target)
    staging = new_staging_dir(target, force=force, manifest=manifest, kind=kind)
    try:
        yield staging
        publish_dir(staging, target, force=force)
    except BaseException as err:
        shutil.rmtree(staging, ignore_errors=True)
        name_the_output(err, staging, target)
        raise


def name_the_output(err: BaseException, staging: Path, target: Path) -> None:
    """Have a system error met while writing name the output asked for, not its staging.

    pyarrow's and safetensors' writers say "No space left on device" without a file, and a
    file in the staging folder is a name the user never gave and will not find. A nameless
    error of another kind (a read's) is left as it is: it need not be the output's.
    """
    if not isinstance(err, OSError):
        return
    where, staged = str(err.filename or ""), str(staging)
    staged_name = bool(where) and where.startswith(staged)
    nameless_write = not where and err.errno in _WRITE_ERRNOS
    if staged_name or nameless_write:
        err.filename = str(target) + where[len(staged) :]


_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS)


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


@cache
def schema_registry() -> Registry:
    """Every bundled schema by its `$id`: the CLI's refer to each other (cli-evaluate to report).

    A validator given it resolves those references offline; without one, jsonschema would try
    to fetch their https://agrilog.dev/schemas/ addresses.
    """
    resources = []
    for entry in files("agrilog.schemas").iterdir():
        if entry.name.endswith(".schema.json"):
            schema = json.loads(entry.read_text(encoding="utf-8"))
            resources.append((schema["$id"], Resource.from_contents(schema)))
    return Registry().with_resources(resources)


def validate(document: Any, schema_name: str, *, where: str) -> None:
    """Validate a document against a bundled schema; the error names `where` and the field."""
    validator = jsonschema.Draft202012Validator(
        load_schema(schema_name), registry=schema_registry()
    )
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


INPUT_KINDS = {"run": "ingest", "dataset": "label", "model": "train"}
"""The directories commands read, by kind (their manifest is `<kind>.json`), and who writes them."""


def output_kind_of(path: Path) -> str | None:
    """Which of agrilog's outputs the directory `path` is (run, dataset, ...), by its manifest."""
    held = (name for name in OUTPUT_MANIFESTS if (Path(path) / name).is_file())
    return next((name.removesuffix(".json") for name in held), None)


def read_input_manifest(path: Path, kind: str) -> dict[str, Any]:
    """The manifest of a run, dataset or model directory, or the refusal that says what is wrong.

    Cheap (no torch, no table): the command line calls it on its inputs before its imports, so
    that a mistyped path is refused at once; the loaders call it as their first check.
    """
    path = Path(path)
    manifest = path / f"{kind}.json"
    if not path.is_dir() or not manifest.exists():
        why = ""
        if not os.path.lexists(path):
            why = " (there is nothing at that path)"
        elif path.is_dir():
            held = output_kind_of(path)
            why = f" (no {manifest.name}{f'; it is a {held} directory' if held else ''})"
        raise SchemaValidationError(
            f"{path}: not a {kind} directory{why}; run `agrilog {INPUT_KINDS[kind]}` first"
        )
    return read_manifest(manifest, kind)


def _json_kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    return {list: "a list", str: "a string"}.get(type(value), "null")


OUTPUT_MARK = b"agrilog"
"""The key in a parquet file's metadata whose value says which agrilog output the file is."""


def marked_schema(schema: Any, kind: bytes) -> Any:
    """A pyarrow schema with the mark of `kind` added to its metadata (`parquet_marked`)."""
    return schema.with_metadata({**(schema.metadata or {}), OUTPUT_MARK: kind})


def parquet_marked(path: Path, kind: bytes) -> bool:
    """Whether `path` is a parquet file agrilog wrote as `kind`, which `--force` may replace."""
    import pyarrow as pa  # not at import: the command line's start stays light
    import pyarrow.parquet as pq

    try:
        return (pq.read_schema(path).metadata or {}).get(OUTPUT_MARK) == kind
    except (OSError, pa.ArrowException):
        return False


def check_output_file(
    target: Path,
    suffixes: tuple[str, ...],
    *,
    force: bool = False,
    ours: tuple[str, Callable[[Path], bool]] | None = None,
) -> None:
    """Refuse, before the work, an output file of another kind, one there already, or unwritable.

    The suffix check keeps a mistyped `--out` from landing on a field file or a log. `ours`
    (what the command writes, and a test of a file for it) limits `force` to an earlier output
    of the command's kind: a field CSV or a run's frames.parquet is never replaced. A folder that
    is a file or cannot be written to is named now, not after a minute of scoring.
    """
    target = Path(target)
    if target.suffix.lower() not in suffixes:
        raise ConfigError(f"{target}: expected a {' or '.join(suffixes)} file; nothing was written")
    if os.path.lexists(target):
        if not force:
            raise OutputExistsError(target)
        if target.is_symlink() or not target.is_file():
            raise AgrilogError(
                f"{target}: --force replaces only a file, and this is not one; nothing was removed"
            )
        if ours is not None and not ours[1](target):
            raise AgrilogError(
                f"{target}: --force replaces only {ours[0]}, and this is not one; nothing was "
                "removed (move it away, or choose another --out)"
            )
    check_creatable(target, "the output file")


@contextlib.contextmanager
def atomic_output_file(target: Path) -> Iterator[Path]:
    """Yield a temporary sibling path that replaces `target` only if the block succeeds.

    The path is this process's own, and the replacing rename is atomic: of two processes writing
    the same file, the last to finish wins, and the file is always one of theirs, whole.
    """
    target = Path(target)
    made = [p for p in (target.parent, *target.parent.parents) if not os.path.lexists(p)]
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _remove_orphans(target.parent, target.name)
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
        _PUBLISHED.append(target)
    except BaseException as err:
        name_the_output(err, staging, target)
        staging.unlink(missing_ok=True)
        for folder in made:  # the folders made for it, innermost first, if still empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise


def require_columns(path: Path, columns: Any, needed: Sequence[str], what: str) -> None:
    """Refuse a table (a field CSV, a truth file) that lacks any of the `needed` columns."""
    missing = [c for c in needed if c not in columns]
    if missing:
        raise SchemaValidationError(
            f"{path}: {what} lacks column(s) {', '.join(missing)} (needs {', '.join(needed)})"
        )
