"""Tests of `psdse_gym.envs.sampler`: scenario draws, loading, model errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from psdse_gym.cases import load_case
from psdse_gym.dynamics import BusFault, FaultClear, LineTrip, Scenario
from psdse_gym.dynamics.stages import check_not_islanded
from psdse_gym.cases import scale_loading
from psdse_gym.envs import FixedScenario, ModelError, ScenarioSampler, tripable_branches
from psdse_gym.envs import sampler as sampler_module
from psdse_gym.errors import PsdseError, ScenarioError

RNG_SEED = 5
N_DRAWS = 200
REPORT_S = 1 / 60
#: Grid times are multiples of the report interval up to round-off (s).
GRID_ATOL_S = 1e-12
#: Clearing delays are whole cycles up to round-off (cycles).
CYCLES_ATOL = 1e-9
#: Share of bolted faults among the draws (bolted_prob = 0.5, 200 draws: +-4.2 std errors).
BOLTED_SHARE_BOUNDS = (0.35, 0.65)


@pytest.fixture(scope="module")
def ieee39():
    return load_case("ieee39")


def test_draws_respect_the_ranges(ieee39):
    sampler = ScenarioSampler()
    rng = np.random.default_rng(RNG_SEED)
    bolted = 0
    for _ in range(N_DRAWS):
        scenario, scale = sampler.sample(rng, ieee39, REPORT_S)
        assert 0.9 <= scale <= 1.1
        fault, clear, *trip = scenario.events
        assert isinstance(fault, BusFault) and isinstance(clear, FaultClear)
        assert 0.5 - REPORT_S / 2 <= fault.t_s <= 1.5 + REPORT_S / 2
        assert abs(fault.t_s / REPORT_S - round(fault.t_s / REPORT_S)) < GRID_ATOL_S / REPORT_S
        cycles = (clear.t_s - fault.t_s) * ieee39.f_hz
        assert 2 - CYCLES_ATOL <= cycles <= 6 + CYCLES_ATOL and abs(cycles - round(cycles)) < CYCLES_ATOL
        bolted += fault.z_fault_pu == 0
        if fault.z_fault_pu != 0:
            assert 0.005 <= complex(fault.z_fault_pu).imag <= 0.05
        for event in trip:
            assert isinstance(event, LineTrip) and event.t_s == clear.t_s
            assert fault.bus in (event.from_bus, event.to_bus)
    assert BOLTED_SHARE_BOUNDS[0] < bolted / N_DRAWS < BOLTED_SHARE_BOUNDS[1]


def test_same_generator_state_same_draw(ieee39):
    sampler = ScenarioSampler()
    a = sampler.sample(np.random.default_rng(RNG_SEED), ieee39, REPORT_S)
    b = sampler.sample(np.random.default_rng(RNG_SEED), ieee39, REPORT_S)
    assert a == b


def test_tripable_branches_never_island(ieee39):
    for bus in ieee39.buses.bus_id:
        for f, t, circuit in tripable_branches(ieee39, int(bus)):
            mask = ieee39.branches.in_service.copy()
            rows = np.flatnonzero(
                ((ieee39.branches.from_bus == f) & (ieee39.branches.to_bus == t)) & mask
            )
            mask[rows[circuit]] = False
            check_not_islanded(ieee39, mask, "test")
    # Bus 30's only branch (to 2) cannot go without islanding its generator.
    assert tripable_branches(ieee39, 30) == []


def test_tripable_branches_are_computed_once_per_case_and_bus(ieee39):
    """The cached answer is the search's own, and a caller changing its copy changes nothing."""
    for bus in ieee39.buses.bus_id:
        assert tripable_branches(ieee39, int(bus)) == sampler_module._tripable_branches(ieee39, int(bus))
    first = tripable_branches(ieee39, 16)
    first.clear()
    assert tripable_branches(ieee39, 16) == sampler_module._tripable_branches(ieee39, 16) != []
    # Another case with the same bus numbers gets its own answer, not the cached one: with line
    # 16-17 open, it is no longer a candidate at bus 16.
    rows = np.flatnonzero((ieee39.branches.from_bus == 16) & (ieee39.branches.to_bus == 17))
    in_service = ieee39.branches.in_service.copy()
    in_service[rows] = False
    other = ieee39.replace(branches=dataclasses.replace(ieee39.branches, in_service=in_service))
    assert (16, 17, 0) in tripable_branches(ieee39, 16)
    assert tripable_branches(other, 16) == sampler_module._tripable_branches(other, 16)
    assert (16, 17, 0) not in tripable_branches(other, 16)


def test_fixed_scenario_ignores_the_generator(ieee39):
    fixed = FixedScenario(Scenario.paper_ieee39(), load_scale=1.02)
    rng = np.random.default_rng(RNG_SEED)
    state = rng.bit_generator.state
    assert fixed.sample(rng, ieee39, REPORT_S) == (Scenario.paper_ieee39(), 1.02)
    assert rng.bit_generator.state == state
    assert not fixed.rejects_unstable


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"load_scale_range": (0.0, 1.0)}, "load_scale_range"),
        ({"bolted_prob": 1.5}, "bolted_prob"),
        ({"clearing_cycles_range": (0, 3)}, "clearing_cycles_range"),
        ({"fault_reactance_pu_range": (-0.1, 0.1)}, "fault_reactance"),
        ({"fault_time_s_range": (2.0, 1.0)}, "fault_time_s_range"),
    ],
)
def test_bad_sampler_arguments(kwargs, match):
    with pytest.raises(ScenarioError, match=match):
        ScenarioSampler(**kwargs)


def test_unknown_fault_bus_is_named(ieee39):
    with pytest.raises(ScenarioError, match="unknown bus 77"):
        ScenarioSampler(fault_buses=(4, 77)).sample(np.random.default_rng(RNG_SEED), ieee39, REPORT_S)


def test_scale_loading_scales_loads_and_scheduled_generation(ieee39):
    scaled = scale_loading(ieee39, 1.1)
    np.testing.assert_allclose(scaled.buses.pd_mw, 1.1 * ieee39.buses.pd_mw)
    np.testing.assert_allclose(scaled.buses.qd_mvar, 1.1 * ieee39.buses.qd_mvar)
    np.testing.assert_allclose(scaled.generators.pg_mw, 1.1 * ieee39.generators.pg_mw)
    assert scale_loading(ieee39, 1.0) is ieee39


def test_model_error_perturbs_within_its_bounds(ieee39):
    error = ModelError(h_rel=0.1, xd_prime_rel=0.2, load_rel=0.05)
    wrong = error.perturb(ieee39, np.random.default_rng(RNG_SEED))
    for new, old, rel in (
        (wrong.machines.h_s, ieee39.machines.h_s, 0.1),
        (wrong.machines.xd_prime_pu, ieee39.machines.xd_prime_pu, 0.2),
    ):
        ratio = new / old
        assert np.all(np.abs(ratio - 1) <= rel) and np.all(ratio != 1)
    loaded = ieee39.buses.pd_mw != 0
    ratio = wrong.buses.pd_mw[loaded] / ieee39.buses.pd_mw[loaded]
    assert np.all(np.abs(ratio - 1) <= 0.05)
    np.testing.assert_array_equal(wrong.branches.x_pu, ieee39.branches.x_pu)
    with pytest.raises(PsdseError, match="load_rel"):
        ModelError(load_rel=-0.1)


def test_clearing_can_be_held_to_the_report_grid():
    import numpy as np

    from psdse_gym.cases import load_case
    from psdse_gym.dynamics import FaultClear
    from psdse_gym.envs import ScenarioSampler

    case = load_case("wscc9")
    interval = 1 / 30
    on_grid = ScenarioSampler(clearing_cycles_range=(3, 3), clear_on_report_grid=True)
    free = ScenarioSampler(clearing_cycles_range=(3, 3))
    for seed in range(5):
        for sampler, expect_on_grid in ((on_grid, True), (free, False)):
            scenario, _ = sampler.sample(np.random.default_rng(seed), case, interval)
            t_clear = next(e.t_s for e in scenario.events if isinstance(e, FaultClear))
            reports = t_clear / interval
            assert (abs(reports - round(reports)) < 1e-9) == expect_on_grid  # 3 cycles = 1.5 reports
