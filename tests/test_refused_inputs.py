"""The bad inputs refused at each public boundary: one table per boundary.

Each row is ``(id, input, error type, words of the message)``: the input is fed where it
enters the package and the test asserts the error's type and that the message names the
problem (the argument, the value, what is valid; for files the file and the line). The
boundaries are the PMU configuration, disturbance events, case files (MATPOWER tables,
machine sidecars, case options), the simulator, the envs (their arguments, reset options,
seeds and actions), the estimators' configuration, checkpoint files, dataset files and the
command lines. Checks that do not fit a table (a file read correctly, a cache regenerated,
a pair of files written together, an out-of-Box action's score) are in the modules of what
they test.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from psdse_gym.cases import load_case
from psdse_gym.dynamics import BusFault, FaultClear, LineTrip, LoadStep, Scenario, check_operating_point, simulate
from psdse_gym.errors import ActionError, CaseError, ConfigError, MeasurementError, ScenarioError, SimulationError
from psdse_gym.measurements import NoiseStd, PMUConfig
from script_helpers import load_script

ROOT = Path(__file__).resolve().parents[1]
INF, NAN = float("inf"), float("nan")


def _rows(table):
    return pytest.mark.parametrize(("given", "error", "words"), [r[1:] for r in table], ids=[r[0] for r in table])


def _assert_refused(error, words, call):
    with pytest.raises(error) as info:
        call()
    assert type(info.value) is error, f"{type(info.value).__name__} is not {error.__name__}"
    for word in words:
        assert word in str(info.value), f"{word!r} not in {str(info.value)!r}"


# ---------------------------------------------------------------------- PMU configuration
PMU_CONFIG = [
    ("student_t_dof inf", {"noise_distribution": "student_t", "student_t_dof": INF}, MeasurementError,
     ["student_t_dof", "finite number > 2", "inf"]),
    ("student_t_dof a string", {"noise_distribution": "student_t", "student_t_dof": "3"}, MeasurementError,
     ["student_t_dof", "'3' (str)"]),
    ("bad_data_sigmas inf", {"bad_data_prob": 0.1, "bad_data_sigmas": INF}, MeasurementError,
     ["bad_data_sigmas", "finite number > 0", "inf"]),
    ("dropout_burst_reports inf", {"dropout_prob": 0.1, "dropout_burst_reports": INF}, MeasurementError,
     ["dropout_burst_reports", "finite number >= 1"]),
    ("dropout_prob a string", {"dropout_prob": "0.1"}, MeasurementError, ["dropout_prob", "'0.1' (str)"]),
    ("channels a string", {"channels": "vm"}, MeasurementError, ["channels", "not the string 'vm'", "('vm',)"]),
    ("channels a set", {"channels": {"vm"}}, MeasurementError, ["channels must be a tuple", "(set)"]),
    ("placement an int", {"placement": 5}, MeasurementError, ["placement must be 'all', 'generators' or a tuple", "5"]),
    ("placement 2.5", {"placement": (1, 2.5)}, MeasurementError,
     ["placement entry 1", "bus number (an integer)", "2.5"]),
    ("placement a string bus", {"placement": ("1",)}, MeasurementError, ["placement entry 0", "'1' (str)"]),
    ("placement True", {"placement": (True,)}, MeasurementError, ["placement entry 0", "True"]),
    ("rate_hz a string", {"rate_hz": "60"}, MeasurementError, ["rate_hz must be one of", "'60' (str)"]),
    ("noise_std a list", {"noise_std": [0.01]}, MeasurementError, ["noise_std must be a NoiseStd or a dict"]),
    ("noise_std unknown field", {"noise_std": {"vm": 0.01}}, MeasurementError,
     ["unknown NoiseStd field 'vm'", "did you mean 'vm_pu'"]),
]


@_rows(PMU_CONFIG)
def test_pmu_config(given, error, words):
    _assert_refused(error, words, lambda: PMUConfig(**given))


def test_pmu_config_from_dict_names_an_unknown_field():
    _assert_refused(MeasurementError, ["unknown PMUConfig field 'rate'", "did you mean 'rate_hz'"],
                    lambda: PMUConfig.from_dict({"rate": 30}))
    _assert_refused(MeasurementError, ["must be a dict of PMUConfig fields", "[30] (list)"],
                    lambda: PMUConfig.from_dict([30]))


def test_noise_std_refuses_a_string():
    _assert_refused(MeasurementError, ["NoiseStd.vm_pu must be a number", "'0.1' (str)"],
                    lambda: NoiseStd(vm_pu="0.1"))


# ---------------------------------------------------------------------- events
EVENTS = [
    ("BusFault bus 8.5", lambda: BusFault(8.5, 1.0), ScenarioError, ["BusFault bus", "bus number (an integer)", "8.5"]),
    ("BusFault bus a string", lambda: BusFault("8", 1.0), ScenarioError, ["BusFault bus", "'8' (str)"]),
    ("BusFault time a string", lambda: BusFault(8, "1"), ScenarioError, ["BusFault time t_s (s)", "'1' (str)"]),
    ("BusFault z a string", lambda: BusFault(8, 1.0, "0.01j"), ScenarioError, ["z_fault_pu", "'0.01j' (str)"]),
    ("FaultClear bus 3.5", lambda: FaultClear(1.0, 3.5), ScenarioError, ["FaultClear bus", "3.5"]),
    ("LineTrip to_bus 2.5", lambda: LineTrip(1, 2.5, 1.0), ScenarioError, ["LineTrip to_bus", "2.5"]),
    ("LineTrip circuit 0.5", lambda: LineTrip(1, 2, 1.0, 0.5), ScenarioError,
     ["LineTrip circuit index must be an integer >= 0", "0.5"]),
    ("LoadStep bus 5.5", lambda: LoadStep(5.5, 1.0), ScenarioError, ["LoadStep bus", "5.5"]),
    ("LoadStep dp a string", lambda: LoadStep(5, 1.0, "10"), ScenarioError, ["LoadStep dp_mw", "'10' (str)"]),
    ("Scenario of one event", lambda: Scenario(BusFault(8, 1.0)), ScenarioError,
     ["Scenario events must be a tuple of events", "(BusFault)"]),
]


@_rows(EVENTS)
def test_events(given, error, words):
    _assert_refused(error, words, given)


# ---------------------------------------------------------------------- case files
SIDECAR_HEADER = "bus,h_s,xd_prime_pu,ra_pu,d_pu\n"
GOOD_ROWS = ["1,23.64,0.0608,0,0", "2,6.4,0.1198,0,0", "3,3.01,0.1813,0,0"]


def _with_row(k: int, row: str) -> str:
    rows = list(GOOD_ROWS)
    rows[k] = row
    return SIDECAR_HEADER + "\n".join(rows) + "\n"


MACHINE_FILES = [
    ("bus 2.7", _with_row(1, "2.7,6.4,0.1198,0,0"), CaseError,
     ["mycase.machines.csv, line 3, column bus", "bus number (an integer)", "2.7"]),
    ("empty cell", _with_row(1, "2,,0.1198,0,0"), CaseError, ["line 3, column h_s: the cell is empty"]),
    ("short row", _with_row(2, "3,3.01,0.1813"), CaseError, ["line 4: short row, no value for ra_pu, d_pu"]),
    ("long row", _with_row(0, "1,23.64,0.0608,0,0,7"), CaseError, ["line 2: more fields than the 5 columns"]),
    ("nan entry", _with_row(0, "1,nan,0.0608,0,0"), CaseError, ["line 2, column h_s: 'nan' is not a finite number"]),
    ("empty file", "", CaseError, ["mycase.machines.csv: machine file is empty", "bus,h_s,xd_prime_pu,ra_pu,d_pu"]),
]


@pytest.fixture
def case9_file(tmp_path, pypower_case, write_matpower):
    return write_matpower(pypower_case("case9"), tmp_path / "mycase.m")


@_rows(MACHINE_FILES)
def test_machine_files(given, error, words, case9_file):
    case9_file.with_suffix(".machines.csv").write_text(given, encoding="utf-8")
    _assert_refused(error, words, lambda: load_case(case9_file))


def _edit_table(ppc: dict, table: str, row: int, column: int, value: float) -> dict:
    ppc[table][row, column] = value
    return ppc


MATPOWER_FILES = [
    ("baseMVA 0", lambda ppc: {**ppc, "baseMVA": 0.0}, CaseError,
     ["mycase.m: line 4: mpc.baseMVA must be a positive number of MVA, got 0.0"]),
    ("baseMVA negative", lambda ppc: {**ppc, "baseMVA": -100.0}, CaseError, ["mpc.baseMVA must be a positive", "-100"]),
    ("bus number 2.7", lambda ppc: _edit_table(ppc, "bus", 1, 0, 2.7), CaseError,
     ["mycase.m", "bus.bus_id must hold integers; rows [1] have [2.7]"]),
    ("generator bus 2.5", lambda ppc: _edit_table(ppc, "gen", 0, 0, 2.5), CaseError,
     ["mycase.m", "gen.bus_id must hold integers; rows [0] have [2.5]"]),
    ("branch end 4.5", lambda ppc: _edit_table(ppc, "branch", 0, 1, 4.5), CaseError,
     ["mycase.m", "branch.to_bus must hold integers; rows [0] have [4.5]"]),
]


@_rows(MATPOWER_FILES)
def test_matpower_files(given, error, words, tmp_path, pypower_case, write_matpower):
    path = write_matpower(given(pypower_case("case9")), tmp_path / "mycase.m")
    _assert_refused(error, words, lambda: load_case(path))


CASE_OPTIONS = [
    ("not JSON", "{enforce_q_limits: yes}", CaseError, ["mycase.options.json: case options are not valid JSON"]),
    ("not an object", "[true]", CaseError, ["case options must be a JSON object, got list"]),
    ("unknown option", '{"enforce_q_limit": true}', CaseError,
     ["unknown case options ['enforce_q_limit']", "known: enforce_q_limits, f_hz, note"]),
    ("a string for a bool", '{"enforce_q_limits": "yes"}', CaseError,
     ["enforce_q_limits must be True or False", "'yes' (str)"]),
    ("f_hz 0", '{"f_hz": 0}', CaseError, ["f_hz must be a finite number > 0, got 0"]),
]


@_rows(CASE_OPTIONS)
def test_case_options(given, error, words, case9_file):
    case9_file.with_suffix(".options.json").write_text(given, encoding="utf-8")
    _assert_refused(error, words, lambda: load_case(case9_file))


def _negated_reactances():
    case = load_case("wscc9")
    return case.replace(branches=dataclasses.replace(case.branches, x_pu=-case.branches.x_pu))


OPERATING_POINTS = [
    ("every reactance negated", _negated_reactances, CaseError,
     ["not small-signal stable", "mostly the machines at bus", "negative series reactance"]),
    ("base_mva a string", lambda: load_case("wscc9").replace(base_mva="100"), CaseError,
     ["base_mva must be a finite number > 0", "'100' (str)"]),
    ("enforce_q_limits a string", lambda: load_case("wscc9").replace(enforce_q_limits="yes"), CaseError,
     ["enforce_q_limits must be True or False", "'yes' (str)"]),
]


@_rows(OPERATING_POINTS)
def test_cases(given, error, words):
    _assert_refused(error, words, lambda: check_operating_point(given()))


# ---------------------------------------------------------------------- simulator
SIMULATE = [
    ("dt_s 0", {"dt_s": 0.0}, SimulationError, ["dt_s (integration step, s) must be a finite number > 0, got 0.0"]),
    ("dt_s NaN", {"dt_s": NAN}, SimulationError, ["dt_s (integration step, s)", "got nan"]),
    ("dt_s in ms", {"dt_s": 1e-9}, SimulationError, ["steps, more than", "is dt_s in seconds?"]),
    ("instability typo", {"instability": "rase"}, SimulationError,
     ["instability must be one of 'report', 'raise'; got 'rase'"]),
    ("method unknown", {"method": "euler"}, SimulationError, ["method must be 'rk4' or a scipy", "'euler'"]),
    ("record_every 0", {"record_every": 0}, SimulationError, ["record_every (steps per recorded point)", ">= 1"]),
    ("option unknown", {"max_angle": 1.0}, SimulationError, ["unknown simulate options ['max_angle']"]),
    ("t_end_s a string", {"t_end_s": "1"}, SimulationError, ["t_end_s must be a finite number > 0", "'1' (str)"]),
]


@_rows(SIMULATE)
def test_simulate(given, error, words):
    case = load_case("wscc9")
    _assert_refused(error, words, lambda: simulate(case, Scenario(), **{"t_end_s": 0.1, **given}))


def test_simulate_refuses_what_is_not_a_scenario():
    _assert_refused(SimulationError, ["scenario must be a Scenario or a list of them, got BusFault"],
                    lambda: simulate(load_case("wscc9"), BusFault(8, 0.05), 0.1))


# ---------------------------------------------------------------------- environments
ENV_ID = "psdse_gym/WSCC9-v1"
ENV_KWARGS = [
    ("episode_length_s a string", {"episode_length_s": "5"}, ConfigError,
     ["episode_length_s must be a finite number > 0", "'5' (str)"]),
    ("episode_length_s NaN", {"episode_length_s": NAN}, ConfigError, ["episode_length_s", "got nan"]),
    ("episode_length_s 0", {"episode_length_s": 0}, ConfigError,
     ["episode_length_s must be a finite number > 0, got 0"]),
    ("episode_length_s negative", {"episode_length_s": -1}, ConfigError, ["episode_length_s", "got -1"]),
    ("pmu unknown field", {"pmu": {"rate": 30}}, MeasurementError,
     ["unknown PMUConfig field 'rate'", "did you mean 'rate_hz'"]),
    ("pmu an int", {"pmu": 5}, ConfigError, ["pmu must be a PMUConfig or a dict of its fields, got 5"]),
    ("substeps_per_report 8.5", {"substeps_per_report": 8.5}, ConfigError,
     ["substeps_per_report must be an integer >= 1, got 8.5"]),
    ("substeps_per_report 0", {"substeps_per_report": 0}, ConfigError, ["substeps_per_report", ">= 1, got 0"]),
    ("substeps_per_report True", {"substeps_per_report": True}, ConfigError, ["substeps_per_report", "got True"]),
    ("prior_std a string", {"prior_std": "0.05"}, ConfigError,
     ["prior_std must be (angle rad, speed rad/s), two positive numbers", "'0.05' (str)"]),
    ("prior_std a number", {"prior_std": 0.05}, ConfigError, ["prior_std must be (angle rad, speed rad/s)", "0.05"]),
    ("prior_std of strings", {"prior_std": ("a", "b")}, ConfigError,
     ["prior_std[0] (angle, rad) must be a finite number > 0", "'a' (str)"]),
    ("prior_std NaN", {"prior_std": (0.05, NAN)}, ConfigError, ["prior_std[1] (speed, rad/s)", "got nan"]),
    ("reward_scale of strings", {"reward_scale": ("a", "b")}, ConfigError, ["reward_scale[0]", "'a' (str)"]),
    ("process_noise_pu a string", {"process_noise_pu": "0.1"}, ConfigError,
     ["process_noise_pu must be a finite number >= 0", "'0.1' (str)"]),
    ("model_error a string", {"model_error": "yes"}, ConfigError,
     ["model_error must be a ModelError, a dict of its fields, True/False or None", "'yes' (str)"]),
    ("model_error 1", {"model_error": 1}, ConfigError, ["model_error must be a ModelError", "got 1"]),
    ("model_error unknown field", {"model_error": {"h": 0.1}}, ConfigError,
     ["unknown ModelError field 'h'", "did you mean 'h_rel'", "h_rel, xd_prime_rel, d_rel, load_rel"]),
    ("model_error field a string", {"model_error": {"h_rel": "0.1"}}, ConfigError,
     ["ModelError.h_rel must be a finite number in [0, 1)", "'0.1' (str)"]),
    ("unknown argument", {"episode_lenght_s": 1.0}, ConfigError,
     ["unknown env argument 'episode_lenght_s'", "did you mean 'episode_length_s'", "the env arguments are case"]),
    ("scenario a string", {"scenario": "paper"}, ConfigError,
     ["scenario must be a Scenario (e.g. Scenario.paper_wscc9()) or None", "'paper' (str)"]),
    ("sampler without sample", {"sampler": 5}, ConfigError,
     ["sampler must have a sample(rng, case, report_interval_s) method and a rejects_unstable", "got 5"]),
    ("max_stages a string", {"max_stages": "4"}, ConfigError, ["max_stages must be an integer >= 1", "'4' (str)"]),
    ("max_stages 2.5", {"max_stages": 2.5}, ConfigError, ["max_stages must be an integer >= 1, got 2.5"]),
    ("stage_telemetry a string", {"stage_telemetry": "no"}, ConfigError,
     ["stage_telemetry must be True or False", "'no' (str)"]),
    ("reveal_truth 1", {"reveal_truth": 1}, ConfigError, ["reveal_truth must be True or False, got 1"]),
    ("case an int", {"case": 5}, ConfigError, ["case must be a case name, a path or a Case, got 5"]),
    ("case not small-signal stable", lambda: {"case": _negated_reactances()}, CaseError,
     ["case 'wscc9': the pre-disturbance operating point is not small-signal stable", "negative series reactance"]),
    ("scenario at an unknown bus", {"scenario": Scenario((BusFault(99, 1.0), FaultClear(1.1)))}, ScenarioError,
     ["BusFault: unknown bus 99 in case 'wscc9'"]),
]


@_rows(ENV_KWARGS)
def test_env_kwargs(given, error, words):
    import gymnasium as gym

    given = given() if callable(given) else given
    _assert_refused(error, words, lambda: gym.make(ENV_ID, **given))
    _assert_refused(error, words, lambda: gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                                                       **given))


def test_env_whose_every_draw_fails_names_the_last_failure():
    import gymnasium as gym

    words = ["no valid episode after 200 draws from ScenarioSampler(", "the last draw (fault at bus",
             "failed with ScenarioError: scenario has", "this env allows 1 (raise max_stages)"]
    _assert_refused(SimulationError, words, lambda: gym.make(ENV_ID, max_stages=1).reset(seed=0))


def test_env_render_mode():
    from psdse_gym.envs import DSEEnv, DSEVectorEnv

    _assert_refused(ConfigError, ["render_mode must be one of ['rgb_array'] or None", "'human' (str)"],
                    lambda: DSEEnv(render_mode="human"))
    _assert_refused(ConfigError, ["DSEVectorEnv does not render (render_mode='rgb_array')"],
                    lambda: DSEVectorEnv(num_envs=2, render_mode="rgb_array"))


def _make_vec(**kwargs):
    import gymnasium as gym

    return gym.make_vec(ENV_ID, vectorization_mode="vector_entry_point", **{"num_envs": 2, **kwargs})


VECTOR_ENVS = [
    ("num_envs 2.5", lambda: _make_vec(num_envs=2.5), ConfigError, ["num_envs must be an integer >= 1, got 2.5"]),
    ("num_envs 0", lambda: _make_vec(num_envs=0), ConfigError, ["num_envs must be an integer >= 1, got 0"]),
    ("max_episode_steps a string", lambda: _make_vec(max_episode_steps="7"), ConfigError,
     ["max_episode_steps must be an integer >= 1", "'7' (str)"]),
    ("seed 1.5", lambda: _make_vec().reset(seed=1.5), ConfigError,
     ["seed must be None, an integer >= 0 or a list of 2 of them (one per env), got 1.5"]),
    ("seed negative", lambda: _make_vec().reset(seed=-1), ConfigError,
     ["seed must be None, an integer >= 0", "got -1"]),
    ("seed True", lambda: _make_vec().reset(seed=True), ConfigError, ["seed must be None", "got True"]),
    ("seed a string", lambda: _make_vec().reset(seed="1"), ConfigError, ["seed must be None", "'1' (str)"]),
    ("seed list too short", lambda: _make_vec().reset(seed=[1]), ConfigError,
     ["1 seeds for 2 envs", "a list of 2 of them"]),
    ("seed list of floats", lambda: _make_vec().reset(seed=[1.5, 2.0]), ConfigError,
     ["seed must be None, an integer >= 0 or a list of 2", "entry 0 is 1.5"]),
    ("seed list negative", lambda: _make_vec().reset(seed=[0, -3]), ConfigError, ["entry 1 is -3"]),
]


@_rows(VECTOR_ENVS)
def test_vector_envs(given, error, words):
    _assert_refused(error, words, given)


@pytest.fixture(scope="module")
def envs():
    """A scalar env and a vector env of two, each reset (the refusals below change neither)."""
    import gymnasium as gym

    scalar = gym.make(ENV_ID, episode_length_s=0.5)
    scalar.reset(seed=0)
    vector = _make_vec(episode_length_s=0.5)
    vector.reset(seed=0)
    return {1: scalar, 2: vector}


RESET_OPTIONS = [
    ("not a dict", (1, [1]), ConfigError,
     ["reset options must be a dict with keys 'scenario' and/or 'load_scale', got [1] (list)"]),
    ("unknown key", (1, {"fault": 3}), ConfigError, ["unknown reset options ['fault']; use 'scenario'"]),
    ("scenario a string", (1, {"scenario": "paper"}), ConfigError,
     ["reset option scenario must be a Scenario or None", "'paper' (str)"]),
    ("scenario a list for one env", (1, {"scenario": [Scenario(), Scenario()]}), ConfigError,
     ["reset option scenario gives 2 scenarios for 1 envs"]),
    ("scenario entry a string", (2, {"scenario": [Scenario(), "x"]}), ConfigError,
     ["reset option scenario (entry 1) must be a Scenario", "'x' (str)"]),
    ("load_scale NaN", (1, {"load_scale": NAN}), ConfigError,
     ["reset option load_scale must be a finite number > 0, got nan"]),
    ("load_scale -1", (1, {"load_scale": -1}), ConfigError, ["reset option load_scale", "got -1"]),
    ("load_scale 0", (1, {"load_scale": 0.0}), ConfigError, ["reset option load_scale", "got 0.0"]),
    ("load_scale a string", (1, {"load_scale": "1.1"}), ConfigError, ["reset option load_scale", "'1.1' (str)"]),
    ("load_scale True", (1, {"load_scale": True}), ConfigError, ["reset option load_scale", "got True"]),
    ("load_scale wrong length", (2, {"load_scale": [1.1]}), ConfigError,
     ["reset option load_scale gives 1 load scales for 2 envs", "a list of 2"]),
    ("load_scale entry NaN", (2, {"load_scale": [1.0, NAN]}), ConfigError,
     ["reset option load_scale (entry 1) must be a finite number > 0, got nan"]),
]


@_rows(RESET_OPTIONS)
def test_reset_options(given, error, words, envs):
    num_envs, options = given
    _assert_refused(error, words, lambda: envs[num_envs].reset(seed=0, options=options))


def _action(num_envs: int, index: tuple[int, ...], value: float) -> np.ndarray:
    a = np.zeros((num_envs, 6) if num_envs > 1 else 6)
    a[index] = value
    return a


ACTIONS = [
    ("NaN angle", (1, _action(1, (1,), NAN)), ActionError,
     ["action has a non-finite entry (nan) at index 1, the delta of machine 2 (rad)", "must be finite"]),
    ("inf speed", (1, _action(1, (5,), INF)), ActionError,
     ["action has a non-finite entry (inf) at index 5, the omega of machine 3 (rad/s)"]),
    ("NaN in the second env", (2, _action(2, (1, 2), NAN)), ActionError,
     ["action of env 1 has a non-finite entry (nan) at index 2, the delta of machine 3"]),
]


@_rows(ACTIONS)
def test_actions(given, error, words, envs):
    num_envs, action = given
    _assert_refused(error, words, lambda: envs[num_envs].step(action))


# ---------------------------------------------------------------------- estimators
def _estimator_rows():
    from baselines.base import EstimatorError

    def cov(kind: str, n: int) -> np.ndarray:
        p = np.eye(n) * 1e-3
        if kind == "nan":
            p[0, 0] = NAN
        elif kind == "negative":
            p = -p
        elif kind == "asymmetric":
            p[0, 1] = 1e-4
        return p

    return [
        ("initial_cov NaN", lambda n, m: {"initial_cov": cov("nan", n)}, EstimatorError,
         ["initial_cov has a non-finite entry (nan) at index [0, 0, 0]"]),
        ("initial_cov indefinite", lambda n, m: {"initial_cov": cov("negative", n)}, EstimatorError,
         ["initial_cov must be a covariance (positive definite)", "smallest eigenvalue -0.001"]),
        ("initial_cov asymmetric", lambda n, m: {"initial_cov": cov("asymmetric", n)}, EstimatorError,
         ["initial_cov must be symmetric"]),
        ("process_noise_cov NaN", lambda n, m: {"process_noise_cov": cov("nan", n)}, EstimatorError,
         ["process_noise_cov has a non-finite entry"]),
        ("R 1e-20", lambda n, m: {"measurement_noise_cov": np.full(m, 1e-20)}, EstimatorError,
         ["measurement_noise_cov: channel 0 has variance 1e-20", ">= 1e-12"]),
        ("R NaN", lambda n, m: {"measurement_noise_cov": np.full(m, NAN)}, EstimatorError,
         ["measurement_noise_cov: channel 0 has variance nan"]),
        ("R a string", lambda n, m: {"measurement_noise_cov": "0.01"}, EstimatorError,
         ["measurement_noise_cov must be numeric, got str"]),
    ]


ESTIMATOR_NAMES = ["EKF", "UKF", "CKF", "EnKF", "PF", "RobustUKF"]


class _Model:
    """What the estimators read of a model when they are built (sizes, noise, prior)."""

    n_states, n_channels, batch_size, n_stages = 4, 6, 2, 3
    process_noise_cov = np.tile(np.eye(4) * 1e-4, (2, 1, 1))
    measurement_noise_var = np.full(6, 1e-4)
    prior_mean = np.zeros((2, 4))
    prior_cov = np.tile(np.eye(4) * 1e-2, (2, 1, 1))


@pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
@pytest.mark.parametrize("row", range(len(_estimator_rows())), ids=[r[0] for r in _estimator_rows()])
def test_estimator_configuration(estimator, row):
    import baselines

    _, make_kwargs, error, words = _estimator_rows()[row]
    model = _Model()
    cls = getattr(baselines, estimator)
    _assert_refused(error, words, lambda: cls(model, **make_kwargs(model.n_states, model.n_channels)))


def _observation(**changes):
    obs = {"z": np.zeros((2, 6)), "mask": np.ones((2, 6), dtype=np.int8), "stage": np.array([0, 1]),
           "t_s": np.zeros((2, 1))}
    return {**obs, **changes}


def _nan_delivered():
    z = np.zeros((2, 6))
    z[1, 4] = NAN
    return _observation(z=z)


OBSERVATIONS = [
    ("stage 7", _observation(stage=np.array([0, 7])), ["observation stage of episode 1 is 7", "in [0, 3)"]),
    ("stage -1", _observation(stage=np.array([-1, 0])), ["observation stage of episode 0 is -1", "in [0, 3)"]),
    ("stage 1.5", _observation(stage=np.array([1.5, 0])), ["observation stage of episode 0 is 1.5"]),
    ("t NaN", _observation(t_s=np.array([[0.0], [NAN]])), ["observation t_s of episode 1 is nan"]),
    ("z NaN where delivered", _nan_delivered(), ["observation z of episode 1 is nan in channel 4",
                                                 "which the mask says arrived"]),
    ("z of strings", _observation(z=[["a"] * 6] * 2), ["observation z / mask must be numeric arrays"]),
]


@pytest.mark.parametrize(("obs", "words"), [r[1:] for r in OBSERVATIONS], ids=[r[0] for r in OBSERVATIONS])
def test_hand_made_observations(obs, words):
    import baselines
    from baselines.base import EstimatorError

    _assert_refused(EstimatorError, words, lambda: baselines.EKF(_Model()).reset(obs, {}))


@pytest.mark.parametrize("estimator", ["EKF", "GRUEstimator"])
def test_from_env_of_a_sync_vector_env_says_what_to_use(estimator):
    import gymnasium as gym

    import baselines
    from baselines.base import EstimatorError

    if estimator == "GRUEstimator":
        pytest.importorskip("torch")
        from baselines.learned.gru import GRUEstimator as cls
    else:
        cls = getattr(baselines, estimator)
    envs = gym.make_vec("psdse_gym/WSCC9-v1", num_envs=2, vectorization_mode="sync")
    _assert_refused(EstimatorError, [f"{estimator}.from_env needs a psdse_gym env or its native vector env",
                                     "SyncVectorEnv", "vectorization_mode='vector_entry_point'"],
                    lambda: cls.from_env(envs))


def test_estimators_refuse_an_env_whose_pmu_noise_is_below_the_floor():
    import baselines
    from baselines.base import EstimatorError

    model = _Model()
    model.measurement_noise_var = np.full(6, 1e-20)
    _assert_refused(EstimatorError, ["the env's PMU noise (model.measurement_noise_var); pass measurement_noise_cov",
                                     "variance 1e-20"], lambda: baselines.EKF(model))


# ---------------------------------------------------------------------- checkpoint files
SHIPPED_GRU = ROOT / "baselines" / "learned" / "checkpoints" / "WSCC9-Clean-v1-gru.pt"


def _truncated(path: Path) -> None:
    path.write_bytes(SHIPPED_GRU.read_bytes()[: SHIPPED_GRU.stat().st_size // 2])


def _edited(change):
    def write(path: Path) -> None:
        import torch

        ckpt = torch.load(SHIPPED_GRU, map_location="cpu", weights_only=True)
        change(ckpt)
        torch.save(ckpt, path)

    return write


def _first_weight(ckpt: dict, value=None) -> None:
    key = next(iter(ckpt["state_dict"]))
    if value is None:
        del ckpt["state_dict"][key]
    else:
        ckpt["state_dict"][key] = value


def _checkpoint_rows():
    from baselines.learned.checkpoint import CheckpointError

    return [
        ("empty file", lambda p: p.write_bytes(b""), CheckpointError, ["bad.pt is empty (0 bytes)"]),
        ("truncated", _truncated, CheckpointError, ["bad.pt cannot be read", "truncated, corrupt"]),
        ("zero-filled", lambda p: p.write_bytes(bytes(4096)), CheckpointError, ["bad.pt cannot be read"]),
        ("no network entry", _edited(lambda c: c.pop("network")), CheckpointError, ["bad.pt lacks 'network'"]),
        ("no state_dict", _edited(lambda c: c.pop("state_dict")), CheckpointError, ["bad.pt lacks 'state_dict'"]),
        ("state_dict a list", _edited(lambda c: c.update(state_dict=[1])), CheckpointError,
         ["'state_dict' is a list, not the expected type"]),
        ("a weight missing", _edited(lambda c: _first_weight(c)), CheckpointError,
         ["bad.pt: its weights do not fit a GRUNet", "Missing key(s)"]),
        ("a weight mis-shaped", _edited(lambda c: _first_weight(c, _zeros((3, 3)))), CheckpointError,
         ["bad.pt: its weights do not fit a GRUNet", "size mismatch"]),
        ("network config broken", _edited(lambda c: c["network"].pop("hidden_size")), CheckpointError,
         ["bad.pt: its network config cannot build a GRUNet", "KeyError"]),
    ]


def _zeros(shape):
    import torch

    return torch.zeros(shape, dtype=torch.float64)


@pytest.mark.parametrize("row", range(9), ids=[
    "empty file", "truncated", "zero-filled", "no network entry", "no state_dict", "state_dict a list",
    "a weight missing", "a weight mis-shaped", "network config broken",
])
def test_checkpoint_files(row, tmp_path):
    pytest.importorskip("torch")
    import gymnasium as gym

    from baselines.learned.gru import GRUEstimator

    _, write, error, words = _checkpoint_rows()[row]
    path = tmp_path / "bad.pt"
    write(path)
    env = gym.make("psdse_gym/WSCC9-v1")
    _assert_refused(error, words, lambda: GRUEstimator.from_env(env, checkpoint=path))


# ---------------------------------------------------------------------- dataset files
def _dataset(episodes: int = 2, reports: int = 3, channels: int = 4, states: int = 6, **changes):
    from psdse_harness.datasets import EpisodeDataset

    import psdse_gym
    from psdse_harness.datasets import DATASET_FORMAT

    rng = np.random.default_rng(0)
    fields = dict(
        metadata={"format": DATASET_FORMAT, "psdse_gym_version": psdse_gym.__version__, "episodes": episodes},
        seeds=np.arange(episodes), z=rng.standard_normal((episodes, reports, channels)),
        mask=np.ones((episodes, reports, channels), dtype=bool), stage=np.zeros((episodes, reports), dtype=np.int64),
        t_s=np.tile(np.arange(reports) / 60.0, (episodes, 1)), x_true=rng.standard_normal((episodes, reports, states)),
        prior_mean=rng.standard_normal((episodes, states)), model={"system.x0": np.zeros((episodes, states))},
    )
    fields.update(changes)
    return EpisodeDataset(**fields)


def _saved_then(change):
    def write(path: Path) -> None:
        data = dict(np.load(_dataset().save(path.with_name("good.npz"))))
        change(data)
        np.savez(path, **data)

    return write


def _nan_truth(data: dict) -> None:
    data["x_true"] = data["x_true"].copy()
    data["x_true"][1, 2, 0] = NAN


def _dataset_rows():
    from psdse_harness.datasets import DatasetFileError

    return [
        ("empty", lambda p: p.write_bytes(b""), DatasetFileError,
         ["bad.npz is empty (0 bytes)", "truncated or corrupt"]),
        ("zero-filled", lambda p: p.write_bytes(bytes(4096)), DatasetFileError,
         ["bad.npz cannot be read", "truncated or corrupt"]),
        ("truncated", lambda p: p.write_bytes(_dataset().save(p.with_name("good.npz")).read_bytes()[:300]),
         DatasetFileError, ["bad.npz cannot be read"]),
        ("an array missing", _saved_then(lambda d: d.pop("x_true")), DatasetFileError,
         ["bad.npz lacks the arrays ['x_true']"]),
        ("NaN in the truth", _saved_then(_nan_truth), DatasetFileError,
         ["bad.npz", "x_true has 1 non-finite values (first at index [1, 2, 0])"]),
        ("inconsistent shapes", _saved_then(lambda d: d.update(stage=d["stage"][:, :2])), DatasetFileError,
         ["bad.npz", "stage has shape (2, 2), expected (2, 3)"]),
        ("seeds short", _saved_then(lambda d: d.update(seeds=d["seeds"][:1])), DatasetFileError,
         ["bad.npz", "seeds has shape (1,), expected (2,)"]),
        ("metadata episodes", _saved_then(_three_episodes), DatasetFileError,
         ["bad.npz: its metadata says 3 episodes, its arrays hold 2"]),
    ]


def _three_episodes(data: dict) -> None:
    meta = json.loads(str(data["metadata_json"]))
    data["metadata_json"] = np.array(json.dumps({**meta, "episodes": 3}))


@pytest.mark.parametrize("row", range(8), ids=[
    "empty", "zero-filled", "truncated", "an array missing", "NaN in the truth", "inconsistent shapes",
    "seeds short", "metadata episodes",
])
def test_dataset_files(row, tmp_path):
    from psdse_harness.datasets import EpisodeDataset

    _, write, error, words = _dataset_rows()[row]
    path = tmp_path / "bad.npz"
    write(path)
    _assert_refused(error, words, lambda: EpisodeDataset.load(path, expect={}))


def test_dataset_of_inconsistent_arrays_is_refused_when_made():
    from psdse_harness.datasets import DatasetFileError

    _assert_refused(DatasetFileError, ["prior_mean has shape (2, 5), expected (2, 6)"],
                    lambda: _dataset(prior_mean=np.zeros((2, 5))))


# ---------------------------------------------------------------------- command lines
def _script(name: str):
    return load_script(name, f"{name}_script_refused")


SMALL = ["--env", "psdse_gym/WSCC9-Paper-v1", "--episodes", "1", "--env-kwargs", '{"episode_length_s": 0.1}']
EVALUATE = [
    ("unknown env", ["--env", "psdse_gym/Nope-v1"], ["--env 'psdse_gym/Nope-v1' is not a registered env id",
                                                     "psdse_gym/WSCC9-v1"]),
    ("--episodes 0", [*SMALL, "--episodes", "0"], ["--episodes must be an integer >= 1, got 0"]),
    ("--episodes -2", [*SMALL, "--episodes", "-2"], ["--episodes must be an integer >= 1, got -2"]),
    ("--seed -1", [*SMALL, "--seed", "-1"], ["--seed must be an integer >= 0, got -1"]),
    ("bad env kwarg", [*SMALL, "--env-kwargs", '{"episode_lenght_s": 1}'],
     ["cannot build psdse_gym/WSCC9-Paper-v1 with --env-kwargs", "episode_lenght_s"]),
    ("env kwargs not JSON", [*SMALL, "--env-kwargs", "{x}"], ["--env-kwargs must be a JSON object"]),
    ("--run-dir a file", [*SMALL, "--run-dir", "{file}"], ["--run-dir", "must be a folder to write into", "a file"]),
    ("--out-dir below a file", [*SMALL, "--out-dir", "{file}"], ["--out-dir", "is a file"]),
    ("learned without torch", ["--env", "psdse_gym/IEEE14-v1", "--episodes", "1", "--estimators", "ekf", "gru",
                               "--env-kwargs", '{"episode_length_s": 0.1}'],
     ["estimator 'gru' cannot be built for this env", "No module named 'torch'"])
    if importlib.util.find_spec("torch") is None else
    ("learned without checkpoint", ["--env", "psdse_gym/IEEE14-v1", "--episodes", "1", "--estimators", "ekf", "gru",
                                    "--env-kwargs", '{"episode_length_s": 0.1}'],
     ["estimator 'gru' cannot be built for this env", "no shipped gru checkpoint for psdse_gym/IEEE14-v1"]),
]


@pytest.mark.parametrize(("argv", "words"), [r[1:] for r in EVALUATE], ids=[r[0] for r in EVALUATE])
def test_evaluate_script(argv, words, tmp_path, capsys):
    file = tmp_path / "a-file"
    file.write_text("not a folder")
    argv = [a.replace("{file}", str(file)) for a in argv]
    if "--out-dir" not in argv:
        argv += ["--out-dir", str(tmp_path / "runs")]
    assert _script("evaluate").main(argv) == 2
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "runs").exists()  # refused before anything was run or written


def test_evaluate_script_ray_without_ray(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert _script("evaluate").main([*SMALL, "--ray", "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --ray: Ray is needed") and 'pip install "psdse-gym[ray]"' in err


TRAIN = [
    ("unknown env", ["--env", "psdse_gym/Nope-v1"], ["--env 'psdse_gym/Nope-v1' is not a registered env id"]),
    ("--episodes 0", ["--episodes", "0"], ["--episodes must be an integer >= 1, got 0"]),
    ("--seed -1", ["--seed", "-1"], ["--seed must be an integer >= 0, got -1"]),
    ("--lr nan", ["--lr", "nan"], ["--lr must be a finite number > 0, got nan"]),
    ("bad env kwarg", ["--env-kwargs", '{"episode_lenght_s": 1}'],
     ["cannot build psdse_gym/WSCC9-v1 with --env-kwargs", "episode_lenght_s"]),
    ("--out-dir a file", ["--out-dir", "{file}"], ["--out-dir", "is a file"]),
    ("--resume without a run", ["--resume"], ["--resume: no checkpoint at"]),
]


@pytest.mark.parametrize(("argv", "words"), [r[1:] for r in TRAIN], ids=[r[0] for r in TRAIN])
def test_train_script(argv, words, tmp_path, capsys):
    pytest.importorskip("torch")
    file = tmp_path / "a-file"
    file.write_text("not a folder")
    argv = [a.replace("{file}", str(file)) for a in argv]
    if "--out-dir" not in argv:
        argv += ["--out-dir", str(tmp_path / "runs")]
    argv += ["--cache-dir", str(tmp_path / "cache")]
    assert _script("train").main(argv) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    for word in words:
        assert word in lines[0]
    assert not (tmp_path / "cache").exists()


def test_train_script_names_a_cache_of_another_version(tmp_path, capsys):
    pytest.importorskip("torch")
    from psdse_gym.envs.registration import registered_kwargs
    from psdse_harness.datasets import SeedSplits, cache_path, dataset_metadata

    env_id, kwargs = "psdse_gym/WSCC9-v1", {"episode_length_s": 0.1}
    splits = SeedSplits.default(2, 1)
    path = cache_path(tmp_path, env_id, kwargs, splits.train)
    meta = {**dataset_metadata(env_id, {**registered_kwargs(env_id), **kwargs}, splits.train), "psdse_gym_version": "0"}
    _dataset(metadata=meta).save(path)
    argv = ["--env", env_id, "--env-kwargs", json.dumps(kwargs), "--episodes", "2", "--validation-episodes", "1",
            "--cache-dir", str(tmp_path), "--out-dir", str(tmp_path / "runs")]
    assert _script("train").main(argv) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]  # besides the progress bar
    assert len(errors) == 1 and "Traceback" not in err
    assert "psdse_gym_version = '0'" in errors[0] and "--regenerate-data" in errors[0]
