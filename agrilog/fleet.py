"""Many logs or runs at once: expand the inputs, run one task per item in parallel, keep going.

A fleet's season is thousands of logs. `run_tasks` runs a module-level function over items
serially, on local processes (`workers`), or on a Dask cluster (`scheduler`, an address such as
tcp://host:8786; needs `agrilog[distributed]` and a filesystem every worker sees). Whatever
runs it, a task that fails gives an `Outcome` with the error's one line instead of stopping the
others; the caller reports them.

Inputs may be files, directories (searched for logs or runs) and glob patterns (expanded here,
so quoting them past the shell works too).
"""

from __future__ import annotations

import glob
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from agrilog.errors import AgrilogError, ConfigError
from agrilog.progress import ProgressFn

LOG_SUFFIXES = (".mcap", ".bag", ".db3")
MANIFESTS = ("run.json", "dataset.json")  # a run, or (for score) a dataset, taken as it is
DASK_CONNECT_TIMEOUT_S = 10
T = TypeVar("T")


@dataclass(frozen=True)
class Outcome(Generic[T]):
    """What one task gave: its value (a stage's typed summary), or the one-line reason it failed."""

    name: str
    value: T | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        """True when the task succeeded."""
        return self.error is None


def _matches(pattern: str) -> list[Path]:
    if Path(pattern).exists() or not glob.has_magic(pattern):
        return [Path(pattern)]
    # glob.glob, not Path.glob: the pattern may be absolute and hold magic anywhere.
    return [Path(p) for p in sorted(glob.glob(pattern, recursive=True))]  # noqa: PTH207


def expand_logs(inputs: Iterable[str | Path]) -> list[Path]:
    """Log files and rosbag2 directories named by files, directories and globs, in order."""
    out: list[Path] = []
    for item in inputs:
        found = _matches(str(item))
        if not found:
            raise ConfigError(f"{item}: no file matches")
        for path in found:
            if path.is_dir() and not (path / "metadata.yaml").exists():
                out += _logs_under(path)
            else:
                out.append(path)
    if not out:
        raise ConfigError(f"no log found in {', '.join(map(str, inputs))}")
    return list(dict.fromkeys(out))


def _logs_under(root: Path) -> list[Path]:
    found = []
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        if "metadata.yaml" in files:
            found.append(here)  # a rosbag2 directory is one log: do not look inside
            dirs.clear()
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        found += [here / f for f in sorted(files) if f.endswith(LOG_SUFFIXES)]
    return found


def expand_runs(inputs: Iterable[str | Path]) -> list[Path]:
    """Run (or dataset) directories named directly, found one or two levels down, or globbed."""
    out: list[Path] = []
    for item in inputs:
        found = _matches(str(item))
        if not found:
            raise ConfigError(f"{item}: no run directory matches")
        for path in found:
            if any((path / m).is_file() for m in MANIFESTS) or not path.is_dir():
                out.append(path)  # load_run names what is wrong with anything else
                continue
            runs = sorted(p.parent for p in [*path.glob("*/run.json"), *path.glob("*/*/run.json")])
            if not runs:
                raise ConfigError(
                    f"{path}: neither a run (run.json) nor a dataset (dataset.json), "
                    "and no run directory in it"
                )
            out += runs
    return list(dict.fromkeys(out))


def distinct_names(paths: Sequence[Path]) -> list[str]:
    """Short distinct names for outputs: stems, prefixed by parent folders where they clash."""
    for depth in range(1, max(len(p.parts) for p in paths) + 1):
        names = ["-".join((*p.parent.parts, p.stem)[-depth:]).lstrip("-") for p in paths]
        if len(set(names)) == len(names):
            return names
    return [f"{p.stem}-{k}" for k, p in enumerate(paths)]


def _guarded(fn: Callable[[Any], Any], item: Any) -> tuple[Any, str | None]:
    """Run one task where it runs, turning its failure into a picklable line."""
    try:
        return fn(item), None
    except AgrilogError as err:
        return None, str(err)
    except Exception as err:  # a worker must report, not die: the message names the type
        return None, f"unexpected {type(err).__name__}: {err}"


def _collected(future: Any) -> tuple[Any, str | None]:
    """A finished job's result; a worker that died (killed, out of memory) is that job's error."""
    try:
        return future.result()
    except Exception as err:
        return None, f"its worker died ({type(err).__name__}: {err})"


def in_fleet(workers: int, scheduler: str | None, *, many: bool = False) -> bool:
    """Whether work goes through `run_tasks` as a fleet rather than as one task in this process.

    The one place that decides it for every command: a fleet when there are `many` items of
    their own (ingest --each, several inputs to score), more than one worker, or a scheduler.
    Fewer than one worker is refused, whichever way the work would go.
    """
    if workers < 1:
        raise ConfigError(f"--workers {workers}: at least 1")
    return many or workers > 1 or scheduler is not None


def run_tasks(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    names: Sequence[str],
    *,
    workers: int = 1,
    scheduler: str | None = None,
    progress: ProgressFn | None = None,
) -> list[Outcome]:
    """fn(item) for every item, in the items' order; failures become Outcomes with an error."""
    in_fleet(workers, scheduler)
    results: dict[int, tuple[Any, str | None]] = {}

    def done(k: int, result: tuple[Any, str | None]) -> None:
        results[k] = result
        if progress is not None:
            progress(len(results), len(items))

    if scheduler is not None:
        _on_dask(fn, items, scheduler, done)
    elif workers == 1 or len(items) == 1:
        for k, item in enumerate(items):
            done(k, _guarded(fn, item))
    else:
        # spawn, not fork: the parent may hold threads (numba, torch, pyarrow) a fork would copy.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(items)), mp_context=context) as pool:
            futures = {pool.submit(_guarded, fn, item): k for k, item in enumerate(items)}
            for future in as_completed(futures):
                done(futures[future], _collected(future))
    return [Outcome(name, *results[k]) for k, name in enumerate(names)]


def _on_dask(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    scheduler: str,
    done: Callable[[int, tuple[Any, str | None]], None],
) -> None:
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError as err:
        raise ConfigError(
            "--scheduler needs dask.distributed: pip install 'agrilog[distributed]'"
        ) from err
    try:
        client = Client(scheduler, timeout=DASK_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({err})") from err
    try:
        futures = [client.submit(_guarded, fn, item, pure=False) for item in items]
        position = {f.key: k for k, f in enumerate(futures)}
        for future in dask_completed(futures):
            done(position[future.key], _collected(future))
    finally:
        client.close()


def failures_line(outcomes: Sequence[Outcome]) -> str | None:
    """'2 of 8 failed: a (why); b (why)', or None when all succeeded."""
    failed = [o for o in outcomes if not o.ok]
    if not failed:
        return None
    reasons = "; ".join(f"{o.name} ({o.error})" for o in failed)
    return f"{len(failed)} of {len(outcomes)} failed: {reasons}"
