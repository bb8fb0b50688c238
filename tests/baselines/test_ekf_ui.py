"""The EKF with unknown inputs: Gillijns & De Moor's recursion on a linear model, unbiased and
consistent whatever the input; the augmented EKF where a report cannot identify the inputs; on
the detailed unknown-input model, consistent once the PMUs report frequency and ROCOF."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from baselines import EKF, EstimatorError
from baselines.ekf_ui import EKFUI
from psdse_harness.evaluate import evaluate
from tests.baselines.filter_helpers import LinearGaussianModel, run_estimator

N_STATES, N_INPUTS, N_CHANNELS = 4, 2, 6
#: Variance of the inputs' random walk in the model (only the first report and the augmented
#: fallback use it); the true inputs jump by far more.
WALK_VAR = 1e-4


class LinearInputModel:
    """``x_k = A x_{k-1} + G d_{k-1} + w``, ``z_k = C x_k + D d_{k-1} + v``, the inputs d as the last
    ``p`` states of the model (held: ``d_k = d_{k-1}`` in f), one stage."""

    def __init__(self, rng: np.random.Generator, batch_size: int, feedthrough: bool):
        n, p, m = N_STATES, N_INPUTS, N_CHANNELS
        self.n_states, self.n_channels, self.batch_size = n + p, m, batch_size
        self.input_index = np.arange(n, n + p)
        a = 0.97 * np.linalg.qr(rng.standard_normal((n, n)))[0]
        g = rng.standard_normal((n, p))
        self.a = np.block([[a, g], [np.zeros((p, n)), np.eye(p)]])
        c = rng.standard_normal((m, n))
        d = 0.5 * rng.standard_normal((m, p)) if feedthrough else np.zeros((m, p))
        self.c = np.hstack([c, d])
        q = np.diag(np.r_[rng.uniform(0.5, 2.0, n) * 1e-3, np.full(p, WALK_VAR)])
        self.process_noise_cov = np.tile(q, (batch_size, 1, 1))
        self.measurement_noise_var = rng.uniform(0.05, 0.1, m) ** 2
        self.prior_mean = np.zeros((batch_size, n + p))
        self.prior_cov = np.tile(np.diag(np.r_[np.full(n, 0.1), np.full(p, 1.0)]), (batch_size, 1, 1))

    def f(self, x: NDArray, stage: NDArray) -> NDArray:
        return x @ self.a.T

    def f_jacobian(self, x: NDArray, stage: NDArray) -> tuple[NDArray, NDArray]:
        return self.f(x, stage), np.broadcast_to(self.a, (len(x), *self.a.shape)).copy()

    def h(self, x: NDArray, stage: NDArray) -> NDArray:
        return x @ self.c.T

    def h_jacobian(self, x: NDArray, stage: NDArray) -> NDArray:
        return np.broadcast_to(self.c, (len(x), *self.c.shape)).copy()

    def residual_x(self, a: NDArray, b: NDArray) -> NDArray:
        return a - b

    def residual_z(self, a: NDArray, b: NDArray) -> NDArray:
        return a - b


def true_inputs(k: int) -> NDArray:
    """An input sequence no random walk of variance `WALK_VAR` follows: steps of 3 and a ramp."""
    return np.array([3.0 * np.sign(np.sin(k / 4.0) + 1e-9), 0.4 * k])


def simulate(model: LinearInputModel, rng: np.random.Generator, n_reports: int):
    """Observations and the truth ``(T, B, n + p)`` (the inputs' entries: the input of the interval before)."""
    b, n, p = model.batch_size, N_STATES, N_INPUTS
    x = model.prior_mean + rng.standard_normal((b, n + p)) @ np.linalg.cholesky(model.prior_cov[0]).T
    truth, obs = [], []
    for k in range(n_reports):
        if k:
            x[:, n:] = true_inputs(k)  # the input over (k-1, k]
            x = model.f(x, None)
            x[:, :n] += rng.standard_normal((b, n)) @ np.linalg.cholesky(model.process_noise_cov[0][:n, :n]).T
        z = model.h(x, None) + np.sqrt(model.measurement_noise_var) * rng.standard_normal((b, model.n_channels))
        truth.append(x.copy())
        obs.append({"z": z, "mask": np.ones_like(z, dtype=np.int8), "stage": np.zeros(b, dtype=np.int64),
                    "t_s": np.full((b, 1), k / 60.0)})
    return obs, np.array(truth)


def gillijns_de_moor(model: LinearInputModel, observations, row: int) -> tuple[NDArray, NDArray, NDArray]:
    """Gillijns & De Moor (2007), section 3, as printed (no feedthrough), one episode: the state
    estimates ``(T, n)``, their covariances and the input estimates ``(T - 1, p)``."""
    n = N_STATES
    a, g, c = model.a[:n, :n], model.a[:n, n:], model.c[:, :n]
    q, r = model.process_noise_cov[row][:n, :n], np.diag(model.measurement_noise_var)
    # Report 0 has no input before it: the augmented Kalman update with the model's prior.
    x_aug, p_aug, z0 = model.prior_mean[row], model.prior_cov[row], observations[0]["z"][row]
    k0 = p_aug @ model.c.T @ np.linalg.inv(model.c @ p_aug @ model.c.T + r)
    x_aug = x_aug + k0 @ (z0 - model.c @ x_aug)
    p_aug = (np.eye(n + N_INPUTS) - k0 @ model.c) @ p_aug
    x, P = x_aug[:n], p_aug[:n, :n]
    xs, ps, ds = [x], [P], []
    for o in observations[1:]:
        y = o["z"][row]
        x_pred, p_pred = a @ x, a @ P @ a.T + q                  # time update
        r_tilde = c @ p_pred @ c.T + r                            # input estimation
        f = c @ g
        p_d = np.linalg.inv(f.T @ np.linalg.inv(r_tilde) @ f)
        m = p_d @ f.T @ np.linalg.inv(r_tilde)
        d = m @ (y - c @ x_pred)
        x_star = x_pred + g @ d                                   # measurement update
        p_star = (np.eye(n) - g @ m @ c) @ p_pred @ (np.eye(n) - g @ m @ c).T + g @ m @ r @ m.T @ g.T
        k = p_pred @ c.T @ np.linalg.inv(r_tilde)
        x = x_star + k @ (y - c @ x_star)
        P = p_star - k @ (r_tilde - f @ p_d @ f.T) @ k.T
        xs.append(x)
        ps.append(P)
        ds.append(d)
    return np.array(xs), np.array(ps), np.array(ds)


def test_it_is_gillijns_and_de_moors_recursion_on_a_linear_model():
    rng = np.random.default_rng(0)
    model = LinearInputModel(rng, batch_size=3, feedthrough=False)
    obs, _ = simulate(model, rng, 30)
    actions, covs = run_estimator(EKFUI(model), obs)
    for row in range(model.batch_size):
        xs, ps, ds = gillijns_de_moor(model, obs, row)
        np.testing.assert_allclose(actions[:, row, :N_STATES], xs, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(covs[:, row, :N_STATES, :N_STATES], ps, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(actions[1:, row, N_STATES:], ds, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("feedthrough", [False, True])
def test_unbiased_and_consistent_whatever_the_input(feedthrough):
    """Over 400 episodes the errors average to zero within their standard error while the inputs
    step and ramp (the augmented EKF, whose walk cannot follow them, is off by many), the mean
    NEES of the whole estimate (states and inputs) is its dimension, and the errors' sample
    covariance is P entry by entry, the states' cross-covariance with the inputs included."""
    rng = np.random.default_rng(1)
    model = LinearInputModel(rng, batch_size=400, feedthrough=feedthrough)
    obs, truth = simulate(model, rng, 40)
    actions, covs = run_estimator(EKFUI(model), obs)
    err = actions - truth
    standard_error = np.sqrt(np.diagonal(covs, axis1=-2, axis2=-1).mean(axis=1) / model.batch_size)
    assert np.abs(err.mean(axis=1) / standard_error).max() < 4.5
    nees = np.einsum("tbi,tbij,tbj->tb", err, np.linalg.inv(covs), err)
    assert abs(nees.mean() / model.n_states - 1.0) < 0.03
    assert np.abs(covariance_z_scores(err[1:], covs[1:])).max() < 4.0

    ekf_err = run_estimator(EKF(model), obs)[0] - truth
    assert np.abs(ekf_err.mean(axis=1)[:, :N_STATES] / standard_error[:, :N_STATES]).max() > 20.0


def covariance_z_scores(err: NDArray, covs: NDArray) -> NDArray:
    """``(N, N)``: per report, the errors' sample covariance over the episodes minus P, in standard
    errors of a sample covariance (``sqrt((P_ii P_jj + P_ij^2) / B)``), averaged over the reports
    (reports are correlated, so each average is at most a unit normal's spread)."""
    n_episodes = err.shape[1]
    sample = np.einsum("tbi,tbj->tij", err, err) / n_episodes
    P = covs.mean(axis=1)
    var = np.diagonal(P, axis1=1, axis2=2)
    standard_error = np.sqrt((var[:, :, None] * var[:, None, :] + P**2) / n_episodes)
    return ((sample - P) / standard_error).mean(axis=0)


def test_a_report_that_cannot_identify_the_inputs_gets_the_augmented_update():
    """With one channel for two inputs no report identifies them: every update is the EKF's."""
    rng = np.random.default_rng(2)
    model = LinearInputModel(rng, batch_size=2, feedthrough=False)
    obs, _ = simulate(model, rng, 12)
    for o in obs:
        o["mask"] = np.zeros_like(o["mask"])
        o["mask"][:, 0] = 1
        o["z"] = np.where(o["mask"], o["z"], 0.0)
    ui, ekf = EKFUI(model), EKF(model)
    a_ui, c_ui = run_estimator(ui, obs)
    a_ekf, c_ekf = run_estimator(ekf, obs)
    np.testing.assert_allclose(a_ui, a_ekf, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(c_ui, c_ekf, rtol=1e-9, atol=1e-14)
    assert ui.diagnostics["input_fallbacks"] == 2 * 11


def test_a_model_without_inputs_is_refused():
    model = LinearGaussianModel(np.random.default_rng(3))
    with pytest.raises(EstimatorError, match="estimator_model='unknown-input'"):
        EKFUI(model)


def test_consistent_on_the_detailed_unknown_input_model_with_frequency_channels():
    """On Kundur-Clean with the PMUs' frequency and ROCOF (ROCOF pins P_m down in one report) the
    EKF-UI's mean NEES is the scored dimension's and its angles are the EKF's (which carries the
    inputs as random-walk states); 28 scored states (P_m is not the plant's state)."""
    kwargs = {"estimator_model": "unknown-input", "frequency": True, "episode_length_s": 2.0}
    result = evaluate("psdse_gym/Kundur-Clean-v1", ["ekf", "ekf-ui"], episodes=8, seed=10, **kwargs).estimators
    ui, ekf = result["ekf-ui"], result["ekf"]
    assert ui.nees_dof == 28 and 0.85 * ui.nees_dof <= ui.nees_mean <= 1.15 * ui.nees_dof
    assert ui.divergence_rate == 0.0 and ui.rmse_delta_deg < 1.2 * ekf.rmse_delta_deg


def run_with_row_1_broken(n_reports: int, break_row_1) -> tuple[EKFUI, NDArray, LinearInputModel]:
    """A 3-episode run with ``break_row_1(model, filter)`` applied: ``(filter, actions, model)``,
    after checking that rows 0 and 2 are those of the same run unbroken."""
    rng = np.random.default_rng(4)
    model = LinearInputModel(rng, batch_size=3, feedthrough=False)
    obs, _ = simulate(model, rng, n_reports)
    clean, _ = run_estimator(EKFUI(model), obs)
    filt = EKFUI(model)
    break_row_1(model, filt)
    actions, _ = run_estimator(filt, obs)
    np.testing.assert_allclose(actions[:, [0, 2]], clean[:, [0, 2]], rtol=1e-12, atol=1e-14)  # the others go on
    return filt, actions, model


def test_a_diverged_row_restarts_from_the_prior_and_the_others_go_on():
    """A row whose prediction is not finite (here: an overflowing f) is re-initialized and counted;
    the other rows' estimates are those of a run without it."""
    def overflow(model, filt):
        f = model.f
        model.f_jacobian = lambda x, stage: (
            np.where(np.arange(len(x))[:, None] == 1, np.inf, f(x, stage)),
            np.broadcast_to(model.a, (len(x), *model.a.shape)).copy(),
        )

    filt, actions, model = run_with_row_1_broken(8, overflow)
    assert filt.diagnostics["divergences"] == 7
    np.testing.assert_array_equal(actions[1:, 1], np.broadcast_to(model.prior_mean[1], (7, model.n_states)))


def test_a_row_whose_factorization_fails_restarts_and_the_others_go_on():
    """A far-diverged row can break a factorization with finite numbers; only that row restarts."""
    def fail_factorization(model, filt):  # as if row 1's input information had no Cholesky factor
        original = filt._input_update

        def failing(report, H, y, rows):
            if rows[1]:
                raise np.linalg.LinAlgError("Matrix is not positive definite")
            return original(report, H, y, rows)

        filt._input_update = failing

    filt, actions, model = run_with_row_1_broken(6, fail_factorization)
    # Reports 1, 3, 5 fail; a restarted row's next report is a first report (no input update).
    assert filt.diagnostics["divergences"] == 3
    np.testing.assert_array_equal(actions[[1, 3, 5], 1], np.broadcast_to(model.prior_mean[1], (3, model.n_states)))
