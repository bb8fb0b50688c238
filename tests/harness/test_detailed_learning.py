"""The learned estimators' data path on a detailed env: a dataset in the estimator model's state
layout, the GRU trained on it and run by the harness; KalmanNet refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from psdse_gym.detailed_model import NOT_THE_PLANTS
from psdse_harness.datasets import EpisodeDataset, generate_dataset

ENV = "psdse_gym/Kundur-Clean-v1"
#: The unknown-input model (32 states): its P_m states are not the plant's, so the truth has NaN there.
KWARGS = {"estimator_model": "unknown-input", "episode_length_s": 0.5}
TRAIN, VALIDATION = range(1_000_000, 1_000_004), range(900_000, 900_002)


@pytest.fixture(scope="module")
def detailed_data():
    return generate_dataset(ENV, TRAIN, KWARGS), generate_dataset(ENV, VALIDATION, KWARGS)


def test_a_detailed_dataset_holds_the_estimator_models_state(detailed_data, tmp_path):
    import gymnasium as gym

    train, _ = detailed_data
    model = gym.make(ENV, **KWARGS).unwrapped.model
    assert train.x_true.shape == (4, 30, model.n_states) and train.prior_mean.shape == (4, model.n_states)
    unscored = np.array([name.rsplit(".", 1)[1] in NOT_THE_PLANTS["unknown-input"] for name in model.state_names])
    assert unscored.sum() == 4  # one P_m per machine
    assert np.isnan(train.x_true[..., unscored]).all() and np.isfinite(train.x_true[..., ~unscored]).all()
    assert train.structure["state_kinds"] == list(model.state_kinds)
    loaded = EpisodeDataset.load(train.save(tmp_path / "kundur.npz"))
    np.testing.assert_array_equal(loaded.x_true, train.x_true)  # NaN where NaN


def test_the_gru_trains_on_a_detailed_env_and_the_harness_scores_it(detailed_data, tmp_path):
    torch = pytest.importorskip("torch")
    from psdse_harness.evaluate import evaluate
    from psdse_harness.training import TrainConfig, Trainer, save_checkpoint, sequence_loss

    config = TrainConfig(model="gru", env_id=ENV, env_kwargs=dict(KWARGS), episodes=len(TRAIN),
                         validation_episodes=len(VALIDATION), epochs=3, seed=0, batch_size=2, hidden_size=16, lr=3e-3)
    trainer = Trainer(config, *detailed_data)

    def train_loss() -> float:
        estimates, _ = trainer.predict(trainer.train)
        return float(sequence_loss(torch.as_tensor(estimates), trainer.train["x_true"], trainer.network.structure))

    before = train_loss()
    for epoch in range(1, 4):
        trainer.train_epoch(epoch)
    assert np.isfinite(before) and train_loss() < before
    scores = trainer.validate()
    assert all(np.isfinite(v) for v in scores.values()), scores

    path = save_checkpoint(tmp_path / "gru.pt", trainer.payload(3, [], {"command": "test"}))
    result = evaluate(ENV, {"mine": _checkpoint_factory(path)},
                      episodes=2, seed=VALIDATION.start, **KWARGS).estimators["mine"]
    assert result.nees_dof == 28  # the scored states: every state but the four P_m
    assert result.rmse_delta_deg == pytest.approx(scores["val_rmse_delta_deg"], rel=1e-9)
    assert np.isfinite(result.nees_mean) and result.divergence_rate == 0.0


def _checkpoint_factory(path):
    from baselines.learned.gru import GRUEstimator

    return lambda env: GRUEstimator.from_env(env, checkpoint=path)
