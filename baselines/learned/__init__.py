"""Learned estimators in torch: a model-free GRU and a KalmanNet-style hybrid.

Everything here but `data` needs torch (``pip install torch``, or the ``learn`` extra);
nothing else under `baselines` or `psdse_gym` imports it. The names below are loaded on
first use. Modules:

* `baselines.learned.data`: seeded episode datasets from the native vector env, cached
  atomically with their metadata; train / validation / test splits by seed range (numpy only).
* `baselines.learned.torch_model`: float64 torch versions of the model's f and h.
* `baselines.learned.gru`: `GRUNet` and `GRUEstimator`.
* `baselines.learned.kalmannet`: `KalmanNetNet` and `KalmanNetEstimator`.
* `baselines.learned.checkpoint`: checkpoint files, and the `LearnedEstimator` base that
  loads the right one for an env.
* `baselines.learned.training`: loss, `Trainer` (epochs, truncated BPTT, validation).

``scripts/train.py`` trains either model in one command; ``baselines.evaluate`` scores them
as ``"gru"`` and ``"kalmannet"`` with the checkpoints shipped in ``checkpoints/``.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Public name -> module that defines it (imported on first use, so that
#: ``import baselines.learned.data`` works without torch).
_EXPORTS = {
    "CheckpointError": "checkpoint", "LearnedEstimator": "checkpoint", "load_checkpoint": "checkpoint",
    "shipped_checkpoint": "checkpoint",
    "DatasetError": "data", "EpisodeDataset": "data", "SeedSplits": "data", "cached_dataset": "data",
    "generate_dataset": "data",
    "GRUEstimator": "gru", "GRUNet": "gru",
    "KalmanNetEstimator": "kalmannet", "KalmanNetNet": "kalmannet",
    "ModelStructure": "torch_model", "TorchSystemModel": "torch_model",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
