"""Shared fixtures: small simulated runs written with the official writers into tmp dirs."""

from __future__ import annotations

from pathlib import Path

import pytest

from agrilog.model.train import TrainConfig
from agrilog.simulation.simulate import SimulationConfig, SimulationResult, simulate

SHARED = Path(__file__).resolve().parents[2] / "shared"
REALLOGS = SHARED / "reallogs"


def small_config(**overrides) -> SimulationConfig:
    """Two short rows, 512 columns, compact points: a few seconds to simulate."""
    base = {"rows": 2, "row_length": (20.0, 20.0), "columns": 512, "layout": "compact", "seed": 3}
    base.update(overrides)
    return SimulationConfig(**base)


@pytest.fixture(scope="session")
def sim_factory(tmp_path_factory):
    """Simulate once per distinct config for the whole session."""
    cache: dict[tuple, SimulationResult] = {}

    def make(**overrides) -> SimulationResult:
        key = tuple(sorted(overrides.items()))
        if key not in cache:
            out = tmp_path_factory.mktemp("sim") / "out"
            cache[key] = simulate(small_config(**overrides), out)
        return cache[key]

    return make


@pytest.fixture(scope="session")
def sim_mcap(sim_factory) -> SimulationResult:
    return sim_factory()


@pytest.fixture(scope="session")
def field_run(sim_factory, tmp_path_factory):
    """A simulated four-row run (two train rows, a val and a test row), ingested: (sim, run dir)."""
    from agrilog.runs.ingest import ingest

    sim = sim_factory(rows=4, row_length=(30.0, 30.0))
    run = ingest([sim.log], tmp_path_factory.mktemp("run") / "run4")
    return sim, run.run_dir


@pytest.fixture(scope="session")
def labelled(field_run, tmp_path_factory):
    """The four-row run labelled into a parquet dataset with preview: (simulation, result)."""
    from agrilog.labels.label import label_runs

    sim, run_dir = field_run
    out = tmp_path_factory.mktemp("ds") / "ds"
    return sim, label_runs([run_dir], sim.field, out, preview=True)


FAST = TrainConfig(epochs=3, lr=1e-4, batch_size=32)  # a tiny training: seconds on a CPU


@pytest.fixture(scope="session")
def trained(labelled, tmp_path_factory):
    """A quick Deep SVDD model of the labelled dataset: (dataset dir, TrainResult)."""
    from agrilog.model.train import train_model

    _, dataset = labelled
    out = tmp_path_factory.mktemp("model") / "svdd"
    return dataset.out_dir, train_model(dataset.out_dir, out, config=FAST)
