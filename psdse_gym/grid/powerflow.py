"""Newton-Raphson AC power flow in polar coordinates with a sparse Jacobian.

Unknowns are the voltage angles of PV and PQ buses and the magnitudes of PQ buses; the
equations are the active-power mismatch at PV and PQ buses and the reactive-power
mismatch at PQ buses (slack: V and angle fixed). The Jacobian uses the complex
derivatives of S = diag(V) conj(Y V) (Zimmerman, MATPOWER technical note 2)::

    dS/dVa = j diag(V) conj(diag(I) - Y diag(V))
    dS/dVm = diag(V) conj(Y diag(V/|V|)) + conj(diag(I)) diag(V/|V|)

Generator Q limits are enforced when asked (``enforce_q_limits``, default: the case's
`Case.enforce_q_limits`) the way MATPOWER's ``ENFORCE_Q_LIMS = 1`` does: solve; every unit
outside its Q range is held at the limit it broke (its P and Q become a negative load and its
bus a PQ bus); solve again, until no unit is outside. One difference: the slack bus's units
are never held (they balance the system; MATPOWER would move the slack elsewhere). Otherwise
the case is solved as given.
"""

from __future__ import annotations

from dataclasses import dataclass

import dataclasses

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from numpy.typing import NDArray

from psdse_gym.cases import ISOLATED, PQ, PV, REF, Case
from psdse_gym.errors import PowerFlowError
from psdse_gym.grid.topology import buses_cut_off
from psdse_gym.grid.ybus import DENSE_MAX_BUSES, build_ybus


#: Stand-in for an infinite generator Q limit when sharing a bus's Q among its units.
UNBOUNDED_Q_MVAR = 1e6


@dataclass(frozen=True, eq=False)
class PowerFlowResult:
    """Solved operating point (system base, bus-table / generator-table order).

    Attributes
    ----------
    vm_pu, va_rad
        Bus voltage magnitude (pu) and angle (rad), shape ``(n_bus,)``.
    pg_pu, qg_pu
        Generator outputs, shape ``(n_gen,)``; 0 for out-of-service units.
    converged, iterations, max_mismatch_pu
        Newton-Raphson outcome: final infinity-norm of the power mismatch (pu).
    """

    vm_pu: NDArray[np.float64]
    va_rad: NDArray[np.float64]
    pg_pu: NDArray[np.float64]
    qg_pu: NDArray[np.float64]
    converged: bool
    iterations: int
    max_mismatch_pu: float

    @property
    def v(self) -> NDArray[np.complex128]:
        """Complex bus voltages, pu."""
        return self.vm_pu * np.exp(1j * self.va_rad)


def bus_types(case: Case) -> tuple[int, NDArray[np.int64], NDArray[np.int64]]:
    """Slack position, PV positions and PQ positions as the power flow uses them.

    A PV bus without an in-service generator is solved as PQ (as MATPOWER does); of several
    slack buses the first is the reference and the others are PV.
    """
    gens = case.generators
    has_gen = np.zeros(case.n_bus, dtype=bool)
    has_gen[case.bus_index(gens.bus_id[gens.in_service])] = True
    kind = case.buses.bus_type.copy()
    kind[(kind == PV) & ~has_gen] = PQ
    refs = np.flatnonzero((kind == REF) & has_gen)
    if len(refs) == 0:
        raise PowerFlowError(f"case {case.name!r}: no slack bus with an in-service generator")
    kind[refs[1:]] = PV
    pv = np.flatnonzero(kind == PV)
    pq = np.flatnonzero(kind == PQ)
    return int(refs[0]), pv, pq


def check_connected(case: Case, branch_in_service: NDArray[np.bool_] | None = None) -> None:
    """Raise `PowerFlowError` if the in-service network is not one island."""
    active = case.buses.bus_type != ISOLATED
    cut_off = active & buses_cut_off(case, branch_in_service, anchor=bus_types(case)[0])
    if np.any(cut_off):
        raise PowerFlowError(
            f"case {case.name!r} is islanded: buses {case.buses.bus_id[cut_off].tolist()} "
            "are not connected to the slack bus by in-service branches"
        )
    if np.any(~active):
        raise PowerFlowError(
            f"case {case.name!r}: isolated buses (type 4) {case.buses.bus_id[~active].tolist()} "
            "are not supported; remove them from the case"
        )


def _jacobian_dense(
    ybus: NDArray[np.complex128], v: NDArray[np.complex128], pvpq: NDArray[np.int64], pq: NDArray[np.int64]
) -> NDArray[np.float64]:
    """The same Jacobian as `_jacobian`, with dense arrays."""
    i_bus = ybus @ v
    v_norm = v / np.abs(v)
    ds_dva = 1j * v[:, None] * np.conj(np.diag(i_bus) - ybus * v[None, :])
    ds_dvm = v[:, None] * np.conj(ybus * v_norm[None, :]) + np.diag(np.conj(i_bus) * v_norm)
    n_pvpq = len(pvpq)
    jac = np.empty((n_pvpq + len(pq), n_pvpq + len(pq)))
    jac[:n_pvpq, :n_pvpq] = ds_dva[np.ix_(pvpq, pvpq)].real
    jac[:n_pvpq, n_pvpq:] = ds_dvm[np.ix_(pvpq, pq)].real
    jac[n_pvpq:, :n_pvpq] = ds_dva[np.ix_(pq, pvpq)].imag
    jac[n_pvpq:, n_pvpq:] = ds_dvm[np.ix_(pq, pq)].imag
    return jac


def _jacobian(
    ybus: sp.csr_matrix, v: NDArray[np.complex128], pvpq: NDArray[np.int64], pq: NDArray[np.int64]
) -> sp.csr_matrix:
    i_bus = ybus @ v
    diag_v = sp.diags(v)
    diag_vnorm = sp.diags(v / np.abs(v))
    ds_dva = 1j * diag_v @ np.conj(sp.diags(i_bus) - ybus @ diag_v)
    ds_dvm = diag_v @ np.conj(ybus @ diag_vnorm) + np.conj(sp.diags(i_bus)) @ diag_vnorm
    ds_dva, ds_dvm = ds_dva.tocsr(), ds_dvm.tocsr()
    j11 = ds_dva[pvpq][:, pvpq].real
    j12 = ds_dvm[pvpq][:, pq].real
    j21 = ds_dva[pq][:, pvpq].imag
    j22 = ds_dvm[pq][:, pq].imag
    return sp.bmat([[j11, j12], [j21, j22]], format="csc")


#: A unit counts as outside its Q range beyond this (MVAr; MATPOWER's ``opf.violation``).
Q_LIMIT_TOL_MVAR = 5e-6


def solve_power_flow(
    case: Case,
    tol: float = 1e-10,
    max_iter: int = 30,
    *,
    raise_on_failure: bool = True,
    enforce_q_limits: bool | None = None,
) -> PowerFlowResult:
    """Solve the AC power flow of ``case`` by Newton-Raphson.

    Parameters
    ----------
    case
        The network; the start point is the case's Vm / Va with generator set-points Vg.
    tol
        Convergence tolerance on the infinity norm of the mismatch, pu.
    max_iter
        Newton iterations allowed (per solve of the Q-limit loop).
    raise_on_failure
        Raise `PowerFlowError` when not converged (default); else return with
        ``converged=False``.
    enforce_q_limits
        Hold units at their Q limits as MATPOWER's ``ENFORCE_Q_LIMS = 1`` (module doc);
        ``None`` (default): as `Case.enforce_q_limits` says. ``iterations`` then counts the
        Newton steps of every solve.

    Raises
    ------
    PowerFlowError
        No slack, islanded network, or no convergence (naming the worst bus and mismatch).
    """
    enforce = case.enforce_q_limits if enforce_q_limits is None else bool(enforce_q_limits)
    if not enforce:
        return _solve(case, tol, max_iter, raise_on_failure)
    return _solve_with_q_limits(case, tol, max_iter, raise_on_failure)


def _solve_with_q_limits(case: Case, tol: float, max_iter: int, raise_on_failure: bool) -> PowerFlowResult:
    """MATPOWER's Q-limit loop (``runpf`` with ``ENFORCE_Q_LIMS = 1``) around `_solve`."""
    gens = case.generators
    n_gen = len(gens)
    pos = case.bus_index(gens.bus_id)
    q_fixed_mvar = np.zeros(n_gen)
    limited = np.zeros(n_gen, dtype=bool)
    work = case
    iterations = 0
    for _ in range(n_gen + 1):
        result = _solve(work, tol, max_iter, raise_on_failure)
        iterations += result.iterations
        if not result.converged:
            break
        on = work.generators.in_service
        qg_mvar = result.qg_pu * case.base_mva
        above = on & (qg_mvar > gens.qmax_mvar + Q_LIMIT_TOL_MVAR)
        below = on & (qg_mvar < gens.qmin_mvar - Q_LIMIT_TOL_MVAR)
        slack = bus_types(work)[0]
        # The slack's units balance the system and are never held (MATPOWER would move the
        # slack to another bus; we keep the case's reference).
        above &= pos != slack
        below &= pos != slack
        hit = above | below
        if not hit.any():
            break
        q_fixed_mvar[above] = gens.qmax_mvar[above]
        q_fixed_mvar[below] = gens.qmin_mvar[below]
        limited |= hit
        work = _hold_at_q_limits(work, result, hit, q_fixed_mvar)
    pg = np.where(limited, gens.pg_mw / case.base_mva, result.pg_pu)
    qg = np.where(limited, q_fixed_mvar / case.base_mva, result.qg_pu)
    return dataclasses.replace(result, pg_pu=pg, qg_pu=qg, iterations=iterations)


def _hold_at_q_limits(
    work: Case, result: PowerFlowResult, hit: NDArray[np.bool_], q_fixed_mvar: NDArray[np.float64]
) -> Case:
    """``work`` with the units ``hit`` taken out and put back as a negative load at their
    limit, their buses made PQ, and every other unit's Q set to its last solved share (what
    it injects at a bus that turns PQ), as MATPOWER's ``runpf`` does."""
    gens, buses = work.generators, work.buses
    pos = work.bus_index(gens.bus_id)
    p_out = np.where(hit, gens.pg_mw, 0.0)
    q_out = np.where(hit, q_fixed_mvar, 0.0)
    pd = buses.pd_mw - np.bincount(pos, weights=p_out, minlength=work.n_bus)
    qd = buses.qd_mvar - np.bincount(pos, weights=q_out, minlength=work.n_bus)
    bus_type = buses.bus_type.copy()
    bus_type[pos[hit]] = PQ
    qg_mvar = np.where(gens.in_service, result.qg_pu * work.base_mva, gens.qg_mvar)
    return work.replace(
        buses=dataclasses.replace(buses, pd_mw=pd, qd_mvar=qd, bus_type=bus_type),
        generators=dataclasses.replace(gens, in_service=gens.in_service & ~hit, qg_mvar=qg_mvar),
    )


def _solve(case: Case, tol: float, max_iter: int, raise_on_failure: bool) -> PowerFlowResult:
    """One Newton-Raphson solve with the case's bus types (see `solve_power_flow`)."""
    check_connected(case)
    slack, pv, pq = bus_types(case)
    pvpq = np.concatenate([pv, pq])
    gens = case.generators
    on = gens.in_service
    gen_pos = case.bus_index(gens.bus_id)
    ybus = build_ybus(case, dense=case.n_bus <= DENSE_MAX_BUSES)

    s_load = (case.buses.pd_mw + 1j * case.buses.qd_mvar) / case.base_mva
    s_gen_bus = np.zeros(case.n_bus, dtype=complex)
    np.add.at(s_gen_bus, gen_pos[on], (gens.pg_mw[on] + 1j * gens.qg_mvar[on]) / case.base_mva)
    s_bus = s_gen_bus - s_load

    vm = case.buses.vm_pu.copy()
    va = np.deg2rad(case.buses.va_deg)
    vm[gen_pos[on]] = gens.vg_pu[on]  # generator set-points (last generator at a bus wins)
    v = vm * np.exp(1j * va)

    def mismatch(v: NDArray[np.complex128]) -> NDArray[np.float64]:
        mis = v * np.conj(ybus @ v) - s_bus
        return np.concatenate([mis[pvpq].real, mis[pq].imag])

    f = mismatch(v)
    norm = float(np.max(np.abs(f))) if f.size else 0.0
    iterations = 0
    n_pvpq = len(pvpq)
    while norm > tol and iterations < max_iter:
        iterations += 1
        if isinstance(ybus, np.ndarray):
            try:
                dx = np.linalg.solve(_jacobian_dense(ybus, v, pvpq, pq), -f)
            except np.linalg.LinAlgError:
                break
        else:
            dx = spla.spsolve(_jacobian(ybus, v, pvpq, pq), -f)
        if not np.all(np.isfinite(dx)):
            break
        va[pvpq] += dx[:n_pvpq]
        vm[pq] += dx[n_pvpq:]
        v = vm * np.exp(1j * va)
        f = mismatch(v)
        norm = float(np.max(np.abs(f)))
        if not np.isfinite(norm):
            break
    converged = bool(np.isfinite(norm) and norm <= tol)
    if not converged and raise_on_failure:
        worst = int(np.nanargmax(np.abs(f))) if np.any(np.isfinite(f)) else 0
        kind = "P" if worst < n_pvpq else "Q"
        bus = pvpq[worst] if worst < n_pvpq else pq[worst - n_pvpq]
        raise PowerFlowError(
            f"case {case.name!r}: power flow did not converge in {iterations} iterations "
            f"(tol {tol:g}); worst mismatch {abs(f[worst]):.3g} pu ({kind}) at bus "
            f"{int(case.buses.bus_id[bus])}"
        )
    pg, qg = _generator_outputs(case, ybus, v, s_load, slack, pv)
    return PowerFlowResult(
        vm_pu=np.abs(v),
        va_rad=np.angle(v),
        pg_pu=pg,
        qg_pu=qg,
        converged=converged,
        iterations=iterations,
        max_mismatch_pu=norm,
    )


def _generator_outputs(
    case: Case,
    ybus: sp.csr_matrix,
    v: NDArray[np.complex128],
    s_load: NDArray[np.complex128],
    slack: int,
    pv: NDArray[np.int64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Generator P and Q after the solve.

    P is fixed except at the slack bus, whose first generator takes the balance. The
    reactive output of a bus is shared among its generators as MATPOWER's ``pfsoln`` does:
    each unit sits at the same fraction of its own Q range,
    ``Q_i = Qmin_i + (Q_bus - Qmin_bus) / (Qmax_bus - Qmin_bus) (Qmax_i - Qmin_i)``
    (bus sums over its units), and units share equally where the bus range is zero.
    """
    gens = case.generators
    on = gens.in_service
    pos = case.bus_index(gens.bus_id)
    s_inj = v * np.conj(ybus @ v) + s_load  # what the generators at each bus produce
    pg = np.where(on, gens.pg_mw / case.base_mva, 0.0)
    qg = np.zeros(len(gens))

    at_slack = np.flatnonzero(on & (pos == slack))
    others = pg[at_slack[1:]].sum()
    pg[at_slack[0]] = s_inj[slack].real - others

    controlled = np.isin(pos, np.concatenate([[slack], pv])) & on
    q_bus = s_inj.imag[pos]
    # Infinite limits (allowed in MATPOWER files) become a large finite range for the sharing.
    qmin = np.where(controlled, np.clip(gens.qmin_mvar, -UNBOUNDED_Q_MVAR, UNBOUNDED_Q_MVAR) / case.base_mva, 0.0)
    qmax = np.where(controlled, np.clip(gens.qmax_mvar, -UNBOUNDED_Q_MVAR, UNBOUNDED_Q_MVAR) / case.base_mva, 0.0)
    n_units = np.bincount(pos, weights=controlled.astype(float), minlength=case.n_bus)[pos]
    qmin_bus = np.bincount(pos, weights=qmin, minlength=case.n_bus)[pos]
    range_bus = np.bincount(pos, weights=qmax - qmin, minlength=case.n_bus)[pos]
    fraction = np.divide(q_bus - qmin_bus, range_bus, out=np.zeros_like(q_bus), where=range_bus != 0)
    shared = np.where(range_bus != 0, qmin + fraction * (qmax - qmin), q_bus / np.maximum(n_units, 1))
    qg[controlled] = np.where(n_units == 1, q_bus, shared)[controlled]
    # Units at PQ buses keep their specified Q.
    fixed = on & ~controlled
    qg[fixed] = gens.qg_mvar[fixed] / case.base_mva
    return pg, qg
