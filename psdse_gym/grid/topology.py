"""Network topology: the islands of a case under a branch status, and the checks built on them."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from psdse_gym.cases import Case
from psdse_gym.grid.ybus import DENSE_MAX_BUSES


def island_labels(case: Case, branch_in_service: NDArray[np.bool_] | None = None) -> NDArray[np.int64]:
    """Island number of each bus, ``(n_bus,)``, with the in-service branches (default: the
    case's own status) as the edges.

    Islands are numbered 0, 1, ... in the order of their first bus in the bus table (scipy's
    `connected_components` numbering, which large cases use).
    """
    mask = case.branches.in_service if branch_in_service is None else np.asarray(branch_in_service, bool)
    f = case.bus_index(case.branches.from_bus[mask])
    t = case.bus_index(case.branches.to_bus[mask])
    if case.n_bus > DENSE_MAX_BUSES:
        graph = sp.coo_matrix((np.ones(len(f)), (f, t)), shape=(case.n_bus, case.n_bus))
        return connected_components(graph, directed=False)[1].astype(np.int64)
    return _min_label_islands(case.n_bus, f, t)


def _min_label_islands(n_bus: int, f: NDArray[np.int64], t: NDArray[np.int64]) -> NDArray[np.int64]:
    """Islands by minimum-label propagation: each bus takes the smallest label among itself and
    its neighbours, then its label's label (pointer jumping), until nothing changes. At the fixed
    point labels agree across every edge, and each island carries its smallest bus position.
    On small networks this is a few array passes, cheaper than building a sparse graph."""
    label = np.arange(n_bus)
    while True:
        new = label.copy()
        np.minimum.at(new, f, label[t])
        np.minimum.at(new, t, label[f])
        new = new[new]
        if np.array_equal(new, label):
            return np.unique(label, return_inverse=True)[1].astype(np.int64)
        label = new


def buses_cut_off(
    case: Case, branch_in_service: NDArray[np.bool_] | None = None, anchor: int | None = None
) -> NDArray[np.bool_]:
    """Which buses are not in the island of bus position ``anchor`` (default: the largest
    island), ``(n_bus,)``."""
    labels = island_labels(case, branch_in_service)
    main = np.bincount(labels).argmax() if anchor is None else labels[anchor]
    return labels != main
