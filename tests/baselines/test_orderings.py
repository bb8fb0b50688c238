"""The benchmark suite's expected orderings, on seeded runs of the registered tasks.

* the robust UKF beats the plain UKF on ``-BadData-v1``;
* the particle filter, which weighs by the env's actual (Student-t) noise density, is not
  worse than the UKF, which can only assume a Gaussian of the same variance, on
  ``-HeavyTail-v1``; with the Gaussian likelihood it is no better than the UKF;
* every filter is consistent on ``-Clean-v1`` (mean NEES in the 95 % band of the
  episode-averaged NEES, and most reports inside it).

Not asserted: Gordon's bootstrap filter as published (``pf-bootstrap``) is not as good as
the UKF at any particle count we can afford: 24 channels of sigma 1e-2 make the likelihood
far narrower than its cloud, so its effective sample size collapses (its diagnostics say
so). The default PF's progressive correction and kernel move are what close that gap.
"""

from __future__ import annotations

import numpy as np
import pytest

from psdse_harness.evaluate import evaluate
from baselines.pf import PF
from baselines.ukf import UKF
from psdse_gym import metrics

#: Episodes of the ordering runs: the default suite runs each claim on the smaller sample
#: (same bounds, so a broken filter still fails it), the slow set on the larger one too.
EPISODES_DEFAULT = 4
EPISODES_SLOW = 8
EPISODE_COUNTS = [
    pytest.param(EPISODES_DEFAULT, id=f"{EPISODES_DEFAULT}-episodes"),
    pytest.param(EPISODES_SLOW, id=f"{EPISODES_SLOW}-episodes", marks=pytest.mark.slow),
]
#: The heavy-tail ordering needs the larger sample: on 4 episodes
#: the PF's speed RMSE is the UKF's equal (measured 0.0137 vs 0.0133 rad/s), not below it.
HEAVY_TAIL_EPISODES = EPISODES_SLOW
#: Seed of the ordering runs (seeds apart from the other tests').
SEED = 30_000
#: 2 s episodes hold the whole disturbance (faults start by 1.5 s, clear within 6 cycles).
SHORT = {"episode_length_s": 2.0}
#: The robust filter must beat the plain one by at least this factor on bad data.
BAD_DATA_MARGIN = 1.5
#: Least share of reports whose episode-averaged NEES is inside the band (95 % if exact).
MIN_SHARE_INSIDE = 0.75
#: Particles of the PF in these runs (the default; 2000 gives the same errors to 2 %).
PF_PARTICLES = 1000


@pytest.mark.parametrize("episodes", EPISODE_COUNTS)
def test_robust_ukf_beats_ukf_on_bad_data(episodes):
    result = evaluate("psdse_gym/WSCC9-BadData-v1", ["ukf", "robust-ukf"], episodes=episodes, seed=SEED, **SHORT)
    plain, robust = result.estimators["ukf"], result.estimators["robust-ukf"]
    assert robust.rmse_delta_rad * BAD_DATA_MARGIN < plain.rmse_delta_rad
    assert robust.rmse_omega_rad_s < plain.rmse_omega_rad_s
    lo, hi = robust.nees_band
    assert lo <= robust.nees_mean <= hi < plain.nees_mean  # the plain UKF is overconfident there


@pytest.mark.slow  # three filters, one of them a 1000-particle PF, on 8 episodes
def test_pf_is_not_worse_than_ukf_on_heavy_tails():
    factories = {
        "ukf": UKF.from_env,
        "pf": lambda env: PF.from_env(env, n_particles=PF_PARTICLES),
        "pf-gaussian": lambda env: PF.from_env(env, n_particles=PF_PARTICLES, likelihood="gaussian"),
    }
    result = evaluate("psdse_gym/WSCC9-HeavyTail-v1", factories, episodes=HEAVY_TAIL_EPISODES, seed=SEED, **SHORT)
    ukf, pf, gaussian = (result.estimators[k] for k in factories)
    assert pf.rmse_delta_rad <= ukf.rmse_delta_rad and pf.rmse_omega_rad_s <= ukf.rmse_omega_rad_s
    assert pf.divergence_rate == 0.0 and pf.diagnostics["ess_collapses"] == 0
    # the gain comes from the likelihood: with the Gaussian one the PF is the UKF's equal, no better
    assert gaussian.rmse_delta_rad > pf.rmse_delta_rad
    assert abs(gaussian.rmse_delta_rad / ukf.rmse_delta_rad - 1.0) < 0.1


@pytest.mark.parametrize("episodes", EPISODE_COUNTS)
@pytest.mark.parametrize("estimator", ["ekf", "ukf", "ckf", "robust-ukf", "enkf", "pf"])
def test_filters_are_consistent_on_clean(estimator, episodes):
    result = evaluate("psdse_gym/WSCC9-Clean-v1", [estimator], episodes=episodes, seed=SEED, **SHORT)
    r = result.estimators[estimator]
    lo, hi = metrics.nees_band(r.nees_dof, episodes)
    assert lo <= r.nees_mean <= hi
    assert r.nees_in_band_share >= MIN_SHARE_INSIDE
    assert r.divergence_rate == 0.0
    assert np.isfinite(r.rmse_delta_rad) and r.rmse_delta_deg < 0.2
