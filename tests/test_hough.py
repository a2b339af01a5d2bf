"""The compiled Hough kernel equals the numpy reference exactly; parameters round trip."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agrilog.errors import ConfigError
from agrilog.hough.transform import (
    HoughParams,
    hough_image,
    hough_votes,
    hough_votes_reference,
    region_points,
)
from agrilog.runs.run import load_run

PARAMS = HoughParams()


def assert_same(x, y, params=PARAMS):
    fast = hough_votes(x, y, params)
    ref = hough_votes_reference(x, y, params)
    assert fast.shape == (params.n_rho, params.n_theta)
    np.testing.assert_array_equal(fast, ref)
    return fast


@pytest.mark.parametrize("n", [0, 1, 7, 2000, 16000, 70000])
def test_random_clouds(n):
    rng = np.random.default_rng(n)
    x, y = rng.uniform(-2, 12, n), rng.uniform(-7, 7, n)  # some votes fall outside rho_max
    votes = assert_same(x, y)
    assert votes.sum() <= n * PARAMS.n_theta


def test_points_on_bin_edges():
    rho_max = PARAMS.rho_limit
    edges = -rho_max + np.arange(PARAMS.n_rho + 1) * (2 * rho_max / PARAMS.n_rho)
    # theta = 0 votes rho = x, theta = pi/2 votes rho = y (up to cos(pi/2) ~ 6e-17).
    x = np.concatenate([edges, np.zeros_like(edges), [rho_max, -rho_max, 0.0]])
    y = np.concatenate([np.zeros_like(edges), edges, [0.0, 0.0, rho_max]])
    votes = assert_same(x, y)
    assert votes[:, 0].sum() >= PARAMS.n_rho  # every edge but the top one lands in a bin


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-15, 15, allow_nan=False, width=32),
            st.floats(-15, 15, allow_nan=False, width=32),
        ),
        max_size=300,
    ),
    st.sampled_from([16, 64, 128, 129]),
)
def test_any_points_any_size(points, size):
    params = HoughParams(n_theta=size, n_rho=size)
    xy = np.array(points, dtype=np.float64).reshape(-1, 2)
    assert_same(xy[:, 0], xy[:, 1], params)


def test_simulated_clouds(field_run):
    _, run_dir = field_run
    run = load_run(run_dir)
    checked = 0
    for _, points in run.iter_clouds():
        if checked % 25 == 0:
            xy = region_points(points, PARAMS)
            assert len(xy) > 0
            assert_same(xy[:, 0], xy[:, 1])
        checked += 1
    assert checked > 100


def test_region_keeps_the_canopy_band():
    rng = np.random.default_rng(1)
    ground = np.column_stack([rng.uniform(0, 9, 500), rng.uniform(-4, 4, 500), np.full(500, -1.8)])
    canopy = np.column_stack(
        [rng.uniform(0, 9, 300), np.full(300, 1.0), rng.uniform(-1.2, -0.1, 300)]
    )
    behind = np.column_stack([rng.uniform(-9, -1, 100), np.zeros(100), np.full(100, -1.0)])
    xy = region_points(np.vstack([ground, canopy, behind]), PARAMS)
    assert len(xy) == 300 and np.allclose(xy[:, 1], 1.0)


@pytest.mark.parametrize("scaling", ["log", "linear"])
def test_image_normalisation_is_absolute(scaling):
    params = replace(PARAMS, scaling=scaling).with_scale(400.0)
    row = np.column_stack([np.linspace(0.5, 9.5, 400), np.full(400, 1.0), np.full(400, 0.5)])
    floor = np.column_stack([np.linspace(-3, 3, 50), np.linspace(-3, 3, 50), np.full(50, -0.8)])
    full = hough_image(np.vstack([row, floor]), params)
    sparse = hough_image(np.vstack([row[::40], floor]), params)
    assert full.max() == 1.0
    assert sparse.max() < 0.5 * full.max()  # an almost empty row stays dark, not stretched


def test_params_round_trip_and_differences():
    params = HoughParams(n_theta=64, n_rho=64, y_half_width=4.0).with_scale(12.5)
    again = HoughParams.from_dict(params.as_dict())
    assert again == params and not params.differences(again)
    other = HoughParams(n_theta=64, n_rho=64).with_scale(12.5)
    assert any(d.startswith("y_half_width") for d in params.differences(other))
    with pytest.raises(ConfigError, match="count_scale"):
        hough_image(np.zeros((3, 3)), HoughParams())
    with pytest.raises(ConfigError, match="empty"):
        HoughParams(x_range=(5.0, 1.0))
