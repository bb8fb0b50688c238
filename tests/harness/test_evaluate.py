"""The evaluation harness: same episodes for every estimator, reproducible numbers, provenance."""

from __future__ import annotations

import json

import numpy as np
import pytest

from psdse_harness.estimators import ESTIMATORS, estimator_factory
from psdse_harness.evaluate import evaluate

ENV = "psdse_gym/WSCC9-Paper-v1"
SHORT = {"episode_length_s": 1.5}


class Frozen:
    """A trivial estimator: always the prior mean (no covariance)."""

    def __init__(self, env):
        self.model = env.unwrapped.model

    @classmethod
    def from_env(cls, env):
        return cls(env)

    def reset(self, obs, info):
        return self.model.prior_mean.copy()

    def estimate(self, obs):
        return self.model.prior_mean.copy()


@pytest.fixture(scope="module")
def result():
    return evaluate(ENV, {"ekf": estimator_factory("ekf"), "frozen": Frozen.from_env}, episodes=3, seed=5,
                    batch_size=2, keep_trajectories=True, **SHORT)


def test_every_estimator_sees_the_same_episodes(result):
    truths = {name: t["truths"] for name, t in result.trajectories.items()}
    np.testing.assert_array_equal(truths["ekf"], truths["frozen"])
    assert [row["seed"] for row in result.estimators["ekf"].episodes] == [5, 6, 7]


def test_the_filter_beats_a_frozen_estimate_and_numbers_are_reproducible(result):
    ekf, frozen = result.estimators["ekf"], result.estimators["frozen"]
    assert ekf.rmse_delta_rad < frozen.rmse_delta_rad / 10
    assert np.isnan(frozen.nees_mean) and np.isfinite(ekf.nees_mean)
    assert set(ekf.rmse_by_phase) == {"pre-fault", "fault", "post-fault"}
    again = evaluate(ENV, ["ekf"], episodes=3, seed=5, batch_size=3, **SHORT)  # other chunking, same episodes
    assert again.estimators["ekf"].rmse_delta_rad == pytest.approx(ekf.rmse_delta_rad, rel=1e-12)


def test_kept_variances_are_the_covariance_diagonal_the_estimator_held(result):
    seen = []  # diag(P) of every call, (E, 2n) each, as the estimator itself holds it

    class Recording:
        def __init__(self, env):
            self.inner = estimator_factory("ekf")(env)

        def reset(self, obs, info):
            return self._record(self.inner.reset(obs, info))

        def estimate(self, obs):
            return self._record(self.inner.estimate(obs))

        @property
        def covariance(self):
            return self.inner.covariance

        def _record(self, x):
            seen.append(np.diagonal(np.asarray(self.inner.covariance), axis1=-2, axis2=-1).copy())
            return x

    kept = evaluate(ENV, {"rec": Recording}, episodes=2, seed=5, batch_size=2, keep_trajectories=True,
                    episode_length_s=0.5).trajectories["rec"]
    np.testing.assert_array_equal(kept["variances"], np.stack(seen, axis=1))
    assert kept["variances"].shape == kept["estimates"].shape
    assert np.isnan(result.trajectories["frozen"]["variances"]).all()  # no covariance: NaN


def test_nll_is_the_mean_of_the_per_report_gaussian_nll(result):
    """The aggregate is the mean of the per-episode means (equal-length episodes), inside its interval;
    an estimator without a covariance has none."""
    ekf, frozen = result.estimators["ekf"], result.estimators["frozen"]
    episodes = np.array([row["nll_mean"] for row in ekf.episodes])
    assert np.all(np.isfinite(episodes))
    np.testing.assert_allclose(ekf.nll_mean, episodes.mean(), rtol=1e-12)  # equal-length episodes
    lo, hi = ekf.nll_mean_ci
    assert lo <= ekf.nll_mean <= hi
    assert np.isnan(frozen.nll_mean) and all(np.isnan(frozen.nll_mean_ci))
    header = result.table().splitlines()[0]
    assert "NLL" in header


def test_results_are_written_with_provenance(result, tmp_path):
    json_path, csv_path = result.save(tmp_path / "run")
    data = json.loads(json_path.read_text(encoding="utf-8"))
    assert data["env_id"] == ENV and data["seed"] == 5 and data["episodes"] == 3
    assert data["env_kwargs"] == {"episode_length_s": "1.5"}
    for key in ("psdse_gym_version", "git_commit", "numpy", "scipy", "gymnasium", "python"):
        assert data["provenance"][key]
    lines = csv_path.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 1 + 2 * 3 and "git_commit" in lines[0]
    assert not list(tmp_path.glob("run/.*"))  # no temporary files left behind


def test_unknown_estimator_is_named():
    with pytest.raises(ValueError, match="unknown estimator 'kalman'"):
        estimator_factory("kalman")
    assert {"ekf", "ukf"} <= set(ESTIMATORS)


def test_diagnostics_of_batches_are_merged_by_kind():
    from psdse_harness.evaluate import merge_diagnostics

    merged = merge_diagnostics(
        [
            {"resamples": 3, "ess_mean": 10.0, "ess_min": 2.0, "note": "x"},
            {"resamples": 1, "ess_mean": 40.0, "ess_min": 5.0},
        ],
        weights=[3, 1],
    )
    assert merged == {"resamples": 4.0, "ess_mean": 17.5, "ess_min": 2.0}


class Runaway(Frozen):
    """The prior mean, its speeds 1e6 rad/s off from report 2 on: a finite estimate beyond the action Box."""

    def estimate(self, obs):
        x = self.model.prior_mean.copy()
        if float(np.asarray(obs["t_s"]).reshape(-1)[0]) > 1.5 / 60:
            x[:, x.shape[1] // 2:] += 1e6
        return x


def test_an_estimate_beyond_the_action_box_is_scored_as_the_env_scores_it():
    """The env clips an action to +-ACTION_BOUND before scoring it; the referee does the same (it
    checks its errors against the env's end-of-episode errors, so a mismatch would raise)."""
    from psdse_gym.envs.report_engine import ACTION_BOUND

    r = evaluate(ENV, {"runaway": Runaway.from_env}, episodes=2, seed=5, **SHORT).estimators["runaway"]
    assert ACTION_BOUND * 0.9 < r.rmse_omega_rad_s < ACTION_BOUND * 1.1
