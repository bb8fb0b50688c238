"""Tests of `psdse_gym.grid.topology`: islands against scipy's connected components."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from psdse_gym.cases import load_case
from psdse_gym.grid import topology
from psdse_gym.grid.topology import buses_cut_off, island_labels

SEED = 20261225
N_RANDOM_GRAPHS = 200


def _scipy_labels(n: int, f: np.ndarray, t: np.ndarray) -> np.ndarray:
    return connected_components(coo_matrix((np.ones(len(f)), (f, t)), shape=(n, n)), directed=False)[1]


def test_small_network_islands_equal_scipy_numbering_on_random_graphs():
    """Forests, cycles, isolated buses and self-loops: the same labels, in the same numbering."""
    rng = np.random.default_rng(SEED)
    for _ in range(N_RANDOM_GRAPHS):
        n = int(rng.integers(1, 60))
        m = int(rng.integers(0, 2 * n))
        f, t = rng.integers(0, n, m), rng.integers(0, n, m)
        ours = topology._min_label_islands(n, f, t)
        np.testing.assert_array_equal(ours, _scipy_labels(n, f, t))


def test_long_chain_in_reverse_order_converges():
    """The worst case for label propagation: a path whose smallest label starts at the far end."""
    n = 150
    f, t = np.arange(n - 1, 0, -1), np.arange(n - 2, -1, -1)
    np.testing.assert_array_equal(topology._min_label_islands(n, f, t), np.zeros(n, dtype=np.int64))


@pytest.mark.parametrize("name", ["ieee39", "case300"])
def test_case_islands_match_scipy_after_opening_branches(name):
    """Both paths (ieee39 takes propagation, case300 scipy) give scipy's labels on a split grid."""
    case = load_case(name)
    rng = np.random.default_rng(SEED)
    br = case.branches
    for _ in range(20):
        mask = br.in_service & (rng.random(len(br.in_service)) > 0.15)
        f, t = case.bus_index(br.from_bus[mask]), case.bus_index(br.to_bus[mask])
        np.testing.assert_array_equal(island_labels(case, mask), _scipy_labels(case.n_bus, f, t))


def test_cut_off_buses_of_a_radial_trip():
    case = load_case("ieee39")
    mask = case.branches.in_service.copy()
    row = np.flatnonzero((case.branches.from_bus == 2) & (case.branches.to_bus == 30))
    mask[row] = False  # bus 30 hangs off bus 2 alone
    cut = buses_cut_off(case, mask)
    assert case.buses.bus_id[cut].tolist() == [30]
    assert not np.any(buses_cut_off(case))
