"""Shared fixtures: small simulated runs written with the official writers into tmp dirs."""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil

# `make test` runs two xdist workers on two cores: one math thread per worker (and per agrilog
# process a test starts) instead of torch's and BLAS's one per core, which oversubscribes the
# cores and made every training several times slower. Set before torch is first imported.
for _threads in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_threads, "1")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402
from filelock import FileLock  # noqa: E402

from agrilog.model.train import TrainConfig  # noqa: E402
from agrilog.simulation.simulate import SimulationConfig, SimulationResult, simulate  # noqa: E402

torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))

SHARED = Path(__file__).resolve().parents[2] / "shared"
REALLOGS = SHARED / "reallogs"


def small_config(**overrides) -> SimulationConfig:
    """Two short rows, 512 columns, compact points: a few seconds to simulate."""
    base = {"rows": 2, "row_length": (20.0, 20.0), "columns": 512, "layout": "compact", "seed": 3}
    base.update(overrides)
    return SimulationConfig(**base)


@pytest.fixture(scope="session")
def shared_build(tmp_path_factory):
    """Build an expensive input once for the whole run, whichever xdist worker asks first.

    `build(out)` writes under `out` and returns a picklable result; the other workers wait on a
    file lock and load the same result, so two workers never simulate or train the same thing
    twice. Without xdist the directory is the session's own.
    """
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # shared by every worker of this run
    root = root / "shared-inputs"
    root.mkdir(exist_ok=True)
    cache: dict[str, object] = {}

    def get(name: str, build):
        if name not in cache:
            home = root / name
            with FileLock(str(home) + ".lock"):
                done = home / "result.pickle"  # our own dataclasses, written just before
                if done.exists():
                    cache[name] = pickle.loads(done.read_bytes())
                else:
                    shutil.rmtree(home, ignore_errors=True)  # a build that raised
                    home.mkdir()
                    cache[name] = build(home)
                    done.write_bytes(pickle.dumps(cache[name]))
        return cache[name]

    return get


@pytest.fixture(scope="session")
def sim_factory(shared_build):
    """Simulate once per distinct config for the whole run."""

    def make(**overrides) -> SimulationResult:
        key = repr(sorted(overrides.items()))
        name = "sim-" + hashlib.sha256(key.encode()).hexdigest()[:16]
        return shared_build(name, lambda home: simulate(small_config(**overrides), home / "out"))

    return make


@pytest.fixture(scope="session")
def sim_mcap(sim_factory) -> SimulationResult:
    return sim_factory()


@pytest.fixture(scope="session")
def field_run(sim_factory, shared_build):
    """A simulated four-row run (two train rows, a val and a test row), ingested: (sim, run dir)."""
    from agrilog.runs.ingest import ingest

    sim = sim_factory(rows=4, row_length=(30.0, 30.0))
    run_dir = shared_build("run4", lambda home: ingest([sim.log], home / "run4").run_dir)
    return sim, run_dir


@pytest.fixture(scope="session")
def labelled(field_run, shared_build):
    """The four-row run labelled into a parquet dataset with preview: (simulation, result)."""
    from agrilog.labels.label import label_runs

    sim, run_dir = field_run
    return sim, shared_build(
        "ds", lambda home: label_runs([run_dir], sim.field, home / "ds", preview=True)
    )


FAST = TrainConfig(epochs=3, lr=1e-4, batch_size=32)  # a tiny training: seconds on a CPU


@pytest.fixture(scope="session")
def trained(labelled, shared_build):
    """A quick Deep SVDD model of the labelled dataset: (dataset dir, TrainResult)."""
    from agrilog.model.train import train_model

    _, dataset = labelled
    model = shared_build(
        "svdd", lambda home: train_model(dataset.out_dir, home / "svdd", config=FAST)
    )
    return dataset.out_dir, model


@pytest.fixture(scope="session")
def small_dataset(field_run, shared_build) -> Path:
    """The four-row run labelled into 32 x 32 Hough images, for tests of how training runs
    (seeds, resume, interrupts, concurrent writers), not of how well it separates: each epoch
    costs a sixteenth of the 128 x 128 one."""
    from agrilog.hough.transform import HoughParams
    from agrilog.labels.label import label_runs

    sim, run_dir = field_run
    hough = HoughParams(n_theta=32, n_rho=32)
    return shared_build(
        "ds32", lambda home: label_runs([run_dir], sim.field, home / "ds32", hough=hough).out_dir
    )


@pytest.fixture(scope="session")
def small_trained(small_dataset, shared_build):
    """A quick Deep SVDD model of the 32 x 32 dataset: (dataset dir, TrainResult)."""
    from agrilog.model.train import train_model

    model = shared_build(
        "svdd32", lambda home: train_model(small_dataset, home / "svdd32", config=FAST)
    )
    return small_dataset, model


# The longest tests, longest first. They start first, on different workers, so that none of
# them starts last while the other worker sits idle; `--maxschedchunk=2` (pyproject.toml) hands
# each worker two tests at a time, so each of these is paired with one short test. A name that
# no longer exists is ignored.
LONGEST_FIRST = (
    "tests/test_readme.py::test_readme_commands_run_and_write_what_they_say",
    "tests/test_cli.py::test_demo_reduced",
    "tests/test_readme.py::test_example_runs[review_a_field.py]",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    longest = sorted((i for i in items if i.nodeid in rank), key=lambda i: rank[i.nodeid])
    rest = [i for i in items if i.nodeid not in rank]
    ordered = []
    for item in longest:
        ordered.append(item)
        if rest:
            ordered.append(rest.pop(0))
    items[:] = ordered + rest
