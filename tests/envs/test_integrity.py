"""Scored episodes leak no truth: not in step info, not in the model, not through the harness.

A leak agent reads everything a step hands out and, wherever something looks like a state,
predicts from it with the model's own f; if the env leaked the state of the report just
scored (as v0 did in ``info["true_state"]``), this agent would score almost exactly
(``x(k+1) = f(x(k))`` up to one report's process noise). Here it must score exactly as a
blind predictor that never reads info. With ``reveal_truth=True`` (the supervised path) the
same agent does score almost exactly, which shows the test would catch a leak.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import psdse_gym  # noqa: F401  (registers the ids)
from baselines import EKF
from psdse_gym.dynamics import Scenario
from psdse_gym.envs import EstimatorView
from psdse_gym.envs.report_engine import STEP_INFO_KEYS
from psdse_gym.errors import StageNotRevealedError
from psdse_gym.metrics import angle_and_speed_rmse
from psdse_harness.evaluate import EvaluationError, evaluate

SEED = 77
LENGTH_S = 2.0
#: The leak agent on an env that reveals the truth: delta RMSE far below the EKF's (rad).
LEAKED_DELTA_RAD = 1e-4
#: The EKF must beat the blind predictor by this factor (the blind score is not itself small).
BLIND_OVER_EKF = 5.0


def _state_like(value, n_states: int):
    """``value`` as a state if it has the shape of one (what a leak agent would try), else None."""
    array = np.asarray(value) if not isinstance(value, (str, list, type(None))) else None
    if array is None or array.dtype.kind not in "fc" or array.size != n_states:
        return None
    return array.reshape(1, n_states).astype(float)


def _run(env_id: str, agent: str, **kwargs) -> np.ndarray:
    """Per-report errors ``(T, 2n)`` of ``agent`` ("blind", "leak" or "ekf") on one seeded episode."""
    env = gym.make(env_id, episode_length_s=LENGTH_S, **kwargs)
    obs, info = env.reset(seed=SEED)
    model = env.unwrapped.model
    n_states = model.n_states
    ekf = EKF.from_env(EstimatorView(env)) if agent == "ekf" else None
    estimate = np.asarray(info["prior_mean"], dtype=float)[None]
    truncated = False
    stage = np.array([obs["stage"]])
    while not truncated:
        if ekf is not None:
            action = ekf.reset(obs, info) if info.get("report") is None else ekf.estimate(obs)
            estimate = np.asarray(action)[None]
        obs, _, _, truncated, info = env.step(estimate[0])
        if truncated:
            break
        leaked = [_state_like(v, n_states) for v in info.values()] if agent == "leak" else []
        leaked = [v for v in leaked if v is not None]
        if ekf is None:
            estimate = model.f(leaked[0] if leaked else estimate, stage)
        stage = np.array([obs["stage"]])
    return np.asarray(info["errors"])


@pytest.mark.parametrize(
    "env_id", ["psdse_gym/WSCC9-Paper-v1", "psdse_gym/WSCC9-UnknownSwitching-v1", "psdse_gym/Kundur-Clean-v1"]
)
def test_a_leak_agent_scores_as_a_blind_predictor(env_id):
    blind, leak = _run(env_id, "blind"), _run(env_id, "leak")
    np.testing.assert_array_equal(leak, blind)


def test_the_blind_predictor_is_a_poor_score():
    """So that equalling it means gaining nothing: an EKF on the same episode is far better."""
    blind, ekf = _run("psdse_gym/WSCC9-Paper-v1", "blind"), _run("psdse_gym/WSCC9-Paper-v1", "ekf")
    assert angle_and_speed_rmse(blind)[0] > BLIND_OVER_EKF * angle_and_speed_rmse(ekf)[0]


@pytest.mark.parametrize("env_id", ["psdse_gym/WSCC9-Paper-v1", "psdse_gym/Kundur-Clean-v1"])
def test_the_leak_agent_would_catch_a_leak(env_id):
    leak = _run(env_id, "leak", reveal_truth=True)
    angles = gym.make(env_id, episode_length_s=0.1).unwrapped.engine.angle_index
    assert np.sqrt(np.mean(leak[1:, angles] ** 2)) < LEAKED_DELTA_RAD


def test_step_info_keys_while_an_episode_runs():
    envs = gym.make_vec("psdse_gym/WSCC9-ModelError-v1", num_envs=2, vectorization_mode="vector_entry_point",
                        episode_length_s=0.5)
    _, info = envs.reset(seed=SEED)
    for _ in range(envs.unwrapped.n_reports - 1):
        _, _, _, truncated, info = envs.step(info["prior_mean"] if "prior_mean" in info else np.zeros((2, 6)))
        assert not truncated.any()
        assert {k for k in info if not k.startswith("_")} == set(STEP_INFO_KEYS)
    _, _, _, truncated, info = envs.step(np.zeros((2, 6)))
    assert truncated.all() and info["true_states"].shape == (2, envs.unwrapped.n_reports, 6)


def test_the_model_reveals_a_stage_only_once_it_is_telemetered():
    env = gym.make("psdse_gym/WSCC9-Paper-v1", episode_length_s=LENGTH_S)
    obs, _ = env.reset(seed=SEED)
    model, engine = env.unwrapped.model, env.unwrapped.engine
    x = model.prior_mean.copy()
    assert model.revealed_stages[0] == 0 and np.isinf(model.system.t_switch_s).all()
    assert np.isnan(model.system.y_red[0, 1:]).all() and not model.available[0, 1:].any()
    for stage in (1, 2):
        with pytest.raises(StageNotRevealedError, match=f"stage {stage} of episode row 0 has not begun"):
            model.f(x, [stage])
        with pytest.raises(StageNotRevealedError):
            model.h_jacobian(x, [stage])
    seen = 0
    while True:
        if obs["stage"] > seen:  # the report that first shows a stage: the model has it now
            seen = obs["stage"]
            assert model.revealed_stages[0] == seen
            np.testing.assert_array_equal(model.system.y_red[0, seen], engine._model_stages.system.y_red[0, seen])
            assert np.isfinite(model.h(x, [seen])).all()
        assert model.revealed_stages[0] == seen
        obs, _, _, truncated, _ = env.step(x[0])
        if truncated:
            break
    assert seen == 2


def test_untelemetered_tasks_offer_the_same_candidates_whatever_the_episode():
    env = gym.make("psdse_gym/WSCC9-UnknownSwitching-v1", episode_length_s=0.5)
    a = Scenario.fault_and_trip(8, (8, 9), name="a")
    b = Scenario.fault_and_trip(5, (5, 7), name="b")
    env.reset(seed=SEED, options={"scenario": a, "load_scale": 1.0})
    model, engine = env.unwrapped.model, env.unwrapped.engine
    first = model.candidates.system.y_red.copy()
    post_fault = engine._model_stages.system.y_red[0, 2].copy()  # line 8-9 out
    env.reset(seed=SEED + 1, options={"scenario": b, "load_scale": 1.0})
    np.testing.assert_array_equal(model.candidates.system.y_red, first)
    labels = model.candidate_labels
    assert labels[0] == "pre-disturbance" and "bolted fault at bus 8" in labels and "line 8-9 out" in labels
    c = labels.index("line 8-9 out")
    np.testing.assert_allclose(first[0, c], post_fault, rtol=1e-12)
    assert model.candidates.revealed_stages[0] == len(labels) - 1


def test_the_harness_refuses_an_env_that_reveals_truth():
    with pytest.raises(EvaluationError, match="reveal_truth=True"):
        evaluate("psdse_gym/WSCC9-v1", ["ekf"], episodes=1, episode_length_s=0.1, reveal_truth=True)


def test_an_estimator_view_holds_no_way_to_the_truth():
    env = gym.make("psdse_gym/WSCC9-v1", episode_length_s=0.5)
    env.reset(seed=SEED)
    view = EstimatorView(env)
    assert view.unwrapped.model is env.unwrapped.model and view.spec.id == "psdse_gym/WSCC9-v1"
    held = list(vars(view).values())
    assert env not in held and env.unwrapped not in held and env.unwrapped.engine not in held
    for name in ("engine", "np_random", "config", "step", "reset"):
        assert not hasattr(view, name), name
