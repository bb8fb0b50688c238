"""The detailed estimator model: complex-step Jacobians equal finite differences, the exact model
is the plant, Q is the held power noise's, hidden stages are refused, and the PMU matrices give
the network's own solution."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import psdse_gym  # noqa: F401  (registers the ids)
from psdse_gym.cases import load_case
from psdse_gym.detailed_model import (
    DETAILED_PROCESS_NOISE_FLOOR,
    ESTIMATOR_MODELS,
    NOT_THE_PLANTS,
    UNKNOWN_INPUT_WALK_STD_PU,
    estimator_records,
    held_power_noise_cov,
)
from psdse_gym.dynamics.detailed.integrate import rk4_step
from psdse_gym.dynamics.detailed.machines.twoaxis import TWOAXIS
from psdse_gym.dynamics.detailed.measurement import detailed_measurement_matrices
from psdse_gym.dynamics.detailed.system import build_detailed_system
from psdse_gym.dynamics.events import Scenario
from psdse_gym.errors import ConfigError, SimulationError, StageNotRevealedError
from psdse_gym.grid.powerflow import solve_power_flow
from psdse_gym.measurements.config import PMUConfig
from psdse_gym.measurements.layout import build_layout
from psdse_gym.measurements.phasors import measure_sources

#: Central differences' step (their own error is ~1e-9 here: truncation h^2, rounding eps / h).
FD_STEP = 1e-6
#: The Jacobians must equal central differences to this, relative to the largest entry.
JACOBIAN_RTOL = 1e-8
#: Step of the fourth-order differences of the frequency rows (truncation h^4, rounding 1e-9 / h).
FREQUENCY_FD_STEP = 3e-3
SEED = 3
#: The averaged Jacobian against its reference of central differences (their error, ~1e-9 of A,
#: grows through the exponential by ||A T||).
AVERAGED_FD_RTOL = 1e-6
#: The averaged Jacobian against the exact one along an episode (Frobenius, relative): bounds of
#: the median and the 90th percentile of its reports (measured on the Kundur episode of the test:
#: 1.6e-5 and 2.8e-5; its worst report 0.25).
AVERAGED_MEDIAN_RTOL, AVERAGED_P90_RTOL = 1e-4, 1e-3


def _env(env_id: str, choice: str, options=None, **kwargs):
    env = gym.make(env_id, estimator_model=choice, **{"episode_length_s": 2.0, **kwargs})
    env.reset(seed=SEED, options=options)
    return env.unwrapped


def _central(fun, x, eps=FD_STEP):
    n = x.shape[-1]
    return np.stack([(fun(x + eps * np.eye(n)[k]) - fun(x - eps * np.eye(n)[k])) / (2 * eps) for k in range(n)], -1)


def _perturbed(env, scale=1e-3):
    """A state near the episode's truth at a fault-on report (every stage revealed)."""
    engine = env.engine
    model = engine._model_stages
    k = int(np.argmax(engine.true_stage[0] == 1))
    rng = np.random.default_rng(SEED)
    x = np.where(np.isnan(engine.x_true[:1, k]), model.system.x0, engine.x_true[:1, k])  # unscored: the model's own
    return model, x + scale * rng.standard_normal((1, model.n_states)), np.array([1])


@pytest.mark.parametrize(
    "env_id, choice",
    [("psdse_gym/Kundur-Clean-v1", c) for c in ESTIMATOR_MODELS]
    + [pytest.param("psdse_gym/NewEngland39Detailed-Clean-v1", "exact", marks=pytest.mark.slow)],
)
def test_jacobians_equal_central_differences(env_id, choice):
    model, x, stage = _perturbed(_env(env_id, choice))
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)  # a float buffer would drop the step
        fx, jac_f = model.f_jacobian(x, stage)
        jac_h = model.h_jacobian(x, stage)
    fd_f = _central(lambda z: model.f(z, stage), x)
    fd_h = _central(lambda z: model.h(z, stage), x)
    assert np.abs(jac_f - fd_f).max() <= JACOBIAN_RTOL * np.abs(jac_f).max()
    assert np.abs(jac_h - fd_h).max() <= JACOBIAN_RTOL * np.abs(jac_h).max()
    np.testing.assert_allclose(fx, model.f(x, stage), rtol=0, atol=1e-13)
    assert np.abs(jac_f).max() > 1 and np.abs(jac_h).max() > 0.1  # not vacuous


@pytest.mark.parametrize("choice", ["exact", "unknown-input"])
def test_the_averaged_jacobian_is_the_exponential_of_the_rate_jacobians_simpson_mean(choice):
    # The reference: the sub-steps taken one by one, the rate Jacobians at the report's start,
    # middle and end by central differences of the derivative, and scipy's expm of their mean.
    model, x, stage = _perturbed(_env("psdse_gym/Kundur-Clean-v1", choice))
    factors = model._factors(stage, 1)
    states = [x]
    for _ in range(model.substeps_per_report):
        states.append(rk4_step(model.system, states[-1], model.dt_s, factors))
    nodes = (states[0], states[model.substeps_per_report // 2], states[-1])
    rate_jacobians = [_central(lambda z: model.system.derivative(z, factors), node)[0] for node in nodes]
    mean_rate_jacobian = (rate_jacobians[0] + 4 * rate_jacobians[1] + rate_jacobians[2]) / 6
    expected = scipy.linalg.expm(mean_rate_jacobian * model.report_interval_s)
    fx, averaged = model.f_jacobian_averaged(x, stage)
    np.testing.assert_array_equal(fx, model.f(x, stage))
    assert np.abs(averaged[0] - expected).max() <= AVERAGED_FD_RTOL * np.abs(expected).max()


def test_the_averaged_jacobian_is_near_the_exact_one_along_an_episode():
    # Report by report along Kundur's true trajectory through a fault and its clearing: mostly
    # far closer than its O(T^3) bound, but not everywhere (a limit that engages inside a report).
    env = _env("psdse_gym/Kundur-Clean-v1", "exact")
    engine = env.engine
    model, x, stage = engine._model_stages, engine.x_true[0], engine.true_stage[0]
    assert len(np.unique(stage)) == 3
    differences = []
    for k in range(0, engine.n_reports, 2):
        fx, exact = model.f_jacobian(x[k : k + 1], stage[k : k + 1])
        fx_avg, averaged = model.f_jacobian_averaged(x[k : k + 1], stage[k : k + 1])
        np.testing.assert_allclose(fx_avg, fx, rtol=0, atol=1e-13)  # f's real path and the complex one's real part
        differences.append(np.linalg.norm(averaged - exact) / np.linalg.norm(exact))
    print(np.median(differences), np.quantile(differences, 0.9), max(differences))
    assert np.median(differences) < AVERAGED_MEDIAN_RTOL and np.quantile(differences, 0.9) < AVERAGED_P90_RTOL
    assert min(differences) > 0.0  # an approximation: a copy of the exact one would pass the bounds


def _central4(fun, x, eps):
    """Fourth-order central differences: the frequency rows' reference (the ROCOF holds an inner
    central difference in time, whose rounding a second-order step of 1e-6 would amplify)."""
    n = x.shape[-1]
    unit = np.eye(n)
    return np.stack([(fun(x - 2 * eps * unit[k]) - 8 * fun(x - eps * unit[k]) + 8 * fun(x + eps * unit[k])
                      - fun(x + 2 * eps * unit[k])) / (12 * eps) for k in range(n)], -1)


@pytest.mark.parametrize("choice", ["exact", "two-axis", "classical"])
def test_the_jacobian_with_frequency_channels_equals_central_differences(choice):
    model, x, stage = _perturbed(_env("psdse_gym/Kundur-Clean-v1", choice, frequency=True))
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)
        jac_h = model.h_jacobian(x, stage)
    fd_h = _central4(lambda z: model.h(z, stage), x, FREQUENCY_FD_STEP)
    assert np.abs(jac_h - fd_h).max() <= JACOBIAN_RTOL * np.abs(jac_h).max()
    rocof = jac_h[0, model.layout.block("rocof")]
    assert np.abs(rocof).max() > 1.0  # not vacuous


def test_frequency_and_rocof_are_the_bus_angles_rates():
    """Against the truth's own bus angles at 2000 reports/s: their central differences in time
    equal the frequency channel, and the frequency's the ROCOF channel (to the differences'
    error, of order (0.5 ms)^2 times the third derivative), between switchings."""
    env = _env("psdse_gym/Kundur-Clean-v1", "exact", frequency=True, pmu=PMUConfig(rate_hz=2000),
               substeps_per_report=1, process_noise_pu=0.0, episode_length_s=0.4,
               options={"scenario": Scenario.fault_and_trip(8, (8, 9), t_fault_s=0.05)})
    engine = env.engine
    model, x, stage = engine._model_stages, engine.x_true[0], engine.true_stage[0]
    z = np.concatenate([model.h(x[k : k + 1], stage[k : k + 1]) for k in range(len(stage))])
    layout = model.layout
    angle = np.unwrap(z[:, layout.block("va")], axis=0)
    freq, rocof = z[:, layout.block("freq")], z[:, layout.block("rocof")]
    dt = 1.0 / 2000
    k = np.arange(2, len(stage) - 2)
    k = k[stage[k - 2] == stage[k + 2]]
    assert len(np.unique(stage)) == 3 and np.abs(freq).max() > 0.1 and np.abs(rocof).max() > 1.0
    np.testing.assert_allclose((angle[k + 1] - angle[k - 1]) / (2 * dt) / (2 * np.pi), freq[k], rtol=0, atol=1e-4)
    np.testing.assert_allclose((freq[k + 1] - freq[k - 1]) / (2 * dt), rocof[k], rtol=0, atol=2e-3)


def test_the_exact_model_is_the_plant_over_every_report():
    """Without process noise, f from each true state gives the next one, through the fault and
    its clearing (the same RK4 step on the same network; events fall on reports)."""
    env = _env("psdse_gym/Kundur-Clean-v1", "exact", process_noise_pu=0.0)
    engine = env.engine
    model, x, stage = engine._model_stages, engine.x_true[0], engine.true_stage[0]
    assert len(np.unique(stage)) == 3
    predicted = np.stack([model.f(x[k : k + 1], stage[k : k + 1])[0] for k in range(engine.n_reports)])
    np.testing.assert_allclose(predicted, x[1:], rtol=0, atol=1e-11)


def test_process_noise_cov_is_the_held_power_noises():
    case = load_case("kundur")
    system = build_detailed_system(case, [Scenario(())])
    sigma, dt, substeps = 1e-2, 1 / 480, 8
    q = held_power_noise_cov(system, dt, substeps, sigma)
    n = system.n_machines
    factors = system.network.stage_factors(np.zeros(1, dtype=np.int64))

    def after_report(w_system_base):  # w (n,) per internal machine, system base
        x = system.x0
        for _ in range(substeps):
            x = rk4_step(system, x, dt, factors, (w_system_base / system.mbase_ratio)[None])
        return x[0]

    gain = _central(after_report, np.zeros(n), eps=1e-3)  # x is all but linear in w: a large step, little rounding
    expected = sigma**2 * gain @ gain.T
    off = q - np.diag(np.diag(q)) - (expected - np.diag(np.diag(expected)))
    assert np.abs(off).max() <= 1e-8 * np.abs(expected).max()
    floor = np.full(q.shape[0], DETAILED_PROCESS_NOISE_FLOOR)
    floor[system.layout.speed_index] /= system.omega_s_rad_s**2
    np.testing.assert_allclose(np.diag(q), np.diag(expected) + floor, rtol=1e-7, atol=1e-20)


def test_a_stage_not_yet_telemetered_is_refused():
    env = _env("psdse_gym/Kundur-Clean-v1", "exact")
    model = env.model
    assert model.revealed_stages[0] == 0 and np.isnan(model.stage_gu[0, 1:]).all()
    x = model.prior_mean
    for method in (model.f, model.f_jacobian, model.h, model.h_jacobian):
        with pytest.raises(StageNotRevealedError, match="stage 1 of episode row 0 has not begun"):
            method(x, np.array([1]))


def test_estimator_models_keep_a_subset_of_the_plants_states():
    sizes = {}
    for choice in ESTIMATOR_MODELS:
        env = _env("psdse_gym/Kundur-Clean-v1", choice)
        engine = env.engine
        sizes[choice] = engine.n_states
        names = env.model.state_names
        shared = engine.truth_index[engine.scored_index]
        assert len(set(shared)) == len(shared) and np.all(shared >= 0)
        plant = build_detailed_system(load_case("kundur"), [Scenario(())]).layout
        for k, j in zip(engine.scored_index, shared):  # same unit and state, same kind
            assert names[k].split("@")[1] == plant.names[j].split("@")[1] and engine.state_kinds[k] == plant.kinds[j]
        unscored = {names[k].rsplit(".", 1)[1] for k in np.flatnonzero(engine.truth_index < 0)}
        assert unscored == set(NOT_THE_PLANTS[choice])
        assert np.isnan(engine.x_true[0][:, engine.truth_index < 0]).all()
    # 4 GENROU (6) + EXDC2 (5) + TGOV1 (2); two-axis drops the two damper fluxes; classical keeps delta, omega
    # unknown-input: the 4 GENROU (24) and each unit's E_fd and P_m
    assert sizes == {"exact": 52, "two-axis": 44, "classical": 8, "unknown-input": 32}


def test_pmu_matrices_give_the_port_networks_terminal_voltages_and_powers():
    case = load_case("ieee39_detailed")
    pf = solve_power_flow(case)
    scenario = Scenario.fault_and_trip(16, (16, 17), t_fault_s=0.1)
    system = build_detailed_system(case, [scenario], pf)
    layout = build_layout(case, PMUConfig())
    mats, _ = detailed_measurement_matrices(case, system, scenario, pf, layout)
    x = system.x0 + 1e-2 * np.random.default_rng(SEED).standard_normal(system.x0.shape)
    e_re, e_im = system.source_phasors(x)
    order = np.argsort(system.machine_order)  # internal machine of each generator position
    kinds = tuple(kind for kind, _ in layout.blocks)
    for stage in range(system.n_stages):
        signals = system.signals(x, system.network.stage_factors(np.array([stage])))
        v_t = (signals["v_re_pu"] + 1j * signals["v_im_pu"])[0, order]
        np.testing.assert_allclose(mats.v_term[stage] @ (e_re + 1j * e_im)[0], v_t, rtol=0, atol=1e-13)
        z = measure_sources(e_re + 1j * e_im, mats.take((stage,)), kinds)[0]
        p_term = (signals["p_e_pu"] * system.mbase_ratio)[0, order]
        np.testing.assert_allclose(z[layout.block("p_gen")], p_term[layout.gen_rows], rtol=0, atol=1e-12)


def test_pmu_matrices_refuse_a_salient_network():
    case = load_case("kundur")
    records = TWOAXIS.records_from(case.dynamics)  # x'_q != x'_d: saliency
    system = build_detailed_system(case, [Scenario(())], records=records)
    with pytest.raises(SimulationError, match="linear network"):
        layout = build_layout(case, PMUConfig())
        detailed_measurement_matrices(case, system, Scenario(()), solve_power_flow(case), layout)


def test_estimator_records_of_each_choice():
    records = load_case("kundur").dynamics
    models = {choice: {r.model for r in estimator_records(records, choice)} for choice in ESTIMATOR_MODELS}
    assert models == {"exact": {"GENROU", "EXDC2", "TGOV1"}, "two-axis": {"TWOAXIS", "EXDC2", "TGOV1"},
                      "classical": {"GENCLS"}, "unknown-input": {"GENROU", "EFDIN", "PMIN"}}
    two_axis = [r for r in estimator_records(records, "two-axis") if r.model == "TWOAXIS"]
    assert all(r.values[7] == r.values[6] for r in two_axis)  # X'q = X'd


def test_states_of_another_size_are_refused_naming_the_size():
    model = _env("psdse_gym/Kundur-Clean-v1", "classical").model
    with pytest.raises(ValueError, match="the model's 8 states on their last axis"):
        model.f(np.zeros((1, 52)), np.array([0]))
    with pytest.raises(ValueError, match="batch size 1"):
        model.h(np.zeros((2, 8)), np.array([0, 0]))


def test_unknown_inputs_random_walk_and_start_at_the_plants_values():
    env = _env("psdse_gym/Kundur-Clean-v1", "unknown-input")
    model, engine = env.model, env.engine
    names = model.state_names
    efd = [k for k, name in enumerate(names) if name.startswith("EFDIN@")]
    pm = [k for k, name in enumerate(names) if name.startswith("PMIN@")]
    assert len(efd) == len(pm) == 4
    q = np.diag(model.process_noise_cov[0])
    assert np.all(q[efd] >= UNKNOWN_INPUT_WALK_STD_PU["efd_pu"] ** 2)
    assert np.all(q[pm] >= UNKNOWN_INPUT_WALK_STD_PU["pm_pu"] ** 2)
    # E_fd is the plant's exciter state: scored, and the model's equilibrium is the plant's
    np.testing.assert_allclose(model.system.x0[0, efd], engine.x_true[0, 0, efd], rtol=0, atol=1e-12)
    x = model.system.x0
    np.testing.assert_allclose(model.f(x, np.array([0])), x, rtol=0, atol=1e-9)  # an equilibrium


def test_stored_episode_arrays_give_back_the_model_and_join_across_widths():
    """What a dataset stores of a detailed model rebuilds it (f and h bit for bit); models whose
    stage changes differ in width join with zero-padded factors and the same f and h."""
    from psdse_gym.detailed_model import concatenate_episode_arrays

    envs = gym.make_vec("psdse_gym/Kundur-Clean-v1", num_envs=3, vectorization_mode="vector_entry_point",
                        episode_length_s=0.5)
    envs.reset(seed=4)
    for _ in range(20):  # past the fault: every row has its fault stage revealed
        envs.step(np.zeros((3, envs.unwrapped.model.n_states)))
    live = envs.unwrapped.model
    x = live.prior_mean + 1e-3 * np.random.default_rng(0).standard_normal(live.prior_mean.shape)
    stage = np.minimum(live.revealed_stages, 1)
    rebuilt = live.with_episode_arrays(live.episode_arrays())
    np.testing.assert_array_equal(rebuilt.f(x, stage), live.f(x, stage))
    np.testing.assert_array_equal(rebuilt.h(x, stage), live.h(x, stage))

    # A batch whose widest stage change is two columns wider: row 0 is padded to its width.
    wider = live.episode_arrays(slice(1, 3))
    gu, gw = wider["stage_gu"], wider["stage_gw"]
    wider["stage_gu"] = np.concatenate([gu, np.zeros((*gu.shape[:3], 2))], -1)
    wider["stage_gw"] = np.concatenate([gw, np.zeros((*gw.shape[:2], 2, gw.shape[3]))], -2)
    joined = concatenate_episode_arrays([live.episode_arrays(slice(0, 1)), wider])
    width = live.stage_gu.shape[-1]
    assert joined["stage_gu"].shape[-1] == width + 2
    hidden = np.arange(live.n_stages) > live.revealed_stages[0]
    assert np.isnan(joined["stage_gu"][0, hidden, :, width:]).all()
    assert not joined["stage_gu"][0, ~hidden, :, width:].any()
    assert not joined["stage_gw"][0, ~hidden, width:].any()
    padded = live.with_episode_arrays(joined)
    np.testing.assert_allclose(padded.f(x, stage), live.f(x, stage), rtol=0, atol=1e-14)
    np.testing.assert_allclose(padded.h(x, stage), live.h(x, stage), rtol=0, atol=1e-14)
    with pytest.raises(ConfigError, match=r"lack the detailed model's episode arrays \['stage_gu'\]"):
        live.with_episode_arrays({k: v for k, v in live.episode_arrays().items() if k != "stage_gu"})
    envs.close()
