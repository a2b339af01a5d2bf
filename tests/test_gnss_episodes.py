"""GNSS at its own rate, with RTK float and single episodes reported as each driver does."""

import itertools

import numpy as np
import pandas as pd
import pytest

from agrilog.errors import ConfigError
from agrilog.logs.sources import open_logs
from agrilog.simulation.gnss import draw_episodes, driver_report
from agrilog.simulation.simulate import simulate

from .conftest import small_config


def test_drivers_report_float_their_own_way():
    rng = np.random.default_rng(0)
    assert driver_report("ublox", "float", 0.3, 0.6, rng).status == 0
    assert driver_report("septentrio", "float", 0.3, 0.6, rng).status == 2
    assert driver_report("septentrio", "float", 0.3, 0.6, rng).covariance_type == 3
    nmea = driver_report("nmea", "float", 0.3, 0.6, rng)
    assert nmea.status == 2 and nmea.covariance_type == 1 and nmea.sigma_h > 2.0
    assert driver_report("nmea", "fixed", 0.01, 0.02, rng).sigma_h < 0.03
    assert {driver_report(d, "single", 2.0, 4.0, rng).status for d in ("ublox", "nmea")} == {0}


def test_episodes_alternate_and_do_not_overlap():
    episodes = draw_episodes(np.random.default_rng(1), 4, 120.0)
    assert [e.quality for e in episodes] == ["float", "single", "float", "single"]
    assert all(a.end_s < b.start_s for a, b in itertools.pairwise(episodes))
    assert all(0.1 <= e.sigma_m <= 0.5 for e in episodes if e.quality == "float")
    assert all(1.0 <= e.sigma_m <= 3.0 for e in episodes if e.quality == "single")


def test_septentrio_float_and_single_at_5_hz(sim_factory):
    result = sim_factory(
        rtk_episodes=2, gnss_rate_hz=5.0, gnss_driver="septentrio", max_duration_s=25.0
    )
    with open_logs([result.log]) as logs:
        fixes = [logs.deserialize(m) for m in logs.messages(["/gnss/fix"])]
    stamps = np.array([f.header.stamp.sec + f.header.stamp.nanosec * 1e-9 for f in fixes])
    assert np.median(np.diff(stamps)) == pytest.approx(0.2, abs=0.002)
    sigma = np.array([np.sqrt(f.position_covariance[0]) for f in fixes])
    status = np.array([f.status.status for f in fixes])
    assert {f.position_covariance_type for f in fixes} == {3}
    # RTK float stays GBAS_FIX for this driver: only the covariance tells it from fixed.
    floating = (status == 2) & (sigma >= 0.1)
    assert floating.any() and ((sigma[floating] >= 0.1) & (sigma[floating] <= 0.5)).all()
    assert ((status == 0) & (sigma >= 1.0)).any()
    assert (sigma[(status == 2) & ~floating] < 0.03).all()
    truth = pd.read_parquet(result.truth)
    assert {"fixed", "float", "single"} <= set(truth["gnss_quality"])


def test_gnss_rate_out_of_range_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="--gnss-rate 40"):
        simulate(small_config(gnss_rate_hz=40.0), tmp_path / "x")
