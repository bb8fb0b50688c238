"""Metrics against direct formulas and known chi-square quantiles."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from psdse_gym import metrics
from psdse_gym.dynamics.state import state_error

RNG_SEED = 20261214
TOL = 1e-12


def test_state_errors_wrap_angles_only():
    truth = np.array([[3.1, -3.1, 0.5, -0.5]])
    estimate = np.array([[-3.1, 3.1, 0.5 + 7.0, -0.5]])
    err = state_error(estimate, truth)
    np.testing.assert_allclose(err, [[2 * np.pi - 6.2, 6.2 - 2 * np.pi, 7.0, 0.0]], atol=TOL)


def test_nees_equals_the_quadratic_form():
    rng = np.random.default_rng(RNG_SEED)
    a = rng.standard_normal((5, 7, 4, 4))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(4)
    e = rng.standard_normal((5, 7, 4))
    direct = np.einsum("...i,...ij,...j->...", e, np.linalg.inv(cov), e)
    np.testing.assert_allclose(metrics.nees(e, cov), direct, rtol=1e-10)


def test_nees_of_a_bad_covariance_is_nan_not_an_error():
    cov = np.stack([np.eye(2), -np.eye(2)])
    out = metrics.nees(np.ones((2, 2)), cov)
    np.testing.assert_allclose(out[0], 2.0)
    assert np.isnan(out[1])


def test_nll_is_the_gaussian_log_density():
    """Independent reference: scipy's multivariate normal log-density, one estimate at a time."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(RNG_SEED)
    a = rng.standard_normal((3, 5, 4, 4))
    cov = 1e-4 * (a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(4))  # small, as estimation errors are
    e = 1e-2 * rng.standard_normal((3, 5, 4))
    direct = np.array([[-multivariate_normal(np.zeros(4), cov[i, j]).logpdf(e[i, j]) for j in range(5)]
                       for i in range(3)])
    nees, nll = metrics.nees_and_nll(e, cov)
    np.testing.assert_allclose(metrics.gaussian_nll(e, cov), direct, rtol=1e-10)
    np.testing.assert_allclose(nll, direct, rtol=1e-10)
    np.testing.assert_allclose(nees, metrics.nees(e, cov), rtol=TOL)


def test_nll_of_a_bad_covariance_is_nan_and_the_rest_are_kept():
    cov = np.stack([np.eye(2), -np.eye(2), 4 * np.eye(2)])
    out = metrics.gaussian_nll(np.ones((3, 2)), cov)
    np.testing.assert_allclose(out[[0, 2]], [1.0 + np.log(2 * np.pi), 0.25 + np.log(8 * np.pi)], rtol=TOL)
    assert np.isnan(out[1])


def test_nll_prefers_the_honest_covariance():
    """For errors of covariance C, the mean NLL under s^2 C is least at s = 1 (a proper score),
    while NEES alone cannot tell a too-wide covariance from a right one once both are scaled."""
    rng = np.random.default_rng(RNG_SEED)
    cov = np.diag([1e-6, 4e-6, 1e-4])
    e = rng.multivariate_normal(np.zeros(3), cov, size=4000)
    scales = np.array([0.5, 0.8, 1.0, 1.25, 2.0])
    mean_nll = [metrics.mean_nll(metrics.gaussian_nll(e, np.broadcast_to(s**2 * cov, (4000, 3, 3)))) for s in scales]
    assert int(np.argmin(mean_nll)) == 2


def test_episode_rows_carry_the_mean_nll():
    errors = np.zeros((2, 3, 2))
    nees = np.ones((2, 3))
    nll = np.array([[1.0, 2.0, 3.0], [np.nan, np.nan, np.nan]])
    rows = metrics.episode_rows(errors, nees, np.zeros((2, 3), dtype=int), 10, nll)
    np.testing.assert_allclose(rows[0]["nll_mean"], 2.0, rtol=TOL)
    assert np.isnan(rows[1]["nll_mean"])
    assert np.isnan(metrics.episode_rows(errors, nees, np.zeros((2, 3), dtype=int), 10)[0]["nll_mean"])


def test_episode_rows_have_the_same_keys_when_an_episode_ends_before_its_fault():
    # Episode 0 reaches the fault and after it, episode 1 ends before its fault: both rows have
    # the columns of every phase reached (a CSV of them is rectangular), NaN where not reached.
    errors = np.ones((2, 4, 2))
    phases = np.array([[0, 1, 2, 2], [0, 0, 0, 0]])
    rows = metrics.episode_rows(errors, np.ones((2, 4)), phases, 10)
    assert list(rows[0]) == list(rows[1])
    assert {"rmse_delta_deg_fault", "rmse_omega_rad_s_post-fault"} <= set(rows[1])
    assert np.isnan(rows[1]["rmse_delta_deg_fault"]) and np.isnan(rows[1]["rmse_omega_rad_s_post-fault"])
    np.testing.assert_allclose(rows[1]["rmse_omega_rad_s_pre-fault"], 1.0, rtol=TOL)
    np.testing.assert_allclose(rows[0]["rmse_omega_rad_s_fault"], 1.0, rtol=TOL)


def test_nees_band_is_the_scaled_chi_square_interval():
    lo, hi = metrics.nees_band(dof=6, n_episodes=20)
    np.testing.assert_allclose([lo, hi], [chi2.ppf(0.025, 120) / 20, chi2.ppf(0.975, 120) / 20], rtol=TOL)
    assert lo < 6 < hi


def test_consistent_gaussian_errors_fall_in_the_band():
    # Errors drawn with the claimed covariance: the episode-averaged NEES lies in the band
    # at about 95 % of reports (and the test can fail: doubling the errors puts it outside).
    rng = np.random.default_rng(RNG_SEED)
    episodes, reports, dof = 20, 400, 6
    cov = np.diag(rng.uniform(0.5, 2.0, dof))
    e = rng.multivariate_normal(np.zeros(dof), cov, size=(episodes, reports))
    lo, hi = metrics.nees_band(dof, episodes)
    per_report = metrics.nees(e, np.broadcast_to(cov, (episodes, reports, dof, dof))).mean(axis=0)
    share = np.mean((per_report >= lo) & (per_report <= hi))
    assert 0.90 < share < 0.99
    doubled = metrics.nees(2 * e, np.broadcast_to(cov, (episodes, reports, dof, dof))).mean(axis=0)
    assert np.mean((doubled >= lo) & (doubled <= hi)) < 0.01


def test_rmse_pools_over_the_selection():
    errors = np.zeros((2, 4, 4))
    errors[0, :2, :2] = 3.0  # angles of episode 0, reports 0-1
    errors[1, :, 2:] = 4.0  # speeds of episode 1, every report
    where = np.zeros((2, 4), dtype=bool)
    where[0, :2] = True
    delta, omega = metrics.angle_and_speed_rmse(errors, where)
    assert delta == pytest.approx(3.0) and omega == pytest.approx(0.0)
    delta, omega = metrics.angle_and_speed_rmse(errors)
    assert delta == pytest.approx(np.sqrt(9 * 4 / 16)) and omega == pytest.approx(np.sqrt(16 * 8 / 16))


def test_divergence_is_judged_on_the_tail_and_on_non_finite_values():
    errors = np.zeros((3, 10, 4))
    errors[0, 0, 0] = 1.0  # early large error: recovered, not diverged
    errors[1, -1, 1] = 2 * metrics.DIVERGENCE_ANGLE_RAD
    errors[2, 3, 2] = np.nan
    np.testing.assert_array_equal(metrics.diverged(errors), [False, True, True])
