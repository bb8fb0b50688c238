"""Kron reduction of the network to the generator internal nodes, one stage per topology.

The augmented network has the buses plus one internal node per machine, joined to its
terminal bus by the machine admittance ``y_g`` (classical: ``1 / (R_a + j x'_d)``; a detailed
machine gives its own, e.g. ``1 / (R_a + j x'')``). Loads are constant
admittances. With bus voltages V_B and internal EMFs E' (no current injected at buses)::

    [Y_BB  Y_BG] [V_B]   [0]
    [Y_GB  Y_GG] [E' ] = [I]

so ``V_B = K E'`` with ``K = -Y_BB^-1 Y_BG`` (the voltage reconstruction matrix) and
``I = Y_red E'`` with ``Y_red = Y_GG + Y_GB K``. A bolted fault at bus f removes f from the
bus set (V_f = 0); a fault through an impedance adds its admittance at f. Y_BB is
factorized, never inverted: densely (LAPACK) up to `DENSE_MAX_BUSES` buses, where building a
sparse matrix costs more than the dense factors, sparsely (SuperLU) above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.errors import SimulationError
from psdse_gym.grid.ybus import DENSE_MAX_BUSES, build_ybus


@dataclass(frozen=True, eq=False)
class NetworkConfig:
    """One network topology: what a stage of a disturbance is.

    Attributes
    ----------
    branch_in_service
        Branch status, shape ``(n_branch,)``.
    load_admittance_pu
        Constant-admittance loads y_L = (P - jQ)/|V|^2, complex pu, shape ``(n_bus,)``.
    fault_admittance_pu
        Fault shunt at each bus, complex pu, shape ``(n_bus,)``: 0 for none, ``inf`` for a
        bolted fault.
    """

    branch_in_service: NDArray[np.bool_]
    load_admittance_pu: NDArray[np.complex128]
    fault_admittance_pu: NDArray[np.complex128]

    @property
    def bolted(self) -> NDArray[np.bool_]:
        return np.isinf(self.fault_admittance_pu.real) | np.isinf(self.fault_admittance_pu.imag)


@dataclass(frozen=True, eq=False)
class NetworkStage:
    """Reduced network of one topology.

    Attributes
    ----------
    y_red
        Reduced admittance between machine internal nodes, shape ``(n, n)``, complex pu.
    v_recon
        Bus-voltage reconstruction, ``V_B = v_recon @ E'``, shape ``(n_bus, n)``.
    """

    y_red: NDArray[np.complex128]
    v_recon: NDArray[np.complex128]


def load_admittance(case: Case, vm_pu: NDArray[np.float64]) -> NDArray[np.complex128]:
    """Constant-admittance equivalent of the bus loads at voltages ``vm_pu``, shape ``(n_bus,)``."""
    s_load = (case.buses.pd_mw + 1j * case.buses.qd_mvar) / case.base_mva
    return np.conj(s_load) / vm_pu**2


def machine_admittance(case: Case) -> NDArray[np.complex128]:
    """``1/(R_a + j x'_d)`` of each in-service machine, shape ``(n,)``."""
    on = case.generators.in_service
    return 1.0 / (case.machines.ra_pu[on] + 1j * case.machines.xd_prime_pu[on])


def augmented_bus_matrix(
    case: Case,
    config: NetworkConfig,
    machine_admittance_pu: NDArray[np.complex128] | None = None,
    *,
    dense: bool = False,
) -> sp.csc_matrix | NDArray[np.complex128]:
    """Y_BB: the bus admittance matrix plus loads, machine and (non-bolted) fault shunts,
    ``(n_bus, n_bus)`` complex pu, CSC (or a dense array with ``dense``).

    ``machine_admittance_pu`` (``(n,)``, system base) is each in-service machine's shunt at its
    terminal bus; default `machine_admittance` (the classical ``1/(R_a + j x'_d)``). Bolted
    faults are not applied here (their rows are removed by the caller).
    """
    y_g = machine_admittance(case) if machine_admittance_pu is None else np.asarray(machine_admittance_pu)
    shunt = config.load_admittance_pu.astype(complex).copy()
    finite_fault = np.where(config.bolted, 0.0, config.fault_admittance_pu)
    shunt += finite_fault
    np.add.at(shunt, case.machine_bus_index(), y_g)
    ybus = build_ybus(case, config.branch_in_service, dense=dense)
    if dense:
        ybus[np.diag_indices(case.n_bus)] += shunt
        return ybus
    return (ybus + sp.diags(shunt)).tocsc()


def reduce_network(
    case: Case, config: NetworkConfig, machine_admittance_pu: NDArray[np.complex128] | None = None
) -> NetworkStage:
    """Kron-reduce ``case`` in topology ``config`` to the machine internal nodes.

    ``machine_admittance_pu`` (``(n,)``, system base) joins each internal node to its terminal
    bus; default `machine_admittance` (the classical ``1/(R_a + j x'_d)``).

    Raises
    ------
    SimulationError
        If Y_BB is singular (a part of the network is left floating).
    """
    y_g = machine_admittance(case) if machine_admittance_pu is None else np.asarray(machine_admittance_pu)
    gen_bus = case.machine_bus_index()
    n, n_bus = len(y_g), case.n_bus
    keep = np.flatnonzero(~config.bolted)
    dense = n_bus <= DENSE_MAX_BUSES
    y_aug = augmented_bus_matrix(case, config, y_g, dense=dense)
    # Y_BG[bus_i, i] = -y_g,i, restricted to the buses kept.
    position = np.full(n_bus, -1)
    position[keep] = np.arange(len(keep))
    y_bg = np.zeros((len(keep), n), dtype=complex)
    live = position[gen_bus] >= 0
    y_bg[position[gen_bus[live]], np.flatnonzero(live)] = -y_g[live]
    try:
        if dense:
            k_kept = np.linalg.solve(y_aug if len(keep) == n_bus else y_aug[np.ix_(keep, keep)], y_bg)
        else:
            k_kept = spla.splu(y_aug[keep][:, keep].tocsc()).solve(y_bg)
    except (RuntimeError, np.linalg.LinAlgError) as exc:  # "Factor is exactly singular", "Singular matrix"
        raise SimulationError(f"case {case.name!r}: network matrix is singular in this stage ({exc})") from None
    del y_bg  # peak memory: two (n_bus, n) arrays at a time, not four (ACTIVSg2000: 14 MB each)
    np.negative(k_kept, out=k_kept)
    if len(keep) == n_bus:
        v_recon = k_kept
    else:
        v_recon = np.zeros((n_bus, n), dtype=complex)
        v_recon[keep] = k_kept
        del k_kept
    # Y_red = Y_GG + Y_GB K, with Y_GG = diag(y_g) and Y_GB[i, bus_i] = -y_g,i.
    y_red = np.diag(y_g) - y_g[:, None] * v_recon[gen_bus]
    if not (np.all(np.isfinite(y_red)) and np.all(np.isfinite(v_recon))):
        raise SimulationError(f"case {case.name!r}: network reduction produced non-finite values")
    return NetworkStage(y_red=y_red, v_recon=v_recon)
