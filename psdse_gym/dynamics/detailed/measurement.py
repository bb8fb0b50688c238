"""What a PMU measures of a detailed system: the measurement matrices of its network, per stage.

With constant-impedance loads and no saliency (`PortNetwork.linear`) every phasor of the
network is linear in the machines' sources ``E`` (`DetailedSystem.source_phasors`, a Norton
source behind each machine's shunt ``alpha = 1 / (R_a + j x'')``, system base)::

    V_bus = K E,    K = Y_aug^-1 [:, machine buses] diag(alpha)     (Y_aug: the network, its
                                                                    loads, faults and the shunts)
    I_machine = alpha (E - V_terminal)

which is the classical reduction (`psdse_gym.grid.reduction.reduce_network`) with ``alpha`` in
place of ``1 / (R_a + j x'_d)``. So the channel matrices are the classical ones
(`psdse_gym.measurements.matrices.measurement_matrices`) of that reduction, and the
measurement function is `psdse_gym.measurements.phasors.measure_sources` of E: one code for
the classical and the detailed PMU channels, and the terminal voltage it gives is the one the
port network solves inside f (the tests hold them equal).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.dynamics.detailed.system import DetailedSystem
from psdse_gym.dynamics.events import Scenario
from psdse_gym.dynamics.stages import StageSchedule, stage_configs
from psdse_gym.errors import SimulationError
from psdse_gym.grid.powerflow import PowerFlowResult
from psdse_gym.grid.reduction import reduce_network
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.matrices import measurement_matrices
from psdse_gym.measurements.phasors import ZERO_PHASOR_PU, MeasurementMatrices


def source_admittances(system: DetailedSystem) -> NDArray[np.complex128]:
    """Each machine's shunt ``alpha`` (system base) in generator order, ``(n,)``."""
    alpha = np.empty(system.n_machines, dtype=complex)
    alpha[system.machine_order] = system.network.alpha
    return alpha


def detailed_schedule(
    case: Case, system: DetailedSystem, scenario: Scenario, power_flow: PowerFlowResult
) -> StageSchedule:
    """The stages of ``scenario`` reduced to the machines' sources (see the module docstring)."""
    if not system.network.linear:
        raise SimulationError(
            "PMU channels of a detailed system need its linear network (constant-impedance loads, x''_d = x''_q); "
            "this one has saliency or ZIP loads"
        )
    times, configs, phases = stage_configs(case, scenario, power_flow)
    alpha = source_admittances(system)
    stages = tuple(reduce_network(case, config, alpha) for config in configs)
    return StageSchedule(t_switch_s=np.asarray(times, dtype=float), configs=tuple(configs), stages=stages,
                         phases=tuple(phases))


def detailed_measurement_matrices(
    case: Case, system: DetailedSystem, scenario: Scenario, power_flow: PowerFlowResult, layout: ChannelLayout
) -> tuple[MeasurementMatrices, NDArray[np.bool_]]:
    """Matrices ``(S, rows, n)`` of every stage of ``scenario`` (acting on E in generator order)
    and the channels available in each ``(S, m)``."""
    return measurement_matrices(case, detailed_schedule(case, system, scenario, power_flow), layout)


def measure_frequency(
    system: DetailedSystem,
    x: NDArray,
    factors: tuple[NDArray, NDArray],
    v_pmu: NDArray[np.complex128],
    rocof: bool,
    p_mech_offset_pu: NDArray | None = None,
) -> NDArray:
    """Frequency deviation (Hz) and, with ``rocof``, ROCOF (Hz/s) at each PMU bus, ``(B, r)`` or ``(B, 2r)``.

    ``x (B, N)`` with each row's stage ``factors`` and its matrix ``v_pmu (B, r, n)`` (the PMU
    buses' voltages from the sources, `measurement_matrices`); ``p_mech_offset_pu`` as in
    `DetailedSystem.derivative`. With ``V = v_pmu E`` and its derivatives along the motion
    (`DetailedSystem.state_rates`, `DetailedSystem.source_motion`), the bus angle theta has

        d theta/dt   = Im(conj(V) dV/dt) / |V|^2
        d2 theta/dt2 = Im(conj(V) d2V/dt2) / |V|^2 - 2 Im(conj(V) dV/dt) Re(conj(V) dV/dt) / |V|^4

    and the channels are these over 2 pi. Real arithmetic throughout, so ``x`` may carry a
    complex step (the measurement Jacobian). A bus with no voltage (a bolted fault) reads 0
    there; its channels are unavailable in that stage.
    """
    x_dot, x_ddot = system.state_rates(x, factors, p_mech_offset_pu, second=rocof)
    motion = system.source_motion(x, x_dot, x_ddot)
    a_re, a_im = v_pmu.real, v_pmu.imag

    def bus_values(e_re: NDArray, e_im: NDArray) -> tuple[NDArray, NDArray]:  # V = A E
        dot = lambda a, e: np.einsum("brn,bn->br", a, e)  # noqa: E731
        return dot(a_re, e_re) - dot(a_im, e_im), dot(a_re, e_im) + dot(a_im, e_re)

    v_re, v_im = bus_values(*motion[0:2])
    dv_re, dv_im = bus_values(*motion[2:4])
    mag2 = v_re**2 + v_im**2
    live = np.real(mag2) > ZERO_PHASOR_PU**2
    mag2 = np.where(live, mag2, 1.0)
    cross = v_re * dv_im - v_im * dv_re
    parts = [np.where(live, cross / mag2, 0.0) / (2.0 * np.pi)]
    if rocof:
        ddv_re, ddv_im = bus_values(*motion[4:6])
        along = v_re * dv_re + v_im * dv_im
        theta_ddot = (v_re * ddv_im - v_im * ddv_re) / mag2 - 2.0 * cross * along / mag2**2
        parts.append(np.where(live, theta_ddot, 0.0) / (2.0 * np.pi))
    return np.concatenate(parts, axis=-1)
