"""A detailed model's f and h for the torch filters, evaluated by the numpy model outside autograd.

`TorchSystemModel` is the classical swing model written again in torch, so that KalmanNet
can back-propagate through f and h. The detailed models (GENROU, exciters, governors, their
limits) have no torch version; `NumpyModel` gives KalmanNet the same interface over a
`psdse_gym.detailed_model.DetailedSystemModel`: ``f`` and ``h`` are the numpy model's own
(the same code as the truth and the filters), their outputs are constants of the autograd
graph, and the residuals are torch operations (they carry the gradient of the estimate).

What that means for training. The gain network still learns end to end through each
truncated-BPTT window along its recurrent state and its features, but a report's prior
``x^-_k = f(x^+_{k-1})`` does not pass the gradient back to the previous update: each gain is
trained to make the report's posterior error small given the prior the filter reached. That
is the Kalman gain's own criterion (in the linear-Gaussian case the gain with the least
posterior error at every report also gives the least at every later one), on the filter's
own rollouts. What it does not see is credit that arrives later through f: a correction of a
state the report does not measure (an unknown input, a model's bias) pays off only in the
reports after it. Back-propagating through f would need its Jacobian at every report and
episode (N complex-step evaluations of f: 52 on Kundur's exact model, 123 on the 39-bus one),
which multiplies the cost of a training step by about that factor.

Shapes: ``x (B, N)`` or ``(B, K, N)``; ``stage (B,)`` integer tensor; ``z (B, [K,] m)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from baselines.learned.torch_model import DTYPE, wrap_angle
from psdse_gym.detailed_model import DetailedSystemModel
from psdse_gym.model import ModelStructure


class NumpyModel:
    """f and h of B episodes of a `DetailedSystemModel` for the torch filters; see the module docstring.

    Parameters
    ----------
    model
        The numpy model. A live env model is read as it stands at every call (its rows are
        rewritten by the env at a reset and when a stage is revealed), so `refresh` and `sync`
        have nothing to copy.

    Attributes
    ----------
    model, structure, batch_size
        As given; ``structure = model.structure``; B.
    is_angle
        ``(m,)`` bool tensor: the angle channels.
    angle_index
        ``(n,)`` long tensor: the rotor-angle states.
    """

    def __init__(self, model: DetailedSystemModel):
        self.model = model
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
        return NumpyModel(self.model.take(rows))

    def refresh(self, model: Any, rows: np.ndarray) -> None:
        """Nothing to copy: the numpy model is read live."""

    def sync(self, model: Any) -> None:
        """Nothing to copy: the numpy model is read live."""

    def f(self, x: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """State after one report interval with the network of ``stage``, ``(B, [K,] N)`` (no gradient).

        An estimate far from any operating point may overflow the model: that row comes back
        non-finite, without numpy's warnings (`KalmanNetNet.restart_lost` restarts and counts it).
        """
        with np.errstate(over="ignore", invalid="ignore"):
            return torch.as_tensor(self.model.f(_numpy(x), _numpy(stage)), dtype=DTYPE)

    def h(self, x: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """Noise-free measurements ``(B, [K,] m)`` of ``x`` in ``stage`` (no gradient; overflow as in `f`)."""
        with np.errstate(over="ignore", invalid="ignore"):
            return torch.as_tensor(self.model.h(_numpy(x), _numpy(stage)), dtype=DTYPE)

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
