"""Tests of `baselines.learned.checkpoint`: round trips, refusals, and the shipped checkpoints.

References: the in-memory network a checkpoint was written from (estimates and covariances
must be equal bit for bit after the round trip), the registered kwargs of the env ids (a
checkpoint serves every id of the configuration it was trained on), and the harness
(`psdse_harness.evaluate`) on the shipped checkpoints' envs.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import psdse_gym  # noqa: E402
from psdse_harness.evaluate import evaluate  # noqa: E402
from baselines.learned.checkpoint import (  # noqa: E402
    CHECKPOINT_DIR, CHECKPOINT_FORMAT, CheckpointError, load_checkpoint, shipped_checkpoint,
)
from baselines.learned.gru import GRUEstimator  # noqa: E402
from baselines.learned.kalmannet import KalmanNetEstimator  # noqa: E402
from psdse_harness.training import save_checkpoint  # noqa: E402
from psdse_gym.envs.registration import canonical_env_kwargs, registered_kwargs  # noqa: E402
from learned_helpers import TINY_ENV, TINY_KWARGS, run_reports_with_covariance  # noqa: E402

ESTIMATOR = {"gru": GRUEstimator, "kalmannet": KalmanNetEstimator}
#: The README's main command runs the learned estimators on the plain id; the Clean task's
#: checkpoints (the same configuration) serve it.
SHIPPED_ENV = "psdse_gym/WSCC9-v1"
SHIPPED_CLEAN = "WSCC9-Clean-v1"
#: A sanity bound for the shipped models on their env (the UKF is near 0.05 deg, 0.008 rad/s).
SHIPPED_MAX_DELTA_DEG = 1.0
SHIPPED_MAX_OMEGA_RAD_S = 0.2
SHIPPED_MAX_BYTES = 4 * 2**20
SEED = 7
N_ENVS = 2
REPORTS = 20


def _envs(env_id=TINY_ENV, **kwargs):
    kwargs = {**TINY_KWARGS, **kwargs} if env_id == TINY_ENV else kwargs
    return gym.make_vec(env_id, num_envs=N_ENVS, vectorization_mode="vector_entry_point", **kwargs)


@pytest.fixture
def saved(tiny_trainer, tmp_path):
    """``(kind, path)`` of the tiny trainer's checkpoint written to disk."""
    path = save_checkpoint(tmp_path / "model.pt", tiny_trainer.payload(1, [], {"command": "test"}))
    return tiny_trainer.config.model, path


def test_round_trip_gives_identical_estimates(tiny_trainer, saved):
    kind, path = saved
    cls = ESTIMATOR[kind]
    envs = _envs()
    obs, info = envs.reset(seed=SEED)
    direct = run_reports_with_covariance(cls(envs.unwrapped.model, tiny_trainer.network), envs, obs, info, REPORTS)
    envs = _envs()
    obs, info = envs.reset(seed=SEED)
    loaded = run_reports_with_covariance(cls.from_env(envs, checkpoint=path), envs, obs, info, REPORTS)
    np.testing.assert_array_equal(loaded[0], direct[0])
    np.testing.assert_array_equal(loaded[1], direct[1])


def test_checkpoint_loads_with_weights_only(saved):
    _, path = saved
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["env_id"] == TINY_ENV and "optimizer" in ckpt and ckpt["format"] == CHECKPOINT_FORMAT
    assert any(name.startswith("cov_head.") for name in ckpt["state_dict"])
    assert list(path.parent.iterdir()) == [path]  # the atomic write left no temporary file


def test_a_checkpoint_for_another_env_is_refused(saved):
    kind, path = saved
    with pytest.raises(CheckpointError, match="trained on psdse_gym/WSCC9-Paper-v1"):
        ESTIMATOR[kind].from_env(_envs(SHIPPED_ENV), checkpoint=path)
    with pytest.raises(CheckpointError, match="kwargs"):
        ESTIMATOR[kind].from_env(_envs(TINY_ENV, process_noise_pu=2e-3), checkpoint=path)
    # On purpose: same structure, another env.
    est = ESTIMATOR[kind].from_env(_envs(SHIPPED_ENV), checkpoint=path, allow_other_env=True)
    assert est.checkpoint_path == str(path)


def test_a_checkpoint_for_another_model_structure_is_refused(saved):
    kind, path = saved
    with pytest.raises(CheckpointError, match="does not fit"):
        ESTIMATOR[kind].from_env(_envs(TINY_ENV, pmu={"placement": "generators"}), checkpoint=path,
                                 allow_other_env=True)


def test_a_checkpoint_from_another_version_is_refused(saved, tmp_path):
    kind, path = saved
    ckpt = torch.load(path, weights_only=True)
    ckpt["psdse_gym_version"] = "0.0.0-old"
    old = save_checkpoint(tmp_path / "old.pt", ckpt)
    with pytest.raises(CheckpointError, match=r"psdse_gym '0\.0\.0-old'.*Retrain it with: test"):
        load_checkpoint(old)
    with pytest.raises(CheckpointError, match="0.0.0-old"):
        ESTIMATOR[kind].from_env(_envs(), checkpoint=old)


def test_other_formats_and_kinds_are_refused(saved, tmp_path):
    kind, path = saved
    other = "kalmannet" if kind == "gru" else "gru"
    with pytest.raises(CheckpointError, match=f"not a '{other}'"):
        load_checkpoint(path, other)
    ckpt = torch.load(path, weights_only=True)
    ckpt["format"] = 999
    with pytest.raises(CheckpointError, match="format 999"):
        load_checkpoint(save_checkpoint(tmp_path / "future.pt", ckpt))
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_no_shipped_checkpoint_names_the_training_command(tmp_path):
    with pytest.raises(CheckpointError, match="scripts/train.py --model gru --env psdse_gym/IEEE14-BadData-v1"):
        shipped_checkpoint("gru", "psdse_gym/IEEE14-BadData-v1", directory=tmp_path)


def _fake_checkpoint(directory, name, env_id, kind="gru"):
    """A checkpoint file with just the fields `shipped_checkpoint` reads."""
    kwargs = canonical_env_kwargs(registered_kwargs(env_id))
    return save_checkpoint(directory / name, {"format": CHECKPOINT_FORMAT, "kind": kind, "env_id": env_id,
                                              "env_kwargs": kwargs})


def test_an_id_of_the_same_configuration_gets_its_checkpoint(tmp_path):
    """The plain id and the Clean task are registered alike: the Clean checkpoint serves both,
    matched on the canonical kwargs, not on the name; another configuration gets none."""
    assert canonical_env_kwargs(registered_kwargs("psdse_gym/WSCC9-v1")) == canonical_env_kwargs(
        registered_kwargs("psdse_gym/WSCC9-Clean-v1"))
    clean = _fake_checkpoint(tmp_path, "WSCC9-Clean-v1-gru.pt", "psdse_gym/WSCC9-Clean-v1")
    _fake_checkpoint(tmp_path, "WSCC9-ModelError-v1-gru.pt", "psdse_gym/WSCC9-ModelError-v1")
    _fake_checkpoint(tmp_path, "WSCC9-Clean-v1-kalmannet.pt", "psdse_gym/WSCC9-Clean-v1", kind="kalmannet")
    assert shipped_checkpoint("gru", "psdse_gym/WSCC9-v1", directory=tmp_path) == clean
    assert shipped_checkpoint("gru", "psdse_gym/WSCC9-Clean-v1", directory=tmp_path) == clean
    assert shipped_checkpoint("kalmannet", "psdse_gym/WSCC9-v1", directory=tmp_path).name == (
        "WSCC9-Clean-v1-kalmannet.pt")
    with pytest.raises(CheckpointError, match="none is trained on its configuration"):
        shipped_checkpoint("gru", "psdse_gym/WSCC9-Paper-v1", directory=tmp_path)  # same case, its own scenario
    with pytest.raises(CheckpointError, match="none is trained"):
        shipped_checkpoint("gru", "psdse_gym/WSCC9-HeavyTail-v1", directory=tmp_path)


def test_a_whole_float_argument_is_the_int_it_equals():
    """``episode_length_s=2`` (as JSON on the training command line) and ``2.0`` (as the
    leaderboard passes it) make the same episodes: a checkpoint trained with one runs with the other."""
    assert canonical_env_kwargs({"episode_length_s": 2.0}) == canonical_env_kwargs({"episode_length_s": 2}) == {
        "episode_length_s": "2"}
    assert canonical_env_kwargs({"episode_length_s": 2.5}) == {"episode_length_s": "2.5"}
    assert canonical_env_kwargs({"frequency": True}) == {"frequency": "True"}


def test_a_detailed_argument_at_its_default_is_the_argument_left_out():
    import inspect

    from psdse_gym.envs.detailed.config import DetailedEnvConfig
    from psdse_gym.envs.registration import DEFAULT_ENV_ARGUMENTS

    signature = inspect.signature(DetailedEnvConfig.build).parameters
    for name, defaults in DEFAULT_ENV_ARGUMENTS.items():
        assert signature[name].default == defaults[0]  # the table is the env's own default
    kundur = {"case": "kundur", "episode_length_s": 2}
    at_defaults = {**kundur, "estimator_model": "exact", "frequency": False}
    assert canonical_env_kwargs(at_defaults) == canonical_env_kwargs(kundur)
    assert "estimator_model" in canonical_env_kwargs({**kundur, "estimator_model": "two-axis"})
    assert "frequency" in canonical_env_kwargs({**kundur, "frequency": True})
    assert "frequency" in canonical_env_kwargs({**kundur, "frequency": 0})  # not False: kept, and refused by the env


def test_two_checkpoints_of_one_configuration_are_ambiguous(tmp_path):
    _fake_checkpoint(tmp_path, "WSCC9-Clean-v1-gru.pt", "psdse_gym/WSCC9-Clean-v1")
    _fake_checkpoint(tmp_path, "WSCC9-Other-v1-gru.pt", "psdse_gym/WSCC9-Clean-v1")
    with pytest.raises(CheckpointError, match="several"):
        shipped_checkpoint("gru", "psdse_gym/WSCC9-v1", directory=tmp_path)


def test_a_checkpoint_runs_on_another_id_of_its_configuration(saved):
    """``check_trained_env`` compares configurations: the same kwargs under another id pass."""
    kind, path = saved
    ckpt = torch.load(path, weights_only=True)
    ckpt["env_id"] = "psdse_gym/Renamed-v1"
    renamed = save_checkpoint(path.parent / "renamed.pt", ckpt)
    est = ESTIMATOR[kind].from_env(_envs(), checkpoint=renamed)
    assert est.checkpoint_path == str(renamed)


def test_the_wscc9_checkpoints_are_shipped():
    for kind in sorted(ESTIMATOR):
        path = shipped_checkpoint(kind, SHIPPED_ENV)
        assert path.name == f"{SHIPPED_CLEAN}-{kind}.pt" and path.exists()


#: Every shipped file; running each in the harness is in the slow set but for the Clean ones
#: (the other tasks' runs cost seconds each, the Clean ones check the same code).
SHIPPED_FILES = sorted(CHECKPOINT_DIR.glob("*.pt"))
SHIPPED_RUNS = [
    pytest.param(path, id=path.name, marks=() if path.name.startswith(SHIPPED_CLEAN) else pytest.mark.slow)
    for path in SHIPPED_FILES
]


@pytest.mark.parametrize("path", SHIPPED_FILES, ids=lambda p: p.name)
def test_shipped_checkpoint_file_is_what_its_name_says(path):
    """Every shipped file is small, named ``<EnvName>-<kind>.pt`` for the env it was trained on,
    found by name, made by this version, exported (no optimizer) and records its command."""
    assert path.stat().st_size < SHIPPED_MAX_BYTES
    env_name, kind = path.stem.rsplit("-", 1)
    env_id = f"psdse_gym/{env_name}"
    assert shipped_checkpoint(kind, env_id) == path
    ckpt = load_checkpoint(path, kind)
    assert ckpt["env_id"] == env_id and ckpt["psdse_gym_version"] == psdse_gym.__version__
    assert "optimizer" not in ckpt
    assert ckpt["training"]["command"].startswith(f"python scripts/train.py --model {kind} --env {env_id}")


@pytest.mark.parametrize("path", SHIPPED_RUNS)
def test_shipped_checkpoint_runs_in_the_harness(path):
    """Every shipped file runs on its env (by name, as scripts/evaluate.py does), with a
    covariance: NEES and NLL are finite."""
    env_name, kind = path.stem.rsplit("-", 1)
    env_id = f"psdse_gym/{env_name}"
    result = evaluate(env_id, [kind], episodes=N_ENVS, seed=0).estimators[kind]
    assert result.rmse_delta_deg < SHIPPED_MAX_DELTA_DEG
    assert result.rmse_omega_rad_s < SHIPPED_MAX_OMEGA_RAD_S
    assert result.divergence_rate == 0.0
    assert np.isfinite(result.nees_mean) and np.isfinite(result.nll_mean)


@pytest.mark.parametrize("kind", sorted(ESTIMATOR))
def test_a_classical_checkpoint_is_refused_on_a_detailed_env_naming_the_layout(kind):
    """A network of the classical swing model does not fit a detailed model's state layout."""
    env = gym.make("psdse_gym/Kundur-Clean-v1", episode_length_s=0.1)
    fits = r"does not fit this env's model \(n_machines: trained 3, env 4.*state_kinds"
    with pytest.raises(CheckpointError, match=fits):
        ESTIMATOR[kind].from_env(env, checkpoint=shipped_checkpoint(kind, SHIPPED_CLEAN), allow_other_env=True)
