"""PF: systematic resampling against a plain per-row version, the exact Kalman filter on a
linear model with many particles, ESS bookkeeping, seeding, tracking a paper episode,
collapse and divergence counting."""

from __future__ import annotations

import numpy as np
import pytest
from filter_helpers import SHORT_REPORTS, LinearGaussianModel, env_episode, exact_kalman_filter, linear_observations

from baselines import PF, EstimatorError
from baselines.pf import ESS_COLLAPSE, systematic_resample

#: Measurement noise std of the linear model in the PF tests: comparable to the process
#: noise, so that the bootstrap proposal is not hopeless (the default model's 0.005 - 0.02
#: makes the likelihood far narrower than the predicted cloud).
LINEAR_R_STD = 0.3
#: Particles of the linear-model accuracy test, and the mean error allowed there, in exact
#: posterior standard deviations (measured ~0.1 at N = 3000; Monte Carlo error ~ 1/sqrt(ESS)).
MANY_PARTICLES, MANY_MEAN_ERR_SD = 3000, 0.25
#: A tenth of the particles: the error must be clearly larger (~ sqrt(10) ideally).
FEW_PARTICLES = 300
#: ESS is 1 / sum w^2 of normalized weights: in [1, N] up to round-off.
ESS_ROUND_OFF = 1e-9
#: RMSE bounds on the 9-bus paper episode after the prior's transient (rad, rad/s); the PF
#: runs at about twice the UKF's error there (see the class Notes).
TRACK_ANGLE_RAD, TRACK_SPEED_RAD_S = 6e-3, 3e-2


def _linear_case(seed: int = 7):
    rng = np.random.default_rng(seed)
    model = LinearGaussianModel(rng, batch_size=8)
    model.measurement_noise_var = np.full(model.n_channels, LINEAR_R_STD**2)
    observations = linear_observations(model, rng, n_reports=30)
    return model, observations


def _run(pf: PF, observations: list) -> tuple[np.ndarray, np.ndarray, list]:
    """Estimates ``(T, B, n)``, ESS ``(T, B)`` and the resampled flags per report."""
    xs, ess, resampled = [pf.reset(observations[0])], [pf.ess.copy()], [pf.resampled.copy()]
    for obs in observations[1:]:
        xs.append(pf.estimate(obs))
        ess.append(pf.ess.copy())
        resampled.append(pf.resampled.copy())
    return np.array(xs), np.array(ess), resampled


def _plain_systematic(w: np.ndarray, u: float) -> np.ndarray:
    """One row, the textbook loop: particle j is the first i with cumsum(w)_i > (u + j) / N."""
    n = len(w)
    cum = np.cumsum(w)
    out = np.empty(n, dtype=np.int64)
    i = 0
    for j in range(n):
        while i < n - 1 and cum[i] <= (u + j) / n:
            i += 1
        out[j] = i
    return out


def test_systematic_resample_equals_plain_loop():
    rng = np.random.default_rng(0)
    w = rng.gamma(0.3, size=(5, 50))
    w[2] = 0.0
    w[2, 17] = 1.0  # all weight on one particle
    w /= w.sum(axis=1, keepdims=True)
    u = rng.random(5)
    idx = systematic_resample(w, u)
    for b in range(5):
        np.testing.assert_array_equal(idx[b], _plain_systematic(w[b], u[b]))
        counts = np.bincount(idx[b], minlength=50)
        assert np.all(counts >= np.floor(50 * w[b] - 1e-9)) and np.all(counts <= np.ceil(50 * w[b] + 1e-9))
    np.testing.assert_array_equal(idx[2], np.full(50, 17))


def test_approaches_exact_kalman_filter_with_many_particles():
    model, observations = _linear_case()
    x_ref, p_ref = exact_kalman_filter(model, observations)
    sd = np.sqrt(np.einsum("tbii->tbi", p_ref))
    errors = {}
    for n_particles in (FEW_PARTICLES, MANY_PARTICLES):
        x, _, _ = _run(PF(model, n_particles=n_particles, seed=1), observations)
        errors[n_particles] = np.sqrt(np.mean(((x - x_ref) / sd) ** 2))
    assert errors[MANY_PARTICLES] < MANY_MEAN_ERR_SD
    assert errors[MANY_PARTICLES] < 0.5 * errors[FEW_PARTICLES]


def test_ess_and_resampling_bookkeeping():
    model, observations = _linear_case()
    n_particles = 500
    pf = PF(model, n_particles=n_particles, seed=3)
    _, ess, resampled = _run(pf, observations)
    delivered = np.array([np.asarray(o["mask"]).astype(bool).any(axis=1) for o in observations])
    ess_updates = ess[delivered]
    assert np.all(ess_updates >= 1.0 - ESS_ROUND_OFF) and np.all(ess_updates <= n_particles * (1 + ESS_ROUND_OFF))
    resampled = np.array(resampled)
    np.testing.assert_array_equal(resampled, ess < 0.5 * n_particles)
    d = pf.diagnostics
    assert d["resamples"] == resampled.sum() > 0
    assert d["ess_updates"] == delivered.sum()
    np.testing.assert_allclose(d["ess_mean"], ess_updates.mean())
    np.testing.assert_allclose(d["ess_min"], ess_updates.min())
    assert d["ess_collapses"] == np.sum(ess_updates < ESS_COLLAPSE)
    np.testing.assert_allclose(pf.weights.sum(axis=1), 1.0)
    np.testing.assert_array_equal(pf.weights[pf.resampled], 1.0 / n_particles)


def test_collapse_is_counted_when_the_likelihood_is_narrow():
    rng = np.random.default_rng(7)
    model = LinearGaussianModel(rng, batch_size=4)  # R std 0.005 - 0.02: far narrower than the cloud
    observations = linear_observations(model, rng, n_reports=20)
    pf = PF(model, n_particles=100, seed=0)
    _run(pf, observations)
    assert pf.diagnostics["ess_collapses"] > 0
    assert pf.diagnostics["ess_min"] < ESS_COLLAPSE
    # A resampled row reports the roughened cloud's covariance, positive definite even
    # when one particle carried the weight.
    assert pf.resampled.any()
    np.linalg.cholesky(pf.P[pf.resampled])


def test_roughening_keeps_particles_distinct():
    model, observations = _linear_case()
    plain = PF(model, n_particles=200, seed=2, roughening=0.0, resample_share=1.0)
    rough = PF(model, n_particles=200, seed=2, resample_share=1.0)
    _run(plain, observations[:3])
    _run(rough, observations[:3])
    distinct_plain = len(np.unique(plain.particles[0], axis=0))
    distinct_rough = len(np.unique(rough.particles[0], axis=0))
    assert distinct_plain < 200 and distinct_rough == 200


def test_same_seed_same_estimates_other_seed_other_estimates():
    model, observations = _linear_case()
    x_a, _, _ = _run(PF(model, n_particles=200, seed=5), observations)
    x_b, _, _ = _run(PF(model, n_particles=200, seed=5), observations)
    x_c, _, _ = _run(PF(model, n_particles=200, seed=6), observations)
    np.testing.assert_array_equal(x_a, x_b)
    assert np.abs(x_a - x_c).max() > 0


def test_tracks_paper_episode():
    model, observations, truth = env_episode("psdse_gym/WSCC9-Paper-v0", 11, SHORT_REPORTS)
    pf = PF(model, seed=0)
    x, _, _ = _run(pf, observations)
    err = (x - truth)[30:]  # after the prior's transient (0.5 s)
    n = model.n_machines
    assert np.sqrt(np.mean(err[:, :n] ** 2)) < TRACK_ANGLE_RAD
    assert np.sqrt(np.mean(err[:, n:] ** 2)) < TRACK_SPEED_RAD_S
    assert pf.diagnostics["divergences"] == 0 and pf.diagnostics["resamples"] > 0


def test_non_finite_particles_are_reinitialized_and_counted():
    model, observations = _linear_case()
    pf = PF(model, n_particles=200, seed=0)
    _run(pf, observations[:5])
    pf.particles[1] = np.nan  # every particle of episode 1
    pf.estimate(observations[5])
    assert pf.diagnostics["divergences"] == 1
    np.testing.assert_array_equal(pf.x[1], model.prior_mean[1])
    for obs in observations[6:]:
        pf.estimate(obs)
    assert np.all(np.isfinite(pf.x)) and pf.diagnostics["divergences"] == 1


def test_a_non_finite_particle_gets_zero_weight():
    model, observations = _linear_case()
    pf = PF(model, n_particles=200, seed=0, resample_share=0.0)
    _run(pf, observations[:5])
    pf.particles[2, 7] = np.nan
    pf.estimate(observations[5])
    assert pf.diagnostics["dead_particles"] == 1 and pf.diagnostics["divergences"] == 0
    assert pf.weights[2, 7] == 0.0
    assert np.all(np.isfinite(pf.particles)) and np.all(np.isfinite(pf.x))


@pytest.mark.parametrize(
    "options, match",
    [({"n_particles": 1}, "n_particles"), ({"resample_share": 1.5}, "resample_share"), ({"roughening": -0.1}, "roughening")],
)
def test_bad_options_are_rejected(options, match):
    with pytest.raises(EstimatorError, match=match):
        PF(LinearGaussianModel(np.random.default_rng(0)), **options)
