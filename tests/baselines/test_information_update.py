"""Information-form measurement updates: the linear-algebra kernels against the textbook
formulas, and the EKF / UKF with ``update="information"`` against ``"standard"`` on real
39-bus episodes (with and without dropped channels), batched."""

from __future__ import annotations

import numpy as np
import pytest
from filter_helpers import LinearGaussianModel, env_episode, exact_kalman_filter, linear_observations, run_estimator

from baselines import EKF, UKF
from baselines.base import EstimatorError
from baselines.linalg import information_update, mT, woodbury_sample_update

#: Kernels vs the textbook formulas with explicit inverses (well-conditioned random data).
KERNEL_RTOL = 1e-10
#: Information vs standard filter over an episode, relative to the largest entry (1e-9: round-off of two exact forms).
FORM_RTOL = 1e-9
#: Linear model: information-form filters vs the exact Kalman filter.
LINEAR_TOL = 1e-10
#: 39-bus episodes: seed, reports (through the fault and its clearing), batch.
EPISODE_SEED, EPISODE_REPORTS, EPISODE_BATCH = 11, 90, 3
EPISODE_IDS = ("psdse_gym/NewEngland39-v1", "psdse_gym/NewEngland39-Dropout-v1")


def _spd(rng: np.random.Generator, batch: int, n: int) -> np.ndarray:
    a = rng.standard_normal((batch, n, n))
    return a @ mT(a) / n + 0.1 * np.eye(n)


@pytest.mark.parametrize("batched_r", [False, True])
def test_information_update_is_the_textbook_information_form(batched_r):
    rng = np.random.default_rng(0)
    b, n_state, k, m = 4, 8, 4, 11
    P = _spd(rng, b, n_state)
    H = np.zeros((b, m, n_state))
    H[..., :k] = rng.standard_normal((b, m, k))
    H[1, 3] = 0.0  # a channel that did not arrive: zero row, zero residual
    y = rng.standard_normal((b, m))
    y[1, 3] = 0.0
    r = rng.uniform(0.1, 0.5, (b, m) if batched_r else m)
    r_inv = 1.0 / np.broadcast_to(r, (b, m))

    dx, P_post, gain = information_update(np.linalg.cholesky(P), H[..., :k], y, r)

    info = np.linalg.inv(P) + mT(H) @ (H * r_inv[..., None])  # P^-1 + H^T R^-1 H
    p_ref = np.linalg.inv(info)
    k_ref = p_ref @ mT(H) * r_inv[:, None, :]  # P^+ H^T R^-1
    np.testing.assert_allclose(P_post, p_ref, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * np.abs(p_ref).max())
    np.testing.assert_allclose(gain.matrix(), k_ref, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * np.abs(k_ref).max())
    np.testing.assert_allclose(dx, (k_ref @ y[..., None])[..., 0], rtol=KERNEL_RTOL, atol=KERNEL_RTOL)
    np.testing.assert_array_equal(gain.matrix()[1][:, 3], 0.0)
    np.testing.assert_array_equal(P_post, mT(P_post))
    assert np.linalg.eigvalsh(P_post).min() > 0


def test_a_batch_of_one_takes_the_same_update():
    # A batch of one goes through LAPACK's triangular solve, a batch through LU: same numbers.
    rng = np.random.default_rng(2)
    b, n_state, k, m = 3, 8, 4, 11
    chol = np.linalg.cholesky(_spd(rng, b, n_state))
    h_lead, y, r = rng.standard_normal((b, m, k)), rng.standard_normal((b, m)), rng.uniform(0.1, 0.5, m)
    batched = information_update(chol, h_lead, y, r)
    for row in range(b):
        single = information_update(chol[row : row + 1], h_lead[row : row + 1], y[row : row + 1], r)
        np.testing.assert_allclose(single[0], batched[0][row : row + 1], rtol=KERNEL_RTOL, atol=KERNEL_RTOL)
        np.testing.assert_allclose(single[1], batched[1][row : row + 1], rtol=KERNEL_RTOL, atol=KERNEL_RTOL)


def test_woodbury_sample_update_is_the_unscented_update():
    rng = np.random.default_rng(1)
    b, n_state, m = 3, 6, 9
    P = _spd(rng, b, n_state)
    chol = np.linalg.cholesky(P)
    # Symmetric sigma-point deviations with unit-sum weights reproduce P exactly.
    d_x = np.concatenate([np.zeros((b, 1, n_state)), np.sqrt(n_state) * mT(chol), -np.sqrt(n_state) * mT(chol)], axis=1)
    w = np.r_[2.0, np.full(2 * n_state, 0.5 / n_state)]
    d_z = rng.standard_normal((b, 2 * n_state + 1, m))
    d_z[0, :, 2] = 0.0  # a missing channel
    r = rng.uniform(0.1, 0.5, m)
    y = rng.standard_normal((b, m))
    y[0, 2] = 0.0

    dx, P_post, gain = woodbury_sample_update(d_x, d_z, w, r, y)

    S = mT(d_z * w[:, None]) @ d_z + np.diag(r)
    p_xz = mT(d_x * w[:, None]) @ d_z
    k_ref = p_xz @ np.linalg.inv(S)
    p_ref = P - k_ref @ S @ mT(k_ref)
    np.testing.assert_allclose(gain.matrix(), k_ref, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * np.abs(k_ref).max())
    np.testing.assert_allclose(P_post, p_ref, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * np.abs(p_ref).max())
    np.testing.assert_allclose(dx, (k_ref @ y[..., None])[..., 0], rtol=KERNEL_RTOL, atol=KERNEL_RTOL)
    np.testing.assert_array_equal(gain.matrix()[0][:, 2], 0.0)
    assert np.linalg.eigvalsh(P_post).min() > 0


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_information_form_is_the_exact_kalman_filter_on_linear_model(cls):
    rng = np.random.default_rng(7)
    model = LinearGaussianModel(rng)
    observations = linear_observations(model, rng, n_reports=30)
    x_ref, p_ref = exact_kalman_filter(model, observations)
    x, p = run_estimator(cls(model, update="information"), observations)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=LINEAR_TOL)
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=LINEAR_TOL)


def _run_both(cls, env_id, **options):
    model, observations, _ = env_episode(env_id, EPISODE_SEED, EPISODE_REPORTS, num_envs=EPISODE_BATCH)
    standard, information = cls(model, update="standard", **options), cls(model, update="information", **options)
    out = []
    for est in (standard, information):
        est.reset(observations[0])
        xs, ps, ks = [est.x.copy()], [est.P.copy()], []
        for k, obs in enumerate(observations[1:]):
            est.estimate(obs)
            xs.append(est.x.copy())
            ps.append(est.P.copy())
            if k % 15 == 0:
                ks.append(est.K.copy())
        out.append((np.array(xs), np.array(ps), np.array(ks)))
    return observations, out


@pytest.mark.parametrize("env_id", EPISODE_IDS)
@pytest.mark.parametrize("cls", [EKF, UKF])
def test_information_form_equals_standard_on_39_bus_episodes(cls, env_id):
    observations, ((x_s, p_s, k_s), (x_i, p_i, k_i)) = _run_both(cls, env_id)
    if "Dropout" in env_id:
        assert not all(o["mask"].all() for o in observations)  # the masks are exercised
    np.testing.assert_allclose(x_i, x_s, rtol=0, atol=FORM_RTOL * np.abs(x_s).max())
    p_scale = np.abs(p_s).max(axis=(-2, -1), keepdims=True)
    np.testing.assert_allclose(p_i / p_scale, p_s / p_scale, rtol=0, atol=FORM_RTOL)
    np.testing.assert_allclose(k_i, k_s, rtol=0, atol=FORM_RTOL * np.abs(k_s).max())
    np.testing.assert_array_equal(p_i, mT(p_i))  # exactly symmetric
    assert np.linalg.eigvalsh(p_i).min() > 0  # and positive definite at every report


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_information_form_keeps_the_prediction_on_an_all_dropped_report(cls):
    model, observations, _ = env_episode(EPISODE_IDS[0], EPISODE_SEED, 30, num_envs=EPISODE_BATCH)
    est = cls(model, update="information")
    run_estimator(est, observations[:20])
    mask = np.array(observations[20]["mask"], copy=True)
    mask[1] = 0
    est.estimate(dict(observations[20], mask=mask))
    np.testing.assert_array_equal(est.x[1], est.x_prior[1])
    np.testing.assert_array_equal(est.P[1], est.P_prior[1])
    np.testing.assert_array_equal(est.K[1], 0.0)


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_auto_takes_the_information_form_on_pmu_layouts(cls):
    model, observations, _ = env_episode(EPISODE_IDS[0], EPISODE_SEED, 10, num_envs=EPISODE_BATCH)
    auto, information = cls(model, update="auto"), cls(model, update="information")
    np.testing.assert_array_equal(run_estimator(auto, observations)[0], run_estimator(information, observations)[0])


class _ReweightingUKF(UKF):
    """A UKF that (like `RobustUKF`) computes its gain in `_update_gain`."""

    def _update_gain(self, d_x, d_z, p_xz, y):
        return super()._update_gain(d_x, d_z, p_xz, y)


def test_ukf_refuses_the_information_form_where_it_does_not_hold():
    model, observations, _ = env_episode(EPISODE_IDS[0], EPISODE_SEED, 10, num_envs=EPISODE_BATCH)
    with pytest.raises(EstimatorError, match="negative covariance weight"):
        UKF(model, update="information", kappa=3.0 - model.n_states)
    with pytest.raises(EstimatorError, match="reweighted R"):
        _ReweightingUKF(model, update="information")
    auto, standard = _ReweightingUKF(model, update="auto"), UKF(model, update="standard")
    np.testing.assert_array_equal(run_estimator(auto, observations)[0], run_estimator(standard, observations)[0])


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_unknown_update_is_rejected(cls):
    model, _, _ = env_episode(EPISODE_IDS[0], EPISODE_SEED, 2)
    with pytest.raises(EstimatorError, match="update must be one of"):
        cls(model, update="sequential")


#: The EKF's time update from the posterior's square root vs F P F^T + Q, relative to P^-'s largest entry.
ROOT_PREDICT_RTOL = 1e-12


@pytest.mark.parametrize("jacobian", ["exact", "averaged"])
def test_the_ekfs_time_update_from_the_posterior_root_is_f_p_ft_plus_q(jacobian):
    # After an information-form update the EKF predicts from P^+ = W W^T: the prior must be
    # F P^+ F^T + Q (to round-off), exactly symmetric, also for a row that received nothing
    # (its root is P^-'s Cholesky factor) and after P is replaced from outside (then P is used).
    model, observations, _ = env_episode(EPISODE_IDS[0], EPISODE_SEED, 40, num_envs=EPISODE_BATCH)
    est = EKF(model, update="information", jacobian=jacobian)
    run_estimator(est, observations[:20])
    mask = np.array(observations[20]["mask"], copy=True)
    mask[1] = 0
    reports = [dict(observations[20], mask=mask), observations[21], observations[22]]
    for k, report in enumerate(reports):
        if k == 2:  # a P set from outside: the root no longer holds
            est.P = est.P + 1e-6 * np.eye(model.n_states)
        p_post = est.P.copy()
        est.estimate(report)
        F = est.F
        expected = F @ p_post @ mT(F) + est.Q
        scale = np.abs(expected).max(axis=(-2, -1), keepdims=True)
        np.testing.assert_allclose(est.P_prior / scale, expected / scale, rtol=0, atol=ROOT_PREDICT_RTOL)
        np.testing.assert_array_equal(est.P_prior, mT(est.P_prior))


def test_the_information_form_ekfs_p_is_replaced_not_edited():
    # Its P is read-only after an update (the next time update uses its square root), so an edit
    # in place fails loudly instead of being ignored; a reset and a new array both work.
    model, observations, _ = env_episode(EPISODE_IDS[0], EPISODE_SEED, 12, num_envs=EPISODE_BATCH)
    est = EKF(model, update="information")
    run_estimator(est, observations[:6])
    with pytest.raises(ValueError, match="read-only"):
        est.P *= 2.0
    est.P = est.P * 2.0
    est.estimate(observations[6])
    est.reset(observations[0])  # re-initializes every row in place
    run_estimator(est, observations[:3])
    assert np.all(np.isfinite(est.P))
