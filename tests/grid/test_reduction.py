"""Tests of `psdse_gym.grid.reduction`: Kron reduction against a full-network solve, properties.

The reference here solves the whole augmented network (every bus plus one internal node
per machine, E' imposed at the internal nodes, V = 0 imposed at bolted-fault buses) as one
dense linear system, assembled in this file from the branch table by the pi-model formula.
It shares no code with `reduce_network` beyond the case data, so agreement to 1e-10 checks
the reduction, the reconstruction matrix, the load and machine admittances and the
stage topologies that `build_schedule` derives from the events.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from psdse_gym.cases import Case, load_case
from psdse_gym.dynamics import BusFault, FaultClear, LineTrip, LoadStep, Scenario, build_schedule, electrical_power
from psdse_gym.errors import SimulationError
from psdse_gym.grid import reduction, solve_power_flow
from psdse_gym.grid.reduction import (
    NetworkConfig,
    load_admittance,
    machine_admittance,
    reduce_network,
)

#: Reduced model vs full-network solve: P_e (pu) and bus voltages (pu).
FULL_NETWORK_ATOL_PU = 1e-10
#: Y_red symmetry (no phase shifters in these cases) and exact zeros, pu.
STRUCTURE_ATOL_PU = 1e-12
#: Dense (LAPACK) against sparse (SuperLU) factors of the same Y_BB: relative to the largest
#: entry of Y_red, and absolute for the reconstruction (entries of order 1).
FACTORIZATION_RTOL = 1e-12
#: A fault through 1e-9 pu approaches the bolted fault to first order in z.
TINY_FAULT_Z_PU = 1e-9
TINY_FAULT_ATOL_PU = 1e-6
#: Identities that hold to rounding: relative, and absolute for load powers (MW, MVAr).
ROUNDING_RTOL = 1e-14
LOAD_POWER_ATOL_MW = 1e-12
#: Random states drawn per stage.
N_RANDOM_STATES = 3
SEED = 20240611


# ---------------------------------------------------------------- full-network reference
def _dense_bus_matrix(case: Case, branch_in_service: np.ndarray) -> np.ndarray:
    """Y_bus assembled branch by branch (pi model, tap a at the from end), plus bus shunts."""
    br = case.branches
    y = np.zeros((case.n_bus, case.n_bus), dtype=complex)
    for row in np.flatnonzero(branch_in_service):
        f = case.bus_index(br.from_bus[row])[0]
        t = case.bus_index(br.to_bus[row])[0]
        y_series = 1.0 / complex(br.r_pu[row], br.x_pu[row])
        y_half_charging = 0.5j * br.b_pu[row]
        a = br.tap_ratio[row] * np.exp(1j * np.deg2rad(br.shift_deg[row]))
        y[f, f] += (y_series + y_half_charging) / abs(a) ** 2
        y[t, t] += y_series + y_half_charging
        y[f, t] += -y_series / np.conj(a)
        y[t, f] += -y_series / a
    y[np.diag_indices(case.n_bus)] += (case.buses.gs_mw + 1j * case.buses.bs_mvar) / case.base_mva
    return y


def full_network_solution(
    case: Case,
    branch_in_service: np.ndarray,
    load_y_pu: np.ndarray,
    fault_y_pu: dict[int, complex],
    e_prime_pu: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Bus voltages and machine air-gap powers from the full augmented network.

    Parameters
    ----------
    branch_in_service
        Branch status, ``(n_branch,)``.
    load_y_pu
        Constant load admittances, ``(n_bus,)``.
    fault_y_pu
        Bus position -> fault admittance (``inf`` for a bolted fault).
    e_prime_pu
        Internal EMFs, ``(n,)`` complex.

    Returns
    -------
    v_bus_pu, p_e_pu
        ``(n_bus,)`` complex and ``(n,)`` real.
    """
    n_bus, n = case.n_bus, len(e_prime_pu)
    on = case.generators.in_service
    y_g = 1.0 / (case.machines.ra_pu[on] + 1j * case.machines.xd_prime_pu[on])
    gen_bus = case.bus_index(case.generators.bus_id[on])
    y_aug = np.zeros((n_bus + n, n_bus + n), dtype=complex)
    y_aug[:n_bus, :n_bus] = _dense_bus_matrix(case, branch_in_service) + np.diag(load_y_pu)
    bolted = []
    for pos, y_f in fault_y_pu.items():
        if np.isinf(y_f):
            bolted.append(pos)
        else:
            y_aug[pos, pos] += y_f
    for i, k in enumerate(gen_bus):
        g = n_bus + i
        y_aug[k, k] += y_g[i]
        y_aug[g, g] += y_g[i]
        y_aug[k, g] -= y_g[i]
        y_aug[g, k] -= y_g[i]
    known = np.array(sorted(bolted) + list(range(n_bus, n_bus + n)), dtype=int)
    unknown = np.setdiff1d(np.arange(n_bus + n), known)
    u = np.zeros(n_bus + n, dtype=complex)
    u[n_bus:] = e_prime_pu  # bolted buses stay at 0
    # No current is injected at the (non-bolted) buses: Y[U, U] u_U = -Y[U, K] u_K.
    u[unknown] = np.linalg.solve(y_aug[np.ix_(unknown, unknown)], -y_aug[np.ix_(unknown, known)] @ u[known])
    injected = y_aug[n_bus:] @ u  # current out of each internal node into the network
    p_e = (e_prime_pu * np.conj(injected)).real
    return u[:n_bus], p_e


def _branch_row(case: Case, a: int, b: int) -> int:
    br = case.branches
    rows = np.flatnonzero(((br.from_bus == a) & (br.to_bus == b)) | ((br.from_bus == b) & (br.to_bus == a)))
    return int(rows[0])


# The stages of each scenario written out by hand: (open branches, faults {bus: z or 0}, load steps
# {bus: (dP MW, dQ MVAr)}), cumulative from stage 0.
STAGE_CASES = {
    "wscc9-paper": (
        "wscc9",
        Scenario.paper_wscc9(),
        [((), {}, {}), ((), {8: 0}, {}), (((8, 9),), {}, {})],
    ),
    "wscc9-impedance-fault-loadstep": (
        "wscc9",
        Scenario(
            [
                BusFault(5, 0.5, 0.02 + 0.1j),
                FaultClear(0.6),
                LineTrip(4, 5, 0.6),
                LoadStep(6, 1.2, dp_mw=30.0, dq_mvar=-10.0),
            ]
        ),
        [((), {}, {}), ((), {5: 0.02 + 0.1j}, {}), (((4, 5),), {}, {}), (((4, 5),), {}, {6: (30.0, -10.0)})],
    ),
    "ieee39-paper": (
        "ieee39",
        Scenario.paper_ieee39(),
        [((), {}, {}), ((), {4: 0}, {}), (((4, 14),), {}, {})],
    ),
    "ieee118-fault-and-trip": (
        "ieee118",
        Scenario([BusFault(61, 1.0), FaultClear(1.05), LineTrip(64, 61, 1.05)]),
        [((), {}, {}), ((), {61: 0}, {}), (((64, 61),), {}, {})],
    ),
    "case300-impedance-fault-and-trip": (
        "case300",
        Scenario([BusFault(175, 1.0, 0.01j), FaultClear(1.05), LineTrip(142, 175, 1.05)]),
        [((), {}, {}), ((), {175: 0.01j}, {}), (((142, 175),), {}, {})],
    ),
    "ieee39-terminal-and-impedance": (
        "ieee39",
        Scenario([BusFault(30, 1.0), BusFault(16, 1.0, 0.005j), FaultClear(1.1, bus=30), FaultClear(1.2)]),
        [((), {}, {}), ((), {30: 0, 16: 0.005j}, {}), ((), {16: 0.005j}, {}), ((), {}, {})],
    ),
}


@pytest.mark.parametrize("label", sorted(STAGE_CASES))
def test_reduced_network_matches_full_network_solve(label):
    case_name, scenario, stages_by_hand = STAGE_CASES[label]
    case = load_case(case_name)
    pf = solve_power_flow(case)
    schedule = build_schedule(case, scenario, pf)
    assert schedule.n_stages == len(stages_by_hand)
    rng = np.random.default_rng(SEED)
    base_load_y = (case.buses.pd_mw - 1j * case.buses.qd_mvar) / case.base_mva / pf.vm_pu**2
    e_mag = 1.0 + 0.1 * rng.random(case.n_machines)
    for stage, (open_lines, faults, load_steps) in zip(schedule.stages, stages_by_hand):
        in_service = case.branches.in_service.copy()
        for a, b in open_lines:
            in_service[_branch_row(case, a, b)] = False
        load_y = base_load_y.copy()
        for bus, (dp, dq) in load_steps.items():
            pos = case.bus_index(bus)[0]
            load_y[pos] += (dp - 1j * dq) / case.base_mva / pf.vm_pu[pos] ** 2
        fault_y = {case.bus_index(b)[0]: (np.inf if z == 0 else 1.0 / z) for b, z in faults.items()}
        for _ in range(N_RANDOM_STATES):
            delta = rng.uniform(-np.pi, np.pi, case.n_machines)
            e_prime = e_mag * np.exp(1j * delta)
            v_full, p_full = full_network_solution(case, in_service, load_y, fault_y, e_prime)
            np.testing.assert_allclose(
                electrical_power(delta, e_mag, stage.y_red), p_full, rtol=0, atol=FULL_NETWORK_ATOL_PU
            )
            np.testing.assert_allclose(stage.v_recon @ e_prime, v_full, rtol=0, atol=FULL_NETWORK_ATOL_PU)


# ---------------------------------------------------------------- properties
def _prefault_config(case: Case, pf) -> NetworkConfig:
    return NetworkConfig(
        branch_in_service=case.branches.in_service.copy(),
        load_admittance_pu=load_admittance(case, pf.vm_pu),
        fault_admittance_pu=np.zeros(case.n_bus, dtype=complex),
    )


def test_load_admittance_draws_the_load_at_the_power_flow_voltage():
    case = load_case("ieee39")
    pf = solve_power_flow(case)
    y_load = load_admittance(case, pf.vm_pu)
    drawn = pf.vm_pu**2 * np.conj(y_load) * case.base_mva  # S = |V|^2 conj(y)
    np.testing.assert_allclose(drawn.real, case.buses.pd_mw, rtol=ROUNDING_RTOL, atol=LOAD_POWER_ATOL_MW)
    np.testing.assert_allclose(drawn.imag, case.buses.qd_mvar, rtol=ROUNDING_RTOL, atol=LOAD_POWER_ATOL_MW)


def test_machine_admittance_is_one_over_ra_plus_jxd():
    case = load_case("wscc9")
    xd_prime_pu = np.array([0.0608, 0.1198, 0.1813])
    np.testing.assert_allclose(machine_admittance(case), 1.0 / (1j * xd_prime_pu), rtol=ROUNDING_RTOL)


@pytest.mark.parametrize("name", ["wscc9", "ieee14", "ieee39"])
def test_reduced_matrix_is_symmetric_without_phase_shifters(name):
    case = load_case(name)
    assert not np.any(case.branches.shift_deg)
    stage = reduce_network(case, _prefault_config(case, solve_power_flow(case)))
    assert stage.y_red.shape == (case.n_machines, case.n_machines)
    assert stage.v_recon.shape == (case.n_bus, case.n_machines)
    np.testing.assert_allclose(stage.y_red, stage.y_red.T, rtol=0, atol=STRUCTURE_ATOL_PU)


def test_bolted_fault_at_a_terminal_decouples_that_machine():
    # With V = 0 at its terminal, machine i only sees its own x'_d: row i of Y_red is y_g,i e_i,
    # and no other machine's current depends on E'_i.
    case = load_case("ieee39")
    pf = solve_power_flow(case)
    i = int(np.flatnonzero(case.generators.bus_id == 30)[0])
    fault = np.zeros(case.n_bus, dtype=complex)
    fault[case.bus_index(30)[0]] = np.inf
    stage = reduce_network(case, dataclasses.replace(_prefault_config(case, pf), fault_admittance_pu=fault))
    expected_row = np.zeros(case.n_machines, dtype=complex)
    expected_row[i] = machine_admittance(case)[i]
    np.testing.assert_allclose(stage.y_red[i], expected_row, rtol=0, atol=STRUCTURE_ATOL_PU)
    np.testing.assert_allclose(stage.y_red[:, i], expected_row, rtol=0, atol=STRUCTURE_ATOL_PU)
    np.testing.assert_array_equal(stage.v_recon[case.bus_index(30)[0]], 0.0)


def test_fault_through_tiny_impedance_approaches_the_bolted_fault():
    case = load_case("wscc9")
    pf = solve_power_flow(case)
    base = _prefault_config(case, pf)
    pos = case.bus_index(7)[0]
    bolted, tiny = np.zeros(case.n_bus, dtype=complex), np.zeros(case.n_bus, dtype=complex)
    bolted[pos], tiny[pos] = np.inf, 1.0 / TINY_FAULT_Z_PU
    y_bolted = reduce_network(case, dataclasses.replace(base, fault_admittance_pu=bolted)).y_red
    y_tiny = reduce_network(case, dataclasses.replace(base, fault_admittance_pu=tiny)).y_red
    np.testing.assert_allclose(y_tiny, y_bolted, rtol=0, atol=TINY_FAULT_ATOL_PU)
    assert not np.allclose(y_bolted, reduce_network(case, base).y_red, atol=1e-2)


def test_lossless_network_reduces_to_a_purely_imaginary_matrix():
    case = load_case("wscc9")
    lossless = case.replace(branches=dataclasses.replace(case.branches, r_pu=np.zeros(len(case.branches))))
    pf = solve_power_flow(case)
    config = dataclasses.replace(
        _prefault_config(lossless, pf), load_admittance_pu=1j * load_admittance(case, pf.vm_pu).imag
    )
    y_red = reduce_network(lossless, config).y_red
    np.testing.assert_allclose(y_red.real, 0.0, rtol=0, atol=STRUCTURE_ATOL_PU)


@pytest.mark.parametrize("case_name", ["ieee39", "case300"])
def test_dense_and_sparse_factorizations_agree(case_name, monkeypatch):
    """Every stage of a fault-and-trip on a small case (dense below `DENSE_MAX_BUSES`) and on
    case300 (sparse): the other factorization gives the same matrices to rounding."""
    scenarios = {
        "ieee39": Scenario([BusFault(16, 1.0), FaultClear(1.05), LineTrip(16, 17, 1.05)]),
        "case300": Scenario([BusFault(175, 1.0, 0.01j), FaultClear(1.05), LineTrip(142, 175, 1.05)]),
    }
    case = load_case(case_name)
    pf = solve_power_flow(case)
    native = build_schedule(case, scenarios[case_name], pf)
    other = 0 if case.n_bus <= reduction.DENSE_MAX_BUSES else case.n_bus
    monkeypatch.setattr(reduction, "DENSE_MAX_BUSES", other)
    swapped = build_schedule(case, scenarios[case_name], pf)
    for a, b in zip(native.stages, swapped.stages):
        scale = np.max(np.abs(a.y_red))
        np.testing.assert_allclose(b.y_red, a.y_red, rtol=0, atol=FACTORIZATION_RTOL * scale)
        np.testing.assert_allclose(b.v_recon, a.v_recon, rtol=0, atol=FACTORIZATION_RTOL)


@pytest.mark.parametrize("dense_max_buses", [0, 1000])
def test_floating_bus_is_a_simulation_error(dense_max_buses, monkeypatch):
    # Bus 4 of wscc9 has no load and no shunt; opening its three branches leaves its row zero.
    monkeypatch.setattr(reduction, "DENSE_MAX_BUSES", dense_max_buses)
    case = load_case("wscc9")
    config = _prefault_config(case, solve_power_flow(case))
    in_service = config.branch_in_service.copy()
    for a, b in ((1, 4), (4, 5), (4, 6)):
        in_service[_branch_row(case, a, b)] = False
    with pytest.raises(SimulationError, match="singular"):
        reduce_network(case, dataclasses.replace(config, branch_in_service=in_service))


# ---------------------------------------------------------------- scaling
def test_no_dense_bus_by_bus_matrix_on_the_2000_bus_grid():
    """Power flow and Kron reduction of ACTIVSg2000 stay sparse in the buses.

    tracemalloc sees every numpy array (not SuperLU's own C storage of the sparse factors):
    the peak of each step must stay below one dense complex n_bus x n_bus matrix (61 MiB),
    which a dense Y_bus, Jacobian, Y_BB or Y_BB^-1 would each reach. The reduction holds
    (n_bus, n) arrays (13 MiB each), at most two at a time.
    """
    import tracemalloc

    case = load_case("activsg2000")
    dense_bus_by_bus_bytes = case.n_bus**2 * np.dtype(complex).itemsize
    tracemalloc.start()
    try:
        pf = solve_power_flow(case)
        pf_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        stage = reduce_network(case, _prefault_config(case, pf))
        reduce_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert stage.v_recon.shape == (case.n_bus, case.n_machines)
    assert pf_peak < dense_bus_by_bus_bytes
    assert reduce_peak < dense_bus_by_bus_bytes
