"""`ModuleEstimator`: any nn.Module of the documented signature runs in the harness; `unroll` trains it."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from torch import nn  # noqa: E402

from baselines.base import EstimatorError  # noqa: E402
from baselines.learned.module_estimator import ModuleEstimator, unroll  # noqa: E402
from baselines.learned.torch_model import TorchSystemModel  # noqa: E402
from learned_helpers import TINY_ENV, TINY_KWARGS, run_reports, tiny_vector_env  # noqa: E402
from psdse_harness.evaluate import evaluate  # noqa: E402

#: The estimator and unroll run the same float64 operations on the same numbers.
SAME_ATOL = 1e-12


class PriorMean(nn.Module):
    """No parameters, no carry: the prior mean (and, if asked, the prior covariance)."""

    def __init__(self, cov: torch.Tensor | None = None):
        super().__init__()
        self.cov = cov

    def forward(self, inputs, carry):
        x = inputs["prior_mean"]
        return (x if self.cov is None else (x, self.cov.expand(len(x), -1, -1))), carry


class Recorder(nn.Module):
    """Records its inputs and counts reports per episode in its carry."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def forward(self, inputs, carry):
        count = torch.zeros(len(inputs["z"]), dtype=torch.long) if carry is None else carry
        count = torch.where(inputs["start"], torch.zeros_like(count), count) + 1
        self.seen.append({k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in inputs.items()})
        self.seen[-1]["count"] = count.clone()
        return inputs["prior_mean"], count


class TinyGRU(nn.Module):
    """A stateful network: a GRU cell over the masked measurements, added to the prior."""

    def __init__(self, n_channels: int, n_states: int, hidden: int = 8):
        super().__init__()
        torch.manual_seed(0)
        self.cell = nn.GRUCell(2 * n_channels, hidden).double()
        self.head = nn.Linear(hidden, n_states).double()

    def forward(self, inputs, carry):
        mask = inputs["mask"].to(inputs["z"].dtype)
        h = torch.zeros(len(mask), self.cell.hidden_size, dtype=mask.dtype) if carry is None else carry
        h = torch.where(inputs["start"][:, None], torch.zeros_like(h), h)
        h = self.cell(torch.cat([inputs["z"] * mask, mask], dim=-1), h)
        return inputs["prior_mean"] + 1e-3 * self.head(h), h


def test_a_module_scores_as_the_estimator_it_implements():
    frozen_cls = type("Frozen", (), {
        "from_env": classmethod(lambda cls, env: cls.__new__(cls)._bind(env)),
        "_bind": lambda self, env: setattr(self, "model", env.unwrapped.model) or self,
        "reset": lambda self, obs, info: self.model.prior_mean.copy(),
        "estimate": lambda self, obs: self.model.prior_mean.copy(),
    })
    result = evaluate(
        TINY_ENV,
        {"module": lambda env: ModuleEstimator.from_env(env, PriorMean()), "frozen": frozen_cls.from_env},
        episodes=2, seed=2, batch_size=2, **TINY_KWARGS,
    )
    module, frozen = result.estimators["module"], result.estimators["frozen"]
    np.testing.assert_allclose(module.rmse_delta_rad, frozen.rmse_delta_rad, rtol=0)
    assert np.isnan(module.nees_mean)


def test_a_covariance_from_the_module_is_scored():
    envs = tiny_vector_env(2)
    cov = torch.as_tensor(envs.unwrapped.model.prior_cov[0])
    envs.close()
    result = evaluate(TINY_ENV, {"m": lambda env: ModuleEstimator.from_env(env, PriorMean(cov))}, episodes=2, seed=2,
                      batch_size=2, **TINY_KWARGS)
    assert np.isfinite(result.estimators["m"].nees_mean)


def test_inputs_carry_and_restarts_follow_the_protocol():
    envs = tiny_vector_env(2)
    n_reports = envs.unwrapped.n_reports
    recorder = Recorder()
    estimator = ModuleEstimator.from_env(envs, recorder, with_model=True)
    obs, info = envs.reset(seed=3)
    first_z = np.array(obs["z"])
    # Through the autoreset (the step after the last report returns the next episode's first) into episode 2.
    run_reports(estimator, envs, obs, info, n_reports + 3)
    envs.close()
    seen = recorder.seen
    np.testing.assert_allclose(seen[0]["z"].numpy(), first_z, rtol=0)
    assert seen[0]["z"].dtype == torch.float64 and isinstance(seen[0]["model"], TorchSystemModel)
    restart = n_reports + 1
    assert [k for k, s in enumerate(seen) if s["start"].any()] == [0, restart]
    assert bool(seen[0]["start"].all()) and bool(seen[restart]["start"].all())
    np.testing.assert_array_equal(seen[restart]["t_s"].numpy(), 0.0)
    assert seen[n_reports - 1]["count"].tolist() == [n_reports] * 2 and seen[-1]["count"].tolist() == [2, 2]


def test_unroll_gives_the_estimators_numbers(tiny_data):
    data = tiny_data[1]
    envs = tiny_vector_env(len(data))
    obs, info = envs.reset(seed=int(data.seeds[0]))
    net = TinyGRU(data.z.shape[-1], data.x_true.shape[-1])
    estimates, *_ = run_reports(ModuleEstimator.from_env(envs, net), envs, obs, info, data.n_reports)
    envs.close()
    x, cov = unroll(net, *(torch.as_tensor(a) for a in (data.z, data.mask, data.stage, data.t_s, data.prior_mean)))
    assert cov is None and x.requires_grad
    np.testing.assert_allclose(x.detach().numpy(), estimates.transpose(1, 0, 2), rtol=0, atol=SAME_ATOL)


def test_a_bad_estimate_shape_is_named():
    class Wrong(nn.Module):
        def forward(self, inputs, carry):
            return inputs["prior_mean"][:, :2], carry

    envs = tiny_vector_env(1)
    obs, info = envs.reset(seed=0)
    with pytest.raises(EstimatorError, match=r"estimate must be a \(1, 6\) tensor, got \(1, 2\)"):
        ModuleEstimator.from_env(envs, Wrong()).reset(obs, info)
    envs.close()


def test_a_module_with_the_torch_model_refuses_a_detailed_env():
    import gymnasium as gym

    env = gym.make("psdse_gym/Kundur-Clean-v1", episode_length_s=0.1)
    with pytest.raises(EstimatorError, match="got a DetailedSystemModel"):
        ModuleEstimator.from_env(env, nn.Identity(), with_model=True)
