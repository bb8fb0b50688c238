"""Training of the learned estimators: loss, epochs, validation, checkpoint payloads.

`Trainer` owns a network, its Adam optimizer and the train / validation datasets. One epoch
visits the training episodes in a seeded random order (the order of epoch e is drawn from
``default_rng([seed, e])``, so a resumed run visits them exactly as an uninterrupted one)
in mini-batches:

* GRU: whole episodes through the GRU (full back-propagation through time, one optimizer
  step per mini-batch);
* KalmanNet: the filter runs through each episode, with truncated back-propagation through
  time: every `TrainConfig.tbptt_steps` reports the loss of the window is back-propagated,
  the optimizer steps, and the filter's carry is detached before it goes on.

The loss has two terms. The estimate's: the mean over reports and states of the squared
error, angles wrapped, each state scaled by `baselines.learned.gaussian.error_scale` (1e-3 rad,
1e-2 rad/s, 1e-3 pu for a detailed model's other states; about the errors of a good filter, so
the kinds weigh alike; `sequence_loss`), states the truth has not left out. The covariance's:
the Gaussian negative log-likelihood of those errors under the network's covariance, per
state dimension, with the errors detached (`covariance_loss`), weighted by
`TrainConfig.nll_weight`: the covariance head learns the spread of the errors the estimate
makes, and the estimate is not pulled towards where the NLL is cheap (see
`baselines.learned.gaussian`). The learning rate follows a cosine from ``lr`` down to
``lr * LR_FINAL_FRACTION`` over the configured epochs.

Validation runs the same batched step code the estimators use in the harness on the
validation episodes and scores it with `psdse_gym.metrics` (pooled RMSE of angles and
speeds, mean NEES and the Gaussian NLL per report), so its numbers are those
`psdse_harness.evaluate` reports on the same seeds; `baseline_validation` scores the UKF (or
another built-in) there for comparison.

Reproducibility: a run is a function of its `TrainConfig` (the seed included) and the
datasets (themselves functions of the env and the seeds), bit for bit on one machine with
one torch thread; a resumed run continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np
import torch

import psdse_gym
from psdse_gym import metrics
from psdse_gym.errors import PsdseError
from psdse_gym.validation import choice, integer, real
from psdse_gym.dynamics.state import state_error
from baselines.learned.checkpoint import CHECKPOINT_FORMAT, CheckpointError
from baselines.learned.gaussian import error_scale, gaussian_nll
from baselines.learned.networks import build_network
from psdse_gym.atomic import atomic_open
from psdse_harness.datasets import EpisodeDataset
from psdse_gym.envs.registration import NON_ENV_KWARGS, canonical_env_kwargs, is_detailed, registered_kwargs
from baselines.learned.gru import GRUNet
from baselines.learned.kalmannet import KalmanNetNet
from baselines.learned.numpy_model import MODEL_GRADIENTS, NumpyModel
from baselines.learned.torch_model import DTYPE, TorchSystemModel, wrap_angle
from psdse_gym.model import ModelStructure

logger = logging.getLogger(__name__)

#: The learning rate ends the cosine schedule at this fraction of its start.
LR_FINAL_FRACTION = 0.05
#: Default hidden width per model kind.
DEFAULT_HIDDEN = {"gru": 128, "kalmannet": 64}


def save_checkpoint(path: str | Path, payload: Mapping[str, Any]) -> Path:
    """``torch.save`` ``payload`` to ``path`` atomically (temporary file + rename)."""
    path = Path(path)
    with atomic_open(path, "wb") as handle:
        torch.save(dict(payload), handle)
    return path


class TrainingError(PsdseError):
    """A training run is configured wrongly."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (stored in its checkpoints)."""

    model: str = "kalmannet"
    """``"gru"`` or ``"kalmannet"``."""
    env_id: str = "psdse_gym/WSCC9-v1"
    """Registered env id the episodes come from."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra ``gym.make_vec`` kwargs (JSON types)."""
    episodes: int = 256
    """Training episodes (seeds from `psdse_harness.datasets.TRAIN_SEED_START`)."""
    validation_episodes: int = 32
    """Validation episodes (seeds from `psdse_harness.datasets.VALIDATION_SEED_START`)."""
    epochs: int = 10
    """Epochs (passes over the training episodes)."""
    seed: int = 0
    """Seed of the weights' initialization and of the episode order."""
    batch_size: int = 32
    """Episodes per mini-batch."""
    lr: float = 1e-3
    """Initial learning rate (Adam)."""
    hidden_size: int = 0
    """Hidden width (0: `DEFAULT_HIDDEN` of the model)."""
    num_layers: int = 1
    """GRU layers (GRU model only)."""
    tbptt_steps: int = 60
    """Reports per truncated-BPTT window (KalmanNet only)."""
    grad_clip: float = 1.0
    """Max global gradient norm."""
    gain_init_episodes: int = 16
    """Training episodes whose EKF gains initialize the KalmanNet output (0: no EKF warm start)."""
    nll_weight: float = 1.0
    """Weight of the covariance head's Gaussian NLL (per state dimension) beside the scaled MSE."""
    model_gradient: str = "none"
    """KalmanNet on a detailed env: whether the gradient passes through the numpy model's f and h,
    and with which Jacobian of f (`baselines.learned.numpy_model.MODEL_GRADIENTS`). A classical
    env's torch model always passes it."""

    def __post_init__(self) -> None:
        choice("model", self.model, tuple(sorted(DEFAULT_HIDDEN)), TrainingError)
        for name in ("episodes", "validation_episodes", "epochs", "batch_size", "tbptt_steps", "num_layers"):
            integer(name, getattr(self, name), TrainingError, low=1)
        for name in ("seed", "hidden_size", "gain_init_episodes"):
            integer(name, getattr(self, name), TrainingError, low=0)
        real("lr", self.lr, TrainingError, low=0.0, low_open=True)
        real("grad_clip", self.grad_clip, TrainingError, low=0.0, low_open=True)
        if not isinstance(self.env_kwargs, dict):
            raise TrainingError(f"env_kwargs must be a dict, got {type(self.env_kwargs).__name__}")
        real("nll_weight", self.nll_weight, TrainingError, low=0.0)
        choice("model_gradient", self.model_gradient, MODEL_GRADIENTS, TrainingError)
        if self.model_gradient != "none" and not (self.model == "kalmannet" and is_detailed(self.env_id)):
            why = "has no model to pass it through" if self.model == "gru" else "passes it through its torch model"
            raise TrainingError(
                f"model_gradient={self.model_gradient!r} applies to KalmanNet on a detailed env (the numpy model's "
                f"f and h); {self.model} on {self.env_id} {why}"
            )

    @property
    def hidden(self) -> int:
        return self.hidden_size or DEFAULT_HIDDEN[self.model]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def batch_tensors(data: EpisodeDataset, template: Any = None, model_gradient: str = "none") -> dict[str, Any]:
    """The dataset as torch tensors, with its model: a `TorchSystemModel` of a classical env's
    episodes; a `NumpyModel` of a detailed env's, on ``template``'s system (`detailed_template`;
    None: no model, which the GRU does not need), passing the gradient as ``model_gradient`` says."""
    structure = ModelStructure.from_dict(data.structure)
    if not structure.state_kinds:
        model: Any = TorchSystemModel(structure, data.model)
    elif template is not None:
        if template.structure != structure:
            raise TrainingError("the dataset's model structure differs from its env's made with the same kwargs today "
                                "(a dataset from another version of the env)")
        model = NumpyModel(template.with_episode_arrays(data.model), model_gradient)
    else:
        model = None
    return {
        "z": torch.as_tensor(data.z, dtype=DTYPE), "mask": torch.as_tensor(data.mask),
        "stage": torch.as_tensor(data.stage, dtype=torch.long), "x_true": torch.as_tensor(data.x_true, dtype=DTYPE),
        "prior_mean": torch.as_tensor(data.prior_mean, dtype=DTYPE), "model": model, "structure": structure,
    }


def detailed_template(env_id: str, env_kwargs: Mapping[str, Any]) -> Any:
    """The `DetailedSystemModel` of a detailed env (its estimator's system, a batch of one) that a
    dataset's stored episode arrays go on."""
    env = gym.make(env_id, **{k: v for k, v in env_kwargs.items() if k not in NON_ENV_KWARGS})
    try:
        return env.unwrapped.model
    finally:
        env.close()


def sequence_loss(x_hat: torch.Tensor, x_true: torch.Tensor, structure: ModelStructure | None = None) -> torch.Tensor:
    """Mean squared scaled error (see the module docstring) over every scored entry of ``(..., N)``.

    ``structure`` gives the state layout (default: the classical ``[delta (n), Delta omega (n)]``
    of ``N = 2n``); a NaN in ``x_true`` (a state the truth has not) is not scored.
    """
    white = _state_error(x_hat, x_true, structure) / _loss_scale(x_true, structure)
    scored = torch.isfinite(white)
    return torch.where(scored, white, torch.zeros_like(white)).pow(2).sum() / scored.sum()


def covariance_loss(
    x_hat: torch.Tensor, x_true: torch.Tensor, chol: torch.Tensor, structure: ModelStructure | None = None
) -> torch.Tensor:
    """Mean Gaussian NLL per state dimension (nats) of the detached errors under the factors ``chol``.

    ``x_hat, x_true (..., N)``, ``chol (..., N, N)`` in units of
    `baselines.learned.gaussian.error_scale`; ``structure`` as in `sequence_loss`. Only the
    covariance head learns from it: the errors are cut from the graph. With states the truth has
    not (NaN columns of ``x_true``) it is the NLL of the scored states' marginal.
    """
    errors = _state_error(x_hat.detach(), x_true, structure)
    scale = _loss_scale(x_true, structure)
    scored = torch.isfinite(x_true).reshape(-1, x_true.shape[-1]).all(dim=0)
    if not scored.all():
        index = scored.nonzero()[:, 0]
        block = (chol @ chol.transpose(-1, -2))[..., index[:, None], index]
        factor, info = torch.linalg.cholesky_ex(block)
        # A block that is not positive definite (a factor gone non-finite) gives NaN: its window takes no step.
        chol = torch.where((info == 0)[..., None, None], factor, torch.full_like(factor, float("nan")))
        errors, scale = errors[..., index], scale[index]
    return gaussian_nll(errors, chol, scale).mean() / errors.shape[-1]


def _loss_scale(x_true: torch.Tensor, structure: ModelStructure | None) -> torch.Tensor:
    """The scale of each state (`baselines.learned.gaussian.error_scale`) ``(N,)``."""
    if structure is None:  # the classical layout: n angles, then n speeds
        n = x_true.shape[-1] // 2
        return error_scale(("angle",) * n + ("speed",) * n)
    return error_scale(structure.kinds_of_states, structure.speed_unit_rad_s)


def _state_error(x_hat: torch.Tensor, x_true: torch.Tensor, structure: ModelStructure | None = None) -> torch.Tensor:
    """``x_hat - x_true`` with the angle entries wrapped (`psdse_gym.dynamics.state.state_error` in torch)."""
    diff = x_hat - x_true
    angles = torch.arange(x_true.shape[-1] // 2) if structure is None else torch.as_tensor(structure.angle_index)
    return diff.index_copy(-1, angles, wrap_angle(diff[..., angles]))


def ekf_median_gain(env_id: str, env_kwargs: Mapping[str, Any], seeds: range) -> np.ndarray:
    """Median over episodes and reports of the EKF's gain ``(2n, m)`` on episodes ``seeds``."""
    from baselines.ekf import EKF

    envs = gym.make_vec(env_id, num_envs=len(seeds), vectorization_mode="vector_entry_point", **dict(env_kwargs))
    try:
        obs, info = envs.reset(seed=seeds.start)
        ekf = EKF.from_env(envs)
        gains = []
        for k in range(envs.unwrapped.n_reports):
            action = ekf.reset(obs, info) if k == 0 else ekf.estimate(obs)
            gains.append(ekf.K.copy())
            obs, *_ = envs.step(action)
    finally:
        envs.close()
    return np.median(np.stack(gains, axis=1), axis=(0, 1))


def new_network(config: TrainConfig, train: Mapping[str, Any], train_seeds: range) -> torch.nn.Module:
    """A fresh network for ``config`` with its normalization fitted on the training tensors."""
    torch.manual_seed(config.seed)
    structure = train["structure"]
    if config.model == "gru":
        net: torch.nn.Module = GRUNet(structure, config.hidden, config.num_layers)
        net.fit_normalization(train["z"], train["mask"], train["x_true"], train["prior_mean"])
    else:
        net = KalmanNetNet(structure, config.hidden)
        net.fit_normalization(train["z"], train["mask"], train["x_true"], train["model"].is_angle)
        if config.gain_init_episodes > 0:
            count = min(config.gain_init_episodes, len(train_seeds))
            seeds = range(train_seeds.start, train_seeds.start + count)
            gain = ekf_median_gain(config.env_id, config.env_kwargs, seeds)
            net.set_initial_gain(torch.as_tensor(gain, dtype=DTYPE))
    return net


def learning_rate(config: TrainConfig, epoch: int) -> float:
    """Cosine schedule: ``lr`` at epoch 1 down to ``lr * LR_FINAL_FRACTION`` at the last."""
    progress = 0.0 if config.epochs <= 1 else (epoch - 1) / (config.epochs - 1)
    low = config.lr * LR_FINAL_FRACTION
    return low + 0.5 * (config.lr - low) * (1.0 + math.cos(math.pi * progress))


class Trainer:
    """A network, its optimizer and its data; see the module docstring.

    Parameters
    ----------
    config
        The run's `TrainConfig`.
    train, validation
        The datasets (episodes of ``config.env_id``).
    network
        An existing network (resume); default: `new_network`.
    optimizer_state
        Adam's state to continue from (resume).
    """

    def __init__(self, config: TrainConfig, train: EpisodeDataset, validation: EpisodeDataset,
                 network: torch.nn.Module | None = None, optimizer_state: Mapping[str, Any] | None = None):
        self.config = config
        self.train_data, self.validation_data = train, validation
        template = None
        if config.model == "kalmannet" and is_detailed(config.env_id):
            template = detailed_template(config.env_id, config.env_kwargs)
        self.train = batch_tensors(train, template, config.model_gradient)
        self.validation = batch_tensors(validation, template, config.model_gradient)
        train_seeds = range(int(train.seeds[0]), int(train.seeds[-1]) + 1)
        self.network = network if network is not None else new_network(config, self.train, train_seeds)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=config.lr)
        #: KalmanNet rows restarted from the prior after a lost prediction (not finite, or run
        #: off; `KalmanNetNet.restart_lost`), and training windows whose loss or gradient was not
        #: finite (no optimizer step), in the last `train_epoch`.
        self.restarts = 0
        self.skipped_windows = 0
        if optimizer_state is not None:
            self.optimizer.load_state_dict(optimizer_state)

    # ------------------------------------------------------------ running the network
    def loss(self, x_hat: torch.Tensor, x_true: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
        """The training loss: `sequence_loss` + ``nll_weight`` `covariance_loss`."""
        structure = self.network.structure
        loss = sequence_loss(x_hat, x_true, structure)
        if self.config.nll_weight > 0:
            loss = loss + self.config.nll_weight * covariance_loss(x_hat, x_true, chol, structure)
        return loss

    def _rollout(self, tensors: Mapping[str, Any], rows: torch.Tensor,
                 on_window: Callable[[torch.Tensor], None] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Estimates ``(b, T, 2n)`` and covariance factors ``(b, T, 2n, 2n)`` of episodes ``rows``;
        ``on_window(loss)`` after each BPTT window."""
        z, mask, stage = tensors["z"][rows], tensors["mask"][rows], tensors["stage"][rows]
        prior = tensors["prior_mean"][rows]
        net = self.network
        if isinstance(net, GRUNet):
            x, chol = net.sequence(z, mask, stage, prior)
            if on_window is not None:
                on_window(self.loss(x, tensors["x_true"][rows], chol))
            return x, chol
        model = tensors["model"].index(rows)
        carry = net.initial_carry(prior)
        stage_prev = stage[:, 0]
        window = self.config.tbptt_steps if on_window is not None else z.shape[1]
        out, out_chol = [], []
        for start in range(0, z.shape[1], window):
            stop = min(start + window, z.shape[1])
            xs, chols, carry, restarts = net.run(model, carry, z[:, start:stop], mask[:, start:stop],
                                                 stage[:, start:stop], stage_prev, prior)
            if on_window is not None:
                self.restarts += restarts
                on_window(self.loss(xs, tensors["x_true"][rows, start:stop], chols))
                carry = carry.detach()
                xs, chols = xs.detach(), chols.detach()
            stage_prev = stage[:, stop - 1]
            out.append(xs)
            out_chol.append(chols)
        return torch.cat(out, dim=1), torch.cat(out_chol, dim=1)

    def train_epoch(self, epoch: int, progress: Any = None) -> float:
        """One pass over the training episodes (``epoch`` 1-based); returns the mean window loss."""
        config = self.config
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(config, epoch)
        self.network.train()
        order = np.random.default_rng([config.seed, epoch]).permutation(len(self.train_data))
        losses: list[float] = []
        self.restarts = self.skipped_windows = 0

        def step(loss: torch.Tensor) -> None:
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(self.network.parameters(), config.grad_clip)
            if not (torch.isfinite(loss) and torch.isfinite(norm)):  # one bad window must not spoil the weights
                self.skipped_windows += 1
                return
            self.optimizer.step()
            losses.append(float(loss.detach()))

        for start in range(0, len(order), config.batch_size):
            rows = torch.as_tensor(order[start:start + config.batch_size])
            self._rollout(self.train, rows, on_window=step)
            if progress is not None:
                progress.update(len(rows))
        self.network.eval()
        if self.restarts or self.skipped_windows:
            logger.warning("epoch %d: %d rollout rows restarted from the prior after a lost prediction, "
                           "%d windows without a step (loss or gradient not finite)", epoch, self.restarts,
                           self.skipped_windows)
        return float(np.mean(losses)) if losses else float("nan")

    @torch.no_grad()
    def predict(self, tensors: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Estimates ``(E, T, 2n)`` and covariances ``(E, T, 2n, 2n)`` (rad, rad/s) of every
        episode of ``tensors`` (eval mode, no gradients)."""
        x, chol = self._predict_factors(tensors)
        return x.numpy(), self.network.covariance(chol).numpy()

    @torch.no_grad()
    def _predict_factors(self, tensors: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        self.network.eval()
        e = tensors["z"].shape[0]
        parts = [self._rollout(tensors, torch.arange(s, min(s + self.config.batch_size, e)))
                 for s in range(0, e, self.config.batch_size)]
        return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])

    def validate(self) -> dict[str, float]:
        """Loss, RMSE, NEES and NLL on the validation episodes (the harness's definitions)."""
        x, chol = self._predict_factors(self.validation)
        estimates, cov = x.numpy(), self.network.covariance(chol).numpy()
        x_true = self.validation_data.x_true
        structure = self.network.structure
        errors = state_error(estimates, x_true, structure.angle_index)
        # A detailed model's speeds are in pu and it may hold states the truth has not (NaN).
        delta, omega = metrics.angle_and_speed_rmse(np.concatenate(
            [errors[..., structure.angle_index], errors[..., structure.speed_index] * structure.speed_unit_rad_s], -1
        ))
        scored = np.flatnonzero(np.all(np.isfinite(x_true), axis=(0, 1)))
        nees, nll = metrics.nees_and_nll(errors[..., scored], cov[..., scored[:, None], scored])
        with torch.no_grad():
            loss = float(self.loss(x, torch.as_tensor(x_true), chol))
        return {"val_loss": loss, "val_rmse_delta_deg": float(np.rad2deg(delta)), "val_rmse_omega_rad_s": omega,
                "val_nees_mean": metrics.mean_nees(nees), "val_nll": metrics.mean_nll(nll)}

    # ------------------------------------------------------------ checkpoints
    def payload(self, epoch: int, history: list[dict[str, Any]], training: Mapping[str, Any],
                with_optimizer: bool = True) -> dict[str, Any]:
        """The checkpoint dict (see `baselines.learned.checkpoint`) after ``epoch``."""
        env_kwargs = {**registered_kwargs(self.config.env_id), **self.config.env_kwargs}
        out = {
            "format": CHECKPOINT_FORMAT, "kind": self.config.model, "psdse_gym_version": psdse_gym.__version__,
            "torch_version": str(torch.__version__), "env_id": self.config.env_id,
            "env_kwargs": canonical_env_kwargs(env_kwargs), "network": self.network.config(),
            "state_dict": {k: v.detach().clone() for k, v in self.network.state_dict().items()},
            "epoch": int(epoch), "history": [dict(h) for h in history],
            "training": {**dict(training), "config": self.config.to_dict()},
        }
        if with_optimizer:
            out["optimizer"] = self.optimizer.state_dict()
        return out

    @classmethod
    def from_checkpoint(
        cls, ckpt: Mapping[str, Any], train: EpisodeDataset, validation: EpisodeDataset, where: str = "checkpoint"
    ) -> Trainer:
        """Continue a run from a training checkpoint (network, optimizer, config); `CheckpointError`
        naming ``where`` (the file) if it lacks the training config or the optimizer state."""
        training = ckpt.get("training")
        config = training.get("config") if isinstance(training, Mapping) else None
        if not isinstance(config, Mapping):
            raise CheckpointError(f"{where} holds no training config (training.config): it cannot be resumed")
        if not isinstance(ckpt.get("optimizer"), Mapping):
            raise CheckpointError(
                f"{where} holds no optimizer state: it is an exported checkpoint, not a training one (last.pt)"
            )
        try:
            train_config = TrainConfig(**config)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{where}: its training config is not this code's ({exc})") from None
        network = build_network(ckpt, where)
        try:
            return cls(train_config, train, validation, network=network, optimizer_state=ckpt["optimizer"])
        except (KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{where}: its optimizer state does not fit the network ({exc})") from None


def baseline_validation(
    env_id: str, env_kwargs: Mapping[str, Any], seeds: range, estimator: str = "ukf"
) -> dict[str, float]:
    """A built-in estimator's RMSE on the validation episodes (through `psdse_harness.evaluate`)."""
    from psdse_harness.evaluate import evaluate

    start = time.perf_counter()
    results = evaluate(env_id, [estimator], episodes=len(seeds), seed=seeds.start, **dict(env_kwargs))
    result = results.estimators[estimator]
    logger.info("%s on %d validation episodes took %.1f s", estimator, len(seeds), time.perf_counter() - start)
    return {"rmse_delta_deg": result.rmse_delta_deg, "rmse_omega_rad_s": result.rmse_omega_rad_s}
