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
from psdse_gym.measurements.phasors import MeasurementMatrices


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
