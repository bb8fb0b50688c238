"""Classical machine model: the swing equations over a Kron-reduced network.

Conventions (stated here once)
------------------------------
Per unit on the system MVA base; time in s; angles in rad; speeds as deviations
Delta omega = omega - omega_s in rad/s, with omega_s = 2 pi f. For machine i::

    d delta_i / dt       = Delta omega_i
    M_i d Delta omega_i/dt = P_m,i - P_e,i - D_i Delta omega_i,     M_i = 2 H_i / omega_s

with H_i in s on the system base, D_i in pu power per rad/s and the electrical power
``P_e = Re(E' conj(Y_red E'))``, ``E'_i = |E'_i| exp(j delta_i)``. (The paper's discrete
form drops dt from the angle update; we integrate the continuous equations.)

All functions are pure, over arrays with leading batch axes: ``delta (..., n)`` and a
reduced matrix ``y_red (..., n, n)`` that broadcasts against it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.state import delta_of, join_state, omega_of


def internal_emf(delta_rad: NDArray, e_mag_pu: NDArray) -> NDArray[np.complex128]:
    """E' = |E'| exp(j delta), shape ``(..., n)``."""
    return e_mag_pu * np.exp(1j * delta_rad)


def machine_currents(delta_rad: NDArray, e_mag_pu: NDArray, y_red: NDArray) -> NDArray[np.complex128]:
    """Machine currents I = Y_red E' (out of the internal node), shape ``(..., n)``."""
    e = internal_emf(delta_rad, e_mag_pu)
    return (y_red @ e[..., None])[..., 0]


def electrical_power(delta_rad: NDArray, e_mag_pu: NDArray, y_red: NDArray) -> NDArray[np.float64]:
    """Air-gap power P_e = Re(E' conj(I)), pu, shape ``(..., n)``."""
    e = internal_emf(delta_rad, e_mag_pu)
    i = (y_red @ e[..., None])[..., 0]
    return (e * np.conj(i)).real


def swing_rhs(
    x: NDArray, y_red: NDArray, e_mag_pu: NDArray, p_mech_pu: NDArray, m: NDArray, d_pu: NDArray
) -> NDArray[np.float64]:
    """Time derivative of the state, shape ``(..., 2n)`` (layout in `psdse_gym.dynamics.state`).

    Parameters
    ----------
    x
        State ``(..., 2n)``: angles (rad) and speed deviations (rad/s).
    y_red
        Reduced admittance ``(..., n, n)``, broadcasting against ``x[..., :n]``.
    e_mag_pu, p_mech_pu, m, d_pu
        |E'| (pu), P_m (pu), M = 2H/omega_s (pu s^2/rad), D (pu per rad/s), each ``(..., n)``.
    """
    omega = omega_of(x)
    p_e = electrical_power(delta_of(x), e_mag_pu, y_red)
    return join_state(omega, (p_mech_pu - p_e - d_pu * omega) / m)


def electrical_power_jacobian(delta_rad: NDArray, e_mag_pu: NDArray, y_red: NDArray) -> NDArray[np.float64]:
    """dP_e/d delta, shape ``(..., n, n)``.

    With A_ij = E'_i conj(Y_ij E'_j) and S_i = sum_j A_ij:  dP_e,i/d delta_j = Im(A_ij) - [i=j] Im(S_i).
    """
    e = internal_emf(delta_rad, e_mag_pu)
    a = e[..., :, None] * np.conj(y_red * e[..., None, :])
    jac = a.imag
    idx = np.arange(e.shape[-1])
    jac[..., idx, idx] -= a.imag.sum(axis=-1)
    return jac


def swing_jacobian(x: NDArray, y_red: NDArray, e_mag_pu: NDArray, m: NDArray, d_pu: NDArray) -> NDArray[np.float64]:
    """d(swing_rhs)/dx, shape ``(..., 2n, 2n)``."""
    delta = delta_of(x)
    n = delta.shape[-1]
    dpe = electrical_power_jacobian(delta, e_mag_pu, y_red)
    batch = np.broadcast_shapes(dpe.shape[:-2], m.shape[:-1])
    jac = np.zeros((*batch, 2 * n, 2 * n))
    idx = np.arange(n)
    jac[..., idx, n + idx] = 1.0
    jac[..., n:, :n] = -dpe / m[..., :, None]
    jac[..., n + idx, n + idx] = -d_pu / m
    return jac
