"""The detailed-dynamics envs: registered, Gymnasium-conform, scored on the estimator model's
state, the vector env equal to the scalar env, bad arguments refused where they enter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import psdse_gym  # noqa: F401  (registers the ids)
from psdse_gym.cases.library import andes_case_files
from psdse_gym.detailed_model import ESTIMATOR_MODELS
from psdse_gym.dynamics.events import Scenario
from psdse_gym.envs.registration import DETAILED_TASK_IDS
from psdse_gym.envs.report_engine import STEP_INFO_KEYS
from psdse_gym.envs.sampler import ModelError, ScenarioSampler
from psdse_gym.errors import ActionError, CaseError, ConfigError, MeasurementError

SEED = 5
KUNDUR = "psdse_gym/Kundur-Clean-v1"
KUNDUR_MODEL_ERROR = "psdse_gym/Kundur-ModelError-v1"
#: A fault at 0.3 s cleared by a line trip, on a noise-free plant: still until the fault.
FAULT_AT_S = 0.3
STILL = {"episode_length_s": 0.5, "process_noise_pu": 0.0}


@pytest.mark.parametrize("choice", ["exact"] + [pytest.param(c, marks=pytest.mark.slow) for c in ESTIMATOR_MODELS[1:]])
def test_check_env(choice):
    env = gym.make(KUNDUR, estimator_model=choice, episode_length_s=0.5)
    check_env(env.unwrapped, skip_render_check=True)


def _with_its_data(env_id: str):
    """NPCC's ids need an installed ANDES (their data's source): slow, skipped without it."""
    if "/NPCC-" not in env_id:
        return env_id
    skip = pytest.mark.skipif(andes_case_files("npcc") is None, reason="NPCC's data come from ANDES, not installed")
    return pytest.param(env_id, marks=[pytest.mark.slow, skip])


@pytest.mark.parametrize("env_id", [_with_its_data(env_id) for env_id in sorted(DETAILED_TASK_IDS)])
def test_every_detailed_id_makes_resets_and_steps(env_id):
    env = gym.make(env_id, episode_length_s=0.1)
    obs, info = env.reset(seed=SEED)
    assert env.observation_space.contains(obs)
    model = env.unwrapped.model
    assert env.action_space.shape == (model.n_states,) == (len(model.state_names),)
    _, reward, _, _, info = env.step(info["prior_mean"])
    assert np.isfinite(reward) and set(info) == set(STEP_INFO_KEYS)


@pytest.mark.parametrize("choice", ESTIMATOR_MODELS)
def test_the_truth_scores_zero_and_the_episode_end_tells_each_kind(choice):
    env = gym.make(KUNDUR, estimator_model=choice, episode_length_s=0.5)
    _, info = env.reset(seed=SEED)
    engine = env.unwrapped.engine
    prior_reward = None
    for k in range(engine.n_reports):
        truth = np.nan_to_num(engine.x_true[0, k], nan=1.0)  # a state the truth has not is not scored
        truth[engine.angle_index] += 2 * np.pi  # a whole turn is no error
        _, reward, _, truncated, step_info = env.step(truth)
        assert reward == pytest.approx(0.0, abs=1e-20)
        if k == 0:
            prior_reward = engine.score(info["prior_mean"][None], np.array([0]))[0][0]
    assert truncated and prior_reward < -1e-3
    kinds = set(env.unwrapped.model.state_kinds)
    expected = {
        "exact": {"rmse_angle_rad", "rmse_speed_pu", "rmse_machine_pu", "rmse_exciter_pu", "rmse_governor_pu"},
        "two-axis": {"rmse_angle_rad", "rmse_speed_pu", "rmse_machine_pu", "rmse_exciter_pu", "rmse_governor_pu"},
        "classical": {"rmse_speed_pu"},
        "unknown-input": {"rmse_angle_rad", "rmse_speed_pu", "rmse_machine_pu", "rmse_exciter_pu"},  # P_m: no state
    }[choice]
    assert {k for k in step_info if k.startswith("rmse_")} == expected
    assert all(step_info[k] == pytest.approx(0.0, abs=1e-12) for k in expected)
    assert step_info["true_states"].shape == (engine.n_reports, engine.n_states) and kinds


@pytest.mark.parametrize("kwargs", [{}, {"frequency": True}])
def test_the_vector_env_is_the_scalar_env_per_seed(kwargs):
    """To rounding: a batch pads every episode's stage factors to the widest (zero columns)."""
    venv = gym.make_vec(KUNDUR, num_envs=2, vectorization_mode="vector_entry_point", episode_length_s=0.5, **kwargs)
    obs_v, info_v = venv.reset(seed=SEED)
    for i in range(2):
        env = gym.make(KUNDUR, episode_length_s=0.5, **kwargs)
        obs, info = env.reset(seed=SEED + i)
        np.testing.assert_allclose(obs["z"], obs_v["z"][i], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(info["prior_mean"], info_v["prior_mean"][i])
        np.testing.assert_allclose(env.unwrapped.engine.x_true[0], venv.unwrapped.engine.x_true[i], rtol=0, atol=1e-12)


def test_reward_scales_and_priors_follow_the_kind_of_each_state():
    env = gym.make(KUNDUR, episode_length_s=0.5, reward_scale=(0.02, 0.03), state_reward_scale_pu=0.5)
    engine = env.unwrapped.engine
    kinds = np.array(engine.state_kinds)
    np.testing.assert_array_equal(engine.reward_scale_per_state[kinds == "angle"], 0.02)
    np.testing.assert_allclose(engine.reward_scale_per_state[kinds == "speed"], 0.03 / engine.omega_s_rad_s)
    np.testing.assert_array_equal(engine.reward_scale_per_state[kinds == "exciter"], 0.5)
    _, info = env.reset(seed=SEED)
    np.testing.assert_allclose(np.diag(info["prior_cov"])[kinds == "machine"], 0.01**2)


def test_an_action_of_the_wrong_size_names_the_estimator_model():
    env = gym.make(KUNDUR, estimator_model="classical", episode_length_s=0.5)
    env.reset(seed=SEED)
    with pytest.raises(ActionError, match="8 states of the 'classical' estimator model"):
        env.step(np.zeros(52))
    bad = env.unwrapped.model.prior_mean[0].copy()
    bad[5] = np.nan
    with pytest.raises(ActionError, match=r"GENCLS@2:1.omega_pu \(speed\)"):
        env.step(bad)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"estimator_model": "fifth-order"}, "estimator_model must be one of"),
        ({"sampler": ScenarioSampler()}, r"load_scale_range must be \(1.0, 1.0\)"),
        ({"state_prior_std_pu": 0.0}, "state_prior_std_pu"),
        ({"case": "wscc9"}, "has no dynamic records"),
    ],
)
def test_bad_arguments_are_refused_at_make(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        gym.make(KUNDUR, **kwargs)


@pytest.mark.parametrize(
    "frequency, match",
    [
        ("yes", r"frequency must be a FrequencyChannels, a dict of its fields, True/False or None, got 'yes' \(str\)"),
        ({"freq_sigma_hz": 0.0}, r"FrequencyChannels.freq_sigma_hz must be a finite number > 0"),
        ({"sigma": 0.1}, "unknown FrequencyChannels field 'sigma'"),
        ({"rocof": "no"}, "FrequencyChannels.rocof must be True or False"),
    ],
)
def test_bad_frequency_channels_are_refused_at_make(frequency, match):
    with pytest.raises(MeasurementError, match=match):
        gym.make(KUNDUR, frequency=frequency)


def test_frequency_channels_follow_the_phasors_and_vanish_at_a_bolted_fault():
    env = gym.make(KUNDUR, episode_length_s=0.5, frequency={"rocof": True})
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=SEED, options={"scenario": Scenario.fault_and_trip(8, (8, 9), t_fault_s=0.1)})
    engine = env.unwrapped.engine
    layout = engine.layout
    assert [kind for kind, _ in layout.blocks][-2:] == ["freq", "rocof"]
    freq, rocof = layout.block("freq"), layout.block("rocof")
    assert layout.names[freq.start].startswith("dF@") and not layout.is_angle[freq].any()
    np.testing.assert_allclose(layout.sigma[freq], 0.01 / 3)
    np.testing.assert_allclose(layout.sigma[rocof], 0.1 / 3)
    faulted = list(layout.names).index("dF@8")
    during = engine.true_stage[0] == 1
    assert during.any() and not engine.mask[0, during, faulted].any() and engine.mask[0, ~during, faulted].all()
    assert np.isfinite(engine.z_obs[0]).all()
    only_frequency = gym.make(KUNDUR, episode_length_s=0.5, frequency={"rocof": False}).unwrapped.engine.layout
    assert [kind for kind, _ in only_frequency.blocks][-1] == "freq" and only_frequency.n_channels == rocof.start


def test_a_load_scale_other_than_one_is_refused_at_reset():
    env = gym.make(KUNDUR, episode_length_s=0.5)
    with pytest.raises(ConfigError, match="load_scale must be 1.0"):
        env.reset(seed=SEED, options={"load_scale": 1.05})
    env.reset(seed=SEED, options={"scenario": Scenario.fault_and_trip(8, (8, 9), t_fault_s=0.1), "load_scale": 1.0})


def _still_episode(env_id: str, **kwargs):
    env = gym.make(env_id, **STILL, **kwargs)
    env.reset(seed=SEED, options={"scenario": Scenario.fault_and_trip(8, (8, 9), t_fault_s=FAULT_AT_S)})
    return env.unwrapped.engine


def test_a_nil_model_error_is_the_clean_truth_simulated_episode_by_episode():
    """The model-error path (a plant per slot, run alone) gives the batched path's truth."""
    clean = _still_episode(KUNDUR)
    nil = _still_episode(KUNDUR, model_error=ModelError(0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(nil.x_true, clean.x_true, rtol=0, atol=1e-12)


def test_model_error_moves_the_plant_to_its_own_equilibrium_and_keeps_the_model_nominal():
    clean, wrong = _still_episode(KUNDUR), _still_episode(KUNDUR_MODEL_ERROR)
    before = np.flatnonzero(clean.t_s[:-1] < FAULT_AT_S - 1e-9)
    scored = wrong.scored_index
    # Each plant sits still before the fault: its records, loads and operating point agree.
    for engine in (clean, wrong):
        drift = np.abs(engine.x_true[0, before][:, scored] - engine.x_true[0, 0, scored])
        assert drift.max() < 1e-9
    # The perturbed plant's equilibrium is not the nominal one; the estimator's model is.
    np.testing.assert_allclose(clean.x_true[0, 0, scored], clean.model.system.x0[0, scored], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(wrong.model.system.x0, clean.model.system.x0)
    angle_shift = np.abs(wrong.x_true[0, 0, wrong.angle_index] - clean.x_true[0, 0, clean.angle_index])
    assert angle_shift.max() > 1e-3


def test_the_model_error_vector_env_is_the_scalar_env_per_seed():
    kwargs = {"episode_length_s": 0.25}
    venv = gym.make_vec(KUNDUR_MODEL_ERROR, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    obs_v, _ = venv.reset(seed=SEED)
    for i in range(2):
        env = gym.make(KUNDUR_MODEL_ERROR, **kwargs)
        obs, _ = env.reset(seed=SEED + i)
        np.testing.assert_allclose(obs["z"], obs_v["z"][i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(env.unwrapped.engine.x_true[0], venv.unwrapped.engine.x_true[i], rtol=0, atol=1e-12)


def test_npcc_without_andes_is_refused_by_name(monkeypatch):
    import importlib.util

    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    with pytest.raises(CaseError, match="case 'npcc' reads its data from an installed ANDES package"):
        gym.make("psdse_gym/NPCC-Clean-v1")


def test_without_stage_telemetry_the_model_offers_the_candidate_networks_and_never_the_stage():
    env = gym.make("psdse_gym/Kundur-UnknownSwitching-v1", episode_length_s=0.5)
    obs, info = env.reset(seed=SEED, options={"scenario": Scenario.fault_and_trip(8, (8, 9), t_fault_s=0.1)})
    engine, model = env.unwrapped.engine, env.unwrapped.model
    for _ in range(engine.n_reports):
        assert obs["stage"] == 0
        obs, *_ = env.step(info["prior_mean"])
    assert len(np.unique(engine.true_stage[0])) == 3 and model.revealed_stages[0] == 0
    assert engine.mask[0].all()  # no channel is flagged missing by the topology: that would tell the switch
    candidates, labels = model.candidates, model.candidate_labels
    assert labels[0] == "pre-disturbance" and candidates.revealed_stages[0] == len(labels) - 1
    full = engine._model_stages  # the episode's own stages, which the estimator is not given
    x = engine.x_true[:1, 10]
    for stage, label in ((1, "bolted fault at bus 8"), (2, "line 8-9")):
        slot = next(k for k, name in enumerate(labels) if name.startswith(label))
        np.testing.assert_allclose(candidates.f(x, np.array([slot])), full.f(x, np.array([stage])), rtol=0, atol=1e-12)
        np.testing.assert_allclose(candidates.h(x, np.array([slot])), full.h(x, np.array([stage])), rtol=0, atol=1e-12)
