"""The IMM over the candidate networks: the EKF when every candidate is the same network; on a
linear model that switches unseen, it finds the network and tracks as the Kalman filter told
the switch does; on the UnknownSwitching tasks it beats the EKF that keeps the pre-disturbance
network."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from baselines import EKF, EstimatorError
from baselines.imm import IMM
from psdse_harness.evaluate import evaluate
from tests.baselines.filter_helpers import (
    LinearGaussianModel, exact_kalman_filter, linear_observations, run_estimator,
)


def with_candidates(model: LinearGaussianModel) -> LinearGaussianModel:
    """``model`` offering its own stages as the candidate networks (slot 0 first)."""
    candidates = copy.copy(model)
    candidates.n_stages = len(model.a)
    model.candidates = candidates
    return model


def untelemetered(observations: list[dict]) -> list[dict]:
    """The reports with the stage hidden (always 0), as on an UnknownSwitching task."""
    return [{**o, "stage": np.zeros_like(o["stage"])} for o in observations]


def test_with_one_network_in_every_slot_it_is_the_ekf():
    rng = np.random.default_rng(0)
    model = LinearGaussianModel(rng, n_stages=3)
    model.a[:] = model.a[0]
    model.c[:] = model.c[0]
    obs = linear_observations(with_candidates(model), rng, 30)
    imm_x, imm_p = run_estimator(IMM(model), obs)
    ekf_x, ekf_p = run_estimator(EKF(model), obs)
    np.testing.assert_allclose(imm_x, ekf_x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(imm_p, ekf_p, rtol=1e-8, atol=1e-14)


def test_a_bank_of_information_form_ekfs_mixes_as_the_standard_one():
    # The mixing writes into the bank's P, which an information-form EKF holds read-only beside its
    # square root: the IMM replaces it, so both banks give the same filter (to round-off).
    rng = np.random.default_rng(1)
    model = with_candidates(LinearGaussianModel(rng, n_stages=2, batch_size=4))
    hidden = untelemetered(linear_observations(model, rng, 30, drop_prob=0.1))
    standard_x, standard_p = run_estimator(IMM(model), hidden)
    information_x, information_p = run_estimator(IMM(model, update="information"), hidden)
    np.testing.assert_allclose(information_x, standard_x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(information_p, standard_p, rtol=1e-8, atol=1e-14)


def test_it_finds_the_network_a_switch_it_was_not_told_of_leads_to():
    """The truth switches to stage 1 at report 10; the reports say stage 0 throughout. The IMM ends
    sure of stage 1 and within 30 % of the Kalman filter that was told the switch; the EKF that
    keeps stage 0 is several times worse."""
    rng = np.random.default_rng(1)
    model = with_candidates(LinearGaussianModel(rng, n_stages=2, batch_size=40))
    obs = linear_observations(model, rng, 60, drop_prob=0.1)
    truth_x, _ = exact_kalman_filter(model, obs)  # told the stages
    hidden = untelemetered(obs)
    imm = IMM(model)
    imm_x, _ = run_estimator(imm, hidden)
    ekf_x, _ = run_estimator(EKF(model), hidden)
    reference, _ = run_estimator(EKF(model), obs)  # the model's own EKF, told the stages

    def rmse(x):
        return float(np.sqrt(np.mean((x[20:] - reference[20:]) ** 2)))

    assert np.all(imm.mode_probability[:, 1] > 0.9)
    np.testing.assert_allclose(reference, truth_x, rtol=1e-8, atol=1e-10)  # the EKF is the KF here
    assert rmse(imm_x) < 0.3 * rmse(ekf_x)


def test_a_model_without_candidates_is_refused():
    with pytest.raises(EstimatorError, match="UnknownSwitching"):
        IMM(LinearGaussianModel(np.random.default_rng(2)))


def test_on_the_classical_unknown_switching_task_it_beats_the_ekf():
    result = evaluate("psdse_gym/WSCC9-UnknownSwitching-v1", ["ekf", "imm"], episodes=8, seed=10_000,
                      episode_length_s=2.0).estimators
    assert result["imm"].rmse_delta_deg < 0.2 * result["ekf"].rmse_delta_deg
    assert result["imm"].divergence_rate == 0.0


@pytest.mark.slow
def test_on_the_detailed_unknown_switching_task_it_beats_the_ekf():
    result = evaluate("psdse_gym/Kundur-UnknownSwitching-v1", ["ekf", "imm"], episodes=2, seed=10_000,
                      episode_length_s=2.0).estimators
    assert result["imm"].rmse_delta_deg < 0.5 * result["ekf"].rmse_delta_deg


def test_the_interaction_is_blom_and_bar_shaloms_mixing():
    """Each mode starts from sum_i mu_{i|j} x_i, covariance sum_i mu_{i|j} (P_i + d d^T), written
    out one episode and one mode at a time."""
    rng = np.random.default_rng(3)
    model = with_candidates(LinearGaussianModel(rng, n_stages=3, batch_size=2))
    imm = IMM(model, switch_probability=0.2)
    b, k, n = 2, 3, model.n_states
    x, P = rng.standard_normal((b * k, n)), np.stack([np.eye(n) + 0.1 * np.diag(rng.random(n)) for _ in range(b * k)])
    mu = rng.dirichlet(np.ones(k), size=b)
    imm.bank.x, imm.bank.P, imm.mode_probability = x.copy(), P.copy(), mu.copy()
    imm._mix(np.ones(b, dtype=bool))
    for e in range(b):
        for j in range(k):
            c = sum(imm.transition[i, j] * mu[e, i] for i in range(k))
            w = [imm.transition[i, j] * mu[e, i] / c for i in range(k)]
            x0 = sum(w[i] * x[e * k + i] for i in range(k))
            p0 = sum(w[i] * (P[e * k + i] + np.outer(x[e * k + i] - x0, x[e * k + i] - x0)) for i in range(k))
            np.testing.assert_allclose(imm.bank.x[e * k + j], x0, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(imm.bank.P[e * k + j], p0, rtol=1e-12, atol=1e-14)
            assert imm.mode_probability[e, j] == pytest.approx(c, rel=1e-12)
