"""Scoring of state estimates: RMSE, NEES and its chi-square band, Gaussian NLL, divergence, per-phase errors.

Errors are `psdse_gym.dynamics.state.state_error`: ``estimate - truth`` with rotor-angle
entries wrapped to (-pi, pi]. Shapes use
``(E, T, 2n)`` for E episodes of T reports unless stated.

NEES (normalized estimation error squared) of an estimate with covariance P is
``e^T P^-1 e``; for a consistent filter it is chi-square with 2n degrees of freedom. The
average over E independent episodes at one report, times E, is chi-square with ``E 2n``
degrees of freedom, which gives the two-sided band used here (Bar-Shalom, Li &
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, sec. 5.4).

The Gaussian negative log-likelihood (NLL) of an error e under its estimate's covariance P
is ``1/2 (e^T P^-1 e + log det P + d log 2 pi)`` nats per report: it rewards an estimator
that is accurate and honest about its accuracy at once (a proper scoring rule): NEES alone
is met by any estimator whose P is as large as its errors, however large both are, and RMSE
ignores P. It depends on the units (rad, rad/s), so compare it between estimators on one
task, not across tasks.
"""

from __future__ import annotations

import functools

from collections.abc import Callable

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.stats import chi2

from psdse_gym.dynamics.stages import PHASES
from psdse_gym.dynamics.state import angle_slice, speed_slice

#: An episode has diverged when the angle error passes this in the last `DIVERGENCE_TAIL` of it.
DIVERGENCE_ANGLE_RAD = 0.2
#: Share of the episode (its end) over which divergence is judged.
DIVERGENCE_TAIL = 0.2
#: Resamples of the episode bootstrap (enough for a stable 95 % percentile interval).
BOOTSTRAP_RESAMPLES = 2000


def rmse(errors: NDArray, where: NDArray[np.bool_] | None = None, axis: tuple[int, ...] | None = None) -> NDArray:
    """Root mean square of ``errors`` over ``axis`` (all by default), optionally only ``where``.

    NaN entries (a state the truth has not: `DetailedEpisodeEngine.scored_index`) are left out;
    the RMSE of none is NaN.
    """
    sq = np.square(errors)
    counted = np.isfinite(sq) if where is None else np.isfinite(sq) & where
    total = np.sum(np.where(counted, sq, 0.0), axis=axis)
    count = np.sum(counted, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.where(count > 0, total / np.maximum(count, 1), np.nan))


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
    return nees_and_nll(errors, cov)[0]


def gaussian_nll(errors: NDArray, cov: NDArray) -> NDArray[np.float64]:
    """Gaussian negative log-likelihood (nats) per estimate, ``1/2 (e^T P^-1 e + log det(2 pi P))``.

    ``errors (..., d)``, ``cov (..., d, d)`` -> ``(...)``; NaN where P is not positive definite.
    """
    return nees_and_nll(errors, cov)[1]


def nees_and_nll(errors: NDArray, cov: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`nees` and `gaussian_nll` from one Cholesky factorization per estimate."""
    shape = errors.shape[:-1]
    d = errors.shape[-1]
    e = errors.reshape(-1, d)
    p = cov.reshape(-1, *cov.shape[-2:])
    quad, log_det = np.full(len(e), np.nan), np.full(len(e), np.nan)
    try:
        chol = np.linalg.cholesky(p)
        # Triangular solve batched: L y = e, NEES = |y|^2; log det P = 2 sum log diag L.
        y = np.linalg.solve(chol, e[..., None])[..., 0]
        quad = np.sum(y * y, axis=-1)
        log_det = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
    except np.linalg.LinAlgError:
        for k in range(len(e)):  # rare: find the bad ones one at a time
            try:
                c, lower = scipy.linalg.cho_factor(p[k], lower=True)
                quad[k] = e[k] @ scipy.linalg.cho_solve((c, lower), e[k])
                log_det[k] = 2.0 * np.sum(np.log(np.diag(c)))
            except (np.linalg.LinAlgError, ValueError):
                pass  # stays NaN
    nll = 0.5 * (quad + log_det + d * np.log(2.0 * np.pi))
    return quad.reshape(shape), nll.reshape(shape)


@functools.lru_cache(maxsize=256)
def nees_band(dof: int, n_episodes: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the NEES averaged over ``n_episodes`` episodes at one report.

    Cached: the bootstrap asks for the same band once per resample, and ``chi2.ppf`` is slow.
    """
    tail = (1.0 - confidence) / 2.0
    total = dof * n_episodes
    return float(chi2.ppf(tail, total) / n_episodes), float(chi2.ppf(1.0 - tail, total) / n_episodes)


def diverged(errors: NDArray) -> NDArray[np.bool_]:
    """Per episode ``(E,)`` from ``errors (E, T, 2n)``: non-finite, or an angle error above
    `DIVERGENCE_ANGLE_RAD` in the final `DIVERGENCE_TAIL` of the episode.

    A state whose errors are NaN at every report is not scored (an estimator model's state the
    truth has not, e.g. the classical model's angle on a detailed env): it counts as neither.
    """
    t = errors.shape[-2]
    n = errors.shape[-1] // 2
    unscored = np.all(np.isnan(errors), axis=-2, keepdims=True)
    finite = np.all(np.isfinite(errors) | unscored, axis=(-2, -1))
    tail = np.where(unscored, 0.0, errors)[..., int(np.floor(t * (1.0 - DIVERGENCE_TAIL))) :, angle_slice(n)]
    with np.errstate(invalid="ignore"):
        big = np.nanmax(np.abs(tail), axis=(-2, -1)) > DIVERGENCE_ANGLE_RAD
    return ~finite | big


# ---------------------------------------------------------------------- aggregation
def rmse_by_phase(errors: NDArray, phases: NDArray[np.int64]) -> dict[str, dict[str, float]]:
    """Pooled angle and speed RMSE over the reports of each phase present.

    ``errors (..., T, 2n)``, ``phases (..., T)`` indices into `PHASES`. Returns
    ``{label: {"delta_rad", "delta_deg", "omega_rad_s"}}`` for the phases that occur.
    """
    out = {}
    for p, label in enumerate(PHASES):
        where = phases == p
        if where.any():
            delta, omega = angle_and_speed_rmse(errors, where)
            out[label] = {"delta_rad": delta, "delta_deg": float(np.rad2deg(delta)), "omega_rad_s": omega}
    return out


def mean_nees(nees_values: NDArray) -> float:
    """Mean of the NEES values that are not NaN (NaN when none is finite: no covariance was given)."""
    return float(np.nanmean(nees_values)) if np.isfinite(nees_values).any() else float("nan")


def mean_nll(nll_values: NDArray) -> float:
    """Mean of the NLL values that are not NaN (NaN when none is finite: no covariance was given)."""
    return mean_nees(nll_values)


def nees_in_band_share(nees_values: NDArray, dof: int, confidence: float = 0.95) -> tuple[float, tuple[float, float]]:
    """Share of reports whose episode-averaged NEES lies in the chi-square band, and the band.

    ``nees_values (E, T)``. At each report the NEES is averaged over the episodes where it is
    finite; a report where no episode has one (no covariance, or a diverged filter) counts as
    outside the band. The share is NaN when no NEES is finite at all.
    """
    e = nees_values.shape[0]
    lo, hi = nees_band(dof, e, confidence)
    finite = np.isfinite(nees_values)
    if not finite.any():
        return float("nan"), (lo, hi)
    count = finite.sum(axis=0)
    total = np.where(finite, nees_values, 0.0).sum(axis=0)
    per_report = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return float(np.mean((per_report >= lo) & (per_report <= hi))), (lo, hi)


def episode_rows(errors: NDArray, nees_values: NDArray, phases: NDArray[np.int64], first_seed: int,
                 nll_values: NDArray | None = None) -> list[dict]:
    """One dict of scores per episode: RMSE overall and per phase, mean NEES and NLL, divergence.

    ``errors (E, T, 2n)``, ``nees_values (E, T)``, ``phases (E, T)``, ``nll_values (E, T)``
    (NaN throughout when not given); episode j has seed ``first_seed + j``. Every row has the
    same keys (a table's columns): the per-phase RMSE of each phase some episode reaches, NaN in
    an episode that does not reach it (one whose fault falls after its end).
    """
    if nll_values is None:
        nll_values = np.full(nees_values.shape, np.nan)
    div = diverged(errors)
    reached = [label for p, label in enumerate(PHASES) if np.any(phases == p)]
    rows = []
    for j in range(errors.shape[0]):
        delta, omega = angle_and_speed_rmse(errors[j])
        row = {
            "episode": j, "seed": first_seed + j,
            "rmse_delta_rad": delta, "rmse_delta_deg": float(np.rad2deg(delta)), "rmse_omega_rad_s": omega,
            "nees_mean": mean_nees(nees_values[j]), "nll_mean": mean_nll(nll_values[j]), "diverged": bool(div[j]),
        }
        own = rmse_by_phase(errors[j], phases[j])
        for label in reached:
            scores = own.get(label, {"delta_deg": float("nan"), "omega_rad_s": float("nan")})
            row[f"rmse_delta_deg_{label}"] = scores["delta_deg"]
            row[f"rmse_omega_rad_s_{label}"] = scores["omega_rad_s"]
        rows.append(row)
    return rows


def episode_bootstrap(
    statistic: Callable[[NDArray[np.int64]], float],
    n_episodes: int,
    confidence: float = 0.95,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of ``statistic(episode indices)`` over episodes resampled with replacement.

    Episodes are the independent unit (reports within an episode are not), so intervals of
    every score are taken over episodes. The generator is seeded: the same results give the
    same interval. With a single episode the interval is the point itself; a statistic that is
    not finite on the whole sample has no interval (NaN, NaN).
    """
    if n_episodes < 2:
        value = float(statistic(np.arange(n_episodes)))
        return value, value
    if not np.isfinite(statistic(np.arange(n_episodes))):
        return float("nan"), float("nan")  # e.g. a NEES share without a covariance
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_episodes, size=(resamples, n_episodes))
    values = np.array([statistic(idx) for idx in draws])
    tail = 100 * (1.0 - confidence) / 2.0
    lo, hi = np.nanpercentile(values, [tail, 100.0 - tail])
    return float(lo), float(hi)


def pooled_rmse_interval(episode_rmse: NDArray, confidence: float = 0.95) -> tuple[float, float]:
    """Bootstrap interval of the pooled RMSE from per-episode RMSEs of equally long episodes
    (the pooled RMSE is the root of the mean per-episode mean square)."""
    mse = np.square(np.asarray(episode_rmse, dtype=float))
    return episode_bootstrap(lambda idx: float(np.sqrt(np.mean(mse[idx]))), len(mse), confidence)
