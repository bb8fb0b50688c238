"""The measurement function h and its Jacobian: PMU quantities from the machines' source phasors.

Every measured phasor is linear in the internal EMFs, ``u = A E'`` with
``E'_j = |E'_j| exp(j delta_j)``, for a stage-dependent matrix A:

* bus voltages at PMU buses: rows of the reconstruction matrix, ``V = K E'``;
* machine (stator) currents: rows of the reduced admittance, ``I = Y_red E'``;
* branch currents leaving a PMU bus: ``(Y_end K) E'``.

Terminal powers are ``S = V_t conj(I)`` at the generator's terminal bus: these are the
quantities a PMU at the terminal sees (``S_term = S_internal - (R_a + j x'_d) |I|^2``).
With ``D_kj = d u_k / d delta_j = j A_kj E'_j``::

    d|u_k|/d delta_j   = Re(conj(u_k) D_kj) / |u_k|
    d angle(u_k)/d delta_j = Im(D_kj / u_k)
    dS_i/d delta_j     = DV_ij conj(I_i) + V_i conj(DI_ij)

Measurements do not depend on the speeds, so d z / d omega = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.swing import apply_to_states, internal_emf

#: Phasors smaller than this (pu) have no defined angle (bolted-fault bus); derivatives 0.
ZERO_PHASOR_PU = 1e-9


@dataclass(frozen=True, eq=False)
class MeasurementMatrices:
    """Stage-dependent matrices of h; leading axes are batch/stage axes, last is ``n``.

    Attributes
    ----------
    v_pmu
        ``(..., n_pmu, n)``: voltage at each PMU bus.
    v_term
        ``(..., n_pg, n)``: terminal voltage of each measured generator.
    y_term
        ``(..., n_pg, n)``: stator current of each measured generator.
    i_branch
        ``(..., n_ib, n)``: current leaving a PMU bus on each measured branch.
    """

    v_pmu: NDArray[np.complex128]
    v_term: NDArray[np.complex128]
    y_term: NDArray[np.complex128]
    i_branch: NDArray[np.complex128]

    @classmethod
    def zeros(cls, layout, leading: tuple[int, ...], n: int) -> MeasurementMatrices:
        """Zeros for the channels of ``layout`` (a `ChannelLayout`) on ``n`` sources, leading axes ``leading``."""
        rows = {"v_pmu": len(layout.pmu_bus), "v_term": len(layout.gen_rows), "y_term": len(layout.gen_rows),
                "i_branch": len(layout.branch_rows)}
        return cls(**{name: np.zeros((*leading, r, n), dtype=complex) for name, r in rows.items()})

    def take(self, index: tuple) -> MeasurementMatrices:
        """Index every array with the same leading index (e.g. ``(batch, stage)``)."""
        return MeasurementMatrices(self.v_pmu[index], self.v_term[index], self.y_term[index], self.i_branch[index])


def measure(
    delta_rad: NDArray, e_mag_pu: NDArray, mats: MeasurementMatrices, kinds: tuple[str, ...]
) -> NDArray[np.float64]:
    """Noise-free measurement vector of the classical machines, ``(..., m)``, blocks in the order of ``kinds``.

    Parameters
    ----------
    delta_rad
        Rotor angles ``(..., n)``.
    e_mag_pu
        |E'| ``(..., n)`` (broadcasting).
    mats
        Matrices of the stage in force, broadcasting against ``delta_rad[..., None, :]``.
    kinds
        Channel kinds present (a sub-sequence of `CHANNEL_KINDS`).
    """
    return measure_sources(internal_emf(delta_rad, e_mag_pu), mats, kinds)


def measure_sources(
    e: NDArray[np.complex128], mats: MeasurementMatrices, kinds: tuple[str, ...]
) -> NDArray[np.float64]:
    """Noise-free measurement vector ``(..., m)`` of the machines' source phasors ``e (..., n)``.

    ``e`` is whatever the matrices map to the network's phasors: E' of the classical machines,
    a detailed machine's Norton source (`psdse_gym.dynamics.detailed.measurement`).
    """
    parts = []
    if "p_gen" in kinds or "q_gen" in kinds:
        s_term = apply_to_states(mats.v_term, e) * np.conj(apply_to_states(mats.y_term, e))
        if "p_gen" in kinds:
            parts.append(s_term.real)
        if "q_gen" in kinds:
            parts.append(s_term.imag)
    for mag, ang, a in (("vm", "va", mats.v_pmu), ("i_mag", "i_ang", mats.i_branch)):
        if mag in kinds or ang in kinds:
            u = apply_to_states(a, e)
            if mag in kinds:
                parts.append(np.abs(u))
            if ang in kinds:
                parts.append(np.angle(u))
    return np.concatenate(parts, axis=-1)


def measure_jacobian(
    delta_rad: NDArray, e_mag_pu: NDArray, mats: MeasurementMatrices, kinds: tuple[str, ...]
) -> NDArray[np.float64]:
    """dh/d delta of the classical machines, ``(..., m, n)`` (the speed columns of dh/dx are zero)."""
    e = internal_emf(delta_rad, e_mag_pu)
    je = 1j * e[..., None, :]  # d E'_j / d delta_j, as a row: every matrix times it is A D (D diagonal)
    return _phasor_jacobian(e, lambda a: a * je, mats, kinds)


def measure_sources_jacobian(
    e: NDArray[np.complex128], de: NDArray[np.complex128], mats: MeasurementMatrices, kinds: tuple[str, ...]
) -> NDArray[np.float64]:
    """dh/dx ``(..., m, N)`` of `measure_sources` given the sources' derivatives ``de = dE/dx (..., n, N)``."""
    return _phasor_jacobian(e, lambda a: a @ de, mats, kinds)


def _phasor_jacobian(e: NDArray, times_de, mats: MeasurementMatrices, kinds: tuple[str, ...]) -> NDArray[np.float64]:
    """The chain rule of the module docstring: ``times_de(A)`` is ``A dE/dx`` for a matrix A of ``mats``."""
    parts = []
    if "p_gen" in kinds or "q_gen" in kinds:
        v_t, i_g = apply_to_states(mats.v_term, e), apply_to_states(mats.y_term, e)
        ds = times_de(mats.v_term) * np.conj(i_g)[..., None] + v_t[..., None] * np.conj(times_de(mats.y_term))
        if "p_gen" in kinds:
            parts.append(ds.real)
        if "q_gen" in kinds:
            parts.append(ds.imag)
    for mag, ang, a in (("vm", "va", mats.v_pmu), ("i_mag", "i_ang", mats.i_branch)):
        if mag in kinds or ang in kinds:
            u = apply_to_states(a, e)[..., None]
            du = times_de(a)
            size = np.abs(u)
            live = size > ZERO_PHASOR_PU
            safe_u = np.where(live, u, 1.0)
            if mag in kinds:
                parts.append(np.where(live, (np.conj(u) * du).real / np.where(live, size, 1.0), 0.0))
            if ang in kinds:
                parts.append(np.where(live, (du / safe_u).imag, 0.0))
    return np.concatenate(parts, axis=-2)
