"""Batched linear algebra of the filters: Cholesky with recovery, nearest PD, solves."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from baselines.linalg import PD_FLOOR_REL, cho_solve, cholesky_pd, nearest_pd, solve_lower, symmetrize

#: Solves against scipy's per-matrix cho_solve (same factorization, other kernels).
SOLVE_RTOL = 1e-10


def _spd(rng: np.random.Generator, batch: int, n: int) -> np.ndarray:
    a = rng.standard_normal((batch, n, n))
    return a @ np.swapaxes(a, -1, -2) / n + 0.1 * np.eye(n)


def test_cho_solve_matches_scipy_per_matrix():
    rng = np.random.default_rng(0)
    a, b = _spd(rng, 5, 7), rng.standard_normal((5, 7, 3))
    chol = np.linalg.cholesky(a)
    x = cho_solve(chol, b)
    for k in range(5):
        np.testing.assert_allclose(x[k], scipy.linalg.cho_solve((chol[k], True), b[k]), rtol=SOLVE_RTOL)
    np.testing.assert_allclose(chol @ solve_lower(chol, b), b, rtol=SOLVE_RTOL, atol=SOLVE_RTOL)


def test_cholesky_pd_leaves_pd_rows_alone_and_repairs_the_others():
    rng = np.random.default_rng(1)
    a = _spd(rng, 4, 6)
    w, v = np.linalg.eigh(a[2])
    w[:2] = [-0.5, 0.0]  # indefinite and singular directions
    a[2] = symmetrize((v * w) @ v.T)
    chol, fixed, repaired = cholesky_pd(a)
    np.testing.assert_array_equal(repaired, [False, False, True, False])
    np.testing.assert_array_equal(fixed[[0, 1, 3]], a[[0, 1, 3]])
    np.testing.assert_allclose(chol @ np.swapaxes(chol, -1, -2), fixed, rtol=1e-12, atol=1e-14)
    assert np.linalg.eigvalsh(fixed[2]).min() > 0


def test_cholesky_pd_without_failure_is_plain_cholesky():
    a = _spd(np.random.default_rng(2), 3, 5)
    chol, fixed, repaired = cholesky_pd(a)
    np.testing.assert_array_equal(chol, np.linalg.cholesky(a))
    assert fixed is a and not repaired.any()


def test_nearest_pd_is_eigenvalue_clipping():
    rng = np.random.default_rng(3)
    q = np.linalg.qr(rng.standard_normal((5, 5)))[0]
    w = np.array([-2.0, -1e-3, 0.5, 1.0, 3.0])
    a = (q * w) @ q.T
    fixed = nearest_pd(a[None])[0]
    w_fixed = np.linalg.eigvalsh(fixed)
    floor = PD_FLOOR_REL * 3.0
    np.testing.assert_allclose(w_fixed, [floor, floor, 0.5, 1.0, 3.0], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(fixed, fixed.T, rtol=0, atol=0)


@pytest.mark.parametrize("n", [1, 4, 20])
def test_nearest_pd_keeps_a_pd_matrix(n):
    a = _spd(np.random.default_rng(n), 2, n)
    np.testing.assert_allclose(nearest_pd(a), a, rtol=1e-10, atol=1e-12)
