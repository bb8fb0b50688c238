"""Tests of `psdse_gym.cases.case`: validation on creation, indexing, immutability."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from psdse_gym.cases import PQ, load_case, perturb_parameters
from psdse_gym.cases.machine_data import REACTANCE_FIELDS, classical_machines
from psdse_gym.errors import CaseError


@pytest.fixture
def wscc9():
    return load_case("wscc9")


def _with(case, table, **changes):
    return case.replace(**{table: dataclasses.replace(getattr(case, table), **changes)})


def test_bus_index_maps_external_numbers(wscc9):
    np.testing.assert_array_equal(wscc9.bus_index([9, 1, 5]), [8, 0, 4])
    assert wscc9.has_bus(8)
    assert not wscc9.has_bus(10)


def test_unknown_bus_is_named_with_the_valid_ones(wscc9):
    with pytest.raises(CaseError, match=r"unknown bus 10 in case 'wscc9'; buses are \[1, 2, 3, 4, 5, 6, 7, 8, 9\]"):
        wscc9.bus_index([4, 10])


def test_duplicate_bus_numbers_are_named(wscc9):
    bus_id = wscc9.buses.bus_id.copy()
    bus_id[8] = 7
    with pytest.raises(CaseError, match=r"bus numbers not unique: \[7\]"):
        _with(wscc9, "buses", bus_id=bus_id)


def test_branch_to_a_missing_bus_is_named(wscc9):
    to_bus = wscc9.branches.to_bus.copy()
    to_bus[3] = 42
    with pytest.raises(CaseError, match=r"branch rows \[3\] have to-bus \[42\], which is not in the bus table"):
        _with(wscc9, "branches", to_bus=to_bus)


def test_case_without_slack_is_refused(wscc9):
    with pytest.raises(CaseError, match=r"has no slack bus \(bus type 3\)"):
        _with(wscc9, "buses", bus_type=np.where(wscc9.buses.bus_type == 3, 2, wscc9.buses.bus_type))


def test_slack_without_generator_is_refused(wscc9):
    with pytest.raises(CaseError, match=r"slack bus \[1\] has no in-service generator"):
        _with(wscc9, "generators", in_service=np.array([False, True, True]))


@pytest.mark.parametrize("h_s", [0.0, -1.0])
def test_non_positive_inertia_is_named(wscc9, h_s):
    with pytest.raises(CaseError, match=rf"H must be positive \(s\); generators at bus \[2\] have \[{h_s}\]"):
        _with(wscc9, "machines", h_s=[23.64, h_s, 3.01])


def test_non_positive_transient_reactance_is_named(wscc9):
    with pytest.raises(CaseError, match=r"x'_d must be positive .* bus \[3\]"):
        _with(wscc9, "machines", xd_prime_pu=[0.0608, 0.1198, 0.0])


def test_machine_rows_must_match_generators(wscc9):
    with pytest.raises(CaseError, match=r"2 machine rows for 3 generators"):
        _with(wscc9, "machines", h_s=[1.0, 2.0], xd_prime_pu=[0.1, 0.1], ra_pu=[0.0, 0.0], d_pu=[0.0, 0.0])


def test_zero_impedance_branch_is_named(wscc9):
    with pytest.raises(CaseError, match=r"branch rows \[0\] have zero impedance"):
        _with(wscc9, "branches", x_pu=np.where(np.arange(9) == 0, 0.0, wscc9.branches.x_pu))


def test_generator_at_a_missing_bus_is_named(wscc9):
    with pytest.raises(CaseError, match=r"generators at bus \[12\], which is not in the bus table"):
        _with(wscc9, "generators", bus_id=[1, 2, 12])


def test_bad_bus_type_is_named(wscc9):
    with pytest.raises(CaseError, match=r"bus \[5\] has \[7\]"):
        _with(wscc9, "buses", bus_type=np.where(wscc9.buses.bus_id == 5, 7, wscc9.buses.bus_type))


def test_non_finite_values_are_named(wscc9):
    with pytest.raises(CaseError, match=r"bus\.pd_mw has non-finite values at rows \[4\]"):
        _with(wscc9, "buses", pd_mw=np.where(wscc9.buses.bus_id == 5, np.nan, wscc9.buses.pd_mw))


def test_tables_are_read_only(wscc9):
    with pytest.raises(ValueError):
        wscc9.buses.pd_mw[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        wscc9.base_mva = 10.0  # type: ignore[misc]


def test_matpower_zero_tap_is_stored_as_one(wscc9):
    np.testing.assert_array_equal(wscc9.branches.tap_ratio, np.ones(9))


def test_sizes_and_synchronous_speed(wscc9):
    assert (wscc9.n_bus, wscc9.n_machines) == (9, 3)
    assert wscc9.omega_s_rad_s == pytest.approx(2 * np.pi * 60)
    assert np.count_nonzero(wscc9.buses.bus_type == PQ) == 6


def test_perturbed_machine_records_agree_with_the_perturbed_machines():
    """H, D and every reactance of each record move with its generator's factors; the other records stay."""
    case = load_case("kundur")
    wrong = perturb_parameters(case, np.random.default_rng(3), h_rel=0.1, xd_prime_rel=0.1, d_rel=0.25, load_rel=0.05)
    summary = classical_machines(wrong, wrong.dynamics)
    for name in ("h_s", "xd_prime_pu", "d_pu"):
        np.testing.assert_allclose(getattr(summary, name), getattr(wrong.machines, name), rtol=1e-14, atol=0)
    assert not np.allclose(wrong.machines.h_s, case.machines.h_s)
    for before, after in zip(case.dynamics, wrong.dynamics):
        if before.model not in REACTANCE_FIELDS:
            assert after == before
            continue
        reactances = list(REACTANCE_FIELDS[before.model])
        ratio = np.array(after.values)[reactances] / np.array(before.values)[reactances]
        np.testing.assert_allclose(ratio, ratio[0], rtol=1e-14)  # one factor: their orderings kept
        assert ratio[0] != 1.0
