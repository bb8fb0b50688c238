"""Scoring of state estimates: RMSE, NEES and its chi-square band, divergence, per-phase errors.

Errors are ``estimate - truth`` with rotor-angle entries wrapped to (-pi, pi]. Shapes use
``(E, T, 2n)`` for E episodes of T reports unless stated.

NEES (normalized estimation error squared) of an estimate with covariance P is
``e^T P^-1 e``; for a consistent filter it is chi-square with 2n degrees of freedom. The
average over E independent episodes at one report, times E, is chi-square with ``E 2n``
degrees of freedom, which gives the two-sided band used here (Bar-Shalom, Li &
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, sec. 5.4).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.stats import chi2

from psdse_gym.dynamics.state import angle_slice, speed_slice, wrap_angle

#: An episode has diverged when the angle error passes this in the last `DIVERGENCE_TAIL` of it.
DIVERGENCE_ANGLE_RAD = 0.2
#: Share of the episode (its end) over which divergence is judged.
DIVERGENCE_TAIL = 0.2


def state_errors(estimate: NDArray, truth: NDArray) -> NDArray[np.float64]:
    """``estimate - truth`` with angle entries wrapped, shape of the inputs ``(..., 2n)``."""
    err = np.asarray(estimate, dtype=float) - truth
    n = err.shape[-1] // 2
    err[..., angle_slice(n)] = wrap_angle(err[..., angle_slice(n)])
    return err


def rmse(errors: NDArray, where: NDArray[np.bool_] | None = None, axis: tuple[int, ...] | None = None) -> NDArray:
    """Root mean square of ``errors`` over ``axis`` (all by default), optionally only ``where``."""
    sq = np.square(errors)
    if where is not None:
        sq = np.where(where, sq, np.nan)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.nanmean(sq, axis=axis))


def angle_and_speed_rmse(errors: NDArray, where: NDArray[np.bool_] | None = None) -> tuple[float, float]:
    """Pooled RMSE of the angle entries (rad) and of the speed entries (rad/s).

    ``errors (..., T, 2n)``; ``where (..., T)`` selects reports.
    """
    n = errors.shape[-1] // 2
    mask = None if where is None else np.broadcast_to(where[..., None], (*where.shape, n))
    return (
        float(rmse(errors[..., angle_slice(n)], mask)),
        float(rmse(errors[..., speed_slice(n)], mask)),
    )


def nees(errors: NDArray, cov: NDArray) -> NDArray[np.float64]:
    """``e^T P^-1 e`` per estimate, ``errors (..., d)``, ``cov (..., d, d)`` -> ``(...)``.

    Cholesky solves; a covariance that is not positive definite gives NaN for that entry.
    """
    shape = errors.shape[:-1]
    e = errors.reshape(-1, errors.shape[-1])
    p = cov.reshape(-1, *cov.shape[-2:])
    out = np.full(len(e), np.nan)
    try:
        chol = np.linalg.cholesky(p)
        # Triangular solve batched: L y = e, NEES = |y|^2.
        y = np.linalg.solve(chol, e[..., None])[..., 0]
        out = np.sum(y * y, axis=-1)
    except np.linalg.LinAlgError:
        for k in range(len(e)):  # rare: find the bad ones one at a time
            try:
                c = scipy.linalg.cho_factor(p[k])
                out[k] = e[k] @ scipy.linalg.cho_solve(c, e[k])
            except (np.linalg.LinAlgError, ValueError):
                out[k] = np.nan
    return out.reshape(shape)


def nees_band(dof: int, n_episodes: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the NEES averaged over ``n_episodes`` episodes at one report."""
    tail = (1.0 - confidence) / 2.0
    total = dof * n_episodes
    return float(chi2.ppf(tail, total) / n_episodes), float(chi2.ppf(1.0 - tail, total) / n_episodes)


def diverged(errors: NDArray) -> NDArray[np.bool_]:
    """Per episode ``(E,)`` from ``errors (E, T, 2n)``: non-finite, or an angle error above
    `DIVERGENCE_ANGLE_RAD` in the final `DIVERGENCE_TAIL` of the episode."""
    t = errors.shape[-2]
    n = errors.shape[-1] // 2
    tail = errors[..., int(np.floor(t * (1.0 - DIVERGENCE_TAIL))) :, angle_slice(n)]
    finite = np.all(np.isfinite(errors), axis=(-2, -1))
    with np.errstate(invalid="ignore"):
        big = np.nanmax(np.abs(tail), axis=(-2, -1)) > DIVERGENCE_ANGLE_RAD
    return ~finite | big
