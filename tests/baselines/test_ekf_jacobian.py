"""EKF with the averaged (once-per-report, block) transition Jacobian against the exact RK4
one: the same estimates, RMSE and NEES on seeded 39-bus episodes, the same estimates on a
detailed model, and the refusals."""

from __future__ import annotations

import numpy as np
import pytest
from filter_helpers import SHORT_REPORTS, LinearGaussianModel, env_episode, run_estimator

from baselines import EKF
from baselines.base import EstimatorError
from psdse_gym.dynamics.state import state_error
from psdse_gym.metrics import angle_and_speed_rmse, nees

#: Relative change of each episode's angle RMSE, speed RMSE and mean NEES (measured: < 4e-5).
METRIC_RTOL = 2e-4
EPISODE_SEED, EPISODE_BATCH = 21, 3
#: On the detailed model: the averaged EKF's estimates from the exact one's, RMS, as a share of
#: the exact one's RMS error against the truth (measured: 0.004).
DETAILED_ESTIMATE_SHARE = 0.01


@pytest.mark.parametrize("env_id", ["psdse_gym/NewEngland39-v1", "psdse_gym/NewEngland39-Paper-v1"])
def test_averaged_jacobian_gives_the_exact_jacobians_rmse_and_nees(env_id):
    model, observations, truth = env_episode(env_id, EPISODE_SEED, SHORT_REPORTS, num_envs=EPISODE_BATCH)
    metrics = {}
    for jacobian in ("exact", "averaged"):
        x, P = run_estimator(EKF(model, jacobian=jacobian), observations)
        err = np.swapaxes(state_error(x, truth), 0, 1)  # (B, T, 2n)
        per_episode = [angle_and_speed_rmse(e) for e in err]
        mean_nees = nees(err, np.swapaxes(P, 0, 1)).mean(axis=1)
        metrics[jacobian] = np.column_stack([np.array(per_episode), mean_nees])  # (B, 3)
    np.testing.assert_allclose(metrics["averaged"], metrics["exact"], rtol=METRIC_RTOL)
    assert np.all(np.isfinite(metrics["averaged"]))


def test_averaged_jacobian_needs_the_swing_model():
    model = LinearGaussianModel(np.random.default_rng(0))
    with pytest.raises(EstimatorError, match="f_jacobian_averaged"):
        EKF(model, jacobian="averaged")
    with pytest.raises(EstimatorError, match="jacobian must be one of"):
        EKF(model, jacobian="pade")


def test_averaged_jacobian_gives_the_exact_jacobians_estimates_on_the_detailed_model():
    # Kundur's exact model (GENROU machines, exciters, governors; 52 states) through each
    # episode's fault and its clearing: the two EKFs' estimates differ by a small share of their
    # error against the truth (the averaged F errs where a limit engages inside a report).
    model, observations, truth = env_episode(
        "psdse_gym/Kundur-Clean-v1", EPISODE_SEED, SHORT_REPORTS, num_envs=EPISODE_BATCH, episode_length_s=2.0
    )
    x_exact, _ = run_estimator(EKF(model), observations)
    x_averaged, _ = run_estimator(EKF(model, jacobian="averaged"), observations)
    error = np.sqrt(np.mean((x_exact - truth) ** 2))
    difference = np.sqrt(np.mean((x_averaged - x_exact) ** 2))
    assert 0.0 < difference < DETAILED_ESTIMATE_SHARE * error
