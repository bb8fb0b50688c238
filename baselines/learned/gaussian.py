"""The Gaussian output of the learned estimators: a Cholesky factor from a network, its covariance and NLL.

A learned estimator reports its estimate x with an error covariance P, so that NEES and the
negative log-likelihood score it as they score the filters. A network layer outputs, per
estimate, ``d (d + 1) / 2`` raw numbers ``r`` for the state dimension ``d`` (2n on the
classical model); they fill a lower-triangular factor in units of `error_scale`::

    L[i, i] = exp(clamp(r_diag[i], -LOG_DIAG_BOUND, LOG_DIAG_BOUND))    positive diagonal
    L[i, j] = r_off[(i, j)]                                           for i > j
    P       = S L L^T S,   S = diag(error_scale per state)            (rad, rad/s, pu)

so ``log det P = 2 sum(log S) + 2 sum(log L_ii)`` exactly and every P is positive definite.
The Gaussian negative log-likelihood of an error e under P is

    NLL = 1/2 |L^-1 S^-1 e|^2 + sum(log L_ii) + sum(log S_i) + d/2 log(2 pi)

(`gaussian_nll`; the same number as `psdse_gym.metrics.gaussian_nll` of e and P).

Training (`psdse_harness.training`) fits the factor to the errors of the network's own
estimate with the NLL of those errors *detached*, while the estimate itself is trained on
the squared error: an NLL-trained mean can buy likelihood by spreading its covariance
instead of being accurate (Seitzer, Tavakoli, Antic & Martius, "On the pitfalls of
heteroscedastic uncertainty estimation with probabilistic neural networks", ICLR 2022), and
the estimate is scored on its RMSE first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from baselines.learned.torch_model import DTYPE

#: The unit S of the covariance factor: rad for the rotor angles, rad/s for the speeds (about
#: the error of a good estimate, so the factor's entries are of order one).
ERROR_SCALE = (1e-3, 1e-2)
#: The unit S of every other state of a detailed model (EMFs, fluxes, exciter and governor
#: states; pu on the machine base): a tenth of the detailed envs' reward scale of these states.
OTHER_ERROR_SCALE_PU = 1e-3
#: Bound on the log of a diagonal entry of L: the standard deviations stay within
#: exp(+-LOG_DIAG_BOUND) of `ERROR_SCALE` (a guard against overflow, far outside what is fitted).
LOG_DIAG_BOUND = 12.0


def n_factor_entries(d: int) -> int:
    """Raw outputs per estimate of a ``d x d`` factor: ``d`` diagonal plus ``d (d - 1) / 2`` below it."""
    return d * (d + 1) // 2


def error_scale(state_kinds: Sequence[str], speed_unit_rad_s: float = 1.0) -> torch.Tensor:
    """``S`` as an ``(N,)`` tensor for states of the kinds ``state_kinds``
    (`psdse_gym.model.ModelStructure.kinds_of_states`): `ERROR_SCALE` for an angle (rad) and a
    speed (rad/s, divided by ``speed_unit_rad_s`` for a speed held in pu), `OTHER_ERROR_SCALE_PU`
    for any other state of a detailed model (EMFs, fluxes, controls: pu)."""
    unit = {"angle": ERROR_SCALE[0], "speed": ERROR_SCALE[1] / speed_unit_rad_s}
    return torch.tensor([unit.get(kind, OTHER_ERROR_SCALE_PU) for kind in state_kinds], dtype=DTYPE)


def cholesky_from_raw(raw: torch.Tensor, d: int) -> torch.Tensor:
    """The factor ``L (..., d, d)`` from raw outputs ``(..., d (d + 1) / 2)`` (diagonal first)."""
    if raw.shape[-1] != n_factor_entries(d):
        raise ValueError(
            f"raw has {raw.shape[-1]} entries per estimate; a {d} x {d} factor takes {n_factor_entries(d)}"
        )
    diag = torch.exp(torch.clamp(raw[..., :d], -LOG_DIAG_BOUND, LOG_DIAG_BOUND))
    rows, cols = torch.tril_indices(d, d, offset=-1)
    chol = torch.zeros(*raw.shape[:-1], d, d, dtype=raw.dtype)
    chol[..., rows, cols] = raw[..., d:]
    return chol + torch.diag_embed(diag)


def covariance(chol: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``P = S L L^T S`` ``(..., d, d)`` in physical units, symmetric by construction."""
    scaled = scale[:, None] * chol  # S L
    return scaled @ scaled.transpose(-1, -2)


def gaussian_nll(errors: torch.Tensor, chol: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood ``(...)`` of ``errors (..., d)`` under ``P = S L L^T S`` (nats).

    A triangular solve, no inverse: ``|L^-1 S^-1 e|^2`` is the NEES of the error.
    """
    d = errors.shape[-1]
    white = torch.linalg.solve_triangular(chol, (errors / scale)[..., None], upper=False)[..., 0]
    log_det_half = torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1) + torch.log(scale).sum()
    return 0.5 * white.pow(2).sum(-1) + log_det_half + 0.5 * d * math.log(2 * math.pi)


__all__ = ["ERROR_SCALE", "LOG_DIAG_BOUND", "OTHER_ERROR_SCALE_PU", "cholesky_from_raw", "covariance", "error_scale",
           "gaussian_nll", "n_factor_entries"]
