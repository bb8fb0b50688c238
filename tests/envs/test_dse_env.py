"""Tests of `DSEEnv`: determinism, pickling, honest timing, oracle scores, masks, errors."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from env_helpers import SHORT_EPISODE_S, assert_episodes_equal, make_short, run_episode
from gymnasium.error import ResetNeeded

from psdse_gym.dynamics import Scenario
from psdse_gym.dynamics.stages import PHASES
from psdse_gym.dynamics.state import state_error
from psdse_gym.envs import DSEEnv, ModelError
from psdse_gym.envs.report_engine import STEP_INFO_KEYS
from psdse_gym.errors import ActionError, ConfigError, MeasurementError, PsdseError
from psdse_gym.measurements import CHANNEL_KINDS

SEED = 2024
#: Steps taken before a pickle round-trip.
STEPS_BEFORE_PICKLE = 45
#: Sample std of the normalized measurement residual vs 1; loss and gross-error shares.
STD_RTOL = 0.05
SHARE_RTOL = 0.15
#: Residuals beyond this many sigmas are gross errors (they are 20 sigmas by default).
GROSS_THRESHOLD_SIGMAS = 8.0
#: Arithmetic done in another order (wrapping, the mean in the reward): relative.
ROUND_OFF_RTOL = 1e-9
ROUND_OFF_ATOL = 1e-12


def _prior_policy(_env, _obs, info):
    return info["prior_mean"]


def _oracle(env, _obs, _info):
    engine = env.unwrapped.engine
    return engine.x_true[0, engine.k[0]]  # the true state of the report just observed (test privilege)


# ------------------------------------------------------------------ determinism
def test_same_seed_same_episode(env_id):
    a = run_episode(make_short(env_id), SEED)
    b = run_episode(make_short(env_id), SEED)
    assert_episodes_equal(a, b)
    assert len(a["reward"]) == SHORT_EPISODE_S * 60


def test_different_seeds_differ(env_id):
    a = run_episode(make_short(env_id), SEED)
    b = run_episode(make_short(env_id), SEED + 1)
    assert not np.array_equal(a["obs"]["z"], b["obs"]["z"])
    assert not np.array_equal(a["reward"], b["reward"])
    assert not np.array_equal(a["reset_info"]["prior_mean"], b["reset_info"]["prior_mean"])


def test_reset_without_seed_continues_the_stream():
    env = make_short("psdse_gym/WSCC9-v1")
    first = run_episode(env, SEED)
    second = run_episode(env, None)
    assert not np.array_equal(first["obs"]["z"], second["obs"]["z"])
    again = make_short("psdse_gym/WSCC9-v1")
    run_episode(again, SEED)
    assert_episodes_equal(second, run_episode(again, None))


def test_pickle_round_trip_continues_identically(env_id):
    env = make_short(env_id)
    _, info = env.reset(seed=SEED)
    for _ in range(STEPS_BEFORE_PICKLE):
        env.step(info["prior_mean"])
    clone = pickle.loads(pickle.dumps(env))
    action = info["prior_mean"] + 0.01

    def rest(e):
        out, truncated = [], False
        while not truncated:
            obs, reward, _, truncated, step_info = e.step(action)
            out.append((obs, reward, step_info))
        return out

    for (obs_a, r_a, i_a), (obs_b, r_b, i_b) in zip(rest(env), rest(clone), strict=True):
        for key in obs_a:
            np.testing.assert_array_equal(obs_a[key], obs_b[key])
        assert r_a == r_b
        assert i_a.keys() == i_b.keys()
        for key in i_a:
            if key == "scenario":
                assert i_a[key] == i_b[key]
            else:
                np.testing.assert_array_equal(i_a[key], i_b[key], err_msg=key)
    # The generator went along too: the next episodes agree.
    assert_episodes_equal(run_episode(env, None), run_episode(clone, None))


# ------------------------------------------------------------ timing and scoring
def test_oracle_scores_zero(env_id):
    record = run_episode(make_short(env_id), SEED, _oracle)
    np.testing.assert_array_equal(record["reward"], 0.0)
    np.testing.assert_array_equal(record["truth"]["errors"], 0.0)


def test_frozen_prefault_estimate_is_worse_during_and_after_the_fault(env_id):
    frozen = lambda env, _obs, _info: env.unwrapped.model.system.x0[0]  # noqa: E731
    record = run_episode(make_short(env_id), SEED, frozen)
    phase = np.array(PHASES)[record["truth"]["phases"]]
    mean = {p: record["reward"][phase == p].mean() for p in PHASES}
    assert set(phase) == set(PHASES)
    assert mean["fault"] < mean["pre-fault"]
    assert mean["post-fault"] < mean["pre-fault"]


def test_step_info_holds_no_truth_until_the_episode_ends(env_id):
    env = make_short(env_id)
    obs, info = env.reset(seed=SEED)
    engine = env.unwrapped.engine
    x_true, t_grid = engine.x_true[0].copy(), engine.t_s
    actions = []
    for k in range(engine.n_reports):
        action = info["prior_mean"] + 0.01 * k
        actions.append(action)
        next_obs, reward, _, truncated, step_info = env.step(action)
        assert step_info["report"] == k and step_info["stage"] == obs["stage"]
        assert step_info["t_s"] == obs["t_s"][0] == t_grid[k]
        assert next_obs["t_s"][0] == t_grid[k + 1]
        assert truncated == (k == engine.n_reports - 1)
        if not truncated:
            assert set(step_info) == set(STEP_INFO_KEYS), sorted(step_info)
        obs = next_obs
    t = engine.n_reports
    np.testing.assert_array_equal(step_info["true_states"], x_true[:t])
    np.testing.assert_array_equal(step_info["errors"], state_error(np.array(actions), x_true[:t]))
    np.testing.assert_array_equal(step_info["phases"], engine.phase[0, :t])
    assert step_info["scenario"] == engine.scenarios[0]


def test_reward_wraps_angle_errors_and_uses_the_scale():
    env = make_short("psdse_gym/WSCC9-v1", reward_scale=(0.1, 2.0))
    env.reset(seed=SEED)
    engine = env.unwrapped.engine
    n = engine.n_machines
    action = engine.x_true[0, 0].copy()
    action[0] += 2 * np.pi + 0.05  # a whole turn off is no error
    action[n] -= 0.5
    _, reward, _, _, _ = env.step(action)
    np.testing.assert_allclose(engine.errors[0, 0, 0], 0.05, rtol=ROUND_OFF_RTOL)
    np.testing.assert_allclose(reward, -((0.05 / 0.1) ** 2 + (0.5 / 2.0) ** 2) / (2 * n), rtol=ROUND_OFF_RTOL)


def test_render_draws_an_rgb_image():
    env = make_short("psdse_gym/WSCC9-v1", render_mode="rgb_array")
    _, info = env.reset(seed=SEED)
    for _ in range(5):
        env.step(info["prior_mean"])
    image = env.render()
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.shape[0] > 100 and image.shape[1] > 100
    assert image.std() > 0  # not blank


def test_the_frame_shows_coi_relative_angles_and_speeds_and_the_truth_only_at_the_end():
    from psdse_gym.envs.render import frame_figure

    env = make_short("psdse_gym/WSCC9-v1", render_mode="rgb_array")
    _, info = env.reset(seed=SEED)
    prior = np.asarray(info["prior_mean"])
    m = env.unwrapped.model.system.m_inertia[0]
    n = m.shape[0]
    truncated, steps = False, 0
    while not truncated:
        _, _, _, truncated, info = env.step(prior)
        steps += 1
        if steps == 3:
            during = env.render()
    assert env.render().shape == during.shape
    t_s = env.unwrapped.engine.t_s
    estimates = np.tile(env.unwrapped.model.prior_mean[0], (4, 1))
    fig = frame_figure("wscc9", t_s, estimates, np.asarray(info["true_states"]), m)
    ax_angle, ax_speed = fig.axes
    angles = np.array([line.get_ydata() for line in ax_angle.lines[:n]])  # the truth's n machines
    np.testing.assert_allclose(m @ angles / m.sum(), 0.0, atol=1e-9)  # relative to the centre of inertia
    np.testing.assert_array_equal(np.array([line.get_ydata() for line in ax_speed.lines[:n]]).T,
                                  np.asarray(info["true_states"])[:, n:])
    assert len(ax_angle.lines) == 2 * n and len(ax_angle.lines[n].get_xdata()) == 4  # estimates drawn as far as given
    blind = frame_figure("wscc9", t_s, estimates, None, m)
    assert len(blind.axes[0].lines) == n  # during an episode: the estimates only


# ----------------------------------------------------------------- observation
def test_float32_observations_are_in_the_space():
    env = make_short("psdse_gym/NewEngland39-v1", dtype="float32")
    obs, info = env.reset(seed=SEED)
    assert obs["z"].dtype == np.float32 and obs["t_s"].dtype == np.float32
    assert obs in env.observation_space
    for _ in range(3):
        obs, *_ = env.step(info["prior_mean"])
        assert obs in env.observation_space
    # The same episode as in float64, rounded once.
    z64 = make_short("psdse_gym/NewEngland39-v1").reset(seed=SEED)[0]["z"]
    np.testing.assert_array_equal(env.reset(seed=SEED)[0]["z"], z64.astype(np.float32))


def test_observations_stay_in_the_space_over_an_episode(env_id):
    env = make_short(env_id)
    record = run_episode(env, SEED)
    space = env.observation_space
    for k in range(len(record["reward"]) + 1):
        assert {key: v[k] for key, v in record["obs"].items()} in space


@pytest.mark.parametrize(("rate_hz", "length_s"), [(10, 0.3), (25, 1.4), (100, 0.7), (60, 0.7 + 1e-11)])
def test_last_report_time_is_inside_the_space(rate_hz, length_s):
    # k * (1 / rate) can exceed the episode length by an ulp (3 * 0.1 > 0.3); k / rate cannot.
    env = DSEEnv(case="wscc9", pmu={"rate_hz": rate_hz}, episode_length_s=length_s)
    _, info = env.reset(seed=SEED)
    truncated = False
    while not truncated:
        obs, _, _, truncated, _ = env.step(info["prior_mean"])
    assert obs["t_s"][0] == env.observation_space["t_s"].high[0] == env.config.episode_length_s
    assert obs in env.observation_space


def test_masks_drop_what_they_say():
    # Paper 9-bus scenario with every channel kind and bursty losses.
    pmu = {"channels": CHANNEL_KINDS, "dropout_prob": 0.2, "dropout_burst_reports": 3.0}
    env = gym.make("psdse_gym/WSCC9-Paper-v1", pmu=pmu)
    record = run_episode(env, SEED)
    z, mask, stage = record["obs"]["z"], record["obs"]["mask"], record["obs"]["stage"]
    names = np.array(env.unwrapped.model.layout.names)
    assert mask.dtype == np.int8
    np.testing.assert_array_equal(z[mask == 0], 0.0)
    phase = np.array([PHASES[p] for p in env.unwrapped.engine.phase[0]])
    va8 = names == "Va@8"
    line89 = np.isin(names, ["Imag@8-9", "Iang@8-9", "Imag@8-9@to", "Iang@8-9@to"])
    np.testing.assert_array_equal(mask[phase == "fault"][:, va8], 0)
    np.testing.assert_array_equal(mask[phase == "post-fault"][:, line89], 0)
    available = env.unwrapped.model.available[0][stage]
    assert not np.any(mask.astype(bool) & ~available)
    np.testing.assert_allclose(1.0 - mask[available].mean(), 0.2, rtol=SHARE_RTOL)


def test_measurement_errors_in_z_match_the_config():
    pmu = {"bad_data_prob": 0.02, "bad_data_sigmas": 20.0}
    env = gym.make("psdse_gym/NewEngland39-Paper-v1", pmu=pmu)
    run_episode(env, SEED)  # to its end: the model has seen every stage
    engine, model = env.unwrapped.engine, env.unwrapped.model
    z_true = np.stack(
        [model.h(engine.x_true[0, k][None], engine.stage[0, k : k + 1])[0] for k in range(engine.n_reports + 1)]
    )
    normalized = model.residual_z(engine.z_obs[0], z_true) / model.layout.sigma
    delivered = engine.mask[0].astype(bool)
    gross = delivered & (np.abs(normalized) > GROSS_THRESHOLD_SIGMAS)
    np.testing.assert_allclose(gross.sum() / delivered.sum(), 0.02, rtol=SHARE_RTOL)
    np.testing.assert_allclose(np.abs(normalized[gross]).mean(), 20.0, rtol=STD_RTOL)
    np.testing.assert_allclose(normalized[delivered & ~gross].std(), 1.0, rtol=STD_RTOL)


# ------------------------------------------------------------------ reset options
def test_reset_options_fix_the_episode():
    env = make_short("psdse_gym/IEEE14-v1")
    scenario = Scenario.fault_and_trip(4, (4, 5), t_fault_s=0.5, name="mine")
    _, info = env.reset(seed=SEED, options={"scenario": scenario, "load_scale": 1.05})
    assert "scenario" not in info and info["load_scale"] == 1.05  # no advance notice of the fault
    assert env.unwrapped.engine.scenarios[0] == scenario
    with pytest.raises(ConfigError, match=r"unknown reset options \['fault'\]"):
        env.reset(options={"fault": 3})


@pytest.mark.parametrize("env_id", ["psdse_gym/WSCC9-v1", "psdse_gym/WSCC9-Paper-v1"])
def test_load_scale_alone_sets_the_loading_and_keeps_the_draws(env_id):
    env = make_short(env_id)
    _, plain = env.reset(seed=SEED)
    plain_scenario, plain_truth = env.unwrapped.engine.scenarios[0], env.unwrapped.engine.x_true[0].copy()
    _, info = env.reset(seed=SEED, options={"load_scale": 1.05})
    engine = env.unwrapped.engine
    assert info["load_scale"] == 1.05
    assert engine.scenarios[0] == plain_scenario  # the sampler's draw, at the loading asked for
    assert not np.allclose(engine.x_true[0, -1], plain_truth[-1])
    # The same draws from the generator: the prior's noise (drawn last) is the same.
    np.testing.assert_allclose(info["prior_mean"] - engine.x_true[0, 0], plain["prior_mean"] - plain_truth[0],
                               rtol=0, atol=ROUND_OFF_ATOL)


def test_actions_beyond_the_box_are_scored_as_the_bound():
    clipped, huge = make_short("psdse_gym/WSCC9-v1"), make_short("psdse_gym/WSCC9-v1")
    bound = clipped.action_space.high
    clipped.reset(seed=SEED)
    huge.reset(seed=SEED)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow on the way
        for sign in (1.0, -1.0):
            _, r_clipped, *_ = clipped.step(sign * bound)
            _, r_huge, *_ = huge.step(np.full_like(bound, sign * 1e300))
            assert np.isfinite(r_huge) and r_huge == r_clipped


# ----------------------------------------------------------------- model error
def test_model_error_perturbs_the_truth_and_keeps_the_model_nominal():
    scenario = Scenario.fault_and_trip(4, (4, 5), t_fault_s=0.5)
    options = {"scenario": scenario, "load_scale": 1.0}
    plain = make_short("psdse_gym/NewEngland39-v1", process_noise_pu=0.0)
    wrong = make_short("psdse_gym/NewEngland39-ModelError-v1", process_noise_pu=0.0)
    plain.reset(seed=SEED, options=options)
    wrong.reset(seed=SEED, options=options)
    nominal, perturbed = plain.unwrapped, wrong.unwrapped
    # The model is the nominal one of the same episode...
    for name, value in nominal.model.episode_arrays().items():
        if name.startswith(("system.", "mats.")):
            np.testing.assert_array_equal(perturbed.model.episode_arrays()[name], value, err_msg=name)
    # ...while the truth moved: another equilibrium and another trajectory.
    assert not np.allclose(perturbed.engine.x_true[0, 0], nominal.engine.x_true[0, 0])
    np.testing.assert_array_equal(nominal.engine.x_true[0, 0], nominal.model.system.x0[0])
    # The nominal model reproduces the nominal truth report to report (no process noise); not the perturbed one.
    x, stage = nominal.engine.x_true[0, :30], nominal.engine.stage[0, :30]
    np.testing.assert_allclose(nominal.model.f(x[:-1][None], stage[:1])[0][0], x[1], rtol=0, atol=ROUND_OFF_ATOL)
    xp = perturbed.engine.x_true[0, :30]
    mismatch = np.abs(perturbed.model.f(xp[:1], stage[:1])[0] - xp[1]).max()
    assert mismatch > 1e3 * ROUND_OFF_ATOL


def test_zero_model_error_is_the_nominal_truth():
    plain = make_short("psdse_gym/WSCC9-v1")
    zero = make_short("psdse_gym/WSCC9-v1", model_error=ModelError(0.0, 0.0, 0.0, 0.0))
    a, b = plain.reset(seed=SEED), zero.reset(seed=SEED)
    # Same scenario and load; the truth's draws of the (zero) errors come before the noise.
    assert plain.unwrapped.engine.scenarios == zero.unwrapped.engine.scenarios
    np.testing.assert_allclose(zero.unwrapped.engine.x_true[0, 0], plain.unwrapped.engine.x_true[0, 0], rtol=1e-12)
    assert a[1]["load_scale"] == b[1]["load_scale"]


# ---------------------------------------------------------------------- errors
@pytest.fixture(scope="module")
def wscc9():
    env = DSEEnv(case="wscc9", episode_length_s=0.5)
    env.reset(seed=SEED)
    return env


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.zeros(3), r"shape \(3,\); expected \(6,\)"),
        (np.zeros((1, 7)), r"shape \(1, 7\)"),
        (np.array([0.0, np.nan, 0, 0, 0, 0]), r"non-finite entry \(nan\) at index 1, the delta of machine 2"),
        (np.array([0.0, 0, 0, 0, 0, np.inf]), r"non-finite entry \(inf\)"),
        ("abc", "numeric"),
    ],
)
def test_bad_action_raises_action_error(wscc9, action, match):
    k = wscc9.engine.k[0]
    with pytest.raises(ActionError, match=match):
        wscc9.step(action)
    assert wscc9.engine.k[0] == k  # a rejected action does not advance the episode


def test_step_before_reset():
    with pytest.raises(RuntimeError, match="reset"):
        DSEEnv(case="wscc9", episode_length_s=0.5).step(np.zeros(6))
    with pytest.raises(ResetNeeded):
        gym.make("psdse_gym/WSCC9-v1", episode_length_s=0.5).step(np.zeros(6))


def test_step_after_truncation():
    env = DSEEnv(case="wscc9", episode_length_s=1 / 60)
    _, info = env.reset(seed=SEED)
    assert env.step(info["prior_mean"])[3] is True
    with pytest.raises(RuntimeError, match="truncated"):
        env.step(info["prior_mean"])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"pmu": {"placement": (1, 999)}}, MeasurementError, r"unknown bus 999"),
        ({"pmu": {"rate_hz": 45}}, MeasurementError, r"rate_hz must be one of .* got 45"),
        ({"pmu": "all"}, ConfigError, "pmu must be a PMUConfig"),
        ({"episode_length_s": 1.005}, ConfigError, r"whole number of report intervals \(1/60 s\)"),
        ({"episode_length_s": 1.0, "pmu": {"rate_hz": 30}, "substeps_per_report": 0}, ConfigError, "substeps"),
        ({"episode_length_s": -1.0}, ConfigError, "episode_length_s"),
        ({"dtype": "float16"}, ConfigError, "dtype must be float32 or float64, got 'float16'"),
        ({"dtype": "int32"}, ConfigError, "dtype must be float32 or float64"),
        ({"dtype": "banana"}, ConfigError, "dtype must be float32 or float64, got 'banana'"),
        ({"prior_std": (0.1, -1.0)}, ConfigError, "prior_std"),
        ({"reward_scale": (0.0, 1.0)}, ConfigError, "reward_scale"),
        ({"process_noise_pu": np.nan}, ConfigError, "process_noise_pu"),
        ({"model_error": {"h_rel": 1.5}}, ConfigError, "h_rel"),
        ({"case": "wscc9", "scenario": Scenario(), "sampler": object()}, ConfigError, "not both"),
        ({"render_mode": "human"}, ConfigError, "render_mode must be one of"),
    ],
)
def test_bad_kwargs_name_the_problem(kwargs, error, match):
    kwargs = {"case": "wscc9", **kwargs}
    with pytest.raises(error, match=match):
        DSEEnv(**kwargs)


def test_too_many_stages_names_the_limit():
    env = DSEEnv(case="wscc9", episode_length_s=0.5, max_stages=2)
    with pytest.raises(PsdseError, match="max_stages"):
        env.reset(seed=SEED, options={"scenario": Scenario.paper_wscc9()})


def test_scenario_is_told_only_after_the_episode():
    env = gym.make("psdse_gym/WSCC9-v1", episode_length_s=0.2)
    obs, info = env.reset(seed=SEED)
    assert "scenario" not in info
    truncated = False
    while not truncated:
        _, _, _, truncated, info = env.step(env.unwrapped.model.prior_mean[0])
        assert ("scenario" in info) == truncated
    assert info["scenario"] == env.unwrapped.engine.scenarios[0]


def test_untelemetered_switching_hides_the_stage_in_obs_and_model():
    """Neither the stage, the mask nor the model tells that (or where) the network switched."""
    env = gym.make("psdse_gym/WSCC9-UnknownSwitching-v1")
    env.reset(seed=SEED, options={"scenario": Scenario.paper_wscc9()})
    engine = env.unwrapped.engine
    assert np.all(engine.stage[0] == 0)
    # Only losses drop channels: the bolted bus 8's angle still arrives during the fault.
    during = engine.t_s < 1.0 + 2 / 60
    during &= engine.t_s >= 1.0
    va8 = engine.layout.names.index("Va@8")
    assert np.all(engine.mask[0, during, va8] == 1)
    model = env.unwrapped.model
    assert model.revealed_stages[0] == 0 and np.isnan(model.system.y_red[0, 1:]).all()
    assert model.candidates is not None and len(model.candidate_labels) == model.candidates.n_stages
