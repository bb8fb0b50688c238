"""The assembled detailed system: flat start for every model, GENCLS = the classical simulator, the state
layout, how records attach to generators, and the `simulate` dispatch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from detailed_helpers import WSCC9_GENROU, records, to_gensal, to_twoaxis, wscc9_with

from psdse_gym.cases import load_case
from psdse_gym.cases.psse.dyr import DyrRecord
from psdse_gym.dynamics import Scenario, simulate
from psdse_gym.dynamics.detailed.integrate import run_rk4
from psdse_gym.dynamics.detailed.loads import ZIPShares
from psdse_gym.dynamics.detailed.machines.twoaxis import TWOAXIS
from psdse_gym.dynamics.detailed.registry import MODELS
from psdse_gym.dynamics.detailed.simulate import DetailedTrajectory, simulate_detailed
from psdse_gym.dynamics.detailed.system import DetailedSystem, build_detailed_system
from psdse_gym.errors import CaseError

#: Flat start: every state stays at its initial value to this (over 10 s at the default step).
FLAT_START_ATOL = 1e-8
#: Length of the flat start at the smallest sub-step: long against the fastest modes (ms), whose
#: instability at that step would show within a fraction of a second; the 10-s run at the
#: default step holds the slow drift.
SMALLEST_STEP_FLAT_S = 2.0
#: GENCLS in the detailed framework vs the classical simulator (same RK4 grid; round-off apart).
CLASSICAL_ATOL = 1e-10

# Control records (PSS/E order), typical values that cover the models' branches.
SEXS_ROW = (0.4, 5.0, 20.0, 0.83, 0.0, 5.0)
IEEEX1_ROW = (0.0, 400.0, 0.02, 0.0, 0.0, 7.3, -7.3, 1.0, 0.79, 0.03, 1.0, 0, 2.0, 0.0016, 3.0, 1.73)
EXDC2_ROW = (0.02, 20.0, 0.02, 1.0, 1.0, 5.2, -4.16, 1.0, 0.83, 0.0754, 1.246, 0, 0.0, 0.0, 1.0, 1.0)
EXST1_ROW = (0.02, 0.2, 0.0, 1.0, 1.0, 50.0, 0.05, 8.0, -3.0, 0.2, 0.1, 1.0)
TGOV1_ROW = (0.05, 0.49, 1.2, 0.0, 2.1, 7.0, 0.0)
IEEEG1_ROW = (
    0,
    0,
    20.0,
    0.0,
    0.0,
    0.1,
    0.2,
    -0.2,
    1.2,
    0.0,
    0.3,
    0.3,
    0.0,
    7.0,
    0.4,
    0.0,
    0.5,
    0.3,
    0.0,
    0.0,
    0.0,
    0.0,
)
IEEEST_SPEED_ROW = (1, 0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, -0.2, 1.2, 0.8)
IEEEST_POWER_ROW = (3, 0, 0.0, 0.0, 0.2, 0.01, 0.0, 0.0, 0.0, 0.0, 0.2, 0.02, 3.0, 3.0, 0.5, 9.0, -9.0, 0.0, 0.0)

#: One system on the 39-bus network that holds every registered model: machine models by generator
#: (buses 30..39) and the controls attached to them.
FLAT_MACHINES = ("GENROU", "GENSAL", "TWOAXIS", "GENCLS", "GENROU", "GENROU", "GENSAL", "GENCLS", "TWOAXIS", "GENROU")
FLAT_CONTROLS = [
    ("SEXS", 30, SEXS_ROW),
    ("TGOV1", 30, TGOV1_ROW),
    ("IEEEST", 30, IEEEST_SPEED_ROW),
    ("IEEEX1", 31, IEEEX1_ROW),
    ("IEEEG1", 31, IEEEG1_ROW),
    ("EXST1", 32, EXST1_ROW),
    ("TGOV1", 32, TGOV1_ROW),
    ("EXDC2", 34, EXDC2_ROW),
    ("IEEEST", 34, IEEEST_POWER_ROW),
    ("IEEEG1", 35, IEEEG1_ROW),
    ("EFDIN", 39, ()),  # an estimator model's unknown inputs
    ("PMIN", 39, ()),
]
FLAT_LOADS = ZIPShares(p_p=0.3, p_i=0.3, p_z=0.4, q_p=0.2, q_i=0.2, q_z=0.6)


def _flat_system(loads: ZIPShares | None = FLAT_LOADS) -> DetailedSystem:
    case = load_case("ieee39")
    # Machine bases sized to the dispatch (the case's 100 MVA would load the machines several times over).
    mbase = np.maximum(1.25 * np.abs(case.generators.pg_mw), 300.0)
    case = case.replace(generators=dataclasses.replace(case.generators, mbase_mva=mbase))
    recs = []
    for row, model in zip(np.flatnonzero(case.generators.in_service), FLAT_MACHINES):
        bus = int(case.generators.bus_id[row])
        genrou = WSCC9_GENROU[row % 3]
        if model == "GENCLS":
            values = (4.0, 1.0)
        else:
            values = {"GENROU": genrou, "GENSAL": to_gensal(genrou), "TWOAXIS": to_twoaxis(genrou)}[model]
        recs += records(model, [bus], [values], file=f"{model.lower()}.dyr")
    for model, bus, row in FLAT_CONTROLS:
        recs += records(model, [bus], [row], file=f"{model.lower()}.dyr")
    return build_detailed_system(case, [Scenario()], records=recs, loads=loads)


def test_flat_system_covers_every_registered_model():
    assert set(FLAT_MACHINES) | {c[0] for c in FLAT_CONTROLS} == set(MODELS)


def test_flat_start_holds_every_state_for_ten_seconds():
    system = _flat_system()
    x = run_rk4(system, 1.0 / 60.0, 600, 60)
    worst = np.abs(x - x[:, :1]).max(axis=(0, 1))
    assert worst.max() <= FLAT_START_ATOL, system.layout.names[int(np.argmax(worst))]


@pytest.mark.slow
@pytest.mark.parametrize("loads", [None, FLAT_LOADS], ids=["constant-z", "zip"])
def test_flat_start_at_the_smallest_env_substep(loads):
    system = _flat_system(loads)
    x = run_rk4(system, 1.0 / 1920.0, int(SMALLEST_STEP_FLAT_S * 1920), 1920)
    np.testing.assert_allclose(x, np.broadcast_to(x[:, :1], x.shape), atol=FLAT_START_ATOL)


def test_gencls_reproduces_the_classical_simulator():
    case, recs = wscc9_with(("GENCLS",) * 3)
    scenario = Scenario.paper_wscc9()
    classical = simulate(case, scenario, t_end_s=1.5, dt_s=1.0 / 480.0)
    detailed = simulate_detailed(case, scenario, 1.5, 1.0 / 480.0, records=recs)
    np.testing.assert_allclose(detailed.delta_rad, classical.delta_rad, atol=CLASSICAL_ATOL)
    np.testing.assert_allclose(detailed.omega_rad_s, classical.omega_rad_s, atol=CLASSICAL_ATOL)
    np.testing.assert_array_equal(detailed.stage, classical.stage)


@pytest.mark.parametrize("complex_step", [False, True], ids=["real", "complex-step"])
def test_each_control_evaluated_once_gives_the_derivative_of_outputs_then_derivatives(complex_step):
    # The derivative evaluates each control's output and derivative together, when its output is
    # due. The reference is the plain order: every output first, then every derivative with the
    # final signals. Equal to the bit, away from the flat start (governors off P_m0, exciters off
    # E_fd0, the stabilizers' outputs non-zero), for every registered model; a control whose
    # derivative read a signal evaluated after its output (its own E_fd, a P_m) would differ.
    system = _flat_system()
    rng = np.random.default_rng(3)
    x = system.x0 * (1.0 + 0.02 * rng.standard_normal(system.x0.shape)) + 0.01 * rng.standard_normal(system.x0.shape)
    if complex_step:
        x = x + 1e-20j * rng.standard_normal(x.shape)
    factors = system.network.stage_factors(np.zeros(system.batch_size, dtype=np.int64))
    offset = 0.01 * rng.standard_normal((system.batch_size, system.n_machines))
    signals = system.all_signals(x, factors, offset)
    assert np.any(signals["v_s_pu"] != 0.0) and not np.allclose(signals["pm_pu"], system.pm0 + offset)
    expected = np.empty_like(x)
    for block in system.blocks:
        view = system._view(block, signals)
        block.write(expected, block.model.derivative(block.params, block.states(x), view, block.refs))
    np.testing.assert_array_equal(system.derivative(x, factors, offset), expected)


def test_layout_names_every_state_and_finds_each_machine():
    system = _flat_system()
    layout = system.layout
    assert layout.size == system.x0.shape[1] == len(set(layout.names))
    assert layout.names[layout.angle_index[1]] == "GENSAL@31:1.delta_rad"
    assert layout.names[layout.speed_index[2]] == "TWOAXIS@32:1.omega_pu"
    first = [layout.names[i] for i in layout.machine_states(0)]
    assert {n.split(".")[0] for n in first} == {"GENROU@30:1", "SEXS@30:1", "TGOV1@30:1", "IEEEST@30:1"}
    np.testing.assert_allclose(system.x0[0, layout.index("TWOAXIS@32:1.omega_pu")], 1.0, atol=0.0)


def test_simulate_dispatches_on_dynamic_records():
    case, recs = wscc9_with(("GENROU", "GENROU", "GENCLS"))
    detailed_case = case.replace(dynamics=tuple(recs))
    trajectory = simulate(detailed_case, Scenario(), t_end_s=0.1, dt_s=1.0 / 480.0)
    assert isinstance(trajectory, DetailedTrajectory)
    assert trajectory.delta_rad.shape == (49, 3) and trajectory.x.shape == (49, trajectory.layout.size)
    np.testing.assert_allclose(trajectory.state("GENROU@1:1.omega_pu"), 1.0, atol=FLAT_START_ATOL)
    assert "GENCLS@3:1.delta_rad" in trajectory.states()
    classical = simulate(detailed_case, Scenario(), t_end_s=0.1, dt_s=1.0 / 480.0, detailed=False)
    assert not isinstance(classical, DetailedTrajectory)


def test_batched_run_equals_one_by_one():
    case, recs = wscc9_with(("GENROU", "GENSAL", "GENROU"))
    scenarios = [
        Scenario.fault_and_trip(8, (8, 9), t_fault_s=0.05),
        Scenario(),
        Scenario.fault_and_trip(7, (7, 5), t_fault_s=0.1013),
    ]
    batch = simulate_detailed(case, scenarios, 0.25, 1.0 / 240.0, records=recs)
    for k, scenario in enumerate(scenarios):
        single = simulate_detailed(case, scenario, 0.25, 1.0 / 240.0, records=recs)
        np.testing.assert_allclose(batch.x[k], single.x, atol=1e-13)


def _record(model, bus, unit_id="1", values=(3.0, 0.0)):
    return DyrRecord(model=model, bus=bus, unit_id=unit_id, values=values, source="x.dyr:9")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ([_record("GENCLS", 5)], "no generator at bus 5 with id '1'"),
        ([_record("GENCLS", 1)], "already has a machine"),
        ([_record("GENXYZ", 1)], "unknown dynamic model 'GENXYZ'"),
    ],
)
def test_records_that_do_not_attach_are_named(extra, message):
    case, recs = wscc9_with(("GENCLS",) * 3)
    with pytest.raises(CaseError, match=message):
        build_detailed_system(case, [Scenario()], records=recs + extra)


def test_a_generator_without_a_machine_record_is_named():
    case, recs = wscc9_with(("GENCLS",) * 3)
    with pytest.raises(CaseError, match="generator at bus 3 .* has no machine record"):
        build_detailed_system(case, [Scenario()], records=recs[:2])


def test_case_without_records_is_refused():
    with pytest.raises(CaseError, match="no dynamic records"):
        build_detailed_system(load_case("wscc9"), [Scenario()])


def test_estimator_model_from_the_same_records():
    """The two-axis reduction of Kundur's machines, controls kept, runs on the same derivative code."""
    case = load_case("kundur")
    reduced = TWOAXIS.records_from(case.dynamics)
    assert {r.model for r in reduced} == {"TWOAXIS", "EXDC2", "TGOV1"}
    truth = build_detailed_system(case, [Scenario()])
    model = build_detailed_system(case, [Scenario()], records=reduced)
    assert model.layout.size == truth.layout.size - 2 * case.n_machines
    # the same operating point and stator losses: the same mechanical power
    np.testing.assert_allclose(model.pm0, truth.pm0, atol=1e-12)
    x = run_rk4(model, 1.0 / 120.0, 120, 60)
    np.testing.assert_allclose(x, np.broadcast_to(x[:, :1], x.shape), atol=FLAT_START_ATOL)
