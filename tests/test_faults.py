"""Interrupting ingest, label and train (SIGINT, SIGTERM, SIGKILL) leaves the previous output or none."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agrilog.cli.main import app
from agrilog.datasets.dataset import load_dataset
from agrilog.manifest import sha256_of
from agrilog.runs.run import load_run

runner = CliRunner()


def _default_sigint() -> None:
    # A shell without job control starts background commands with SIGINT ignored, and children
    # inherit that: Python then installs no KeyboardInterrupt handler and Ctrl-C does nothing.
    # The command under test gets SIGINT as a user's terminal delivers it, however pytest was run.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "agrilog", *args, "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,  # noqa: PLW1509 (the test starts no thread of its own)
    )


def _wait_for(pattern: str, parent: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until something matching `pattern` appears in `parent` (the command is mid-way)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if list(parent.glob(pattern)):
            return
        if proc.poll() is not None:
            pytest.fail(f"finished before it could be interrupted: {proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"{pattern} never appeared in {parent}")


def _leftovers(parent: Path, name: str) -> list[Path]:
    return list(parent.glob(f".{name}.partial-*")) + list(parent.glob(f".{name}.old-*"))


def _cli(*args: str) -> subprocess.CompletedProcess:
    """The same command run to its end, in this process: only the interrupted ones need their own."""
    result = runner.invoke(app, [*args, "-q"])
    return subprocess.CompletedProcess(args, result.exit_code, result.stdout, result.stderr)


def test_interrupted_ingest_keeps_the_previous_run(sim_mcap, tmp_path):
    out = tmp_path / "run"
    done = _cli("ingest", str(sim_mcap.log), "--out", str(out))
    assert done.returncode == 0, done.stderr
    before = sha256_of(out)
    # Ctrl-C exits 130 after cleaning up; SIGTERM (`kill`, `timeout`) the same way, with 143;
    # SIGKILL leaves its staging.
    stops = {signal.SIGINT: ("interrupted", (130,)), signal.SIGTERM: ("terminated", (143,))}
    for sig in (*stops, signal.SIGKILL):
        proc = _start("ingest", str(sim_mcap.log), "--out", str(out), "--force")
        _wait_for(".run.partial-*/clouds.parquet", tmp_path, proc)
        proc.send_signal(sig)
        word, codes = stops.get(sig, ("", (-9,)))
        assert proc.wait(timeout=60) in codes
        if word:
            assert word in proc.stderr.read() and not _leftovers(tmp_path, "run")
        assert sha256_of(out) == before and len(load_run(out).kept) > 0
    assert _leftovers(tmp_path, "run")  # what the killed process could not clean up
    # A rerun completes, and sweeps what the killed process left behind.
    rerun = _cli("ingest", str(sim_mcap.log), "--out", str(out), "--force")
    assert rerun.returncode == 0, rerun.stderr
    assert not _leftovers(tmp_path, "run")


def _inspect_doing(tmp_path, body: str) -> subprocess.CompletedProcess:
    """`agrilog inspect` through the console entry, its work replaced by `body`, run with -m.

    With -m, as `python -m agrilog` is: a script's SystemExit leaves Python another way.
    """
    (tmp_path / "inspect_doing.py").write_text(
        "import atexit, os, signal, sys, time\n"
        "import agrilog.logs.inspect as inspect\n"
        "from agrilog.cli.main import main\n"
        f"def work(*args, **kwargs):\n    {body}\n"
        "inspect.inspect_logs = work\n"
        "sys.argv = ['agrilog', 'inspect', 'any.mcap']\n"
        "main()\n"
    )
    return subprocess.run(
        [sys.executable, "-m", "inspect_doing"], cwd=tmp_path, capture_output=True, text=True,
        timeout=120, check=False, preexec_fn=_default_sigint,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("sig", "code", "word"), [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")]
)
def test_a_signal_inside_an_exec_keeps_its_exit_code(tmp_path, sig, code, word):
    # CPython would die by SIGINT at exit (-2) once an interrupt crossed exec() of a string,
    # as rosbags builds its decoders.
    kill = f"os.kill(os.getpid(), signal.{sig}); time.sleep(5)"
    done = _inspect_doing(tmp_path, f"exec({kill!r})")
    assert done.returncode == code, done.stderr
    assert done.stderr.startswith(f"{word}: nothing was written"), done.stderr


@pytest.mark.parametrize(
    ("sig", "code", "word"), [("SIGINT", 130, "interrupted"), ("SIGTERM", 143, "terminated")]
)
def test_a_signal_during_an_import_it_would_abort_waits_for_its_end(tmp_path, sig, code, word):
    # torch's import runs Python from C++: a KeyboardInterrupt raised there aborted the process
    # (exit 134). A module in the list is imported whole, and the signal is raised after it.
    (tmp_path / "held_mod.py").write_text(
        f"import os, pathlib, signal, time\nos.kill(os.getpid(), signal.{sig})\n"
        "time.sleep(0.3)\npathlib.Path('imported whole').touch()\n"
    )
    body = (
        "import agrilog.errors as e; e.IMPORTS_NOT_TO_INTERRUPT = ('held_mod',); "
        "import held_mod; time.sleep(5)"
    )
    done = _inspect_doing(tmp_path, body)
    assert done.returncode == code, done.stderr
    assert done.stderr.startswith(f"{word}: nothing was written"), done.stderr
    assert (tmp_path / "imported whole").exists()


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_after_the_command_ended_changes_nothing(tmp_path, sig):
    # The command is over, its output whole: a signal in Python's teardown read as an interrupt.
    kill = f"lambda: (os.kill(os.getpid(), signal.{sig}), time.sleep(0.5))"
    done = _inspect_doing(tmp_path, f"atexit.register({kill}); raise SystemExit(0)")
    assert done.returncode == 0 and done.stderr == "", done.stderr


def _blocked_signals() -> None:
    _default_sigint()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_command_started_with_the_signals_blocked_still_stops(sim_mcap, tmp_path, sig, code):
    # A mask survives exec: started by a thread that had them blocked, the command never saw
    # them, ran to its end and replaced the output (exit 0).
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "agrilog", "ingest", str(sim_mcap.log), "--out", str(out), "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=_blocked_signals,  # noqa: PLW1509
    )  # fmt: skip
    _wait_for(".run.partial-*/clouds.parquet", tmp_path, proc)
    proc.send_signal(sig)
    assert proc.wait(timeout=60) == code, proc.stderr.read()
    assert not out.exists() and not _leftovers(tmp_path, "run")


def _fleet_ingest(log: Path, tmp_path: Path, names: tuple[str, ...]):
    """`ingest --each --workers 2` of the log under each name, started in its own group."""
    for name in names:
        (tmp_path / "logs" / name).mkdir(parents=True)
        (tmp_path / "logs" / name / "run.mcap").symlink_to(log)
    out = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "agrilog", "ingest", str(tmp_path / "logs"), "--each", "--out",
         str(out), "--workers", "2", "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=_default_sigint,  # noqa: PLW1509
    )  # fmt: skip
    return out, proc


def test_ctrl_c_of_a_fleet_says_which_logs_are_kept(sim_mcap, tmp_path):
    # The terminal sends Ctrl-C to the whole group: the parent and its worker processes.
    out, proc = _fleet_ingest(sim_mcap.log, tmp_path, ("a", "b", "c"))
    _wait_for("runs/[!.]*/run.json", tmp_path, proc)  # the first log is done, the others are not
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    said = proc.stderr.read()
    assert "Traceback" not in said and said.count("\n") == 1, said
    kept = sorted(p.name for p in out.iterdir())
    assert kept and all((out / name / "run.json").is_file() for name in kept), kept
    if len(kept) == 3:
        assert "all 3 had finished, and their runs are kept" in said, said
    else:
        assert f"{len(kept)} of 3 had finished, and their runs are kept" in said, said
        assert all(f"logs/{name.split('-')[0]}/run.mcap" in said for name in kept), said
    assert not list(out.glob(".*")), "an interrupted task left its staging behind"


def _starting_workers(parent: int) -> list[int]:
    """The spawned worker processes of `parent` (Linux /proc), whether or not they have started."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            command = (entry / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"spawn_main" in command:
            found.append(int(entry.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers in /proc")
def test_ctrl_c_while_a_fleets_workers_start_is_one_line(sim_mcap, tmp_path):
    # A Ctrl-C that reaches the workers while they import (the first seconds of a fleet) raised
    # KeyboardInterrupt in each, and each printed its traceback under the interrupt's line.
    out, proc = _fleet_ingest(sim_mcap.log, tmp_path, ("a", "b"))
    end = time.monotonic() + 60
    while len(_starting_workers(proc.pid)) < 2 and time.monotonic() < end:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    said = proc.stderr.read()
    assert "Traceback" not in said and said.count("\n") == 1, said
    assert not out.exists() or not list(out.glob(".*")), "the interrupt left a staging folder"


def test_killed_label_keeps_no_half_dataset(field_run, tmp_path):
    sim, run_dir = field_run
    out = tmp_path / "ds"
    proc = _start("label", str(run_dir), "--field", str(sim.field), "--out", str(out))
    _wait_for(".ds.partial-*/samples/*/part-0.parquet", tmp_path, proc)
    proc.kill()
    proc.wait(timeout=60)
    assert not out.exists()
    rerun = subprocess.run(
        [
            sys.executable,
            "-m",
            "agrilog",
            "label",
            str(run_dir),
            "--field",
            str(sim.field),
            "--out",
            str(out),
            "-q",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert rerun.returncode == 0, rerun.stderr
    assert len(load_dataset(out).samples) > 0 and not _leftovers(tmp_path, "ds")


def test_killed_training_resumes_from_its_last_epoch(small_dataset, tmp_path):
    out = tmp_path / "model"
    args = [
        "train",
        str(small_dataset),
        "--out",
        str(out),
        "--quick",
        "--epochs",
        "4",
        "--batch-size",
        "32",
    ]
    proc = _start(*args)
    _wait_for(".model.partial-*/checkpoint.pt", tmp_path, proc, timeout=120)
    proc.kill()
    proc.wait(timeout=60)
    assert not out.exists()
    resumed = _cli(*args, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    with (out / "history.csv").open() as stream:
        epochs = [int(row["epoch"]) for row in csv.DictReader(stream)]
    assert epochs == [1, 2, 3, 4]


def test_killed_evaluate_keeps_the_previous_report(field_run, small_trained, tmp_path):
    sim, run_dir = field_run
    _, model = small_trained
    out = tmp_path / "review"
    args = ["evaluate", str(run_dir), "--model", str(model.out_dir), "--field", str(sim.field)]
    args += ["--row", "all-test", "--out", str(out)]
    done = _cli(*args)
    assert done.returncode == 0, done.stderr
    for sig in (signal.SIGINT, signal.SIGKILL):
        # A small review can publish between the staging folder's appearance and the signal:
        # that round interrupted nothing, so it is tried again on the report it published.
        for _ in range(3):
            before = sha256_of(out)
            proc = _start(*args, "--force")
            _wait_for(".review.partial-*", tmp_path, proc, timeout=300)
            proc.send_signal(sig)
            if proc.wait(timeout=60) != 0:
                break
        assert proc.returncode != 0, "evaluate finished before each of 3 signals"
        assert sha256_of(out) == before  # the old report, whole
    rerun = _cli(*args, "--force")
    assert rerun.returncode == 0, rerun.stderr
    assert not _leftovers(tmp_path, "review")


def test_interrupted_training_says_truly_whether_it_can_resume(small_dataset, tmp_path):
    out = tmp_path / "model"
    args = ["train", str(small_dataset), "--out", str(out), "--epochs", "6", "--batch-size", "2"]
    # One suite run on a loaded machine saw the training run to its end (exit 0) after the
    # signal, which 34 runs alone never did (the cause is not pinned down): a round that
    # finished is tried again, and a second in a row fails.
    for _ in range(2):
        shutil.rmtree(out, ignore_errors=True)
        proc = _start(*args)
        _wait_for(".model.partial-*", tmp_path, proc, timeout=300)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=120)
        said = proc.stderr.read()
        if code != 0:
            break
    assert code == 130, f"{code}: {said} {proc.stdout.read()[-300:]}"  # even inside an exec
    resumed = _cli(*args, "--resume")
    if "nothing to resume" in said:
        assert not _leftovers(tmp_path, "model")
        assert resumed.returncode == 1 and "no interrupted training" in resumed.stderr
    else:
        assert "is kept for --resume; continue with: agrilog train" in said, said
        assert f"--out {out} --epochs 6 --batch-size 2 -q --resume" in said, said  # as typed
        assert resumed.returncode == 0, resumed.stderr
    assert "Traceback" not in said
