"""Tests of `psdse_gym.measurements.layout`: channel names, order, sigmas for each placement."""

from __future__ import annotations

import numpy as np
import pytest

from psdse_gym.cases import load_case
from psdse_gym.errors import MeasurementError
from psdse_gym.measurements import CHANNEL_KINDS, NoiseStd, PMUConfig, build_layout, pmu_buses


@pytest.fixture(scope="module")
def wscc9():
    return load_case("wscc9")


def test_default_layout_is_the_papers_measurement_set(wscc9):
    # Generator P and Q, then every bus voltage magnitude and angle (the paper's order).
    layout = build_layout(wscc9, PMUConfig())
    buses = [int(b) for b in wscc9.buses.bus_id]
    expected = (
        [f"P_gen@{b}" for b in (1, 2, 3)] + [f"Q_gen@{b}" for b in (1, 2, 3)]
        + [f"Vm@{b}" for b in buses] + [f"Va@{b}" for b in buses]
    )
    assert list(layout.names) == expected
    assert [k for k, _ in layout.blocks] == ["p_gen", "q_gen", "vm", "va"]
    assert layout.n_channels == 2 * 3 + 2 * 9
    np.testing.assert_array_equal(layout.is_angle, [name.startswith("Va@") for name in expected])
    np.testing.assert_array_equal(layout.sigma, 1e-2)


def test_generators_placement_on_ieee39():
    case = load_case("ieee39")
    layout = build_layout(case, PMUConfig(placement="generators"))
    gen_buses = list(range(30, 40))
    assert list(layout.names) == (
        [f"P_gen@{b}" for b in gen_buses] + [f"Q_gen@{b}" for b in gen_buses]
        + [f"Vm@{b}" for b in gen_buses] + [f"Va@{b}" for b in gen_buses]
    )
    np.testing.assert_array_equal(case.buses.bus_id[pmu_buses(case, PMUConfig(placement="generators"))], gen_buses)


def test_explicit_bus_list_keeps_its_order_and_measures_only_its_generators(wscc9):
    layout = build_layout(wscc9, PMUConfig(placement=(8, 1, 5)))
    assert list(layout.names) == ["P_gen@1", "Q_gen@1", "Vm@8", "Vm@1", "Vm@5", "Va@8", "Va@1", "Va@5"]
    np.testing.assert_array_equal(layout.gen_rows, [0])


def test_branch_current_channels_name_both_ends(wscc9):
    # Bus 4 is the from end of 4-5 and 4-6 and the to end of 1-4; bus 7 likewise.
    config = PMUConfig(placement=(4, 7), channels=("vm", "va", "i_mag", "i_ang"))
    layout = build_layout(wscc9, config)
    ends = ["4-5", "4-6", "7-8", "1-4@to", "5-7@to", "2-7@to"]
    assert list(layout.names) == (
        ["Vm@4", "Vm@7", "Va@4", "Va@7"] + [f"Imag@{e}" for e in ends] + [f"Iang@{e}" for e in ends]
    )
    full = build_layout(wscc9, PMUConfig(channels=CHANNEL_KINDS))
    assert len(full.branch_rows) == 2 * len(wscc9.branches)  # every branch seen from both ends


def test_sigmas_follow_the_channel_kind(wscc9):
    noise = NoiseStd(p_gen_pu=1.0, q_gen_pu=2.0, vm_pu=3.0, va_rad=4.0, i_mag_pu=5.0, i_ang_rad=6.0)
    layout = build_layout(wscc9, PMUConfig(channels=CHANNEL_KINDS, noise_std=noise))
    for kind, block in layout.blocks:
        np.testing.assert_array_equal(layout.sigma[block], noise.of(kind))
        np.testing.assert_array_equal(layout.is_angle[block], kind in ("va", "i_ang"))


def test_channels_are_put_in_canonical_order(wscc9):
    layout = build_layout(wscc9, PMUConfig(channels=("va", "p_gen")))
    assert [k for k, _ in layout.blocks] == ["p_gen", "va"]


def test_unknown_bus_in_placement_names_it(wscc9):
    with pytest.raises(MeasurementError, match=r"unknown bus 99\b.*wscc9"):
        build_layout(wscc9, PMUConfig(placement=(1, 99)))


def test_placement_without_generators_cannot_report_generator_powers(wscc9):
    with pytest.raises(MeasurementError, match="p_gen"):
        build_layout(wscc9, PMUConfig(placement=(5, 8)))
    layout = build_layout(wscc9, PMUConfig(placement=(5, 8), channels=("vm", "va")))
    assert list(layout.names) == ["Vm@5", "Vm@8", "Va@5", "Va@8"]


def test_block_of_an_absent_kind_raises(wscc9):
    layout = build_layout(wscc9, PMUConfig())
    with pytest.raises(MeasurementError, match="i_mag"):
        layout.block("i_mag")
