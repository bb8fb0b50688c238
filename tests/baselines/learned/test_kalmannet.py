"""Tests of `baselines.learned.kalmannet`: the filter's timing, its gain, and the protocol.

References: with a zero gain the filter is the model's open-loop prediction, computed here
with the numpy `SystemModel.f`; the training path (`KalmanNetNet.run`) for the harness path
(`KalmanNetEstimator`); a scalar env for the vector env.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from baselines.learned.kalmannet import KalmanNetEstimator, KalmanNetNet  # noqa: E402
from baselines.learned.torch_model import TorchSystemModel  # noqa: E402
from psdse_gym.model import ModelStructure  # noqa: E402
from learned_helpers import (  # noqa: E402
    TINY_HIDDEN, assert_single_env_is_a_batch_of_one, run_reports, run_reports_with_covariance, tiny_vector_env,
)

#: The same arithmetic along two code paths, over a whole tiny episode.
PATH_ATOL = 1e-12
PATH_RTOL = 1e-10
#: torch against numpy f, accumulated over a tiny episode (rad, rad/s).
OPEN_LOOP_ATOL = 1e-10
SEED = 1_000_000
N_ENVS = 2


def _vector_env(n=N_ENVS):
    return tiny_vector_env(n)


@pytest.fixture(scope="module")
def network(tiny_data):
    torch.manual_seed(0)
    train, _ = tiny_data
    net = KalmanNetNet(ModelStructure.from_dict(train.structure), hidden_size=TINY_HIDDEN)
    net.fit_normalization(torch.as_tensor(train.z), torch.as_tensor(train.mask), torch.as_tensor(train.x_true),
                          torch.tensor(train.structure["is_angle"]))
    return net.eval()


def _zero_gain(net):
    silent = KalmanNetNet.from_config(net.config())
    silent.load_state_dict(net.state_dict())
    with torch.no_grad():
        silent.out[-1].weight.zero_()
        silent.out[-1].bias.zero_()
    return silent.eval()


def test_zero_gain_is_the_models_open_loop_prediction(network):
    """Predict with the previous report's stage, from the prior at report 0 (the EKF's timing)."""
    envs = _vector_env()
    obs, info = envs.reset(seed=SEED)
    model = envs.unwrapped.model
    stages = envs.unwrapped.engine.stage
    est = KalmanNetEstimator(model, _zero_gain(network))
    n_reports = envs.unwrapped.n_reports
    estimates, *_ = run_reports(est, envs, obs, info, n_reports)
    x = model.prior_mean.copy()
    expected = [x]
    for k in range(1, n_reports):
        x = model.f(x, stages[:, k - 1])
        expected.append(x)
    np.testing.assert_allclose(estimates, np.stack(expected), rtol=0, atol=OPEN_LOOP_ATOL)
    np.testing.assert_array_equal(est.K, 0.0)


def test_initial_gain_is_what_the_untrained_network_outputs(network):
    rng = np.random.default_rng(5)
    s = network.structure
    gain = rng.standard_normal((s.n_states, s.n_channels)) * 0.1
    net = _zero_gain(network)
    net.set_initial_gain(torch.as_tensor(gain))
    carry = net.initial_carry(torch.zeros(3, s.n_states, dtype=torch.float64))
    zeros = torch.zeros(3, s.n_channels, dtype=torch.float64)
    with torch.no_grad():
        k, _ = net.gain(carry, zeros, zeros, zeros.bool(), torch.zeros(3, dtype=torch.long))
    np.testing.assert_allclose(k.numpy(), np.broadcast_to(gain, k.shape), rtol=1e-12)


def test_run_equals_the_estimator_one_report_at_a_time(network, tiny_data):
    """Training runs `KalmanNetNet.run`; the harness `KalmanNetEstimator`: same estimates and covariances."""
    envs = _vector_env()
    obs, info = envs.reset(seed=SEED)
    est = KalmanNetEstimator(envs.unwrapped.model, network)
    n_reports = envs.unwrapped.n_reports
    estimates, covariances = run_reports_with_covariance(est, envs, obs, info, n_reports)
    train, _ = tiny_data
    rows = slice(0, N_ENVS)
    model = TorchSystemModel(ModelStructure.from_dict(train.structure), {k: v[rows] for k, v in train.model.items()})
    with torch.no_grad():
        stage = torch.as_tensor(train.stage[rows])
        prior = torch.as_tensor(train.prior_mean[rows])
        x, chol, _, restarts = network.run(model, network.initial_carry(prior), torch.as_tensor(train.z[rows]),
                                           torch.as_tensor(train.mask[rows]), stage, stage[:, 0], prior)
    assert restarts == 0
    np.testing.assert_allclose(np.swapaxes(estimates, 0, 1), x.numpy(), rtol=0, atol=PATH_ATOL)
    np.testing.assert_allclose(np.swapaxes(covariances, 0, 1), network.covariance(chol).numpy(), rtol=PATH_RTOL,
                               atol=0)


def test_single_env_is_a_batch_of_one(network):
    assert_single_env_is_a_batch_of_one(lambda model: KalmanNetEstimator(model, network), SEED, PATH_ATOL)


def test_autoreset_rows_restart_with_the_new_episodes_model(network):
    envs = _vector_env()
    obs, info = envs.reset(seed=SEED)
    est = KalmanNetEstimator(envs.unwrapped.model, network)
    # T scored reports, then the last (unscored) one; the step after it autoresets.
    _, obs, info = run_reports(est, envs, obs, info, envs.unwrapped.n_reports + 1)
    assert np.all(obs["t_s"] == 0)
    fresh = KalmanNetEstimator(envs.unwrapped.model, network)
    after_fresh, *_ = run_reports(fresh, _Replay(obs, info), obs, info, 1)
    np.testing.assert_allclose(est.estimate(obs), after_fresh[0], rtol=0, atol=PATH_ATOL)
    assert est.diagnostics["restarts"] == N_ENVS
    np.testing.assert_array_equal(est.torch_model.e_mag_pu.numpy(), envs.unwrapped.model.system.e_mag_pu)


class _Replay:
    """A stand-in env whose step returns the same observation (only report 0 is used)."""

    def __init__(self, obs, info):
        self.obs, self.info = obs, info

    def step(self, action):
        return self.obs, 0.0, False, False, self.info
