"""Estimator specs: built-in names, import targets, files, factories and checkpoints, mixed in one evaluation."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest

from baselines.base import EstimatorError
from psdse_harness.estimators import (
    CheckpointEstimator,
    ImportedEstimator,
    estimator_applies,
    parse_checkpoint_specs,
    resolve_estimators,
)
from psdse_harness.evaluate import evaluate
from user_estimators import HOLD_PRIOR_SOURCE

ENV = "psdse_gym/WSCC9-Paper-v1"
SHORT = {"episode_length_s": 0.5}
#: Same episodes, same estimator code: the numbers agree to the last bit.
SAME_RTOL = 0.0

USER_MODULE = "user_estimators_for_tests"
USER_CODE = HOLD_PRIOR_SOURCE + textwrap.dedent(
    """

    def make_hold(env):
        return HoldPrior.from_env(env)


    NOT_AN_ESTIMATOR = 3
    """
)


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    """A folder with the user's module, on sys.path for this module's tests."""
    folder = tmp_path_factory.mktemp("user")
    (folder / f"{USER_MODULE}.py").write_text(USER_CODE, encoding="utf-8")
    sys.path.insert(0, str(folder))
    yield folder
    sys.path.remove(str(folder))
    sys.modules.pop(USER_MODULE, None)


def test_names_targets_files_and_objects_mix(user_dir):
    from baselines.ukf import UKF

    resolved = resolve_estimators([
        "ekf",
        f"{USER_MODULE}:HoldPrior",
        f"hold2={USER_MODULE}:make_hold",
        f"file={user_dir / (USER_MODULE + '.py')}:HoldPrior",
        UKF,
        ("ukf-again", "ukf"),
        ("ckf", None),
    ])
    assert list(resolved) == ["ekf", "HoldPrior", "hold2", "file", "UKF", "ukf-again", "ckf"]
    assert resolved["ekf"] is None and resolved["ckf"] is None and resolved["ukf-again"] is None
    assert isinstance(resolved["HoldPrior"], ImportedEstimator) and resolved["HoldPrior"].module_digest
    assert resolved["UKF"] == UKF.from_env
    assert resolved["file"].module_digest == resolved["HoldPrior"].module_digest  # the same file's bytes
    assert resolved["file"].target == f"{(user_dir / USER_MODULE).resolve()}.py:HoldPrior"  # any working directory


def test_a_mapping_of_labels_resolves_like_pairs(user_dir):
    resolved = resolve_estimators({"ekf": None, "mine": f"{USER_MODULE}:HoldPrior"})
    assert resolved == {"ekf": None, "mine": ImportedEstimator.resolve(f"{USER_MODULE}:HoldPrior")}


def test_evaluate_scores_built_ins_and_user_estimators_together(user_dir):
    mixed = evaluate(ENV, resolve_estimators(["ekf", f"{USER_MODULE}:HoldPrior"]), episodes=2, seed=3, **SHORT)
    alone = evaluate(ENV, ["ekf"], episodes=2, seed=3, **SHORT)
    assert list(mixed.estimators) == ["ekf", "HoldPrior"]
    np.testing.assert_allclose(mixed.estimators["ekf"].rmse_delta_rad, alone.estimators["ekf"].rmse_delta_rad,
                               rtol=SAME_RTOL)
    hold = mixed.estimators["HoldPrior"]
    assert hold.rmse_delta_rad > 10 * mixed.estimators["ekf"].rmse_delta_rad and np.isnan(hold.nees_mean)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("kalman", "unknown estimator 'kalman'"),
        ("no_such_module_xyz:Thing", "cannot import no_such_module_xyz"),
        (f"{USER_MODULE}:Missing", "has no attribute 'Missing'"),
        (f"{USER_MODULE}:NOT_AN_ESTIMATOR", "neither a class with from_env"),
        ("missing/file.py:Thing", "file missing/file.py does not exist"),
        (f"bad label={USER_MODULE}:HoldPrior", "estimator label 'bad label'"),
        (":Thing", "must read 'package.module:Name'"),
    ],
)
def test_bad_specs_are_named(user_dir, spec, message):
    with pytest.raises(EstimatorError, match=message):
        resolve_estimators([spec])


def test_a_label_given_twice_is_refused(user_dir):
    with pytest.raises(EstimatorError, match="'ekf' is given twice"):
        resolve_estimators(["ekf", f"ekf={USER_MODULE}:HoldPrior"])


@pytest.mark.parametrize("spec", ["noequals", "=path.pt", "name="])
def test_checkpoint_specs_read_name_equals_path(spec):
    with pytest.raises(EstimatorError, match="must read NAME=PATH"):
        parse_checkpoint_specs([spec])
    assert parse_checkpoint_specs(["a=x.pt", "a=y.pt", "b=z.pt"]) == {"a": ["x.pt", "y.pt"], "b": ["z.pt"]}


# ---------------------------------------------------------------- checkpoints (torch)
@pytest.fixture
def saved_checkpoint(tiny_trainer, tmp_path):
    pytest.importorskip("torch")
    from psdse_harness.training import save_checkpoint

    path = save_checkpoint(tmp_path / "mine.pt", tiny_trainer.payload(1, [], {"command": "test"}))
    return tiny_trainer.config.model, path


@pytest.mark.parametrize("tiny_trainer", ["gru"], indirect=True)  # the kind does not matter here: the faster
def test_a_checkpoint_of_ones_own_runs_as_the_trained_network(saved_checkpoint):
    from learned_helpers import TINY_ENV, TINY_KWARGS

    from psdse_harness.estimators import ESTIMATORS, import_target

    kind, path = saved_checkpoint
    resolved = resolve_estimators(["ekf"], [f"mine={path}"])
    assert list(resolved) == ["ekf", "mine"] and isinstance(resolved["mine"], CheckpointEstimator)
    assert resolved["mine"].kind == kind and estimator_applies(resolved["mine"], TINY_ENV)
    assert not estimator_applies(resolved["mine"], "psdse_gym/IEEE14-v1")
    assert estimator_applies(resolved["mine"], TINY_ENV, TINY_KWARGS)
    assert not estimator_applies(resolved["mine"], TINY_ENV, {})  # trained on shorter episodes than the id's
    assert estimator_applies(None, TINY_ENV, {}) and estimator_applies(resolved["ekf"], "psdse_gym/IEEE14-v1")
    klass = import_target(ESTIMATORS[kind][0])
    both = {"mine": resolved["mine"], "direct": lambda env: klass.from_env(env, checkpoint=path)}
    result = evaluate(TINY_ENV, both, episodes=2, seed=1, **TINY_KWARGS)
    np.testing.assert_allclose(result.estimators["mine"].rmse_delta_rad, result.estimators["direct"].rmse_delta_rad,
                               rtol=SAME_RTOL)


def test_a_checkpoint_replaces_the_shipped_one_of_its_kind_only(saved_checkpoint):
    kind, path = saved_checkpoint
    resolved = resolve_estimators([kind], {kind: [path]})
    assert list(resolved) == [kind] and isinstance(resolved[kind], CheckpointEstimator)
    other = "gru" if kind == "kalmannet" else "kalmannet"
    with pytest.raises(EstimatorError, match=f"holds a {kind!r} model, but {other!r} is the built-in"):
        resolve_estimators([], [f"{other}={path}"])
    with pytest.raises(EstimatorError, match="already an estimator that is not learned"):
        resolve_estimators(["ekf"], [f"ekf={path}"])
    with pytest.raises(EstimatorError, match="more than one trained on"):
        resolve_estimators([], [f"mine={path}", f"mine={path}"])


def test_a_checkpoint_for_another_env_is_refused_unless_allowed(saved_checkpoint):
    import gymnasium as gym

    from baselines.learned.checkpoint import CheckpointError

    _, path = saved_checkpoint
    env = gym.make_vec("psdse_gym/WSCC9-v1", num_envs=1, vectorization_mode="vector_entry_point", **SHORT)
    try:
        with pytest.raises(CheckpointError, match="no .* checkpoint for psdse_gym/WSCC9-v1"):
            resolve_estimators([], [f"mine={path}"])["mine"](env)
        anywhere = resolve_estimators([], [f"mine={path}"], allow_other_env=True)["mine"]
        assert estimator_applies(anywhere, "psdse_gym/WSCC9-v1")
        assert anywhere(env).checkpoint_path == str(path)
    finally:
        env.close()


def test_a_checkpoint_serves_every_id_of_its_configuration():
    """Matched on the canonical kwargs, not the id: a Clean checkpoint runs on the plain id."""
    from psdse_gym.envs.registration import canonical_env_kwargs, registered_kwargs

    from psdse_harness.estimators import CheckpointRef

    def config(env_id):
        return canonical_env_kwargs(registered_kwargs(env_id))

    clean = CheckpointRef("psdse_gym/WSCC9-Clean-v1", config("psdse_gym/WSCC9-Clean-v1"), "clean.pt", "")
    error = CheckpointRef("psdse_gym/WSCC9-ModelError-v1", config("psdse_gym/WSCC9-ModelError-v1"), "error.pt", "")
    both = CheckpointEstimator("gru", (clean, error))
    assert both.checkpoint_for("psdse_gym/WSCC9-v1", config("psdse_gym/WSCC9-v1")) is clean
    assert both.checkpoint_for("psdse_gym/WSCC9-ModelError-v1", config("psdse_gym/WSCC9-ModelError-v1")) is error
    assert both.checkpoint_for("psdse_gym/WSCC9-Paper-v1", config("psdse_gym/WSCC9-Paper-v1")) is None
    assert estimator_applies(both, "psdse_gym/WSCC9-v1", {})
    assert not estimator_applies(both, "psdse_gym/WSCC9-Paper-v1", {})
