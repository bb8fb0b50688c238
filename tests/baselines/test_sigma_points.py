"""Sigma-point sets: filterpy's points and weights, and the moments they reproduce."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints

from baselines import MerweSigmaPoints, SymmetricSigmaPoints

#: Same formulas as filterpy, batched (Cholesky of P vs of c P: round-off only).
POINTS_RTOL = 1e-12

MERWE = [(1.0, 2.0, 0.0), (0.5, 2.0, 0.0), (1e-3, 2.0, 0.0), (1.0, 2.0, -3.0)]


def _moments(points: np.ndarray, wm: np.ndarray, wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = np.einsum("k,bkn->bn", wm, points)
    d = points - mean[:, None]
    return mean, np.einsum("k,bki,bkj->bij", wc, d, d)


@pytest.fixture
def gaussian():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((3, 6))
    a = rng.standard_normal((3, 6, 6))
    return x, a @ np.swapaxes(a, -1, -2) / 6 + 0.1 * np.eye(6)


@pytest.mark.parametrize("alpha,beta,kappa", MERWE)
def test_merwe_equals_filterpy(gaussian, alpha, beta, kappa):
    x, P = gaussian
    ours = MerweSigmaPoints(6, alpha, beta, kappa)
    ref = MerweScaledSigmaPoints(6, alpha, beta, kappa)
    np.testing.assert_allclose(ours.Wm, ref.Wm, rtol=POINTS_RTOL)
    np.testing.assert_allclose(ours.Wc, ref.Wc, rtol=POINTS_RTOL)
    points = ours.sigma_points(x, P)
    for b in range(3):
        np.testing.assert_allclose(points[b], ref.sigma_points(x[b], P[b]), rtol=POINTS_RTOL, atol=POINTS_RTOL)


def test_symmetric_equals_julier_without_its_centre(gaussian):
    x, P = gaussian
    ours, ref = SymmetricSigmaPoints(6), JulierSigmaPoints(6, kappa=0.0)
    np.testing.assert_allclose(ours.Wm, ref.Wm[1:], rtol=POINTS_RTOL)
    assert ref.Wm[0] == 0.0
    points = ours.sigma_points(x, P)
    for b in range(3):
        np.testing.assert_allclose(points[b], ref.sigma_points(x[b], P[b])[1:], rtol=POINTS_RTOL, atol=POINTS_RTOL)


@pytest.mark.parametrize("points", [MerweSigmaPoints(6), MerweSigmaPoints(6, 0.5), SymmetricSigmaPoints(6)])
def test_points_reproduce_mean_and_covariance(gaussian, points):
    x, P = gaussian
    mean, cov = _moments(points.sigma_points(x, P), points.Wm, points.Wc)
    np.testing.assert_allclose(mean, x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cov, P, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(points.Wm.sum(), 1.0, rtol=1e-12)


def test_default_merwe_weights_are_non_negative():
    for n in (6, 20):
        points = MerweSigmaPoints(n)
        assert points.Wm[0] == 0.0 and points.Wc[0] == 2.0
        assert np.all(points.Wc >= 0) and np.all(points.Wm >= 0)


def test_degenerate_merwe_spread_is_rejected():
    with pytest.raises(ValueError, match="n \\+ lambda"):
        MerweSigmaPoints(4, alpha=1.0, kappa=-4.0)
