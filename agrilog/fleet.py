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

import contextlib
import glob
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from agrilog.errors import (
    AgrilogError,
    ConfigError,
    Interrupted,
    caused_by_interrupt,
    raise_swallowed_interrupts,
    system_error_line,
    undecodable_name,
)
from agrilog.progress import ProgressFn

LOG_SUFFIXES = (".mcap", ".bag", ".db3")
MANIFESTS = ("run.json", "dataset.json")  # a run, or (for score) a dataset, taken as it is
DASK_CONNECT_TIMEOUT_S = 10
INTERRUPTED = "interrupted"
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


def expand_patterns(inputs: Iterable[str | Path]) -> list[Path]:
    """The paths named by files, directories and globs, in order; each path once.

    A glob quoted past the shell is expanded as the shell would; one that matches nothing is
    refused, naming it. Directories are left as they are, for `inspect` to open as one log.
    """
    out: list[Path] = []
    for item in inputs:
        found = _matches(str(item))
        if not found:
            raise ConfigError(f"{item}: no file matches")
        out += found
    return _once(out)


def expand_logs(inputs: Iterable[str | Path]) -> list[Path]:
    """Log files and rosbag2 directories named by files, directories and globs, in order."""
    inputs = list(inputs)
    out: list[Path] = []
    for path in expand_patterns(inputs):
        if path.is_dir() and not (path / "metadata.yaml").exists():
            # A folder without any is kept as it is: opening it says what it holds instead.
            out += _logs_under(path) or [path]
        else:
            out.append(path)
    if not out:
        raise ConfigError(f"no log found in {', '.join(map(str, inputs))}")
    for path in out:
        refuse_undecodable_name(path)
    return _once(out)


def _once(paths: list[Path]) -> list[Path]:
    """Each path once, in order: one named twice (a, ./x/../a) counts once.

    Compared by their absolute spelling, not resolved: links to one file keep their distinct
    names, as `--each` makes distinct runs of them.
    """
    first: dict[str, Path] = {}
    for path in paths:
        first.setdefault(os.path.abspath(path), path)  # noqa: PTH100 (lexical: links kept)
    return list(first.values())


def refuse_undecodable_name(path: Path) -> None:
    """Refuse a log or run whose name is not UTF-8 (`errors.undecodable_name`), naming it."""
    shown = undecodable_name(path)
    if shown is not None:
        raise ConfigError(f"{shown}: the name is not valid UTF-8; rename it to UTF-8")


def _logs_under(root: Path) -> list[Path]:
    """Every log below `root`, linked folders followed (a folder of links to recordings)."""
    found = []
    for folder, dirs, files in os.walk(root, followlinks=True):
        here = Path(folder)
        real = os.path.realpath(here)
        if any(os.path.realpath(up) == real for up in here.parents):
            dirs.clear()  # a link back up the tree: its logs are found there
            continue
        if "metadata.yaml" in files:
            found.append(here)  # a rosbag2 directory is one log: do not look inside
            dirs.clear()
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        found += [here / f for f in sorted(files) if f.endswith(LOG_SUFFIXES)]
    return found


def expand_runs(inputs: Iterable[str | Path], *, datasets: bool = False) -> list[Path]:
    """Run directories named directly, found one or two levels down, or globbed.

    `datasets`: the command takes dataset directories too (score), and the refusal says so.
    """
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
                what = (
                    "neither a run (run.json) nor a dataset (dataset.json)"
                    if datasets
                    else ("not a run (no run.json)")
                )
                raise ConfigError(f"{path}: {what}, and no run directory in it")
            out += runs
    for path in out:
        refuse_undecodable_name(path)
    return _once(out)


def distinct_names(paths: Sequence[Path]) -> list[str]:
    """Short distinct names for outputs: stems, prefixed by parent folders where they clash."""
    for depth in range(1, max(len(p.parts) for p in paths) + 1):
        names = ["-".join((*p.parent.parts, p.stem)[-depth:]).lstrip("-") for p in paths]
        if len(set(names)) == len(names):
            return names
    return [f"{p.stem}-{k}" for k, p in enumerate(paths)]


def _guarded(fn: Callable[[Any], Any], item: Any) -> tuple[Any, str | None]:
    """Run one task where it runs, turning its failure into a picklable line."""
    _Worker.in_task = True
    try:
        return fn(item), None
    except AgrilogError as err:
        return None, str(err)
    except OSError as err:  # a full disk, a read-only folder: the system's words, not a type
        if caused_by_interrupt(err):
            raise KeyboardInterrupt from None
        return None, system_error_line(err)
    except Exception as err:  # a worker must report, not die: the message names the type
        if caused_by_interrupt(err):
            raise KeyboardInterrupt from None
        return None, f"unexpected {type(err).__name__}: {err}"
    finally:
        _Worker.in_task = False


def _worker_task(fn: Callable[[Any], Any], item: Any) -> tuple[Any, str | None]:
    """`_guarded` in a worker process, where Ctrl-C ends the task (its output cleaned up)."""
    if _Worker.interrupted:  # the parent cancels what it can; this one was on its way
        return None, INTERRUPTED
    try:
        return _guarded(fn, item)
    except KeyboardInterrupt:
        if _Worker.terminated:  # its output is cleaned up; a pool that terminates joins it
            os._exit(143)
        return None, INTERRUPTED


class _Worker:
    """A worker process's Ctrl-C state: plain flags, since a signal handler must take no lock."""

    in_task = False
    interrupted = False
    terminated = False


def _worker_started() -> None:
    """A worker's own Ctrl-C handling: no traceback, and a clean exit through the pool.

    The terminal sends Ctrl-C to the workers as well as to the parent. Inside a task it raises,
    so that the task's output is cleaned up; otherwise it is noted, and no task starts after it.
    The worker was started with SIGINT blocked (see `_in_processes`): one during its start
    arrives here. It never exits on its own: one that died holding the pool's queue lock would
    hang the others.
    """
    signal.signal(signal.SIGINT, _worker_interrupted)
    signal.signal(signal.SIGTERM, _worker_terminated)
    raise_swallowed_interrupts(_worker_interrupted)
    _block_sigint(False)


def _worker_interrupted(signum: int, frame: Any) -> None:
    _Worker.interrupted = True
    if _Worker.in_task:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent forwards it too: once is enough
        raise KeyboardInterrupt


def _worker_terminated(signum: int, frame: Any) -> None:
    """SIGTERM ends a running task as Ctrl-C does, then the worker; an idle one dies at once.

    `timeout` and `kill -TERM -PGID` reach the workers with the parent; a pool whose worker
    died terminates the others the same way and joins them, so none may outlive it.
    """
    if not _Worker.in_task:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    _Worker.terminated = True
    _worker_interrupted(signum, frame)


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
    keeps: str | None = None,
    output_of: Callable[[Any], Path] | None = None,
) -> list[Outcome]:
    """fn(item) for every item, in the items' order; failures become Outcomes with an error.

    `keeps` names what a finished task leaves behind on its own ("runs"), where each task
    publishes its output: Ctrl-C then raises `Interrupted`, saying which items had finished.
    Without it, the tasks' results are the caller's to write, and Ctrl-C stays as it is.
    `output_of(item)` is the file a task writes last: one written since the start counts as
    finished, though its result had not come back when Ctrl-C came.
    """
    in_fleet(workers, scheduler)
    results: dict[int, tuple[Any, str | None]] = {}
    started = time.time_ns() - FILE_CLOCK_SLACK_NS
    try:
        _run_all(fn, items, results, workers=workers, scheduler=scheduler, progress=progress)
    except KeyboardInterrupt:
        if keeps is None:
            raise
        for k, item in enumerate(items):
            # Not back, or back as interrupted: Ctrl-C may land after its output was published.
            if (
                results.get(k, (None, INTERRUPTED))[1] == INTERRUPTED
                and output_of is not None
                and _written_since(output_of(item), started)
            ):
                results[k] = (None, None)
        raise _fleet_interrupted(names, results, keeps) from None
    return [Outcome(name, *results[k]) for k, name in enumerate(names)]


FILE_CLOCK_SLACK_NS = 50_000_000  # file times come from a coarse clock, a few ms behind


def _written_since(path: Path, start_ns: int) -> bool:
    try:
        return path.stat().st_mtime_ns >= start_ns
    except OSError:
        return False


def _fleet_interrupted(
    names: Sequence[str], results: dict[int, tuple[Any, str | None]], keeps: str
) -> Interrupted:
    finished = [names[k] for k, (_, error) in sorted(results.items()) if error is None]
    if not finished:
        return Interrupted("nothing was written")
    if len(finished) == len(names):
        return Interrupted(f"all {len(names)} had finished, and their {keeps} are kept")
    return Interrupted(
        f"{len(finished)} of {len(names)} had finished, and their {keeps} are kept "
        f"({', '.join(finished)}); nothing else was written"
    )


def _run_all(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    results: dict[int, tuple[Any, str | None]],
    *,
    workers: int,
    scheduler: str | None,
    progress: ProgressFn | None,
) -> None:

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
        _in_processes(fn, items, workers, done)


def _in_processes(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int,
    done: Callable[[int, tuple[Any, str | None]], None],
) -> None:
    # spawn, not fork: the parent may hold threads (numba, torch, pyarrow) a fork would copy.
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        min(workers, len(items)), mp_context=context, initializer=_worker_started
    )
    # The workers start with SIGINT blocked (a mask survives exec) until their handler is set.
    # Blocked only now: the pool's queues start multiprocessing's resource tracker, whose launch
    # unblocks SIGINT again in this thread, and the workers themselves start at the submits.
    _block_sigint(True)
    collected: set[int] = set()
    try:
        futures = {pool.submit(_worker_task, fn, item): k for k, item in enumerate(items)}
        _block_sigint(False)  # a Ctrl-C while the workers started lands here
        for future in as_completed(futures):
            done(futures[future], _collected(future))
            collected.add(futures[future])
    except KeyboardInterrupt:
        for child in multiprocessing.active_children():  # a kill -INT of the parent alone
            with contextlib.suppress(ProcessLookupError):
                os.kill(child.pid, signal.SIGINT)
        _shutdown_whole(pool)  # running tasks clean up and return
        for future, k in futures.items():  # a task may have finished as the interrupt came
            if k not in collected and future.done() and not future.cancelled():
                done(k, _collected(future))
        raise
    finally:
        _block_sigint(False)
        _shutdown_whole(pool)


def _shutdown_whole(pool: ProcessPoolExecutor) -> None:
    """Shut the pool down, its workers joined: a Ctrl-C or SIGTERM meanwhile waits for the end.

    One raised inside the join (CPython's Thread.join) marks the pool's manager thread stopped
    while it runs: the workers and the pool's queues then outlived the exit, and the resource
    tracker printed "leaked semaphore objects" under the interrupt's line.
    """
    if threading.current_thread() is not threading.main_thread():  # handlers are main's only
        pool.shutdown(wait=True, cancel_futures=True)
        return
    held: list[int] = []
    kinds = [getattr(signal, name) for name in ("SIGINT", "SIGTERM") if hasattr(signal, name)]
    before = {kind: signal.signal(kind, lambda signum, _: held.append(signum)) for kind in kinds}
    try:
        pool.shutdown(wait=True, cancel_futures=True)
    finally:
        for kind, handler in before.items():
            signal.signal(kind, handler)
    if held:
        signal.raise_signal(held[0])  # now as it would have been


def _block_sigint(block: bool) -> None:
    if hasattr(signal, "pthread_sigmask"):  # POSIX; elsewhere a worker's start is not guarded
        signal.pthread_sigmask(signal.SIG_BLOCK if block else signal.SIG_UNBLOCK, {signal.SIGINT})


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
