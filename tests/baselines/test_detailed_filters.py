"""The baselines on the detailed models, through the model interface unchanged.

The sigma-point filters are consistent on the exact model's Clean task of Kundur and of the
39-bus system (mean NEES near the state dimension), and the UKF on NPCC's with a prior narrow
enough for its sigma points (not at the default prior); every filter runs on every estimator-model
choice; the EKF's estimate is the UKF's equal while its covariance is not: before any fault, its
variance of the fast flux combinations falls to Q's floor while their error does not (the last
test).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from psdse_gym.cases.library import andes_case_files
from psdse_gym.detailed_model import DETAILED_PROCESS_NOISE_FLOOR, ESTIMATOR_MODELS
from psdse_gym.envs.report_engine import action_error
from psdse_gym.envs.view import EstimatorView
from psdse_harness.estimators import estimator_factory
from psdse_harness.evaluate import evaluate

KUNDUR = "psdse_gym/Kundur-Clean-v1"
NEW_ENGLAND = "psdse_gym/NewEngland39Detailed-Clean-v1"
NPCC = "psdse_gym/NPCC-Clean-v1"
SEED = 10
EPISODES = 8
SHORT = {"episode_length_s": 2.0}
#: Mean NEES of a consistent filter, as a share of the state dimension, over 8 episodes: the
#: chi-square band of 8 x 52 dof is [0.87, 1.14]; the UKF measures about 0.9 on Kundur (its sigma
#: points overstate the spread of |V| and the angles a little) and 1.0 on the 39-bus system, so
#: the bounds leave that margin.
NEES_SHARE_BOUNDS = (0.7, 1.3)


@pytest.mark.parametrize(("env_id", "estimator", "n_states"), [
    (KUNDUR, "ukf", 52),
    pytest.param(KUNDUR, "ckf", 52, marks=pytest.mark.slow),
    pytest.param(NEW_ENGLAND, "ukf", 123, marks=pytest.mark.slow),
])
def test_sigma_point_filters_are_consistent_on_the_exact_model(env_id, estimator, n_states):
    r = evaluate(env_id, [estimator], episodes=EPISODES, seed=SEED, **SHORT).estimators[estimator]
    lo, hi = NEES_SHARE_BOUNDS
    assert r.nees_dof == n_states and lo * r.nees_dof <= r.nees_mean <= hi * r.nees_dof
    assert r.divergence_rate == 0.0 and r.rmse_delta_deg < 0.3


#: A prior a tenth of the detailed envs' default in the angles and speeds and a fifth in the
#: other states: NPCC's UKF sigma points then lie about as far out as Kundur's at the default.
NPCC_NARROW_PRIOR = {"prior_std": (0.005, 0.005), "state_prior_std_pu": 0.002}
#: NPCC's UKF at the default prior: mean NEES above this share of the dimension (it measures
#: about 14 over these episodes; a consistent filter's is 1).
NPCC_DEFAULT_PRIOR_NEES_SHARE_ABOVE = 5.0


@pytest.mark.slow
@pytest.mark.skipif(andes_case_files("npcc") is None, reason="NPCC's data come from ANDES, not installed")
def test_the_ukf_on_npcc_is_consistent_where_its_sigma_points_stay_near():
    """On 382 states the UKF's points lie sqrt(382) = 19.5 prior standard deviations out (the
    least any points with non-negative weights can, `baselines.sigma_points.MerweSigmaPoints`):
    at the default prior (0.05 rad, 0.01 pu) about 1 rad and 0.2 pu, and the filter is
    overconfident from the first reports on; with a narrower prior it is consistent, so f, h,
    Q and R of the 48-machine model are right and the spread is what fails."""
    kwargs = {"episodes": 2, "seed": SEED, "episode_length_s": 1.0}
    narrow = evaluate(NPCC, ["ukf"], **kwargs, **NPCC_NARROW_PRIOR).estimators["ukf"]
    lo, hi = NEES_SHARE_BOUNDS
    assert narrow.nees_dof == 382 and lo * narrow.nees_dof <= narrow.nees_mean <= hi * narrow.nees_dof
    assert narrow.divergence_rate == 0.0
    default = evaluate(NPCC, ["ukf"], **kwargs).estimators["ukf"]
    assert default.nees_mean > NPCC_DEFAULT_PRIOR_NEES_SHARE_ABOVE * default.nees_dof


@pytest.mark.slow
@pytest.mark.parametrize("choice", ESTIMATOR_MODELS)
def test_every_filter_runs_on_every_estimator_model(choice):
    names = ["ekf", "ukf", "ckf", "enkf", "robust-ukf", "pf"]
    result = evaluate(KUNDUR, names, episodes=2, seed=SEED, estimator_model=choice, episode_length_s=1.0)
    for name in names:
        r = result.estimators[name]
        assert np.isfinite(r.rmse_omega_rad_s) and np.isfinite(r.nees_mean), name
        if choice == "classical":  # its angle is E''s, not the rotor's: not scored
            assert np.isnan(r.rmse_delta_deg) and r.nees_dof == 4, name
        else:
            assert r.rmse_delta_deg < 3.0, name


@pytest.mark.slow
def test_the_ekfs_estimate_is_the_ukfs_equal():
    result = evaluate(KUNDUR, ["ekf", "ukf"], episodes=4, seed=SEED, **SHORT)
    ekf, ukf = result.estimators["ekf"], result.estimators["ukf"]
    assert abs(ekf.rmse_delta_deg / ukf.rmse_delta_deg - 1.0) < 0.2
    assert abs(ekf.rmse_omega_rad_s / ukf.rmse_omega_rad_s - 1.0) < 0.2


@pytest.mark.slow
def test_frequency_channels_sharpen_the_speed_estimate():
    """A PMU's frequency is the bus angle's rate: with it the filters pin the speeds down far
    better (they measure about a third of the Δω error without it on Kundur-Clean)."""
    kwargs = {"episodes": 4, "seed": SEED, **SHORT}
    without = evaluate(KUNDUR, ["ekf", "ukf"], **kwargs).estimators
    with_frequency = evaluate(KUNDUR, ["ekf", "ukf"], frequency=True, **kwargs).estimators
    for name in ("ekf", "ukf"):
        assert with_frequency[name].rmse_omega_rad_s < 0.6 * without[name].rmse_omega_rad_s, name
        assert with_frequency[name].rmse_delta_deg < without[name].rmse_delta_deg, name
        assert with_frequency[name].divergence_rate == 0.0


#: GENROU's flux states: E'_q, E'_d and the damper fluxes, whose differences decay with the
#: subtransient time constants (tens of ms, about a report).
FLUX_STATES = ("e_q1_pu", "e_d1_pu", "psi_kd_pu", "psi_kq_pu")


def _errors_and_covariances(name: str, n_reports: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """Errors ``(T, E, N)`` and covariances ``(T, E, N, N)`` of ``name`` on Kundur-Clean, the phases ``(E, T)``."""
    envs = gym.make_vec(KUNDUR, num_envs=2, vectorization_mode="vector_entry_point", episode_length_s=0.6)
    obs, info = envs.reset(seed=SEED)
    estimator = estimator_factory(name)(EstimatorView(envs))
    engine = envs.unwrapped.engine
    errors, covariances = [], []
    for k in range(envs.unwrapped.n_reports):
        action = estimator.reset(obs, info) if k == 0 else estimator.estimate(obs)
        errors.append(action_error(np.asarray(action), engine.x_true[:, k], engine.angle_index))
        covariances.append(np.array(estimator.covariance))
        obs, _, _, _, step_info = envs.step(action)
    names = list(envs.unwrapped.model.state_names)
    return np.array(errors)[:n_reports], np.array(covariances)[:n_reports], step_info["phases"], names


@pytest.mark.slow
def test_the_ekfs_covariance_collapses_below_the_fast_flux_error_before_any_fault():
    """Why the EKF is out of the NEES band where the UKF is in it, with the same estimates.

    Its linearized transition contracts the fast flux combinations (E'_q against psi_kd, E'_d
    against psi_kq) within a report, so its variance there falls to Q's floor; their actual
    error, the same in both filters' estimates, is held up by the second-order terms of the
    flux dynamics, which the UKF's sigma points carry and the EKF's Jacobian cannot.
    """
    n = 25
    e_ekf, p_ekf, phases, names = _errors_and_covariances("ekf", n)
    e_ukf, p_ukf, _, _ = _errors_and_covariances("ukf", n)
    assert np.all(np.asarray(phases)[:, :n] == 0)  # pre-fault throughout
    nees_ekf = np.einsum("tei,tei->te", e_ekf, np.linalg.solve(p_ekf, e_ekf[..., None])[..., 0])
    nees_ukf = np.einsum("tei,tei->te", e_ukf, np.linalg.solve(p_ukf, e_ukf[..., None])[..., 0])
    dof = len(names)
    t, row = np.unravel_index(np.argmax(nees_ekf), nees_ekf.shape)
    assert nees_ekf[t, row] > 5 * dof and nees_ukf[t, row] < 1.5 * dof
    assert np.median(nees_ukf[10:]) < 1.3 * dof < 2 * dof < np.median(nees_ekf[10:])

    w, v = np.linalg.eigh(p_ekf[t, row])
    share = (v.T @ e_ekf[t, row]) ** 2 / w  # the NEES by the EKF's principal directions
    j = np.argmax(share)
    worst, ekf_var = v[:, j], w[j]
    assert ekf_var < 10 * DETAILED_PROCESS_NOISE_FLOOR  # at the floor
    flux = np.array([name.split(".")[-1] in FLUX_STATES for name in names])
    assert np.sum(worst[flux] ** 2) > 0.8  # a flux direction
    err_ekf, err_ukf = worst @ e_ekf[t, row], worst @ e_ukf[t, row]
    assert 0.5 < err_ukf / err_ekf < 2.0  # the same error in both estimates
    assert err_ekf**2 > 100 * ekf_var
    assert worst @ p_ukf[t, row] @ worst > 100 * ekf_var  # the UKF's variance covers it
