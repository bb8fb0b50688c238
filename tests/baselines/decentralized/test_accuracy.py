"""Decentralized against centralized accuracy on the same seeded episodes: where it loses, why,
and where it wins.

Where it loses. Each local filter knows its machine's acceleration only through its measured
terminal power (sigma_P / M per report), not from the network as the centralized EKF does, and
its angle reference only through its own terminal angle (sigma 1e-2 rad). Its angle RMSE is
several times the centralized EKF's (the 10 % the design aimed at is out of reach with terminal
data alone). That the gap is the noisy voltage input and nothing else is shown by feeding the
local filters the true terminal voltage: they then match the centralized EKF to within 10 %.

Where it wins. It needs no network model: on UnknownSwitching (an untold topology change) the
centralized EKF loses track and the local filters do not; on ModelError, with each machine's
mechanical power estimated, the local filters beat the centralized EKF. (Remote bad data: see
`test_decentralized_filters`.)
"""

from __future__ import annotations

import numpy as np
import pytest
from decentralized_helpers import recorded_episodes, run_estimator

from baselines import EKF
from baselines.decentralized import DEKF
from psdse_gym import metrics
from psdse_gym.dynamics.state import state_error
from psdse_gym.measurements import PMUConfig
from psdse_harness.evaluate import evaluate

#: Most the decentralized angle RMSE may exceed the centralized EKF's, as a ratio (measured
#: 5.8 Clean / 6.9 Dropout on NewEngland39; on 4 episodes of 2 s 4.1 / 5.1 on IEEE118, 4.1 / 4.5 on Case300).
MAX_RATIO_TO_CENTRALIZED = 8.0
#: With the true terminal voltage as input: within 10 % of the centralized EKF (measured 0.27 of
#: it on NewEngland39: the local filters are then the better ones).
EXACT_INPUT_RATIO = 1.10
#: Variance given to the exact voltage channels (a noise-free input, kept positive).
EXACT_INPUT_VAR = 1e-12
#: On UnknownSwitching the decentralized angle RMSE is below this share of the centralized
#: EKF's (measured 0.07).
UNKNOWN_SWITCHING_RATIO = 0.3
DROPOUT = {"dropout_prob": 0.1, "dropout_burst_reports": 5.0}
SEED = 0


def _ratio(env_id: str, episodes: int, length_s: float, **env_kwargs) -> float:
    result = evaluate(env_id, ["ekf", "dekf"], episodes=episodes, seed=SEED, batch_size=episodes,
                      episode_length_s=length_s, **env_kwargs)
    rmse = {name: r.rmse_delta_rad for name, r in result.estimators.items()}
    assert all(np.isfinite(v) for v in rmse.values())
    return rmse["dekf"] / rmse["ekf"]


def _exact_input_ratio(env_id: str, episodes: int, length_s: float, **env_kwargs) -> float:
    """Angle RMSE of the DEKF fed the true terminal voltages over the centralized EKF's (noisy data)."""
    model, observations, truth = recorded_episodes(env_id, SEED, episodes, length_s, **env_kwargs)
    n = model.n_machines
    est = DEKF(model)
    index = est.channels.input_index
    rows = np.arange(model.batch_size)
    exact = []
    for k, obs in enumerate(observations):
        e_prime = model.system.e_mag_pu * np.exp(1j * truth[k][:, :n])
        v = (model.mats.v_term[rows, np.asarray(obs["stage"])] @ e_prime[..., None])[..., 0]  # gen_rows = all
        z, mask = np.array(obs["z"], dtype=float), np.array(obs["mask"])
        z[:, index[:, 0]], z[:, index[:, 1]] = np.abs(v), np.angle(v)
        mask[:, index.ravel()] = 1
        exact.append({**obs, "z": z, "mask": mask})
    r = model.measurement_noise_var.copy()
    r[index.ravel()] = EXACT_INPUT_VAR
    rmse = {}
    for name, estimator, data in (("ekf", EKF(model), observations),
                                  ("dekf", DEKF(model, measurement_noise_cov=r), exact)):
        x, _ = run_estimator(estimator, data)
        rmse[name] = metrics.angle_and_speed_rmse(state_error(x, truth))[0]
    return rmse["dekf"] / rmse["ekf"]


@pytest.mark.parametrize("task", ["Clean", "Dropout"])
def test_newengland39_within_the_measured_gap(task):
    assert _ratio(f"psdse_gym/NewEngland39-{task}-v1", 4, 2.0) <= MAX_RATIO_TO_CENTRALIZED


def test_newengland39_with_the_true_voltage_matches_the_centralized_ekf():
    assert _exact_input_ratio("psdse_gym/NewEngland39-v1", 4, 2.0) <= EXACT_INPUT_RATIO


def test_an_untold_topology_change_does_not_throw_the_local_filters():
    assert _ratio("psdse_gym/NewEngland39-UnknownSwitching-v1", 4, 2.0) <= UNKNOWN_SWITCHING_RATIO


def test_a_wrong_model_needs_the_mechanical_power_estimated():
    """On ModelError the model's P_m disagrees with each machine's own power against its measured
    voltage: with P_m fixed the local speeds run away; estimated, the local filters beat the
    centralized EKF (which the same wrong model misleads through the whole network)."""
    result = evaluate("psdse_gym/NewEngland39-ModelError-v1", ["ekf", "dekf", "dekf-pm"], episodes=4, seed=SEED,
                      batch_size=4, episode_length_s=3.0)
    r = result.estimators
    assert r["dekf"].divergence_rate > 0 and r["dekf-pm"].divergence_rate == 0
    assert r["dekf-pm"].rmse_delta_rad < r["ekf"].rmse_delta_rad


@pytest.mark.slow
@pytest.mark.parametrize("dropout", [False, True], ids=["Clean", "Dropout"])
@pytest.mark.parametrize("env_id", ["psdse_gym/IEEE118-v1", "psdse_gym/Case300-v1"])
def test_large_cases_within_the_measured_gap(env_id, dropout):
    placement = "generators" if "Case300" in env_id else "all"
    kwargs = {"pmu": PMUConfig(placement=placement, **DROPOUT)} if dropout else {}
    assert _ratio(env_id, 4, 2.0, **kwargs) <= MAX_RATIO_TO_CENTRALIZED


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["psdse_gym/IEEE118-v1", "psdse_gym/Case300-v1"])
def test_large_cases_with_the_true_voltage_match_the_centralized_ekf(env_id):
    assert _exact_input_ratio(env_id, 4, 2.0) <= EXACT_INPUT_RATIO
