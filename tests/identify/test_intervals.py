"""The jackknife covariance of identify/intervals.py on least-squares problems whose answer is known."""

import numpy as np
import pytest

from pneuservo.identify.intervals import Z95, interval_quantile, jackknife_covariance, residual_blocks


def _solved(jac, noise):
    """Residuals at the least-squares solution of jac·φ = noise (what the fit leaves)."""
    return noise - jac @ np.linalg.lstsq(jac, noise, rcond=None)[0]


def test_white_noise_gives_the_textbook_covariance():
    g = np.random.default_rng(3)
    ratios = []
    for _ in range(20):
        jac = g.standard_normal((20000, 3)) * [1.0, 10.0, 0.1]
        r = _solved(jac, 0.1 * g.standard_normal(20000))
        cov = jackknife_covariance(jac, r, np.arange(20000) // 500)
        ratios.append(np.diag(cov) / np.diag(0.01 * np.linalg.inv(jac.T @ jac)))
    assert np.mean(ratios, axis=0) == pytest.approx(1.0, abs=0.15)


def test_errors_correlated_over_hundreds_of_samples_widen_it_where_they_matter():
    g = np.random.default_rng(4)
    n = 20000
    jac = g.standard_normal((n, 2))
    # slow errors (correlated over ~200 samples) on the second column's information
    slow = np.repeat(g.standard_normal(n // 200), 200)
    jac[:, 1] = np.repeat(g.standard_normal(n // 200), 200)
    r = _solved(jac, 0.1 * g.standard_normal(n) + 0.1 * slow)
    white = np.diag(np.mean(r**2) * np.linalg.inv(jac.T @ jac))
    cov = jackknife_covariance(jac, r, np.arange(n) // 500)
    assert cov[1, 1] > 5 * white[1]
    assert cov[0, 0] == pytest.approx(white[0], rel=0.5)


def test_unseen_directions_and_too_few_blocks_have_infinite_variance():
    g = np.random.default_rng(5)
    jac = g.standard_normal((3000, 3))
    jac[:, 2] = jac[:, 0] + jac[:, 1]  # a null direction
    r = _solved(jac, g.standard_normal(3000))
    assert np.all(np.isinf(np.diag(jackknife_covariance(jac, r, np.arange(3000) // 100))))
    ok = g.standard_normal((3000, 3))
    r = _solved(ok, g.standard_normal(3000))
    assert np.all(np.isinf(jackknife_covariance(ok, r, np.arange(3000) // 1000)))  # 3 blocks, 3 fields
    assert np.all(np.isfinite(jackknife_covariance(ok, r, np.arange(3000) // 750)))  # 4 blocks


def test_blocks_stay_within_a_log_and_the_quantile_is_students():
    blocks = residual_blocks([np.arange(0, 3 * 1200), np.arange(0, 3 * 700)], [1200, 700], 500)
    assert np.unique(blocks[: 3 * 1200]).size == 3 and np.unique(blocks[3 * 1200:]).size == 2
    assert set(blocks[: 3 * 1200]).isdisjoint(blocks[3 * 1200:])
    assert interval_quantile(24) == pytest.approx(2.0687, abs=1e-4)
    assert Z95 < interval_quantile(1000) < 1.97 and interval_quantile(1) == np.inf
