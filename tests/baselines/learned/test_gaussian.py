"""Tests of `baselines.learned.gaussian`: the factor, its covariance and the NLL.

References: scipy's multivariate normal log-density and the numpy metric
`psdse_gym.metrics.gaussian_nll` (the harness's score) for the torch NLL; a direct
``S L L^T S`` for the covariance; a closed-form minimum for the fitted NLL.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from baselines.learned.gaussian import (  # noqa: E402
    LOG_DIAG_BOUND, cholesky_from_raw, covariance, error_scale, gaussian_nll, n_factor_entries,
)
from psdse_gym import metrics  # noqa: E402

SEED = 11
ROUND_OFF = 1e-12
#: torch and numpy NLL along different factorizations.
NLL_RTOL = 1e-10
#: The fitted standard deviations against the sample ones (Adam to a tolerance, not exact).
FIT_RTOL = 2e-2
FIT_SAMPLES, FIT_STEPS = 1000, 200


def _raw(shape, d, rng, off_diagonal=0.3):
    """Random raw outputs; off-diagonal entries of ``off_diagonal`` std (a well-conditioned P)."""
    raw = rng.standard_normal((*shape, n_factor_entries(d)))
    raw[..., d:] *= off_diagonal
    return torch.as_tensor(raw)


def test_factor_is_lower_triangular_with_exp_diagonal():
    rng = np.random.default_rng(SEED)
    raw = _raw((5,), 4, rng)
    chol = cholesky_from_raw(raw, 4).numpy()
    np.testing.assert_array_equal(np.triu(chol, k=1), 0.0)
    np.testing.assert_allclose(np.diagonal(chol, axis1=-2, axis2=-1), np.exp(raw[:, :4].numpy()), rtol=ROUND_OFF)
    rows, cols = np.tril_indices(4, k=-1)
    np.testing.assert_array_equal(chol[:, rows, cols], raw[:, 4:].numpy())


def test_factor_diagonal_is_bounded():
    raw = torch.zeros(1, n_factor_entries(2), dtype=torch.float64)
    raw[0, 0], raw[0, 1] = 1e3, -1e3
    diag = np.diagonal(cholesky_from_raw(raw, 2).numpy()[0])
    np.testing.assert_allclose(diag, np.exp([LOG_DIAG_BOUND, -LOG_DIAG_BOUND]), rtol=ROUND_OFF)


def test_wrong_number_of_raw_entries_is_refused():
    with pytest.raises(ValueError, match="takes 10"):
        cholesky_from_raw(torch.zeros(3, 9, dtype=torch.float64), 4)


def test_covariance_is_s_l_lt_s_and_positive_definite():
    rng = np.random.default_rng(SEED)
    chol = cholesky_from_raw(_raw((7,), 6, rng), 6)
    scale = error_scale(("angle",) * 3 + ("speed",) * 3)
    np.testing.assert_array_equal(scale.numpy(), [1e-3] * 3 + [1e-2] * 3)
    p = covariance(chol, scale).numpy()
    s = np.diag(scale.numpy())
    direct = s @ chol.numpy() @ np.swapaxes(chol.numpy(), -1, -2) @ s
    np.testing.assert_allclose(p, direct, rtol=ROUND_OFF, atol=0)
    np.testing.assert_array_equal(p, np.swapaxes(p, -1, -2))
    assert np.all(np.linalg.eigvalsh(p) > 0)


def test_nll_equals_scipy_and_the_harness_metric():
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(SEED)
    chol = cholesky_from_raw(_raw((2, 3), 6, rng), 6)
    scale = error_scale(("angle",) * 3 + ("speed",) * 3)
    errors = torch.as_tensor(rng.standard_normal((2, 3, 6))) * scale
    nll = gaussian_nll(errors, chol, scale).numpy()
    p = covariance(chol, scale).numpy()
    direct = np.array([[-multivariate_normal(np.zeros(6), p[i, j]).logpdf(errors[i, j].numpy()) for j in range(3)]
                       for i in range(2)])
    np.testing.assert_allclose(nll, direct, rtol=NLL_RTOL)
    np.testing.assert_allclose(nll, metrics.gaussian_nll(errors.numpy(), p), rtol=NLL_RTOL)


def test_minimizing_the_nll_fits_the_sample_covariance():
    """A constant factor fitted by the NLL to samples of known covariance finds their covariance
    (the maximum-likelihood estimate is the sample covariance), gradients through the factor."""
    rng = np.random.default_rng(SEED)
    true_std = np.array([2e-3, 5e-4, 3e-2, 1e-2])
    samples = torch.as_tensor(rng.standard_normal((FIT_SAMPLES, 4)) * true_std)
    scale = error_scale(("angle",) * 2 + ("speed",) * 2)
    raw = torch.zeros(n_factor_entries(4), dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.Adam([raw], lr=0.1)
    for _ in range(FIT_STEPS):
        optimizer.zero_grad()
        loss = gaussian_nll(samples, cholesky_from_raw(raw, 4), scale).mean()  # one factor for all
        loss.backward()
        optimizer.step()
    fitted = covariance(cholesky_from_raw(raw.detach(), 4), scale).numpy()
    sample = np.cov(samples.numpy().T, bias=True)
    np.testing.assert_allclose(np.sqrt(np.diag(fitted)), np.sqrt(np.diag(sample)), rtol=FIT_RTOL)
