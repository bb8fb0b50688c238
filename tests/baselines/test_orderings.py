"""The benchmark suite's expected orderings, on seeded runs of the registered tasks (issue 6).

* the robust UKF beats the plain UKF on ``-BadData-v0``;
* the Kalman-type filters are consistent on ``-Clean-v0`` (mean NEES in the 95 % band of the
  episode-averaged NEES, and most reports inside it).

What does not hold, and is therefore not asserted: the bootstrap particle filter is not as
good as the UKF on ``-HeavyTail-v0`` (nor on ``-Clean-v0``) at any particle count we can
afford: 24 channels of sigma 1e-2 make the likelihood so peaked in 6 dimensions that the
effective sample size collapses (its diagnostics say so), and its jittered covariance is
over-cautious (NEES about 3 for 6 degrees of freedom).
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.evaluate import evaluate
from psdse_gym import metrics

#: Episodes and seed of the ordering runs (seeds apart from the other tests').
EPISODES = 8
SEED = 30_000
#: 2 s episodes hold the whole disturbance (faults start by 1.5 s, clear within 6 cycles).
SHORT = {"episode_length_s": 2.0}
#: The robust filter must beat the plain one by at least this factor on bad data.
BAD_DATA_MARGIN = 1.5
#: Least share of reports whose episode-averaged NEES is inside the band (95 % if exact).
MIN_SHARE_INSIDE = 0.75


def test_robust_ukf_beats_ukf_on_bad_data():
    result = evaluate("psdse_gym/WSCC9-BadData-v0", ["ukf", "robust-ukf"], episodes=EPISODES, seed=SEED, **SHORT)
    plain, robust = result.estimators["ukf"], result.estimators["robust-ukf"]
    assert robust.rmse_delta_rad * BAD_DATA_MARGIN < plain.rmse_delta_rad
    assert robust.rmse_omega_rad_s < plain.rmse_omega_rad_s
    lo, hi = robust.nees_band
    assert lo <= robust.nees_mean <= hi < plain.nees_mean  # the plain UKF is overconfident there


@pytest.mark.parametrize("estimator", ["ekf", "ukf", "ckf", "robust-ukf", "enkf"])
def test_filters_are_consistent_on_clean(estimator):
    result = evaluate("psdse_gym/WSCC9-Clean-v0", [estimator], episodes=EPISODES, seed=SEED, **SHORT)
    r = result.estimators[estimator]
    lo, hi = metrics.nees_band(r.nees_dof, EPISODES)
    assert lo <= r.nees_mean <= hi
    assert r.nees_in_band_share >= MIN_SHARE_INSIDE
    assert r.divergence_rate == 0.0
    assert np.isfinite(r.rmse_delta_rad) and r.rmse_delta_deg < 0.2
