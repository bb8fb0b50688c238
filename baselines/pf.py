"""Bootstrap particle filter over a batch of episodes (numpy, no loop over episodes).

Gordon, Salmond & Smith's (1993) sampling-importance-resampling filter: particles are
propagated through the model with process noise drawn from Q (the transition prior is the
proposal), weighted by the Gaussian likelihood of the delivered channels, and resampled
systematically when the effective sample size drops. The particles of all episodes go
through ``model.f`` and ``model.h`` as one ``(B, N, 2n)`` batch; all random numbers come
from the filter's own seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from baselines.base import Estimator, EstimatorError, ModelLike, NoiseSettings, Report
from baselines.enkf import gaussian_draws
from baselines.linalg import cholesky_pd, mT, symmetrize

#: Default particle count. The bootstrap proposal ignores the report, so the number needed
#: grows steeply with the number of informative channels; see the class Notes.
DEFAULT_PARTICLES = 1000
#: Resample when ESS < this share of N (the customary N / 2).
DEFAULT_RESAMPLE_SHARE = 0.5
#: Gordon et al.'s (1993) roughening constant K.
DEFAULT_ROUGHENING = 0.2
#: An update whose ESS is below this (particles) counts as a collapse: fewer than two
#: particles carry the weight, so the weighted covariance is close to singular.
ESS_COLLAPSE = 2.0



def systematic_resample(weights: NDArray, u: NDArray) -> NDArray[np.int64]:
    """Systematic resampling indices ``(B, N)`` for normalized ``weights (B, N)``.

    ``u (B,)`` uniforms on [0, 1): particle j of row b is the one whose cumulative weight
    interval holds ``(u_b + j) / N`` (Kitagawa 1996; Douc, Cappe & Moulines 2005).

    Notes
    -----
    All rows are searched at once: row b's cumulative weights and positions are shifted by
    b, which keeps one sorted array, so a single ``searchsorted`` serves the batch. The last
    cumulative weight is set to exactly 1 so that round-off never points past the row.
    """
    b, n = weights.shape
    cum = np.cumsum(weights, axis=1)
    cum[:, -1] = 1.0
    offset = np.arange(b)[:, None]
    positions = (u[:, None] + np.arange(n)) / n
    idx = np.searchsorted((cum + offset).ravel(), (positions + offset).ravel(), side="right")
    return np.minimum(idx.reshape(b, n) - offset * n, n - 1)


class PF(Estimator):
    """Bootstrap particle filter with systematic resampling, batched over episodes.

    Parameters
    ----------
    model
        The `SystemModel` (``PF.from_env(env)`` reads ``env.unwrapped.model``).
    n_particles
        Particles per episode, N >= 2 (default `DEFAULT_PARTICLES`).
    resample_share
        Resample a row when its ESS falls below ``resample_share * N``; 1 resamples at
        every report, 0 never (default `DEFAULT_RESAMPLE_SHARE`).
    roughening
        Gordon et al.'s constant K of the jitter added after resampling (0: none); default
        `DEFAULT_ROUGHENING`.
    seed
        Seed of the filter's ``np.random.default_rng``; ``reset`` does not reseed.
    process_noise_cov, measurement_noise_cov, initial_cov
        Overrides of Q, R and the initial covariance (see `NoiseSettings`).

    Attributes
    ----------
    x, P
        Weighted mean ``(B, 2n)`` of the particles after the last update (before resampling),
        and their weighted covariance ``(B, 2n, 2n)``, plus the roughening kernel's
        covariance in rows that were resampled (see Notes).
    particles
        ``(B, N, 2n)`` after the last report (resampled rows: after resampling and roughening).
    weights
        Normalized weights ``(B, N)`` (uniform in rows that were resampled).
    log_likelihood
        Log-likelihood of the last report per particle, up to a constant per row, ``(B, N)``.
    ess
        Effective sample size ``1 / sum w_i^2`` of the last update, before resampling, ``(B,)``.
    resampled
        Rows resampled at the last report, ``(B,)`` bool.
    noise
        The `NoiseSettings` (``Q``, ``r_var``, ``initial_cov``).
    rng
        The generator every draw comes from.
    diagnostics
        Besides `new_diagnostics`: ``resamples`` (row resamplings), ``ess_collapses``
        (row updates with ESS < `ESS_COLLAPSE`), ``dead_particles`` (particles whose state
        or likelihood went non-finite, given zero weight, in rows that had live ones), and
        over the row updates that had
        channels ``ess_updates``, ``ess_sum`` (additive, so runs can be pooled), and this
        run's ``ess_mean`` and ``ess_min``.

    Notes
    -----
    Per report (Gordon et al. 1993; Doucet & Johansen 2009, alg. "SIR")::

        X_i <- f(X_i) + w_i,  w_i ~ N(0, Q)
        log w_i <- log w_i - 1/2 sum_j (z_j - h_j(X_i))^2 / R_jj      (delivered channels j)
        w <- w / sum w,   ESS = 1 / sum w_i^2,   resample if ESS < share * N

    Random numbers, per call, in this order: at a (re)start ``(k, N, 2n)`` standard normals
    for the k rows started; at every prediction ``(B, N, 2n)`` for the process noise (rows
    restarting discard theirs); at an update that resamples R rows, ``R`` uniforms for the
    systematic draw and ``(R, N, 2n)`` normals for the roughening.

    Weights are kept as logarithms and normalized by their maximum (log-sum-exp), so a
    report far out in the likelihood's tail underflows no weight to zero. Innovations of
    angle channels are wrapped (`SystemModel.residual_z`).

    Estimate: the weighted mean, formed relative to the particle of largest weight,
    ``x = X_best + sum w_i wrap(X_i - X_best)`` (angles are circular; the particles lie well
    within pi of each other), and the weighted covariance ``sum w_i dX_i dX_i^T``.

    Roughening (Gordon et al. 1993). Resampling copies particles, and with a
    transition noise as small as Q the copies stay almost equal: the cloud collapses onto
    a few points. After resampling, each particle gets an independent jitter of standard
    deviation ``K E_j N^(-1/d)`` in state j, where ``E_j`` is the spread (max - min) of the
    particles in j before resampling and d = 2n; ``K = 0.2`` is the paper's value. The
    jitter adds variance the posterior does not have; it is the price of keeping the cloud
    alive, and it is what makes the filter conservative after a resampling. The covariance
    reported for a resampled row is that of the density the roughened cloud represents,
    the weighted covariance plus ``diag(sigma_j^2)`` (a kernel density's covariance): when a
    few particles carry the weight, the weighted covariance alone is near zero while the
    estimate's error is not, which would report a NEES of 10^10 and more.

    Failure modes, counted not hidden. The bootstrap proposal ignores the report. With many
    precise channels (24 on the 9-bus system, 98 on the 39-bus one, sigma 0.01) the
    likelihood is far narrower than the predicted cloud, so few particles carry the
    weight; ``ess_collapses`` counts the updates where fewer than two did, and
    ``ess_mean`` shows how degenerate the filter ran. A row whose weights or particles go
    non-finite is re-initialized from the prior (``divergences``, see `Estimator`); a
    particle that goes non-finite alone gets zero weight and is counted (``dead_particles``).
    """

    def __init__(
        self,
        model: ModelLike,
        *,
        n_particles: int = DEFAULT_PARTICLES,
        resample_share: float = DEFAULT_RESAMPLE_SHARE,
        roughening: float = DEFAULT_ROUGHENING,
        seed: int | None = 0,
        process_noise_cov: NDArray | None = None,
        measurement_noise_cov: NDArray | None = None,
        initial_cov: NDArray | None = None,
    ):
        if int(n_particles) != n_particles or n_particles < 2:
            raise EstimatorError(f"n_particles must be an integer >= 2, got {n_particles!r}")
        if not 0.0 <= resample_share <= 1.0:
            raise EstimatorError(f"resample_share must lie in [0, 1], got {resample_share!r}")
        if not roughening >= 0.0:
            raise EstimatorError(f"roughening must be >= 0, got {roughening!r}")
        super().__init__(model)
        self.n_particles = int(n_particles)
        self.noise = NoiseSettings(model, process_noise_cov, measurement_noise_cov, initial_cov)
        self.resample_share = float(resample_share)
        self.roughening = float(roughening)
        self.rng = np.random.default_rng(seed)
        b, n, k = model.batch_size, model.n_states, self.n_particles
        self.particles = np.zeros((b, k, n))
        self.weights = np.full((b, k), 1.0 / k)
        self.log_likelihood = np.zeros((b, k))
        self.x = np.zeros((b, n))
        self.P = np.tile(np.eye(n), (b, 1, 1))
        self.ess = np.full(b, float(k))
        self.resampled = np.zeros(b, dtype=bool)
        self._log_w = np.zeros((b, k))

    def _new_diagnostics(self) -> dict[str, Any]:
        return {
            **super()._new_diagnostics(), "resamples": 0, "ess_collapses": 0, "dead_particles": 0,
            "ess_updates": 0, "ess_sum": 0.0,
            "ess_mean": float("nan"), "ess_min": float("nan"),
        }

    def _factor(self, P: NDArray) -> NDArray[np.float64]:
        chol, _, repaired = cholesky_pd(P)
        self.diagnostics["pd_recoveries"] += int(repaired.sum())
        return chol

    def _initialize(self, rows: NDArray[np.bool_]) -> None:
        x0 = self.model.prior_mean[rows]
        self.particles[rows] = gaussian_draws(self.rng, x0, self._factor(self.noise.initial_cov[rows]), self.n_particles)
        self._log_w[rows] = 0.0
        self.weights[rows] = 1.0 / self.n_particles
        self.x[rows] = x0
        self.P[rows] = self.noise.initial_cov[rows]

    def _predict(self, stage: NDArray[np.int64], restart: NDArray[np.bool_]) -> None:
        b, n = self.model.batch_size, self.model.n_states
        noise = gaussian_draws(self.rng, np.zeros((b, n)), self._factor(self.noise.Q), self.n_particles)
        X = self.model.f(self.particles, stage) + noise
        X[restart] = self.particles[restart]  # new episodes start from their fresh draw
        self.particles = X

    def _update(self, report: Report) -> None:
        model, mask = self.model, report.mask
        X = self.particles
        innovations = np.where(mask[:, None, :], model.residual_z(report.z[:, None, :], model.h(X, report.stage)), 0.0)
        log_lik = -0.5 * np.sum(innovations**2 / self.noise.r_var, axis=-1)  # (B, N)
        alive = np.isfinite(log_lik) & np.all(np.isfinite(X), axis=-1)
        log_w = np.where(alive, self._log_w + log_lik, -np.inf)
        with np.errstate(invalid="ignore"):  # a row with no live particle gets NaN weights: a divergence
            log_w = log_w - np.max(log_w, axis=1, keepdims=True)  # log-sum-exp: the best weight is 1
            w = np.exp(log_w)
            w /= w.sum(axis=1, keepdims=True)
        self.log_likelihood = log_lik

        best = X[np.arange(X.shape[0]), np.argmax(w, axis=1)]  # (B, 2n)
        if not alive.all():  # dead particles (zero weight) become copies of the best: no NaN in the sums
            X = np.where(alive[..., None], X, best[:, None, :])
            self.diagnostics["dead_particles"] += int(np.sum(~alive & alive.any(axis=1, keepdims=True)))
        d_best = model.residual_x(X, best[:, None, :])
        self.x = best + np.einsum("bk,bkn->bn", w, d_best)
        d_x = model.residual_x(X, self.x[:, None, :])
        self.P = symmetrize(mT(d_x * w[..., None]) @ d_x)
        self.ess = 1.0 / np.sum(w**2, axis=1)
        self._count_ess(self.ess[mask.any(axis=1)])

        resample = self.ess < self.resample_share * self.n_particles
        self.resampled = resample
        if resample.any():
            idx = systematic_resample(w[resample], self.rng.random(int(resample.sum())))
            kept = np.take_along_axis(X[resample], idx[..., None], axis=1)
            spread = np.ptp(X[resample], axis=1)  # E_j, (R, 2n)
            sigma = self.roughening * spread * self.n_particles ** (-1.0 / model.n_states)
            X[resample] = kept + sigma[:, None, :] * self.rng.standard_normal(kept.shape)
            self.P[resample] += sigma[:, :, None] ** 2 * np.eye(model.n_states)  # the kernel's spread (see Notes)
            log_w[resample] = 0.0
            w[resample] = 1.0 / self.n_particles
            self.diagnostics["resamples"] += int(resample.sum())
        self.particles, self._log_w, self.weights = X, log_w, w

    def _count_ess(self, ess: NDArray) -> None:
        if ess.size == 0:
            return
        d = self.diagnostics
        d["ess_sum"] += float(ess.sum())
        d["ess_updates"] += int(ess.size)
        d["ess_mean"] = d["ess_sum"] / d["ess_updates"]
        d["ess_min"] = float(np.nanmin([d["ess_min"], ess.min()]))
        d["ess_collapses"] += int(np.sum(ess < ESS_COLLAPSE))

    def _state(self) -> NDArray[np.float64]:
        return self.x

    def _cov(self) -> NDArray[np.float64]:
        return self.P
