"""Fixtures of the learned-estimator tests: tiny datasets and tiny trained checkpoints.

Everything is small (episodes of `TINY_LENGTH_S`, a handful of them, narrow networks) so
the suite stays fast. torch is imported inside the fixtures only: the test modules call
``pytest.importorskip("torch")`` first, so without torch they are skipped, not broken.
"""

from __future__ import annotations

import pytest
from tiny_helpers import TINY_ENV, TINY_KWARGS, TINY_TRAIN, TINY_VALIDATION, tiny_config


@pytest.fixture(scope="session")
def tiny_splits():
    from baselines.learned.data import SeedSplits

    return SeedSplits.default(TINY_TRAIN, TINY_VALIDATION)


@pytest.fixture(scope="session")
def tiny_data(tiny_splits):
    """``(train, validation)`` datasets of the tiny env (generated once per session)."""
    from baselines.learned.data import generate_dataset

    return (
        generate_dataset(TINY_ENV, tiny_splits.train, TINY_KWARGS),
        generate_dataset(TINY_ENV, tiny_splits.validation, TINY_KWARGS),
    )


@pytest.fixture(scope="session", params=["gru", "kalmannet"])
def tiny_trainer(request, tiny_data):
    """A `Trainer` of each kind after one epoch on the tiny data."""
    from baselines.learned.training import Trainer

    trainer = Trainer(tiny_config(request.param), *tiny_data)
    trainer.train_epoch(1)
    return trainer


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """One intra-op thread: the tiny tensors gain nothing from more, and the CPUs are shared."""
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)
