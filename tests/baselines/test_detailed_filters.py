"""The baselines on the detailed models, through the model interface unchanged.

The sigma-point filters are consistent on the exact model's Clean task (mean NEES near the
state dimension); every filter runs on every estimator-model choice; the EKF's estimate is the
UKF's equal while its covariance is not (see the README: it is overconfident through faults on
the detailed models, whose exciters and saturation are far from linear over a fault report).
"""

from __future__ import annotations

import numpy as np
import pytest

from psdse_gym.detailed_model import ESTIMATOR_MODELS
from psdse_harness.evaluate import evaluate

KUNDUR = "psdse_gym/Kundur-Clean-v1"
SEED = 10
EPISODES = 8
SHORT = {"episode_length_s": 2.0}
#: Mean NEES of a consistent filter, as a share of the state dimension, over 8 episodes: the
#: chi-square band of 8 x 52 dof is [0.87, 1.14]; the UKF measures about 0.9 (its sigma points
#: overstate the spread of |V| and the angles a little), so the bounds leave that margin.
NEES_SHARE_BOUNDS = (0.7, 1.3)


@pytest.mark.parametrize("estimator", ["ukf", pytest.param("ckf", marks=pytest.mark.slow)])
def test_sigma_point_filters_are_consistent_on_the_exact_model(estimator):
    r = evaluate(KUNDUR, [estimator], episodes=EPISODES, seed=SEED, **SHORT).estimators[estimator]
    lo, hi = NEES_SHARE_BOUNDS
    assert r.nees_dof == 52 and lo * r.nees_dof <= r.nees_mean <= hi * r.nees_dof
    assert r.divergence_rate == 0.0 and r.rmse_delta_deg < 0.3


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
