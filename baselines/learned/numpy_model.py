"""A detailed model's f and h for the torch filters, evaluated by the numpy model.

`TorchSystemModel` is the classical swing model written again in torch, so that KalmanNet
can back-propagate through f and h. The detailed models (GENROU, exciters, governors, their
limits) have no torch version; `NumpyModel` gives KalmanNet the same interface over a
`psdse_gym.detailed_model.DetailedSystemModel`: ``f`` and ``h`` are the numpy model's own
(the same code as the truth and the filters), and the residuals are torch operations (they
carry the gradient of the estimate).

The gradient through f and h (``gradient``). With ``"none"`` (the default) their outputs are
constants of the autograd graph: the gain network still learns end to end through each
truncated-BPTT window along its recurrent state and its features, but a report's prior
``x^-_k = f(x^+_{k-1})`` does not pass the gradient back to the previous update: each gain is
trained to make the report's posterior error small given the prior the filter reached. That
is the Kalman gain's own criterion (in the linear-Gaussian case the gain with the least
posterior error at every report also gives the least at every later one), on the filter's
own rollouts. What it does not see is credit that arrives later through f: a correction of a
state the report does not measure (an unknown input, a model's bias) pays off only in the
reports after it. With ``"averaged"`` or ``"exact"`` f and h are autograd functions whose
backward pass is the vector-Jacobian product with the numpy model's own Jacobians, ``g^T F``
and ``g^T H``: F from `DetailedSystemModel.f_jacobian_averaged` (three derivative evaluations
on N complex rows and an N x N exponential per episode, accurate to a few 1e-5 but where a
limit engages inside the report) or `DetailedSystemModel.f_jacobian` (complex step through
every RK4 sub-step, ``4 x substeps_per_report`` evaluations on N complex rows), H from
`DetailedSystemModel.h_jacobian`. They are evaluated only where a gradient is wanted (an
input that requires one, with autograd on); the estimator's and validation's rollouts, under
``torch.no_grad``, call plain f and h. A row whose f or Jacobian is not finite (a prediction
run off, which `KalmanNetNet.restart_lost` restarts) passes no gradient.

Shapes: ``x (B, N)`` or ``(B, K, N)``; ``stage (B,)`` integer tensor; ``z (B, [K,] m)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from baselines.learned.torch_model import DTYPE, wrap_angle
from psdse_gym.detailed_model import DetailedSystemModel
from psdse_gym.errors import ConfigError
from psdse_gym.model import ModelStructure
from psdse_gym.validation import choice

#: How `NumpyModel` passes the gradient through f and h (see the module docstring).
MODEL_GRADIENTS = ("none", "averaged", "exact")


class NumpyModel:
    """f and h of B episodes of a `DetailedSystemModel` for the torch filters; see the module docstring.

    Parameters
    ----------
    model
        The numpy model. A live env model is read as it stands at every call (its rows are
        rewritten by the env at a reset and when a stage is revealed), so `refresh` and `sync`
        have nothing to copy.
    gradient
        One of `MODEL_GRADIENTS`: whether and with which Jacobian of f the gradient passes
        through f and h (see the module docstring).

    Attributes
    ----------
    model, structure, batch_size
        As given; ``structure = model.structure``; B.
    is_angle
        ``(m,)`` bool tensor: the angle channels.
    angle_index
        ``(n,)`` long tensor: the rotor-angle states.
    """

    def __init__(self, model: DetailedSystemModel, gradient: str = "none"):
        self.model = model
        self.gradient = choice("gradient", gradient, MODEL_GRADIENTS, ConfigError)
        self.structure: ModelStructure = model.structure
        self.is_angle = torch.tensor(self.structure.is_angle, dtype=torch.bool)
        self.angle_index = torch.as_tensor(np.asarray(model.angle_index), dtype=torch.long)

    @property
    def batch_size(self) -> int:
        return int(self.model.batch_size)

    def index(self, rows: torch.Tensor | np.ndarray | slice) -> NumpyModel:
        """The episodes ``rows`` as a new model."""
        if isinstance(rows, torch.Tensor):
            rows = rows.numpy()
        return NumpyModel(self.model.take(rows), self.gradient)

    def refresh(self, model: Any, rows: np.ndarray) -> None:
        """Nothing to copy: the numpy model is read live."""

    def sync(self, model: Any) -> None:
        """Nothing to copy: the numpy model is read live."""

    def f(self, x: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """State after one report interval with the network of ``stage``, ``(B, [K,] N)``.

        The gradient passes as ``gradient`` says, for ``x (B, N)``. An estimate far from any
        operating point may overflow the model: that row comes back non-finite, without
        numpy's warnings (`KalmanNetNet.restart_lost` restarts and counts it).
        """
        if self._wants_gradient(x):
            return _ThroughJacobian.apply(x, stage, self._f_and_jacobian)
        with np.errstate(over="ignore", invalid="ignore"):
            return torch.as_tensor(self.model.f(_numpy(x), _numpy(stage)), dtype=DTYPE)

    def h(self, x: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """Noise-free measurements ``(B, [K,] m)`` of ``x`` in ``stage`` (gradient and overflow as in `f`)."""
        if self._wants_gradient(x):
            return _ThroughJacobian.apply(x, stage, self._h_and_jacobian)
        with np.errstate(over="ignore", invalid="ignore"):
            return torch.as_tensor(self.model.h(_numpy(x), _numpy(stage)), dtype=DTYPE)

    def _f_and_jacobian(self, x: np.ndarray, stage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f and F, F by the Jacobian ``gradient`` names."""
        jacobian = self.model.f_jacobian_averaged if self.gradient == "averaged" else self.model.f_jacobian
        return jacobian(x, stage)

    def _h_and_jacobian(self, x: np.ndarray, stage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h and H."""
        return self.model.h(x, stage), self.model.h_jacobian(x, stage)

    def _wants_gradient(self, x: torch.Tensor) -> bool:
        if self.gradient == "none" or not (torch.is_grad_enabled() and x.requires_grad):
            return False
        if x.dim() != 2:
            raise ConfigError(f"the gradient through f and h is for states (B, N); got shape {tuple(x.shape)}")
        return True

    def residual_z(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``a - b`` for measurement vectors, angle channels wrapped to (-pi, pi]."""
        r = a - b
        return torch.where(self.is_angle, wrap_angle(r), r)

    def residual_x(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``a - b`` for states, rotor-angle entries wrapped to (-pi, pi]."""
        r = a - b
        return r.index_copy(-1, self.angle_index, wrap_angle(r[..., self.angle_index]))


def _numpy(a: torch.Tensor) -> np.ndarray:
    return a.detach().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)


def _finite_rows(value: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
    """``jacobian (B, ., N)`` with the rows where it or ``value (B, .)`` is not finite zeroed (no gradient)."""
    finite = np.isfinite(value).all(axis=-1) & np.isfinite(jacobian).all(axis=(-2, -1))
    return np.where(finite[:, None, None], jacobian, 0.0)


class _ThroughJacobian(torch.autograd.Function):
    """A numpy function with its Jacobian, ``value_and_jacobian(x, stage) -> (y (B, .), J (B, ., N))``,
    as a torch function whose backward is ``g^T J``."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, stage: torch.Tensor, value_and_jacobian) -> torch.Tensor:
        with np.errstate(over="ignore", invalid="ignore"):
            value, jac = value_and_jacobian(_numpy(x), _numpy(stage))
        ctx.save_for_backward(torch.as_tensor(_finite_rows(value, jac), dtype=DTYPE))
        return torch.as_tensor(value, dtype=DTYPE)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        (jac,) = ctx.saved_tensors
        return (grad[:, None, :] @ jac)[:, 0], None, None
