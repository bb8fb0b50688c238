"""A KalmanNet-style hybrid: the model's predict step, a recurrent network for the Kalman gain.

After Revach, Shlezinger, Ni, Escoriza, van Sloun and Eldar, "KalmanNet: Neural network
aided Kalman filtering for partially known dynamics", IEEE Trans. Signal Processing 70
(2022) 1532-1547. Per report k (the same timing as the EKF: predict with the network stage
of the previous report, update with the new one)::

    x^-_k = f(x^+_{k-1}, stage_{k-1})                  the model's RK4 transition (torch)
    y_k   = mask * wrap(z_k - h(x^-_k, stage_k))       innovation (dropped channels 0)
    K_k   = diag(s_x) GainNet(features_k) diag(1/sigma)  (2n x m)
    x^+_k = x^-_k + K_k y_k

The gain comes from a GRU fed with the paper's four features (its "architecture 1"), each
normalized and passed through asinh (linear near 0, logarithmic for the large values of a
fault transient):

    F1  observation difference   wrap(z_k - z_{k-1})      / training-set RMS of report-to-report changes
    F2  innovation               y_k                      / PMU sigma
    F3  forward update diff.     x^+_{k-1} - x^-_{k-1}    / s_x
    F4  forward evolution diff.  x^+_{k-1} - x^+_{k-2}    / training-set RMS of true state increments

plus the delivery mask, the one-hot stage, a first-report flag and the saturating report
count. ``s_x`` (`baselines.learned.gaussian.error_scale` of each state's kind: 1e-3 rad,
1e-2 rad/s, 1e-3 pu for a detailed model's other states, about the error of a good estimate)
and the PMU sigmas make the network's output a dimensionless gain of order 0.1-1.

The model. On the classical envs f and h are `TorchSystemModel` (the swing model in torch) and
training back-propagates through them. On the detailed envs they are the numpy model's own,
through `baselines.learned.numpy_model.NumpyModel`: by default outside autograd, so that each
gain is trained on the posterior error of its report given the prior the filter reached (that
module says why this is the Kalman gain's own criterion), or, with
`psdse_harness.training.TrainConfig.model_gradient`, with the gradient passed through f and h
by the model's Jacobians.
The state is the estimator model's whole state (N entries, ``2n`` on the classical model).

Covariance. The error covariance of x^+_k comes from a learned Gaussian head on the gain
GRU's state (linear-tanh-linear to a Cholesky factor, `baselines.learned.gaussian`), not from
Joseph's form ``P+ = (I - K H) P- (I - K H)^T + K R K^T`` with ``P- = F P+ F^T + Q``.
Joseph's form is valid for any gain, but it needs what the learned filter is there to do
without: the transition Jacobian F at every report (2n more evaluations of f in training,
20 on the 39-bus system, where f already dominates the cost) and a Q and R that describe the
plant. Under model error (the truth's parameters are not the model's) the model's Q is
wrong by construction, so the propagated P would be overconfident exactly where the learned
gain helps, and a learned Q would be needed anyway. The head sees what carries the current
error level (the innovations, the sizes of the last updates, the stage and the time since
the start, through the GRU's state) and is fitted to the filter's own errors with the
Gaussian NLL, so it is calibrated on the errors the filter makes, model error included.

Training (`psdse_harness.training`) is end to end through time on the true states, with
truncated back-propagation through time. Before training, the output layer's bias is set to
the median normalized gain of the EKF on training episodes and its weights are scaled down
(`GAIN_INIT_WEIGHT_SCALE`), so the untrained network is already a sensible constant-gain
filter and training refines a working estimator instead of searching from a random one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from baselines.base import Report
from baselines.learned.estimator import LearnedEstimator
from baselines.learned.gaussian import cholesky_from_raw, covariance, error_scale, n_factor_entries
from baselines.learned.gru import COV_INIT_WEIGHT_SCALE, STEPS_SATURATION, STD_FLOOR
from baselines.learned.numpy_model import NumpyModel
from baselines.learned.torch_model import DTYPE, TorchSystemModel, wrap_angle
from psdse_gym.detailed_model import DetailedSystemModel
from psdse_gym.model import ModelStructure

#: How far a prediction (rad, rad/s, pu) or its measurement (pu, rad, Hz) may be from the prior
#: mean (from zero) before the row counts as lost (`KalmanNetNet.restart_lost`): far beyond any
#: state of a power system (an out-of-step machine's angle gains 2 pi a slip cycle), far below
#: where float64 overflows in the model or in the network's features.
LOST_DEVIATION = 1e6
#: Factor on the output layer's initial weights when its bias is set to a known gain.
GAIN_INIT_WEIGHT_SCALE = 0.1


@dataclass(frozen=True, eq=False)
class KalmanNetCarry:
    """What the filter carries from report to report (batch of B episodes).

    Attributes
    ----------
    x, x_prior
        ``(B, 2n)`` the last posterior and prior estimates.
    x_prev
        ``(B, 2n)`` the posterior before ``x`` (for F4).
    f3, f4
        ``(B, 2n)`` update and evolution differences of the previous report (set by `predict`).
    z_prev, mask_prev
        ``(B, m)`` the previous report (for F1).
    hidden
        ``(B, H)`` the gain GRU's state.
    steps
        ``(B,)`` reports processed in the episode.
    gain
        ``(B, 2n, m)`` the last gain (physical units).
    chol
        ``(B, 2n, 2n)`` the Cholesky factor of the last posterior's error covariance, in
        units of `baselines.learned.gaussian.ERROR_SCALE`.
    """

    x: torch.Tensor
    x_prior: torch.Tensor
    x_prev: torch.Tensor
    f3: torch.Tensor
    f4: torch.Tensor
    z_prev: torch.Tensor
    mask_prev: torch.Tensor
    hidden: torch.Tensor
    steps: torch.Tensor
    gain: torch.Tensor
    chol: torch.Tensor

    def detach(self) -> KalmanNetCarry:
        """The same values cut from the autograd graph (truncated back-propagation)."""
        return KalmanNetCarry(**{k: getattr(self, k).detach() for k in self.__dataclass_fields__})


class KalmanNetNet(nn.Module):
    """The gain network with its feature normalization; the filter steps are its methods.

    Parameters
    ----------
    structure
        The env model's structure (sizes, channel layout, report interval).
    hidden_size
        Width of the input layer and of the GRU.
    """

    kind = "kalmannet"

    def __init__(self, structure: ModelStructure, hidden_size: int = 64):
        super().__init__()
        self.structure = structure
        self.hidden_size = int(hidden_size)
        n2, m, s = structure.n_states, structure.n_channels, structure.n_stages
        self.n_features = 3 * m + 2 * n2 + s + 2
        scale = error_scale(structure.kinds_of_states, structure.speed_unit_rad_s)
        self.register_buffer("sigma", torch.tensor(structure.sigma, dtype=DTYPE), persistent=False)
        self.register_buffer("gain_state_scale", scale)
        self.register_buffer("obs_diff_scale", torch.ones(m, dtype=DTYPE))
        self.register_buffer("state_diff_scale", torch.ones(n2, dtype=DTYPE))
        self.inp = nn.Linear(self.n_features, self.hidden_size)
        self.gru = nn.GRUCell(self.hidden_size, self.hidden_size)
        self.out = nn.Sequential(nn.Linear(self.hidden_size, self.hidden_size), nn.ReLU(),
                                 nn.Linear(self.hidden_size, n2 * m))
        self.cov_head = nn.Sequential(nn.Linear(self.hidden_size, self.hidden_size), nn.Tanh(),
                                      nn.Linear(self.hidden_size, n_factor_entries(n2)))
        self.register_buffer("error_scale", scale.clone(), persistent=False)
        with torch.no_grad():  # start at L = I: P = S^2, errors of about ERROR_SCALE
            self.cov_head[-1].weight.mul_(COV_INIT_WEIGHT_SCALE)
            self.cov_head[-1].bias.zero_()
        self.to(DTYPE)

    # ------------------------------------------------------------ config
    def config(self) -> dict[str, Any]:
        return {"structure": self.structure.to_dict(), "hidden_size": self.hidden_size}

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> KalmanNetNet:
        return cls(ModelStructure.from_dict(config["structure"]), int(config["hidden_size"]))

    # ------------------------------------------------------------ carry
    def initial_carry(self, prior_mean: torch.Tensor) -> KalmanNetCarry:
        b, n2, m = prior_mean.shape[0], self.structure.n_states, self.structure.n_channels
        zeros_x = torch.zeros(b, n2, dtype=DTYPE)
        return KalmanNetCarry(
            x=prior_mean.clone(), x_prior=prior_mean.clone(), x_prev=prior_mean.clone(), f3=zeros_x, f4=zeros_x.clone(),
            z_prev=torch.zeros(b, m, dtype=DTYPE), mask_prev=torch.zeros(b, m, dtype=torch.bool),
            hidden=torch.zeros(b, self.hidden_size, dtype=DTYPE), steps=torch.zeros(b, dtype=torch.long),
            gain=torch.zeros(b, n2, m, dtype=DTYPE), chol=torch.eye(n2, dtype=DTYPE).expand(b, n2, n2).clone(),
        )

    def reset_rows(self, carry: KalmanNetCarry, rows: torch.Tensor, prior_mean: torch.Tensor) -> KalmanNetCarry:
        """The carry with rows ``rows`` (bool ``(B,)``) started afresh from ``prior_mean``."""
        fresh = self.initial_carry(prior_mean)
        out = {}
        for name in carry.__dataclass_fields__:
            old, new = getattr(carry, name), getattr(fresh, name)
            out[name] = torch.where(rows.reshape(-1, *([1] * (old.dim() - 1))), new, old)
        return KalmanNetCarry(**out)

    def restart_lost(self, model: TorchSystemModel, carry: KalmanNetCarry, stage: torch.Tensor,
                     prior_mean: torch.Tensor) -> tuple[KalmanNetCarry, torch.Tensor, torch.Tensor]:
        """Rows whose prediction is lost, started afresh from ``prior_mean`` (the report is then
        their first): the carry, those rows ``(B,)`` bool and the measurement ``h(x^-)`` of the
        carry's prediction in ``stage`` ``(B, m)`` (what `update` compares the report with). A
        prediction is lost when it, or its measurement, is not finite or is further than
        `LOST_DEVIATION` from the prior mean (or from zero).

        An estimate that runs off to where the model overflows would put NaN or infinity into
        the gain network, and in training into every weight's gradient. The estimator does what
        the filters' divergence recovery does (`baselines.base.Estimator`), before the update
        instead of after it, so that training, validation and the harness run one filter.
        """
        with torch.no_grad():
            lost = ~(torch.abs(carry.x_prior - prior_mean) <= LOST_DEVIATION).all(dim=-1)  # NaN compares False
        # The measurement of the prediction the update will use: a lost row's is its prior's.
        z_hat = model.h(torch.where(lost[:, None], prior_mean, carry.x_prior), stage)
        with torch.no_grad():
            far = ~(torch.abs(z_hat) <= LOST_DEVIATION).all(dim=-1)
        if far.any():
            z_hat = torch.where(far[:, None], model.h(prior_mean, stage), z_hat)
        lost = lost | far
        if lost.any():
            carry = self.reset_rows(carry, lost, prior_mean)
        return carry, lost, z_hat

    # ------------------------------------------------------------ filter
    def predict(self, model: TorchSystemModel, carry: KalmanNetCarry, stage_prev: torch.Tensor) -> KalmanNetCarry:
        """Time update with the model's f; rows with no report yet keep their prior."""
        started = (carry.steps > 0)[:, None]
        twice = (carry.steps > 1)[:, None]
        f3 = torch.where(started, model.residual_x(carry.x, carry.x_prior), torch.zeros_like(carry.x))
        f4 = torch.where(twice, model.residual_x(carry.x, carry.x_prev), torch.zeros_like(carry.x))
        x_prior = torch.where(started, model.f(carry.x, stage_prev), carry.x)
        return replace(carry, x_prior=x_prior, x_prev=carry.x, f3=f3, f4=f4)

    def gain(self, carry: KalmanNetCarry, innovation: torch.Tensor, obs_diff: torch.Tensor, mask: torch.Tensor,
             stage: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Kalman gain ``(B, 2n, m)`` (physical units) and the new GRU state."""
        n2, m = self.structure.n_states, self.structure.n_channels
        first = (carry.steps == 0).to(DTYPE)[:, None]
        steps = (torch.clamp(carry.steps, max=STEPS_SATURATION).to(DTYPE) / STEPS_SATURATION)[:, None]
        feats = torch.cat([
            torch.asinh(obs_diff / self.obs_diff_scale),
            torch.asinh(innovation / self.sigma),
            torch.asinh(carry.f3 / self.gain_state_scale),
            torch.asinh(carry.f4 / self.state_diff_scale),
            mask.to(DTYPE),
            nn.functional.one_hot(stage, self.structure.n_stages).to(DTYPE),
            first, steps,
        ], dim=-1)
        hidden = self.gru(torch.relu(self.inp(feats)), carry.hidden)
        k_normalized = self.out(hidden).reshape(-1, n2, m)
        return self.gain_state_scale[:, None] * k_normalized / self.sigma, hidden

    def update(self, model: TorchSystemModel, carry: KalmanNetCarry, z: torch.Tensor, mask: torch.Tensor,
               stage: torch.Tensor, z_hat: torch.Tensor) -> KalmanNetCarry:
        """Measurement update with the learned gain, and the posterior's covariance factor;
        ``z_hat = h(x^-, stage)`` (`restart_lost` gives it)."""
        zeros = torch.zeros_like(z)
        innovation = torch.where(mask, model.residual_z(z, z_hat), zeros)
        both = mask & carry.mask_prev & (carry.steps > 0)[:, None]
        obs_diff = torch.where(both, model.residual_z(z, carry.z_prev), zeros)
        gain, hidden = self.gain(carry, innovation, obs_diff, mask, stage)
        x = carry.x_prior + (gain @ innovation[..., None])[..., 0]
        chol = cholesky_from_raw(self.cov_head(hidden), self.structure.n_states)
        return replace(carry, x=x, z_prev=z, mask_prev=mask, hidden=hidden, steps=carry.steps + 1, gain=gain,
                       chol=chol)

    def covariance(self, chol: torch.Tensor) -> torch.Tensor:
        """The error covariance ``(..., 2n, 2n)`` (rad, rad/s) of a factor in the carry."""
        return covariance(chol, self.error_scale)

    def run(self, model: TorchSystemModel, carry: KalmanNetCarry, z: torch.Tensor, mask: torch.Tensor,
            stage: torch.Tensor, stage_prev: torch.Tensor, prior_mean: torch.Tensor,
            ) -> tuple[torch.Tensor, torch.Tensor, KalmanNetCarry, int]:
        """Several reports ``(B, L, .)`` in a row; ``stage_prev (B,)`` is the stage before the first,
        ``prior_mean (B, N)`` what a row restarts from (`restart_lost`).

        Returns the posteriors ``(B, L, N)``, their covariance factors ``(B, L, N, N)``, the
        carry after the last report and the number of row restarts.
        """
        xs, chols, restarts = [], [], 0
        for k in range(z.shape[1]):
            carry = self.predict(model, carry, stage_prev)
            carry, lost, z_hat = self.restart_lost(model, carry, stage[:, k], prior_mean)
            restarts += int(lost.sum())
            carry = self.update(model, carry, z[:, k], mask[:, k], stage[:, k], z_hat)
            stage_prev = stage[:, k]
            xs.append(carry.x)
            chols.append(carry.chol)
        return torch.stack(xs, dim=1), torch.stack(chols, dim=1), carry, restarts

    # ------------------------------------------------------------ initialization
    @torch.no_grad()
    def fit_normalization(self, z: torch.Tensor, mask: torch.Tensor, x_true: torch.Tensor,
                          is_angle: torch.Tensor) -> None:
        """Feature scales from training episodes ``(E, T, .)``: RMS of report-to-report changes."""
        dz = z[:, 1:] - z[:, :-1]
        dz = torch.where(is_angle, wrap_angle(dz), dz)
        both = (mask[:, 1:] & mask[:, :-1]).to(DTYPE)
        rms = torch.sqrt((both * dz**2).sum(dim=(0, 1)) / both.sum(dim=(0, 1)).clamp(min=1.0))
        self.obs_diff_scale.copy_(rms.clamp(min=STD_FLOOR))
        dx = x_true[:, 1:] - x_true[:, :-1]
        angles = torch.as_tensor(self.structure.angle_index, dtype=torch.long)
        dx = dx.index_copy(-1, angles, wrap_angle(dx[..., angles]))
        # A state the truth has not (NaN in x_true, a detailed estimator model's) keeps the gain's scale.
        known = torch.isfinite(dx)
        count = known.sum(dim=(0, 1))
        mean_square = torch.where(known, dx, torch.zeros_like(dx)).pow(2).sum(dim=(0, 1)) / count.clamp(min=1)
        scale = torch.where(count > 0, torch.sqrt(mean_square), self.gain_state_scale)
        self.state_diff_scale.copy_(scale.clamp(min=STD_FLOOR))

    @torch.no_grad()
    def set_initial_gain(self, gain: torch.Tensor) -> None:
        """Make the untrained network output about ``gain`` ``(2n, m)`` (physical units)."""
        k_normalized = gain * self.sigma / self.gain_state_scale[:, None]
        last = self.out[-1]
        last.bias.copy_(k_normalized.reshape(-1))
        last.weight.mul_(GAIN_INIT_WEIGHT_SCALE)


class KalmanNetEstimator(LearnedEstimator):
    """The KalmanNet-style filter as an `Estimator` (batched; single env = batch of one).

    ``KalmanNetEstimator.from_env(env)`` loads the shipped checkpoint for the env's id;
    ``from_env(env, checkpoint=PATH)`` another one. The transition and measurement functions
    are the env model's, through `TorchSystemModel` on a classical env (its rows refreshed at
    every restart and whenever the telemetry shows a new stage) and `NumpyModel` on a detailed
    one (which reads the live model).

    Attributes
    ----------
    x_prior, K
        The last prediction ``(B, 2n)`` and gain ``(B, 2n, m)``.
    covariance
        The Gaussian head's P of the last estimate ``(B, 2n, 2n)``.
    """

    kind = "kalmannet"
    network_class = KalmanNetNet

    def __init__(self, model: Any, network: KalmanNetNet, checkpoint_path: str | None = None):
        super().__init__(model, network, checkpoint_path)
        live = self.model
        self.torch_model = NumpyModel(live) if isinstance(live, DetailedSystemModel) else (
            TorchSystemModel.from_system_model(live))
        self._carry = network.initial_carry(torch.as_tensor(np.array(model.prior_mean), dtype=DTYPE))

    @property
    def x_prior(self) -> np.ndarray:
        return self._carry.x_prior.numpy().copy()

    @property
    def K(self) -> np.ndarray:
        return self._carry.gain.numpy().copy()

    def _initialize(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=bool)
        self.torch_model.refresh(self.model, np.flatnonzero(rows))  # the env rewrote these rows
        prior = np.array(self.model.prior_mean)
        self._carry = self.network.reset_rows(self._carry, torch.as_tensor(rows), torch.as_tensor(prior, dtype=DTYPE))
        self._x[rows] = prior[rows]
        self._P[rows] = np.array(self.model.prior_cov)[rows]

    @torch.no_grad()
    def _predict(self, stage: np.ndarray, restart: np.ndarray) -> None:
        # Restarted rows have steps == 0 and keep their prior (see KalmanNetNet.predict).
        self._carry = self.network.predict(self.torch_model, self._carry, torch.as_tensor(stage, dtype=torch.long))

    @torch.no_grad()
    def _update(self, report: Report) -> None:
        self.torch_model.sync(self.model)  # a stage this report shows for the first time
        stage = torch.as_tensor(report.stage, dtype=torch.long)
        prior = torch.as_tensor(np.array(self.model.prior_mean), dtype=DTYPE)
        self._carry, lost, z_hat = self.network.restart_lost(self.torch_model, self._carry, stage, prior)
        self.diagnostics["divergences"] += int(lost.sum())
        self._carry = self.network.update(
            self.torch_model, self._carry, torch.as_tensor(report.z, dtype=DTYPE), torch.as_tensor(report.mask), stage,
            z_hat,
        )
        self._x = self._carry.x.numpy().copy()
        self._P = self.network.covariance(self._carry.chol).numpy().copy()
