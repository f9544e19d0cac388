"""fit %, metrics and residual whiteness as the fit reports them."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.fit_residuals import angle_metrics, minima_spread, swing_metrics, whiteness


def test_angle_metrics_follow_the_contract():
    y = np.array([1.0, -1.0, 1.0, -1.0])
    y_hat = np.array([0.5, -1.0, 1.0, -1.0])
    m = angle_metrics(y, y_hat)
    assert m["fit_percent"] == pytest.approx(100 * (1 - 0.5 / 2.0))  # ||y - y_hat|| = 0.5, ||y - mean|| = 2
    assert m["rmse_deg"] == pytest.approx(0.25) and m["max_abs_deg"] == pytest.approx(0.5)


def test_whiteness_tells_white_from_coloured():
    rng = np.random.default_rng(0)
    white = whiteness(rng.normal(size=2000))
    coloured = whiteness(np.sin(np.arange(2000) * 0.05) + 0.1 * rng.normal(size=2000))
    assert white["band_99"] == pytest.approx(2.576 / np.sqrt(2000))
    assert white["fraction_inside"] >= 0.9 and coloured["fraction_inside"] < 0.1
    assert len(white["acf"]) == len(white["lags"]) == 40


def test_swing_metrics_same_definition_for_both():
    t = np.arange(0, 60, 0.03)
    decaying = 10 * np.exp(-t / 10) * np.sin(2 * np.pi * t / 2)
    out = swing_metrics(t, decaying, decaying)
    assert out["swing_reduction_percent_measured"] == out["swing_reduction_percent_simulated"]
    assert out["swing_reduction_percent_measured"] > 95.0
    assert 0 < out["settling_time_s_measured"] < 60


def test_coloured_covariance_widens_for_coloured_residuals():
    """The mean of AR(1) noise (rho 0.9): its long-run std is sigma / (1 - rho) / sqrt(n),
    about 4.4x the white-noise formula; the plain std claims the latter."""
    from scipy.signal import lfilter

    from pipeline.fit_residuals import coloured_covariance

    rng = np.random.default_rng(2)
    n, rho = 2000, 0.9
    ratios, white = [], []
    for _ in range(20):
        e = lfilter([1.0], [1.0, -rho], rng.normal(size=n))
        r = e - e.mean()
        cov, info = coloured_covariance(np.ones((n, 1)), r, np.zeros(n, int), n - 1)
        ratios.append(np.sqrt(cov[0, 0]) / (1.0 / (1.0 - rho) / np.sqrt(n)))
        white.append(info["std_ratio_to_white"][0])
    assert 0.6 < np.mean(ratios) < 1.2
    assert np.mean(white) > 3.0
    cov, info = coloured_covariance(np.ones((n, 1)), rng.normal(size=n), np.zeros(n, int), n - 1)
    assert info["std_ratio_to_white"][0] == pytest.approx(1.0, abs=0.15)  # white: unchanged


def test_minima_spread_weighs_other_minima_by_their_cost():
    offsets = np.array([[0.0, 0.0], [0.2, -0.1]])
    # equally good minima: half the squared offset each way
    spread, weights = minima_spread(offsets, np.array([0.0, 0.0]), c2=4.0)
    np.testing.assert_allclose(spread, np.outer([0.2, -0.1], [0.2, -0.1]) / 2)
    np.testing.assert_allclose(weights, [1.0, 1.0])
    # worse by dcost = c2: weight e^-1; far worse: no spread
    spread, weights = minima_spread(offsets, np.array([0.0, 4.0]), c2=4.0)
    np.testing.assert_allclose(spread[0, 0], 0.04 * np.exp(-1) / (1 + np.exp(-1)))
    spread, _ = minima_spread(offsets, np.array([0.0, 400.0]), c2=4.0)
    assert np.abs(spread).max() < 1e-40
    # one minimum only: nothing added
    assert not minima_spread(offsets[:1], np.array([0.0]), 4.0)[0].any()
