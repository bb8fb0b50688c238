"""Bus admittance matrix (pi-model branches, off-nominal taps, phase shifters, bus shunts).

For a branch from f to t with series admittance y_s = 1/(r + jx), total charging b and
complex tap a = tau e^{j theta_shift} at the from end (MATPOWER's convention)::

    [I_f]   [ (y_s + j b/2) / |a|^2    -y_s / conj(a) ] [V_f]
    [I_t] = [ -y_s / a                  y_s + j b/2   ] [V_t]

and ``Y_bus = C_f^T Y_f + C_t^T Y_t + diag(G_s + j B_s) / S_base``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.errors import CaseError

#: Networks up to this many buses are assembled and solved as dense matrices (the power flow's
#: Newton steps, the Kron reductions): below it, building a sparse matrix costs more than the
#: dense factorization it would save.
DENSE_MAX_BUSES = 200


@dataclass(frozen=True)
class BranchAdmittances:
    """The four pi-model entries of every in-service branch (complex pu), and its end buses.

    Shapes are ``(n_active,)``; ``rows`` are the positions of those branches in the case.
    """

    rows: NDArray[np.int64]
    from_index: NDArray[np.int64]
    to_index: NDArray[np.int64]
    y_ff: NDArray[np.complex128]
    y_ft: NDArray[np.complex128]
    y_tf: NDArray[np.complex128]
    y_tt: NDArray[np.complex128]


def _in_service(case: Case, branch_in_service: NDArray[np.bool_] | None) -> NDArray[np.bool_]:
    if branch_in_service is None:
        return case.branches.in_service
    mask = np.asarray(branch_in_service, dtype=bool).reshape(-1)
    if mask.shape != (len(case.branches),):
        raise CaseError(
            f"branch_in_service has {mask.size} entries, case {case.name!r} has {len(case.branches)} branches"
        )
    return mask


def branch_admittances(case: Case, branch_in_service: NDArray[np.bool_] | None = None) -> BranchAdmittances:
    """Pi-model admittances of the in-service branches (or of those in ``branch_in_service``)."""
    br = case.branches
    rows = np.flatnonzero(_in_service(case, branch_in_service))
    y_s = 1.0 / (br.r_pu[rows] + 1j * br.x_pu[rows])
    half_charging = 0.5j * br.b_pu[rows]
    tap = br.tap_ratio[rows] * np.exp(1j * np.deg2rad(br.shift_deg[rows]))
    y_tt = y_s + half_charging
    return BranchAdmittances(
        rows=rows,
        from_index=case.bus_index(br.from_bus[rows]),
        to_index=case.bus_index(br.to_bus[rows]),
        y_ff=y_tt / (tap * np.conj(tap)),
        y_ft=-y_s / np.conj(tap),
        y_tf=-y_s / tap,
        y_tt=y_tt,
    )


def bus_shunt_admittance(case: Case) -> NDArray[np.complex128]:
    """Bus shunt admittance G_s + j B_s in pu, shape ``(n_bus,)``."""
    return (case.buses.gs_mw + 1j * case.buses.bs_mvar) / case.base_mva


def build_ybus(
    case: Case, branch_in_service: NDArray[np.bool_] | None = None, *, dense: bool = False
) -> sp.csr_matrix | NDArray[np.complex128]:
    """Bus admittance matrix, shape ``(n_bus, n_bus)``, complex pu, rows in bus-table order.

    Parameters
    ----------
    case
        The network.
    branch_in_service
        Optional override of the branch status, shape ``(n_branch,)``; default: the case's.
    dense
        Return a dense ndarray instead of a CSR matrix (for small systems, see
        `DENSE_MAX_BUSES`); the stamps are summed into it directly.
    """
    adm = branch_admittances(case, branch_in_service)
    n = case.n_bus
    f, t = adm.from_index, adm.to_index
    diag = np.arange(n)
    rows = np.concatenate([f, f, t, t, diag])
    cols = np.concatenate([f, t, f, t, diag])
    vals = np.concatenate([adm.y_ff, adm.y_ft, adm.y_tf, adm.y_tt, bus_shunt_admittance(case)])
    if dense:
        ybus = np.zeros((n, n), dtype=complex)
        np.add.at(ybus, (rows, cols), vals)
        return ybus
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))  # duplicates are summed


def build_branch_matrices(
    case: Case, branch_in_service: NDArray[np.bool_] | None = None
) -> tuple[sp.csr_matrix, sp.csr_matrix, NDArray[np.int64]]:
    """``(Y_f, Y_t, rows)``: from- and to-end branch currents are ``Y_f V`` and ``Y_t V``.

    Shapes ``(n_active, n_bus)``; ``rows`` are the case positions of the active branches.
    """
    adm = branch_admittances(case, branch_in_service)
    k = np.arange(len(adm.rows))
    shape = (len(k), case.n_bus)
    y_f = sp.csr_matrix(
        (
            np.concatenate([adm.y_ff, adm.y_ft]),
            (np.concatenate([k, k]), np.concatenate([adm.from_index, adm.to_index])),
        ),
        shape=shape,
    )
    y_t = sp.csr_matrix(
        (
            np.concatenate([adm.y_tf, adm.y_tt]),
            (np.concatenate([k, k]), np.concatenate([adm.from_index, adm.to_index])),
        ),
        shape=shape,
    )
    return y_f, y_t, adm.rows
