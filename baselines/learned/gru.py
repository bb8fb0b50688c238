"""A model-free recurrent estimator: a GRU over the PMU reports, output the model's state and its covariance.

The state is the env model's: ``[delta, Delta omega]`` per machine on the classical envs, the
estimator model's whole state on the detailed ones (`psdse_gym.model.ModelStructure.state_kinds`;
its rotor angles are what the reference below applies to, a state the truth has not is left out
of the loss).

It never calls the model's f or h; it learns the map from the measurement sequence to the
machine states from training episodes. Two choices make it generalize across operating
points and across the unbounded drift of the angles (with little damping and no governors
the whole system's frequency wanders after a disturbance, and the rotor angles of an
episode run over many turns):

* Reference angle. Every report gets a reference ``theta_ref``: the circular mean of its
  delivered angle channels (bus voltage angles and current angles), ``atan2(sum sin z,
  sum cos z)`` over the delivered ones. Angle channels enter the network as
  ``wrap(z - theta_ref)`` and the network predicts ``wrap(delta_i - theta_ref)`` (the
  machines' angles relative to the network's), so its inputs and outputs stay bounded and
  do not depend on where the episode's angles have drifted. A report with no angle channel
  keeps the previous reference (or, at an episode's first report, the circular mean of the
  prior's angles). Speeds are absolute; the reference's rate ``wrap(theta_ref,k -
  theta_ref,k-1) / dt`` is an input, so the network sees the drift it must follow.
* Normalization from the training set: every input channel and output is shifted and
  scaled by its mean and standard deviation over the training episodes (delivered entries
  only); a dropped channel enters as 0 with its mask bit.

Inputs per report (``2m + S + 2`` features): normalized measurements, the delivery mask,
the normalized reference rate, the one-hot stage, and the report count since the start
(saturating at `STEPS_SATURATION`). Network: linear -> GRU, then two heads on the GRU's
output, each linear-tanh-linear: the mean (the state estimate) and a Gaussian head, the
Cholesky factor of the estimate's error covariance (`baselines.learned.gaussian`), so the
estimator reports P as the filters do. The covariance of ``delta`` is that of ``delta - ref``:
the reference is a function of the measurements, not an uncertain quantity of its own.

The prior the env gives at reset is used only as the fall-back reference above: at report
0 the measurements say far more about the angles (sigma 1e-2 against 5e-2), and the truth's
speed deviation starts at exactly 0 (the pre-disturbance equilibrium), which the network
learns.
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
from baselines.learned.torch_model import DTYPE, wrap_angle
from psdse_gym.model import ModelStructure

#: The step-count feature saturates after this many reports (1 s at 60 reports/s).
STEPS_SATURATION = 60
#: Floor on a normalization standard deviation (a channel that never varies in training).
STD_FLOOR = 1e-6
#: Factor on the initial weights of a Gaussian head's output layer (its bias starts at L = I).
COV_INIT_WEIGHT_SCALE = 0.1


def circular_mean(angle_rad: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``atan2(sum w sin a, sum w cos a)`` over the last axis, and whether any weight is nonzero."""
    s = torch.sum(weight * torch.sin(angle_rad), dim=-1)
    c = torch.sum(weight * torch.cos(angle_rad), dim=-1)
    return torch.atan2(s, c), weight.sum(dim=-1) > 0


@dataclass(frozen=True, eq=False)
class GRUCarry:
    """What the GRU estimator carries from report to report (batch of B episodes).

    Attributes
    ----------
    ref
        ``(B,)`` reference angle of the last report, rad.
    hidden
        ``(L, B, H)`` GRU state.
    steps
        ``(B,)`` reports processed in the episode.
    """

    ref: torch.Tensor
    hidden: torch.Tensor
    steps: torch.Tensor


class GRUNet(nn.Module):
    """The GRU network with its normalization (buffers fitted on the training set).

    Parameters
    ----------
    structure
        The env model's structure (sizes, channel layout, report interval).
    hidden_size, num_layers
        GRU width and depth.
    """

    kind = "gru"

    def __init__(self, structure: ModelStructure, hidden_size: int = 128, num_layers: int = 1):
        super().__init__()
        self.structure = structure
        self.hidden_size, self.num_layers = int(hidden_size), int(num_layers)
        m, n2, s = structure.n_channels, structure.n_states, structure.n_stages
        self.n_features = 2 * m + 1 + s + 1
        self.register_buffer("is_angle", torch.tensor(structure.is_angle, dtype=torch.bool), persistent=False)
        self.register_buffer("z_mean", torch.zeros(m, dtype=DTYPE))
        self.register_buffer("z_std", torch.ones(m, dtype=DTYPE))
        self.register_buffer("rate_mean", torch.zeros(1, dtype=DTYPE))
        self.register_buffer("rate_std", torch.ones(1, dtype=DTYPE))
        self.register_buffer("out_mean", torch.zeros(n2, dtype=DTYPE))
        self.register_buffer("out_std", torch.ones(n2, dtype=DTYPE))
        self.inp = nn.Linear(self.n_features, self.hidden_size)
        self.gru = nn.GRU(self.hidden_size, self.hidden_size, self.num_layers, batch_first=True)
        self.head = nn.Sequential(nn.Linear(self.hidden_size, self.hidden_size), nn.Tanh(),
                                  nn.Linear(self.hidden_size, n2))
        self.cov_head = nn.Sequential(nn.Linear(self.hidden_size, self.hidden_size), nn.Tanh(),
                                      nn.Linear(self.hidden_size, n_factor_entries(n2)))
        self.register_buffer(
            "error_scale", error_scale(structure.kinds_of_states, structure.speed_unit_rad_s), persistent=False
        )
        self.register_buffer("angle_index", torch.as_tensor(structure.angle_index), persistent=False)
        with torch.no_grad():  # start at L = I: P = S^2, errors of about ERROR_SCALE
            self.cov_head[-1].weight.mul_(COV_INIT_WEIGHT_SCALE)
            self.cov_head[-1].bias.zero_()
        self.to(DTYPE)

    # ------------------------------------------------------------ config
    def config(self) -> dict[str, Any]:
        return {"structure": self.structure.to_dict(), "hidden_size": self.hidden_size, "num_layers": self.num_layers}

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> GRUNet:
        return cls(ModelStructure.from_dict(config["structure"]), int(config["hidden_size"]), int(config["num_layers"]))

    # ------------------------------------------------------------ carry
    def initial_carry(self, prior_mean: torch.Tensor) -> GRUCarry:
        b = prior_mean.shape[0]
        angles = prior_mean[:, self.angle_index]
        ref, _ = circular_mean(angles, torch.ones_like(angles))
        hidden = torch.zeros(self.num_layers, b, self.hidden_size, dtype=DTYPE)
        return GRUCarry(ref=ref, hidden=hidden, steps=torch.zeros(b, dtype=torch.long))

    def reset_rows(self, carry: GRUCarry, rows: torch.Tensor, prior_mean: torch.Tensor) -> GRUCarry:
        """The carry with rows ``rows`` (bool ``(B,)``) started afresh from ``prior_mean``."""
        fresh = self.initial_carry(prior_mean)
        return GRUCarry(
            ref=torch.where(rows, fresh.ref, carry.ref),
            hidden=torch.where(rows[None, :, None], fresh.hidden, carry.hidden),
            steps=torch.where(rows, fresh.steps, carry.steps),
        )

    # ------------------------------------------------------------ features
    def raw_inputs(self, carry: GRUCarry, z: torch.Tensor, mask: torch.Tensor) -> tuple:
        """Reference, its rate, and the re-referenced measurements of one report (unnormalized)."""
        angle_weight = (mask & self.is_angle).to(DTYPE)
        ref_now, has_angle = circular_mean(z, angle_weight)
        ref = torch.where(has_angle, ref_now, carry.ref)
        rate = torch.where(carry.steps > 0, wrap_angle(ref - carry.ref) / self.structure.report_interval_s,
                           torch.zeros_like(ref))
        z_ref = torch.where(self.is_angle, wrap_angle(z - ref[:, None]), z)
        return ref, rate, z_ref

    def features(self, carry: GRUCarry, z: torch.Tensor, mask: torch.Tensor, stage: torch.Tensor) -> tuple:
        """Normalized input features ``(B, F)`` of one report, and its reference angle ``(B,)``."""
        ref, rate, z_ref = self.raw_inputs(carry, z, mask)
        z_n = torch.where(mask, (z_ref - self.z_mean) / self.z_std, torch.zeros_like(z_ref))
        rate_n = ((rate - self.rate_mean) / self.rate_std)[:, None]
        onehot = nn.functional.one_hot(stage, self.structure.n_stages).to(DTYPE)
        steps = (torch.clamp(carry.steps, max=STEPS_SATURATION).to(DTYPE) / STEPS_SATURATION)[:, None]
        return torch.cat([z_n, mask.to(DTYPE), rate_n, onehot, steps], dim=-1), ref

    def readout(self, out: torch.Tensor, ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Estimate and covariance factor from the GRU output.

        Returns ``x (..., N)`` (each rotor angle ``ref + y``, every other state ``y``) and the
        factor ``L (..., N, N)`` of its error covariance in units of `error_scale`
        (`baselines.learned.gaussian.covariance` gives P).
        """
        y = self.out_mean + self.out_std * self.head(out)
        x = y.index_add(-1, self.angle_index, ref[..., None].expand(*ref.shape, len(self.angle_index)))
        return x, cholesky_from_raw(self.cov_head(out), self.structure.n_states)

    def covariance(self, chol: torch.Tensor) -> torch.Tensor:
        """The error covariance ``(..., N, N)`` (rad, rad/s, pu) of a factor from `readout`."""
        return covariance(chol, self.error_scale)

    # ------------------------------------------------------------ running
    def step(self, carry: GRUCarry, z: torch.Tensor, mask: torch.Tensor, stage: torch.Tensor) -> tuple:
        """One report for a batch: ``(x (B, N), L (B, N, N), new carry)``."""
        feats, ref = self.features(carry, z, mask, stage)
        out, hidden = self.gru(torch.relu(self.inp(feats))[:, None, :], carry.hidden)
        x, chol = self.readout(out[:, 0], ref)
        return x, chol, GRUCarry(ref=ref, hidden=hidden, steps=carry.steps + 1)

    def sequence_features(self, z: torch.Tensor, mask: torch.Tensor, stage: torch.Tensor,
                          prior_mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features ``(E, T, F)`` and references ``(E, T)`` of whole episodes (no GRU involved)."""
        carry = self.initial_carry(prior_mean)
        feats, refs = [], []
        for k in range(z.shape[1]):
            f, ref = self.features(carry, z[:, k], mask[:, k], stage[:, k])
            feats.append(f)
            refs.append(ref)
            carry = replace(carry, ref=ref, steps=carry.steps + 1)
        return torch.stack(feats, dim=1), torch.stack(refs, dim=1)

    def sequence(self, z: torch.Tensor, mask: torch.Tensor, stage: torch.Tensor,
                 prior_mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Estimates ``(E, T, N)`` and covariance factors ``(E, T, N, N)`` of whole episodes."""
        feats, refs = self.sequence_features(z, mask, stage, prior_mean)
        out, _ = self.gru(torch.relu(self.inp(feats)))
        return self.readout(out, refs)

    # ------------------------------------------------------------ normalization
    @torch.no_grad()
    def fit_normalization(self, z: torch.Tensor, mask: torch.Tensor, x_true: torch.Tensor,
                          prior_mean: torch.Tensor) -> None:
        """Set the input and output normalization from training episodes ``(E, T, .)`` (a state the
        truth has not, NaN in ``x_true``, gets mean 0 and scale 1)."""
        carry = self.initial_carry(prior_mean)
        z_refs, rates, refs = [], [], []
        for k in range(z.shape[1]):
            ref, rate, z_ref = self.raw_inputs(carry, z[:, k], mask[:, k])
            z_refs.append(z_ref)
            rates.append(rate)
            refs.append(ref)
            carry = replace(carry, ref=ref, steps=carry.steps + 1)
        z_ref, rate, ref = torch.stack(z_refs, 1), torch.stack(rates, 1), torch.stack(refs, 1)
        w = mask.to(DTYPE)
        count = w.sum(dim=(0, 1)).clamp(min=1.0)
        mean = (w * z_ref).sum(dim=(0, 1)) / count
        var = (w * (z_ref - mean) ** 2).sum(dim=(0, 1)) / count
        self.z_mean.copy_(mean)
        self.z_std.copy_(torch.sqrt(var).clamp(min=STD_FLOOR))
        self.rate_mean.copy_(rate.mean().reshape(1))
        self.rate_std.copy_(rate.std().clamp(min=STD_FLOOR).reshape(1))
        target = x_true.clone()
        target[..., self.angle_index] = wrap_angle(x_true[..., self.angle_index] - ref[..., None])
        mean, std = _mean_and_std(target.reshape(-1, target.shape[-1]))
        self.out_mean.copy_(mean)
        self.out_std.copy_(std.clamp(min=STD_FLOOR))


def _mean_and_std(samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and (unbiased) standard deviation of ``samples (K, N)`` per column over the finite
    entries; a column with fewer than two gets 0 and 1."""
    finite = torch.isfinite(samples)
    count = finite.sum(dim=0)
    mean = torch.nanmean(samples, dim=0)
    squares = torch.where(finite, samples - mean, torch.zeros_like(samples)) ** 2
    std = torch.sqrt(squares.sum(dim=0) / (count - 1).clamp(min=1))
    return torch.where(count > 1, mean, 0.0), torch.where(count > 1, std, 1.0)


class GRUEstimator(LearnedEstimator):
    """The GRU as an `Estimator` (batched; a single env's observation is a batch of one).

    ``GRUEstimator.from_env(env)`` loads the shipped checkpoint for the env's id;
    ``from_env(env, checkpoint=PATH)`` another one (see `LearnedEstimator.from_env`).
    The model's f and h are not used; its prior only for the fall-back reference angle.
    ``covariance`` is the Gaussian head's P of the last estimate.
    """

    kind = "gru"
    network_class = GRUNet

    def __init__(self, model: Any, network: GRUNet, checkpoint_path: str | None = None):
        super().__init__(model, network, checkpoint_path)
        self._carry = network.initial_carry(torch.as_tensor(np.array(model.prior_mean), dtype=DTYPE))

    def _initialize(self, rows: np.ndarray) -> None:
        prior = np.array(self.model.prior_mean)
        self._carry = self.network.reset_rows(
            self._carry, torch.as_tensor(np.asarray(rows, dtype=bool)), torch.as_tensor(prior, dtype=DTYPE)
        )
        self._x[rows] = prior[rows]
        self._P[rows] = np.array(self.model.prior_cov)[rows]

    def _predict(self, stage: np.ndarray, restart: np.ndarray) -> None:
        """Nothing to predict: a model-free estimator does all its work in `_update`."""

    @torch.no_grad()
    def _update(self, report: Report) -> None:
        x, chol, self._carry = self.network.step(
            self._carry, torch.as_tensor(report.z, dtype=DTYPE), torch.as_tensor(report.mask),
            torch.as_tensor(report.stage, dtype=torch.long),
        )
        self._x = x.numpy().copy()
        self._P = self.network.covariance(chol).numpy().copy()


__all__ = ["GRUCarry", "GRUEstimator", "GRUNet", "STEPS_SATURATION", "circular_mean"]
