"""Tests of `psdse_gym.dynamics.stages`: events to network stages, and the errors against a case."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from psdse_gym.cases import Case, load_case
from psdse_gym.dynamics import PHASES, BusFault, FaultClear, LineTrip, LoadStep, Scenario, build_schedule
from psdse_gym.errors import ScenarioError
from psdse_gym.grid import solve_power_flow

#: Load admittance after a LoadStep vs conj(dS)/|V|^2 by hand, pu.
LOAD_STEP_ATOL_PU = 1e-15


def _schedule(case: Case, scenario: Scenario):
    return build_schedule(case, scenario, solve_power_flow(case))


def _with_parallel_circuit(case: Case, a: int, b: int) -> Case:
    """``case`` with a second, identical circuit between buses a and b (appended last)."""
    br = case.branches
    row = int(np.flatnonzero((br.from_bus == a) & (br.to_bus == b))[0])
    fields = {f.name: np.append(getattr(br, f.name), getattr(br, f.name)[row]) for f in dataclasses.fields(br)}
    return case.replace(branches=type(br)(**fields))


def test_events_at_the_same_instant_form_one_stage():
    case = load_case("wscc9")
    schedule = _schedule(case, Scenario.paper_wscc9())
    assert schedule.n_stages == 3  # pre-fault; fault; cleared and tripped together
    np.testing.assert_array_equal(schedule.t_switch_s, [1.0, 1.0 + 2 / 60])
    assert schedule.phases == ("pre-fault", "fault", "post-fault")
    assert set(schedule.phases) <= set(PHASES)
    fault_cfg, post_cfg = schedule.configs[1], schedule.configs[2]
    assert np.flatnonzero(fault_cfg.bolted).tolist() == case.bus_index(8).tolist()
    assert fault_cfg.branch_in_service.all()
    assert not post_cfg.bolted.any()
    (opened,) = np.flatnonzero(~post_cfg.branch_in_service)
    assert {int(case.branches.from_bus[opened]), int(case.branches.to_bus[opened])} == {8, 9}


def test_undisturbed_scenario_has_one_stage():
    schedule = _schedule(load_case("ieee39"), Scenario())
    assert schedule.n_stages == 1
    assert schedule.t_switch_s.shape == (0,)
    assert schedule.phases == ("pre-fault",)


def test_fault_through_impedance_and_load_step_configs():
    case = load_case("wscc9")
    pf = solve_power_flow(case)
    z = 0.01 + 0.05j
    schedule = build_schedule(
        case, Scenario([BusFault(5, 0.5, z), FaultClear(0.6), LoadStep(6, 1.0, dp_mw=20.0, dq_mvar=5.0)]), pf
    )
    assert schedule.phases == ("pre-fault", "fault", "post-fault", "post-fault")
    pos5, pos6 = case.bus_index([5, 6])
    assert schedule.configs[1].fault_admittance_pu[pos5] == 1.0 / z
    assert not schedule.configs[1].bolted.any()
    np.testing.assert_array_equal(schedule.configs[2].fault_admittance_pu, 0.0)
    step = schedule.configs[3].load_admittance_pu - schedule.configs[2].load_admittance_pu
    expected = np.zeros(case.n_bus, dtype=complex)
    expected[pos6] = (20.0 - 5.0j) / case.base_mva / pf.vm_pu[pos6] ** 2
    np.testing.assert_allclose(step, expected, rtol=0, atol=LOAD_STEP_ATOL_PU)


@pytest.mark.parametrize(
    ("event", "message"),
    [
        (BusFault(99, 1.0), r"BusFault: unknown bus 99 in case 'wscc9'"),
        (LineTrip(8, 99, 1.0), r"LineTrip 8-99: unknown bus 99"),
        (LoadStep(42, 1.0, dp_mw=10.0), r"LoadStep: unknown bus 42"),
    ],
)
def test_unknown_bus_is_a_scenario_error(event, message):
    with pytest.raises(ScenarioError, match=message):
        _schedule(load_case("wscc9"), Scenario([event]))


def test_clearing_an_unknown_bus_is_a_scenario_error():
    # Scenario-level checks pass (a fault at that number is active); the case has no bus 99.
    with pytest.raises(ScenarioError, match="unknown bus 99"):
        _schedule(load_case("wscc9"), Scenario([BusFault(99, 1.0), FaultClear(1.1, bus=99)]))


def test_line_that_does_not_exist_is_a_scenario_error():
    with pytest.raises(ScenarioError, match=r"no in-service line 4-9 \(circuit 0\).*0 circuit\(s\).*\[1, 5, 6\]"):
        _schedule(load_case("wscc9"), Scenario([LineTrip(4, 9, 1.0)]))


def test_tripping_an_open_line_again_is_a_scenario_error():
    with pytest.raises(ScenarioError, match=r"no in-service line 9-8 \(circuit 0\).*0 circuit\(s\)"):
        _schedule(load_case("wscc9"), Scenario([LineTrip(8, 9, 1.0), LineTrip(9, 8, 2.0)]))


def test_parallel_circuit_index():
    case = _with_parallel_circuit(load_case("wscc9"), 8, 9)
    schedule = _schedule(case, Scenario([LineTrip(9, 8, 1.0, circuit=1)]))  # orientation does not matter
    assert np.flatnonzero(~schedule.configs[1].branch_in_service).tolist() == [len(case.branches) - 1]
    with pytest.raises(ScenarioError, match=r"no in-service line 8-9 \(circuit 2\).*2 circuit\(s\) there"):
        _schedule(case, Scenario([LineTrip(8, 9, 1.0, circuit=2)]))
    with pytest.raises(ScenarioError, match=r"circuit 1\).*1 circuit\(s\) there"):
        _schedule(load_case("wscc9"), Scenario([LineTrip(8, 9, 1.0, circuit=1)]))


@pytest.mark.parametrize(
    ("name", "line", "buses", "machines"),
    [
        ("wscc9", (2, 7), r"\[2\]", r"\[2\]"),
        ("ieee39", (2, 30), r"\[30\]", r"\[30\]"),
        ("ieee39", (19, 20), r"\[20, 34\]", r"\[34\]"),
        ("ieee39", (29, 38), r"\[38\]", r"\[38\]"),
    ],
)
def test_trip_that_islands_a_machine_is_a_scenario_error(name, line, buses, machines):
    message = rf"tripping line {line[0]}-{line[1]} .*buses {buses}.*machines at bus {machines}"
    with pytest.raises(ScenarioError, match=message):
        _schedule(load_case(name), Scenario([BusFault(line[0], 1.0), FaultClear(1.05), LineTrip(*line, 1.05)]))


def test_trip_that_islands_only_a_load_bus_is_a_scenario_error():
    # ieee39 bus 12 hangs on two transformers (11-12, 12-13); losing both splits it off.
    with pytest.raises(ScenarioError, match=r"buses \[12\] lose their connection") as info:
        _schedule(load_case("ieee39"), Scenario([LineTrip(11, 12, 1.0), LineTrip(12, 13, 2.0)]))
    assert "islands the machines" not in str(info.value)
