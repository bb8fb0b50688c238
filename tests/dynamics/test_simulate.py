"""Tests of `psdse_gym.dynamics.simulate`: RK4 against solve_ivp, events, batching, energy, failures.

The reference is `solve_ivp` (DOP853, rtol = atol = 1e-11) on the same equations, stage by
stage (`simulate(..., method="DOP853")`). Absolute speeds drift with D = 0, but the checks
below compare absolute states of the same model, so no centre-of-inertia frame is needed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from psdse_gym.cases import Case, load_case, scale_loading
from psdse_gym.dynamics import (
    DEFAULT_DT_S,
    BusFault,
    FaultClear,
    LineTrip,
    LoadStep,
    RK4Integrator,
    Scenario,
    angle_from_coi,
    prepare_scenario,
    simulate,
    simulate_system,
    stack_systems,
)
from psdse_gym.envs.config import EnvConfig
from psdse_gym.errors import ScenarioError, SimulationError
from psdse_gym.grid import solve_power_flow

#: RK4 at the default step vs the tight solve_ivp reference (far below PMU noise of 1e-2): rad and rad/s.
RK4_VS_REFERENCE_ATOL = 1e-6
#: The envs' truth step must integrate the scored dynamics to within this (rad and rad/s) of a
#: tight reference: 1e-4 of the PMU noise (1e-2) and below a thousandth of the best filters' errors.
TRUTH_STEP_TARGET = 1e-6
#: Random draws of the envs' own sampler per case for that check (faults, trips, loadings).
TRUTH_STEP_DRAWS = 8
TRUTH_STEP_SEED = 5
#: The reference itself.
REFERENCE_METHOD = "DOP853"
REFERENCE_TOL = 1e-11
#: Convergence order: steps in the asymptotic regime (at 1/1920 s the RK4 error, ~1e-10, is
#: already near the reference's own), and the bounds on the error ratio when the step halves.
#: Fourth order gives 2^4 = 16; the O(h^5) term and the event sub-steps move it by a few %.
CONVERGENCE_DT_S = (1.0 / 120.0, 1.0 / 240.0)
CONVERGENCE_RATIO_BOUNDS = (14.0, 18.0)
#: Energy conservation relative to the largest kinetic energy after clearing.
ENERGY_RTOL = 1e-9
#: An off-grid event misplaced onto the grid moves the trajectory by far more than the tolerance.
MISPLACED_EVENT_MIN_DIFF = 1e-4
#: Times on the output grid are k dt computed without accumulation (s).
GRID_TIME_ATOL_S = 1e-12
#: Equilibrium before the fault (rad/s) and the power-flow tolerance for t = 0 voltages (pu).
EQUILIBRIUM_ATOL = 1e-9
POWER_FLOW_ATOL_PU = 1e-8
#: The implicit path (Radau, analytic Jacobian) at a moderate tolerance, and its agreement.
RADAU_TOL = 1e-9
RADAU_ATOL = 1e-6
#: Margin by which a check must exceed its tolerance to count as non-trivial.
NONTRIVIAL_FACTOR = 1e3
#: Step large enough that explicit RK4 diverges on the damping terms of wscc9 (|h D/M| >> 2.8).
DIVERGING_DT_S = 50.0

PAPER = {"wscc9": Scenario.paper_wscc9(), "ieee39": Scenario.paper_ieee39()}


def _max_error(traj, ref) -> tuple[float, float]:
    return (
        float(np.abs(traj.delta_rad - ref.delta_rad).max()),
        float(np.abs(traj.omega_rad_s - ref.omega_rad_s).max()),
    )


@pytest.fixture(scope="module")
def paper_runs():
    """name -> (RK4 at the default step, reference), 10 s of the paper scenario."""
    runs = {}
    for name, scenario in PAPER.items():
        case = load_case(name)
        pf = solve_power_flow(case)
        rk4 = simulate(case, scenario, 10.0, power_flow=pf, record_every=4)
        ref = simulate(
            case, scenario, 10.0, power_flow=pf, record_every=4,
            method=REFERENCE_METHOD, rtol=REFERENCE_TOL, atol=REFERENCE_TOL,
        )
        runs[name] = (rk4, ref)
    return runs


# ---------------------------------------------------------------- accuracy
@pytest.mark.parametrize("name", sorted(PAPER))
def test_rk4_at_default_step_matches_solve_ivp_on_paper_scenarios(paper_runs, name):
    rk4, ref = paper_runs[name]
    assert rk4.method == "rk4" and ref.method == REFERENCE_METHOD
    np.testing.assert_array_equal(rk4.t_s, ref.t_s)
    assert rk4.t_s[-1] == pytest.approx(10.0, abs=GRID_TIME_ATOL_S)
    np.testing.assert_allclose(rk4.delta_rad, ref.delta_rad, rtol=0, atol=RK4_VS_REFERENCE_ATOL)
    np.testing.assert_allclose(rk4.omega_rad_s, ref.omega_rad_s, rtol=0, atol=RK4_VS_REFERENCE_ATOL)
    np.testing.assert_array_equal(rk4.stage, ref.stage)
    # The fault really disturbs the system: the check above is not trivially met.
    assert np.abs(rk4.omega_rad_s).max() > NONTRIVIAL_FACTOR * RK4_VS_REFERENCE_ATOL


@pytest.mark.parametrize("name", ["wscc9", "ieee39"])
def test_the_envs_truth_step_meets_its_accuracy_target_and_is_not_wasted(name):
    # The envs integrate their truth with EnvConfig's sub-steps per 60 Hz report. Over draws of
    # their own sampler (5 s: faults, clearings, trips, loadings) RK4 at that step is within
    # TRUTH_STEP_TARGET of DOP853 at 1e-12; at half as many sub-steps it is not (the 9-bus system's
    # fast modes set the step), so the step is within a factor of two of the cheapest that meets it.
    config = EnvConfig.build(case=name)
    case, rng = load_case(name), np.random.default_rng(TRUTH_STEP_SEED)
    systems = []
    while len(systems) < TRUTH_STEP_DRAWS:
        scenario, load_scale = config.sampler.sample(rng, case, config.pmu.report_interval_s)
        loaded = scale_loading(case, load_scale)
        try:
            systems.append(prepare_scenario(loaded, scenario, solve_power_flow(loaded))[0])
        except ScenarioError:  # a draw the env would redraw
            continue
    system = stack_systems(systems)
    per_report = config.substeps_per_report

    def run(substeps, **options):
        return simulate_system(system, 5.0, config.pmu.report_interval_s / substeps, record_every=substeps, **options)

    reference = run(per_report, method=REFERENCE_METHOD, rtol=1e-12, atol=1e-12)
    errors = {k: max(_max_error(run(k), reference)) for k in (per_report, per_report // 2)}
    assert errors[per_report] <= TRUTH_STEP_TARGET
    if name == "wscc9":
        assert errors[per_report // 2] > TRUTH_STEP_TARGET
    assert not reference.lost_synchronism.any()


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_scenarios_keep_synchronism(paper_runs, name):
    rk4, ref = paper_runs[name]
    assert not rk4.lost_synchronism and not ref.lost_synchronism
    assert np.isnan(rk4.t_loss_s)


@pytest.mark.parametrize("name", sorted(PAPER))
def test_rk4_error_shrinks_sixteenfold_when_the_step_halves(name):
    # Paper event times (1 s, 1 s + 2 cycles) lie on both grids; compare at 1/60 s marks.
    case = load_case(name)
    pf = solve_power_flow(case)
    t_end, record_dt = 5.0, 1.0 / 60.0
    ref = simulate(
        case, PAPER[name], t_end, record_dt, power_flow=pf,
        method=REFERENCE_METHOD, rtol=REFERENCE_TOL, atol=REFERENCE_TOL,
    )
    errors = []
    for dt in CONVERGENCE_DT_S:
        every = int(round(record_dt / dt))
        traj = simulate(case, PAPER[name], t_end, dt, power_flow=pf, record_every=every)
        errors.append(max(_max_error(traj, ref)))
    ratio = errors[0] / errors[1]
    assert CONVERGENCE_RATIO_BOUNDS[0] <= ratio <= CONVERGENCE_RATIO_BOUNDS[1], (errors, ratio)
    assert errors[1] > NONTRIVIAL_FACTOR * REFERENCE_TOL  # well above the reference's own error


def test_implicit_solve_ivp_path_with_analytic_jacobian_agrees():
    case = load_case("wscc9")
    pf = solve_power_flow(case)
    kwargs = dict(power_flow=pf, record_every=32)
    radau = simulate(case, PAPER["wscc9"], 2.0, method="Radau", rtol=RADAU_TOL, atol=RADAU_TOL, **kwargs)
    ref = simulate(case, PAPER["wscc9"], 2.0, method=REFERENCE_METHOD, rtol=REFERENCE_TOL, atol=REFERENCE_TOL, **kwargs)
    np.testing.assert_allclose(radau.delta_rad, ref.delta_rad, rtol=0, atol=RADAU_ATOL)
    np.testing.assert_allclose(radau.omega_rad_s, ref.omega_rad_s, rtol=0, atol=RADAU_ATOL)


# ---------------------------------------------------------------- events
def _rk4_and_reference(case: Case, scenario: Scenario, t_end: float, **options):
    pf = solve_power_flow(case)
    rk4 = simulate(case, scenario, t_end, power_flow=pf, **options)
    ref = simulate(
        case, scenario, t_end, power_flow=pf, method=REFERENCE_METHOD, rtol=REFERENCE_TOL, atol=REFERENCE_TOL,
        **options,
    )
    return rk4, ref


def test_off_grid_events_split_the_step():
    case = load_case("wscc9")
    t_fault, t_clear = 1.0003, 1.0003 + 0.07  # neither on the 1/1920 s grid
    assert (t_fault / DEFAULT_DT_S) % 1 > 0.1 and (t_clear / DEFAULT_DT_S) % 1 > 0.1
    scenario = Scenario([BusFault(7, t_fault), FaultClear(t_clear), LineTrip(7, 5, t_clear)])
    rk4, ref = _rk4_and_reference(case, scenario, 3.0)
    np.testing.assert_allclose(rk4.delta_rad, ref.delta_rad, rtol=0, atol=RK4_VS_REFERENCE_ATOL)
    np.testing.assert_allclose(rk4.omega_rad_s, ref.omega_rad_s, rtol=0, atol=RK4_VS_REFERENCE_ATOL)
    # Rounding the events onto the grid instead would be caught by that tolerance.
    on_grid = Scenario([BusFault(7, 1.0), FaultClear(1.07), LineTrip(7, 5, 1.07)])
    rounded = simulate(case, on_grid, 3.0)
    assert max(_max_error(rounded, rk4)) > MISPLACED_EVENT_MIN_DIFF


def test_several_events_inside_one_step():
    # Fault, clearing and a trip all inside (1.0, 1.0 + dt): three sub-steps in one grid step.
    case = load_case("wscc9")
    scenario = Scenario([BusFault(5, 1.0001), FaultClear(1.0004), LineTrip(4, 5, 1.0004)])
    assert scenario.event_times_s[-1] < 1.0 + DEFAULT_DT_S
    rk4, ref = _rk4_and_reference(case, scenario, 2.0)
    np.testing.assert_allclose(rk4.delta_rad, ref.delta_rad, rtol=0, atol=RK4_VS_REFERENCE_ATOL)
    np.testing.assert_allclose(rk4.omega_rad_s, ref.omega_rad_s, rtol=0, atol=RK4_VS_REFERENCE_ATOL)
    assert np.abs(rk4.omega_rad_s[-1]).max() > MISPLACED_EVENT_MIN_DIFF


def test_recorded_stage_switches_exactly_at_event_times():
    case = load_case("wscc9")
    traj = simulate(case, PAPER["wscc9"], 2.0)
    k_fault, k_clear = 1920, 1920 + 64  # 1 s and 1 s + 2 cycles at 1920 steps/s
    np.testing.assert_allclose(traj.t_s[[k_fault, k_clear]], [1.0, 1.0 + 2 / 60], rtol=0, atol=GRID_TIME_ATOL_S)
    assert traj.stage[k_fault - 1] == 0 and traj.stage[k_fault] == 1  # right-continuous
    assert traj.stage[k_clear - 1] == 1 and traj.stage[k_clear] == 2
    np.testing.assert_array_equal(np.unique(traj.stage), [0, 1, 2])
    np.testing.assert_array_equal(np.flatnonzero(np.diff(traj.stage)) + 1, [k_fault, k_clear])
    np.testing.assert_array_equal(traj.phase[[0, k_fault, k_clear]], [0, 1, 2])
    # Nothing moves before the fault: the pre-fault state is an equilibrium.
    np.testing.assert_allclose(traj.omega_rad_s[:k_fault], 0.0, rtol=0, atol=EQUILIBRIUM_ATOL)


def test_integrator_tracks_grid_time_and_stage():
    case = load_case("wscc9")
    system, _ = prepare_scenario(case, Scenario([BusFault(8, 0.0101), FaultClear(0.0202)]))
    dt = 0.005
    integrator = RK4Integrator(system, dt)
    stages = [int(integrator.stage[0])]
    for _ in range(6):
        integrator.step()
        stages.append(int(integrator.stage[0]))
    assert integrator.t_s == 6 * dt  # k dt, no accumulated round-off
    assert stages == [0, 0, 0, 1, 1, 2, 2]  # stage at t = 0, 0.005, ..., 0.03 s
    with pytest.raises(SimulationError, match="dt_s must be positive"):
        RK4Integrator(system, 0.0)


def test_bus_voltages_follow_the_stage():
    case = load_case("wscc9")
    pf = solve_power_flow(case)
    traj = simulate(case, PAPER["wscc9"], 1.5, power_flow=pf, record_every=16, bus_voltages=True)
    assert traj.v_bus_pu.shape == (len(traj.t_s), case.n_bus)
    np.testing.assert_allclose(traj.v_bus_pu[0], pf.v, rtol=0, atol=POWER_FLOW_ATOL_PU)
    fault_rows = traj.stage == 1
    assert fault_rows.any()
    np.testing.assert_array_equal(traj.v_bus_pu[fault_rows, case.bus_index(8)[0]], 0.0)  # bolted fault
    assert simulate(case, PAPER["wscc9"], 1.5, power_flow=pf, record_every=16).v_bus_pu is None


# ---------------------------------------------------------------- batching
#: End of the mixed-batch runs (s): just past the last event (a line trip at 2.0 s), so every
#: scenario's every stage is simulated in the batch and alone.
MIXED_BATCH_T_END_S = 2.1


def test_mixed_batch_equals_each_scenario_alone():
    case = load_case("ieee39")
    pf = solve_power_flow(case)
    scenarios = [
        Scenario.paper_ieee39(),
        Scenario.fault_and_trip(16, (16, 17), t_fault_s=0.5003, clear_after_s=0.07),  # off-grid
        Scenario([BusFault(21, 0.8, 0.01j), FaultClear(0.9)]),  # through an impedance, no trip
        Scenario([LoadStep(20, 0.3, dp_mw=200.0, dq_mvar=50.0)]),
        Scenario(),  # undisturbed
        Scenario([BusFault(26, 1.2001), FaultClear(1.2601), LineTrip(26, 27, 1.2601), LineTrip(26, 28, 2.0)]),
    ]
    options = dict(power_flow=pf, record_every=16, bus_voltages=True)
    batch = simulate(case, scenarios, MIXED_BATCH_T_END_S, **options)
    assert batch.delta_rad.shape == (len(scenarios), len(batch.t_s), case.n_machines)
    for b, scenario in enumerate(scenarios):
        alone = simulate(case, scenario, MIXED_BATCH_T_END_S, **options)
        np.testing.assert_array_equal(batch.delta_rad[b], alone.delta_rad)
        np.testing.assert_array_equal(batch.omega_rad_s[b], alone.omega_rad_s)
        np.testing.assert_array_equal(batch.v_bus_pu[b], alone.v_bus_pu)
        np.testing.assert_array_equal(batch.stage[b], alone.stage)
        np.testing.assert_array_equal(batch.phase[b], alone.phase)
        assert batch.lost_synchronism[b] == alone.lost_synchronism


# ---------------------------------------------------------------- energy function
def _lossless_wscc9(damped: bool) -> Case:
    """wscc9 with r = 0, loads purely reactive (P_d = 0, Q_d kept), and D = 0 unless ``damped``.

    Without resistive loads the generation must balance by itself: machines 2 and 3 give
    60 and 30 MW and the slack machine absorbs 90 MW.
    """
    case = load_case("wscc9")
    assert not np.any(case.buses.gs_mw) and not np.any(case.machines.ra_pu)
    return case.replace(
        branches=dataclasses.replace(case.branches, r_pu=np.zeros(len(case.branches))),
        buses=dataclasses.replace(case.buses, pd_mw=np.zeros(case.n_bus)),
        generators=dataclasses.replace(case.generators, pg_mw=np.array([0.0, 60.0, 30.0])),
        machines=dataclasses.replace(case.machines, d_pu=case.machines.d_pu if damped else np.zeros(3)),
    )


def _transient_energy(system, stage: int, delta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """W = sum 1/2 M w^2 - sum P_m d - sum_{i<j} E_i E_j B_ij cos(d_i - d_j), shape ``(T,)``.

    With G_red = 0, P_e,i = sum_{j != i} E_i E_j B_ij sin(d_i - d_j) = d/d d_i of the last sum,
    so dW/dt = sum w_i (M_i dw_i/dt - P_m,i + P_e,i) = -sum D_i w_i^2.
    """
    m, p_m, e = system.m_inertia[0], system.p_mech_pu[0], system.e_mag_pu[0]
    b = system.y_red[0, stage].imag
    i, j = np.triu_indices(len(e), 1)
    kinetic = 0.5 * np.sum(m * omega**2, axis=-1)
    coupling = np.sum(e[i] * e[j] * b[i, j] * np.cos(delta[:, i] - delta[:, j]), axis=-1)
    potential = -np.sum(p_m * delta, axis=-1) - coupling
    return kinetic + potential


def _post_fault_energy(damped: bool):
    case = _lossless_wscc9(damped)
    system, _ = prepare_scenario(case, PAPER["wscc9"])
    np.testing.assert_array_equal(system.y_red.real, 0.0)  # lossless: G_red = 0 in every stage
    traj = simulate_system(system, 5.0).squeeze()
    assert not traj.lost_synchronism
    post = traj.stage == 2
    energy = _transient_energy(system, 2, traj.delta_rad[post], traj.omega_rad_s[post])
    kinetic_scale = 0.5 * np.max(np.sum(system.m_inertia[0] * traj.omega_rad_s[post] ** 2, axis=-1))
    return energy, kinetic_scale


def test_transient_energy_is_conserved_without_losses_or_damping():
    energy, scale = _post_fault_energy(damped=False)
    assert scale > NONTRIVIAL_FACTOR * ENERGY_RTOL  # the fault put real energy into the swings
    np.testing.assert_allclose(energy, energy[0], rtol=0, atol=ENERGY_RTOL * scale)


def test_transient_energy_decreases_with_damping():
    energy, scale = _post_fault_energy(damped=True)
    assert energy[-1] < energy[0] - NONTRIVIAL_FACTOR * ENERGY_RTOL * scale
    assert np.all(np.diff(energy) <= ENERGY_RTOL * scale)  # dW/dt = -sum D w^2 <= 0


# ---------------------------------------------------------------- failures
def test_loss_of_synchronism_is_flagged_and_can_raise():
    case = load_case("wscc9")
    pf = solve_power_flow(case)
    long_fault = Scenario([BusFault(7, 1.0), FaultClear(1.5)])
    traj = simulate(case, long_fault, 3.0, power_flow=pf, record_every=8)
    assert traj.lost_synchronism
    assert 1.0 < traj.t_loss_s <= 3.0
    k = int(np.searchsorted(traj.t_s, traj.t_loss_s))
    spread = np.abs(angle_from_coi(traj.delta_rad, case.machines.h_s / (np.pi * case.f_hz))).max(axis=-1)
    assert spread[k] > np.pi and np.all(spread[:k] <= np.pi)
    with pytest.raises(SimulationError, match=r"loss of synchronism in scenarios \[0\]"):
        simulate(case, long_fault, 3.0, power_flow=pf, record_every=8, instability="raise")


def test_synchronism_threshold_is_an_option():
    case = load_case("wscc9")
    traj = simulate(case, PAPER["wscc9"], 2.0, record_every=16, max_angle_from_coi_rad=0.1)
    assert traj.lost_synchronism and traj.t_loss_s < 1.0  # pre-fault spread is already > 0.1 rad


def test_diverging_step_is_a_simulation_error():
    case = load_case("wscc9")
    with pytest.raises(SimulationError, match="non-finite state in scenarios \\[0\\]"):
        simulate(case, PAPER["wscc9"], 200 * DIVERGING_DT_S, DIVERGING_DT_S)


def test_bad_time_grid_is_a_simulation_error():
    case = load_case("wscc9")
    with pytest.raises(SimulationError, match="not a whole number of steps"):
        simulate(case, Scenario(), 1.0001, 0.01)
    with pytest.raises(SimulationError, match="record_every = 3 must divide the 100 steps"):
        simulate(case, Scenario(), 1.0, 0.01, record_every=3)
    with pytest.raises(SimulationError, match="t_end_s must be a finite number > 0"):
        simulate(case, Scenario(), 0.0, 0.01)
