"""Tests of `psdse_harness.training` and ``scripts/train.py``: learning, resuming, outputs.

References: the loss before and after a few steps on the same tiny data; an uninterrupted
run for a resumed one (same weights bit for bit: the episode order of each epoch is drawn
from the seed and the epoch, and Adam's state travels in the checkpoint).
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from baselines.learned.checkpoint import load_checkpoint  # noqa: E402
from psdse_harness.training import save_checkpoint  # noqa: E402
from psdse_harness.training import (  # noqa: E402
    LR_FINAL_FRACTION, TrainConfig, Trainer, covariance_loss, learning_rate, sequence_loss,
)
from learned_helpers import TINY_ENV, TINY_HIDDEN, TINY_LENGTH_S, TINY_TRAIN, TINY_VALIDATION, tiny_config  # noqa: E402
from script_helpers import load_script  # noqa: E402

KINDS = ["gru", "kalmannet"]
#: Epochs of the "loss goes down" check.
LEARNING_EPOCHS = 3
ROUND_OFF = 1e-12


def _train_loss(trainer: Trainer) -> float:
    estimates, _ = trainer.predict(trainer.train)
    return float(sequence_loss(torch.as_tensor(estimates), trainer.train["x_true"]))


@pytest.mark.parametrize("kind", KINDS)
def test_a_few_training_steps_lower_the_loss(kind, tiny_data):
    trainer = Trainer(tiny_config(kind, epochs=LEARNING_EPOCHS), *tiny_data)
    before = _train_loss(trainer)
    for epoch in range(1, LEARNING_EPOCHS + 1):
        trainer.train_epoch(epoch)
    assert _train_loss(trainer) < before


#: KalmanNet's resume in the slow set: the resume code is the same for both kinds, and four
#: KalmanNet epochs (backpropagation through its RK4 sub-steps) cost seconds.
@pytest.mark.parametrize("kind", ["gru", pytest.param("kalmannet", marks=pytest.mark.slow)])
def test_resuming_from_a_checkpoint_continues_the_same_run(kind, tiny_data, tmp_path):
    straight = Trainer(tiny_config(kind), *tiny_data)
    straight.train_epoch(1)
    straight.train_epoch(2)
    first = Trainer(tiny_config(kind), *tiny_data)
    first.train_epoch(1)
    path = save_checkpoint(tmp_path / "last.pt", first.payload(1, [{"epoch": 1}], {"command": "test"}))
    ckpt = load_checkpoint(path, kind)
    assert ckpt["epoch"] == 1
    resumed = Trainer.from_checkpoint(ckpt, *tiny_data)
    resumed.train_epoch(ckpt["epoch"] + 1)
    for (name, a), b in zip(straight.network.state_dict().items(), resumed.network.state_dict().values()):
        np.testing.assert_array_equal(b.numpy(), a.numpy(), err_msg=name)


def test_resuming_an_exported_checkpoint_is_refused_by_name(tiny_data, tmp_path):
    from baselines.learned.checkpoint import CheckpointError

    trainer = Trainer(tiny_config("gru"), *tiny_data)
    payload = trainer.payload(1, [{"epoch": 1}], {"command": "test"})
    payload.pop("optimizer")  # what --export writes
    ckpt = load_checkpoint(save_checkpoint(tmp_path / "exported.pt", payload), "gru")
    with pytest.raises(CheckpointError, match=r"exported\.pt holds no optimizer state: it is an exported checkpoint"):
        Trainer.from_checkpoint(ckpt, *tiny_data, where=f"checkpoint {tmp_path / 'exported.pt'}")


def test_learning_rate_follows_the_cosine():
    config = TrainConfig(model="gru", epochs=5, lr=1e-3)
    assert learning_rate(config, 1) == pytest.approx(1e-3, rel=ROUND_OFF)
    assert learning_rate(config, 5) == pytest.approx(1e-3 * LR_FINAL_FRACTION, rel=ROUND_OFF)
    assert learning_rate(config, 3) == pytest.approx(1e-3 * (1 + LR_FINAL_FRACTION) / 2, rel=ROUND_OFF)


def test_loss_wraps_angle_errors():
    truth = torch.zeros(1, 2, 6, dtype=torch.float64)
    turned = truth.clone()
    turned[..., :3] += 2 * math.pi
    assert float(sequence_loss(turned, truth)) == pytest.approx(0.0, abs=ROUND_OFF)


def test_the_covariance_loss_trains_the_covariance_only():
    """The NLL term sees the errors detached: no gradient reaches the estimate through it."""
    rng = np.random.default_rng(3)
    x_hat = torch.as_tensor(rng.standard_normal((2, 5, 6)) * 1e-3).requires_grad_()
    raw = torch.zeros(2, 5, 21, dtype=torch.float64, requires_grad=True)
    from baselines.learned.gaussian import cholesky_from_raw

    covariance_loss(x_hat, torch.zeros(2, 5, 6, dtype=torch.float64), cholesky_from_raw(raw, 6)).backward()
    assert x_hat.grad is None
    assert torch.any(raw.grad != 0)


def test_loss_is_the_mse_plus_the_weighted_nll(tiny_trainer):
    x_true = tiny_trainer.train["x_true"][:2]
    x_hat, chol = tiny_trainer._rollout(tiny_trainer.train, torch.arange(2))
    mse, nll = sequence_loss(x_hat, x_true), covariance_loss(x_hat, x_true, chol)
    assert float(tiny_trainer.loss(x_hat, x_true, chol)) == pytest.approx(
        float(mse + tiny_trainer.config.nll_weight * nll), rel=ROUND_OFF)
    mean_only = Trainer.__new__(Trainer)
    mean_only.config = tiny_config(tiny_trainer.config.model, nll_weight=0.0)
    mean_only.network = tiny_trainer.network
    assert float(mean_only.loss(x_hat, x_true, chol)) == float(mse)


def test_validation_scores_the_covariance(tiny_trainer):
    scores = tiny_trainer.validate()
    assert np.isfinite(scores["val_nees_mean"]) and scores["val_nees_mean"] > 0
    assert np.isfinite(scores["val_nll"])


def test_bad_configs_are_refused():
    from psdse_harness.training import TrainingError

    with pytest.raises(TrainingError, match="model must be"):
        TrainConfig(model="lstm")
    with pytest.raises(TrainingError, match="epochs"):
        TrainConfig(model="gru", epochs=0)
    with pytest.raises(TrainingError, match="nll_weight"):
        TrainConfig(model="gru", nll_weight=-1.0)
    with pytest.raises(TrainingError, match="lr must be a finite number > 0, got nan"):
        TrainConfig(model="gru", lr=float("nan"))
    with pytest.raises(TrainingError, match=r"seed must be an integer >= 0, got -1"):
        TrainConfig(model="gru", seed=-1)
    TrainConfig(model="kalmannet", env_id="psdse_gym/Kundur-Clean-v1")  # the detailed envs take either


# ---------------------------------------------------------------------- the script
@pytest.fixture(scope="module")
def train_script():
    try:
        yield load_script("train")
    finally:
        del sys.modules["train_script"]


def _argv(tmp_path: Path, name: str, epochs: int, *extra: str) -> list[str]:
    return [
        "--model", "gru", "--env", TINY_ENV, "--episodes", str(TINY_TRAIN), "--validation-episodes",
        str(TINY_VALIDATION), "--epochs", str(epochs), "--batch-size", "2", "--hidden-size", str(TINY_HIDDEN),
        "--env-kwargs", f'{{"episode_length_s": {TINY_LENGTH_S}}}', "--out-dir", str(tmp_path / "runs"),
        "--cache-dir", str(tmp_path / "datasets"), "--threads", "1", "--name", name, *extra,
    ]


def test_script_resume_continues_from_the_saved_epoch(train_script, tmp_path, monkeypatch, capsys):
    assert train_script.main(_argv(tmp_path, "straight", 2, "--export", str(tmp_path / "export.pt"))) == 0
    straight = load_checkpoint(tmp_path / "runs" / "straight" / "last.pt", "gru")

    original = Trainer.train_epoch

    def interrupted(self, epoch, progress=None):
        if epoch == 2:
            raise KeyboardInterrupt  # the run is killed during epoch 2
        return original(self, epoch, progress)

    monkeypatch.setattr(Trainer, "train_epoch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_script.main(_argv(tmp_path, "cut", 2))
    assert load_checkpoint(tmp_path / "runs" / "cut" / "last.pt")["epoch"] == 1
    monkeypatch.undo()
    assert train_script.main(_argv(tmp_path, "cut", 2, "--resume")) == 0
    resumed = load_checkpoint(tmp_path / "runs" / "cut" / "last.pt", "gru")

    assert [h["epoch"] for h in resumed["history"]] == [1, 2]
    assert "--resume" in resumed["training"]["resumed"][0]
    for name, value in straight["state_dict"].items():
        np.testing.assert_array_equal(resumed["state_dict"][name].numpy(), value.numpy(), err_msg=name)
    run = tmp_path / "runs" / "cut"
    with open(run / "log.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert float(rows[0]["ukf_rmse_delta_deg"]) > 0
    assert (run / "loss.png").stat().st_size > 0 and (run / "best.pt").exists()
    exported = load_checkpoint(tmp_path / "export.pt", "gru")
    assert "optimizer" not in exported and exported["training"]["command"].startswith("python scripts/train.py")
    capsys.readouterr()


def test_script_reproduces_a_run_bit_for_bit_from_its_seed(train_script, tmp_path, capsys):
    """Two runs of one command (the seed included) give the same weights and validation history;
    another seed gives other weights (the test can fail)."""
    names = {"first": "0", "again": "0", "other": "1"}
    for name, seed in names.items():
        assert train_script.main(_argv(tmp_path, name, 1, "--no-baseline", "--seed", seed)) == 0
    ckpts = {name: load_checkpoint(tmp_path / "runs" / name / "last.pt", "gru") for name in names}
    for key, value in ckpts["first"]["state_dict"].items():
        np.testing.assert_array_equal(ckpts["again"]["state_dict"][key].numpy(), value.numpy(), err_msg=key)
    first, again = ckpts["first"]["history"][0], ckpts["again"]["history"][0]
    assert {k: v for k, v in first.items() if k != "epoch_seconds"} == {
        k: v for k, v in again.items() if k != "epoch_seconds"}
    assert not all(torch.equal(ckpts["other"]["state_dict"][k], v) for k, v in ckpts["first"]["state_dict"].items())
    capsys.readouterr()


def test_script_refuses_to_overwrite_or_to_resume_nothing(train_script, tmp_path, capsys):
    assert train_script.main(_argv(tmp_path, "fresh", 1, "--resume", "--no-baseline")) == 2
    assert train_script.main(_argv(tmp_path, "fresh", 1, "--no-baseline")) == 0
    assert train_script.main(_argv(tmp_path, "fresh", 1, "--no-baseline")) == 2
    assert "--resume" in capsys.readouterr().err
