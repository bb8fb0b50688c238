"""The learned estimators' data path on a detailed env: a dataset in the estimator model's state
layout and model arrays, the GRU and KalmanNet trained on it and run by the harness."""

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


@pytest.mark.parametrize("kind", ["gru", "kalmannet"])
def test_a_learned_estimator_trains_on_a_detailed_env_and_the_harness_scores_it_as_validation_did(
        kind, detailed_data, tmp_path):
    """On the unknown-input model (states the truth has not): the loss falls, and the harness,
    running the live env's model, gives the validation's numbers (KalmanNet: from the stored
    model arrays)."""
    torch = pytest.importorskip("torch")
    from baselines.learned.gru import GRUEstimator
    from baselines.learned.kalmannet import KalmanNetEstimator
    from baselines.learned.numpy_model import NumpyModel
    from psdse_harness.evaluate import evaluate
    from psdse_harness.training import TrainConfig, Trainer, save_checkpoint, sequence_loss

    extra = {"tbptt_steps": 10, "gain_init_episodes": 2} if kind == "kalmannet" else {}
    config = TrainConfig(model=kind, env_id=ENV, env_kwargs=dict(KWARGS), episodes=len(TRAIN),
                         validation_episodes=len(VALIDATION), epochs=3, seed=0, batch_size=2, hidden_size=16, lr=3e-3,
                         **extra)
    trainer = Trainer(config, *detailed_data)
    assert isinstance(trainer.train["model"], NumpyModel if kind == "kalmannet" else type(None))

    def train_loss() -> float:
        estimates, _ = trainer.predict(trainer.train)
        return float(sequence_loss(torch.as_tensor(estimates), trainer.train["x_true"], trainer.network.structure))

    before = train_loss()
    for epoch in range(1, 4):
        trainer.train_epoch(epoch)
    assert np.isfinite(before) and train_loss() < before
    scores = trainer.validate()
    assert all(np.isfinite(v) for v in scores.values()), scores

    path = save_checkpoint(tmp_path / f"{kind}.pt", trainer.payload(3, [], {"command": "test"}))
    estimator = GRUEstimator if kind == "gru" else KalmanNetEstimator
    result = evaluate(ENV, {"mine": lambda env: estimator.from_env(env, checkpoint=path)},
                      episodes=2, seed=VALIDATION.start, **KWARGS).estimators["mine"]
    assert result.nees_dof == 28  # the scored states: every state but the four P_m
    assert result.rmse_delta_deg == pytest.approx(scores["val_rmse_delta_deg"], rel=1e-9)
    assert result.rmse_omega_rad_s == pytest.approx(scores["val_rmse_omega_rad_s"], rel=1e-9)
    assert np.isfinite(result.nees_mean) and result.divergence_rate == 0.0


def test_a_detailed_datasets_model_arrays_measure_its_truth_to_the_pmu_noise():
    """The stored model arrays rebuild each episode's model (stage factors included): h of the
    true state at each report is the report to within the PMU noise (whitened RMS about 1)."""
    import gymnasium as gym

    kwargs = {"episode_length_s": 1.5}  # the exact model (every state is the plant's), past fault and trip
    data = generate_dataset(ENV, range(1_000_000, 1_000_003), kwargs)
    template = gym.make(ENV, **kwargs).unwrapped.model
    model = template.with_episode_arrays(data.model)
    white = []
    for k in range(data.z.shape[1]):
        residual = model.residual_z(data.z[:, k], model.h(data.x_true[:, k], data.stage[:, k]))
        white.append((residual / np.sqrt(model.measurement_noise_var))[data.mask[:, k]])
    rms = float(np.sqrt(np.mean(np.concatenate(white) ** 2)))
    assert 0.9 < rms < 1.1, rms
    assert (data.stage.max(axis=1) == 2).all()  # the fault's and the trip's stage factors are used


def test_the_numpy_model_is_the_detailed_model_and_passes_gradients_through_the_residuals():
    torch = pytest.importorskip("torch")
    import gymnasium as gym

    from baselines.learned.numpy_model import NumpyModel

    envs = gym.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", **KWARGS)
    envs.reset(seed=3)
    live = envs.unwrapped.model
    bridge = NumpyModel(live)
    x = torch.as_tensor(live.prior_mean, dtype=torch.float64).requires_grad_()
    stage = torch.zeros(2, dtype=torch.long)
    np.testing.assert_array_equal(bridge.f(x, stage).numpy(), live.f(live.prior_mean, np.zeros(2, dtype=int)))
    np.testing.assert_array_equal(bridge.h(x, stage).numpy(), live.h(live.prior_mean, np.zeros(2, dtype=int)))
    assert not bridge.f(x, stage).requires_grad
    turn = np.where(np.isin(np.arange(live.n_states), live.angle_index), 2 * np.pi, 0.0)
    shifted = x.detach() + torch.as_tensor(turn)
    np.testing.assert_allclose(bridge.residual_x(shifted, x).detach().numpy(), 0.0, atol=1e-12)  # angles wrapped
    bridge.residual_x(x, x.detach() * 0.5).sum().backward()
    np.testing.assert_array_equal(x.grad.numpy(), 1.0)
    assert bridge.index(torch.tensor([1])).model.prior_mean.shape == (1, live.n_states)
    envs.close()


@pytest.mark.parametrize("gradient", ["exact", "averaged"])
def test_the_numpy_models_gradient_through_f_and_h_is_their_jacobians_vector_product(gradient):
    """With ``gradient``, f and h pass ``g^T F`` and ``g^T H``: against central differences of
    the numpy f and h along random directions (exact: to the differences' own error, measured
    1e-8 of the largest slope; averaged: to the averaged Jacobian's, measured 3e-5); without one, and
    under ``no_grad``, nothing is differentiated (the plain numpy call, bit for bit)."""
    torch = pytest.importorskip("torch")
    import gymnasium as gym

    from baselines.learned.numpy_model import NumpyModel
    from psdse_gym.errors import ConfigError

    envs = gym.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point", **KWARGS)
    envs.reset(seed=3)
    live = envs.unwrapped.model
    bridge = NumpyModel(live, gradient)
    stage = torch.zeros(2, dtype=torch.long)
    rng = np.random.default_rng(0)
    x0 = np.array(live.prior_mean) + 1e-3 * rng.standard_normal(live.prior_mean.shape)
    x = torch.as_tensor(x0).requires_grad_()
    g_f = rng.standard_normal(live.n_states)
    g_h = rng.standard_normal(live.n_channels)
    fx, hx = bridge.f(x, stage), bridge.h(x, stage)
    np.testing.assert_array_equal(fx.detach().numpy(), live.f(x0, np.zeros(2, dtype=int)))
    np.testing.assert_array_equal(hx.detach().numpy(), live.h(x0, np.zeros(2, dtype=int)))
    ((fx * torch.as_tensor(g_f)).sum() + (hx * torch.as_tensor(g_h)).sum()).backward()
    tolerance = 1e-7 if gradient == "exact" else 2e-4
    for _ in range(3):
        d = rng.standard_normal(x0.shape)
        d /= np.linalg.norm(d)
        eps = 1e-6
        plus, minus = x0 + eps * d, x0 - eps * d
        st = np.zeros(2, dtype=int)
        d_f = live.f(plus, st) - live.f(minus, st)
        d_h = live.residual_z(live.h(plus, st), live.h(minus, st))
        slope = (d_f @ g_f + d_h @ g_h) / (2 * eps)  # (B,)
        product = (x.grad.numpy() * d).sum(axis=-1)
        np.testing.assert_allclose(product, slope, rtol=0, atol=tolerance * np.abs(slope).max())
    with torch.no_grad():
        assert not bridge.f(x, stage).requires_grad
    assert not NumpyModel(live).f(x, stage).requires_grad
    assert bridge.index(torch.tensor([1])).gradient == gradient
    with pytest.raises(ConfigError, match="gradient"):
        NumpyModel(live, "finite-difference")
    envs.close()


def test_a_kalmannet_trained_with_the_gradient_through_the_model_passes_it_back_across_reports(detailed_data):
    """``model_gradient``: the loss at a window's last report reaches the earlier gains along the
    gain GRU's state and features in either case, and with the gradient through the model also
    through each prior ``f(x^+)``, so the weights' gradients differ (and stay finite); a
    configuration it does not apply to is refused, naming it."""
    torch = pytest.importorskip("torch")
    from psdse_harness.training import Trainer, TrainConfig, TrainingError

    grads = {}
    for gradient in ("none", "averaged"):
        config = TrainConfig(model="kalmannet", env_id=ENV, env_kwargs=dict(KWARGS), episodes=len(TRAIN),
                             validation_episodes=len(VALIDATION), epochs=1, hidden_size=8, gain_init_episodes=0,
                             model_gradient=gradient)
        torch.manual_seed(0)
        trainer = Trainer(config, *detailed_data)
        net, tensors, rows = trainer.network, trainer.train, torch.arange(2)
        model, prior = tensors["model"].index(rows), tensors["prior_mean"][rows]
        z, mask, stage = tensors["z"][rows, :4], tensors["mask"][rows, :4], tensors["stage"][rows, :4]
        carry = net.initial_carry(prior)
        xs, _, _, _ = net.run(model, carry, z, mask, stage, stage[:, 0], prior)
        xs[:, -1].pow(2).sum().backward()
        grads[gradient] = torch.cat([p.grad.reshape(-1) for p in net.parameters() if p.grad is not None])
    assert torch.isfinite(grads["averaged"]).all()
    assert not torch.allclose(grads["none"], grads["averaged"])
    with pytest.raises(TrainingError, match="model_gradient='averaged' applies to KalmanNet on a detailed env"):
        TrainConfig(model="gru", env_id=ENV, model_gradient="averaged")
    with pytest.raises(TrainingError, match="torch model"):
        TrainConfig(model="kalmannet", env_id="psdse_gym/WSCC9-v1", model_gradient="exact")
    with pytest.raises(TrainingError, match="model_gradient must be one of"):
        TrainConfig(model="kalmannet", env_id=ENV, model_gradient="yes")


#: The detailed boards' learned checkpoints: (page folder, part, estimator, task, estimator model).
#: Each file lies beside its page as `_board_checkpoint` names it.
BOARD_CHECKPOINTS = [
    ("kundur", 8, "gru", "Clean", "exact"),
    ("kundur", 9, "kalmannet", "Clean", "exact"),
    ("kundur", 10, "kalmannet", "ModelError", "exact"),
    ("kundur", 11, "gru", "ModelError", "exact"),
    ("kundur", 13, "kalmannet", "BadData", "exact"),
    ("kundur", 14, "kalmannet", "UnknownSwitching", "exact"),
    ("kundur", 15, "kalmannet", "LowRate", "exact"),
    ("kundur", 15, "kalmannet", "Sparse", "exact"),
    ("kundur", 15, "kalmannet", "Dropout", "exact"),
    ("kundur", 15, "kalmannet", "HeavyTail", "exact"),
    ("kundur", 16, "kalmannet", "Clean", "unknown-input"),
    ("kundur", 16, "kalmannet", "Clean", "two-axis"),
    ("kundur", 17, "kalmannet", "LowRate", "two-axis"),
    ("kundur", 17, "kalmannet", "UnknownSwitching", "two-axis"),
    ("kundur", 18, "kalmannet", "Sparse", "two-axis"),
    ("kundur", 18, "kalmannet", "Dropout", "two-axis"),
    ("kundur", 18, "kalmannet", "HeavyTail", "two-axis"),
    ("kundur", 18, "kalmannet", "BadData", "two-axis"),
    ("kundur", 19, "kalmannet", "ModelError", "two-axis"),
    ("kundur", 20, "kalmannet", "LowRate", "unknown-input"),
    ("kundur", 20, "kalmannet", "Sparse", "unknown-input"),
    ("kundur", 20, "kalmannet", "Dropout", "unknown-input"),
    ("kundur", 21, "kalmannet", "HeavyTail", "unknown-input"),
    ("kundur", 21, "kalmannet", "BadData", "unknown-input"),
    ("kundur", 22, "kalmannet", "UnknownSwitching", "unknown-input"),
    ("ne39", 14, "gru", "Clean", "exact"),
    ("ne39", 15, "kalmannet", "Clean", "exact"),
    ("ne39", 17, "kalmannet", "LowRate", "exact"),
]
#: The system of each board page, as its env ids spell it.
BOARD_SYSTEMS = {"kundur": "Kundur", "ne39": "NewEngland39Detailed"}


def _board_checkpoint(page: str, kind: str, task: str, estimator_model: str) -> tuple[str, str]:
    """``(env id, checkpoint file name)`` of a board cell: ``<kind>-<System>-<task>-v1[-<model>]-2s.pt``,
    the model named where it is not the exact one."""
    env_name = f"{BOARD_SYSTEMS[page]}-{task}-v1"
    model = "" if estimator_model == "exact" else f"-{estimator_model}"
    return f"psdse_gym/{env_name}", f"{kind}-{env_name}{model}-2s.pt"


def test_every_checkpoint_beside_a_board_page_is_one_the_slow_test_re_runs():
    from pathlib import Path

    boards = Path(__file__).resolve().parents[2] / "docs" / "leaderboard-detailed"
    listed = {boards / page / _board_checkpoint(page, kind, task, model)[1]
              for page, _, kind, task, model in BOARD_CHECKPOINTS}
    assert all(path.is_file() for path in listed), sorted(p.name for p in listed if not p.is_file())
    assert set(boards.glob("*/*.pt")) == listed


@pytest.mark.slow
@pytest.mark.parametrize("page, part, kind, task, estimator_model", BOARD_CHECKPOINTS)
def test_a_boards_learned_checkpoint_gives_its_published_cell(page, part, kind, task, estimator_model):
    """The checkpoint beside a detailed board's page, run by the harness on the board's 20 episodes,
    gives the part's δ and Δω RMSE and NLL (the board's command, without the board)."""
    pytest.importorskip("torch")
    import csv
    from pathlib import Path

    from baselines.learned.gru import GRUEstimator
    from baselines.learned.kalmannet import KalmanNetEstimator
    from psdse_harness.evaluate import evaluate

    env_id, checkpoint = _board_checkpoint(page, kind, task, estimator_model)
    folder = Path(__file__).resolve().parents[2] / "docs" / "leaderboard-detailed" / page
    with open(folder / f"leaderboard-{part}.csv", newline="") as handle:
        column = f"{env_id} [{estimator_model}]"
        (row,) = [r for r in csv.DictReader(handle) if r["estimator"] == kind and r["task"] == column]
    estimator = {"gru": GRUEstimator, "kalmannet": KalmanNetEstimator}[kind]
    path = folder / checkpoint
    result = evaluate(env_id, {kind: lambda env: estimator.from_env(env, checkpoint=path)}, episodes=20, seed=10_000,
                      episode_length_s=2.0, estimator_model=estimator_model).estimators[kind]
    assert result.rmse_delta_deg == pytest.approx(float(row["delta_rmse_deg"]), rel=1e-6)
    assert result.rmse_omega_rad_s == pytest.approx(float(row["omega_rmse_rad_s"]), rel=1e-6)
    assert result.nll_mean == pytest.approx(float(row["nll"]), rel=1e-6)


def test_a_kalmannet_row_whose_prediction_overflows_restarts_and_leaves_the_gradient_finite(detailed_data):
    """An estimate that overflows the detailed model, or runs off further than any power system's
    state: that row starts afresh from the prior (counted), the others run on, and no NaN
    reaches the weights."""
    torch = pytest.importorskip("torch")
    from baselines.learned.kalmannet import KalmanNetNet
    from psdse_harness.training import Trainer, TrainConfig, sequence_loss

    config = TrainConfig(model="kalmannet", env_id=ENV, env_kwargs=dict(KWARGS), episodes=len(TRAIN),
                         validation_episodes=len(VALIDATION), epochs=1, hidden_size=8, gain_init_episodes=0)
    trainer = Trainer(config, *detailed_data)
    net: KalmanNetNet = trainer.network
    tensors, rows = trainer.train, torch.arange(3)
    model, prior = tensors["model"].index(rows), tensors["prior_mean"][rows]
    z, mask, stage = tensors["z"][rows, :5], tensors["mask"][rows, :5], tensors["stage"][rows, :5]
    carry = net.initial_carry(prior)
    _, _, carry, restarts = net.run(model, carry, z[:, :2], mask[:, :2], stage[:, :2], stage[:, 0], prior)
    assert restarts == 0
    wild = carry.x.clone()
    wild[1] = 1e200  # overflows the model
    wild[2, torch.as_tensor(net.structure.angle_index)] += 1e7  # finite through f and h, but no power system's
    carry = type(carry)(**{**{k: getattr(carry, k) for k in carry.__dataclass_fields__}, "x": wild})
    xs, chols, after, restarts = net.run(model, carry, z[:, 2:], mask[:, 2:], stage[:, 2:], stage[:, 1], prior)
    assert restarts == 2 and torch.isfinite(xs).all() and int(after.steps[0]) == 5
    assert int(after.steps[1]) == int(after.steps[2]) == 3
    loss = sequence_loss(xs, tensors["x_true"][rows, 2:5], net.structure)
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)
