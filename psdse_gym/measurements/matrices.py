"""Per-stage measurement matrices of one episode, and which channels exist in each stage.

A channel is structurally unavailable in a stage when its quantity does not exist there:
the voltage angle of a bus held at zero by a bolted fault, or the current of an open
branch. The env clears those bits of the observation mask; estimators skip them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.dynamics.stages import StageSchedule
from psdse_gym.grid.ybus import branch_admittances
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.phasors import MeasurementMatrices


def measurement_matrices(
    case: Case, schedule: StageSchedule, layout: ChannelLayout
) -> tuple[MeasurementMatrices, NDArray[np.bool_]]:
    """Matrices ``(S, rows, n)`` for every stage of ``schedule``, and availability ``(S, m)``."""
    gen_bus = case.machine_bus_index()[layout.gen_rows]
    adm = branch_admittances(case, np.ones(len(case.branches), dtype=bool))
    rows = layout.branch_rows
    at_from = layout.branch_at_from
    # Current leaving the PMU end: I = y_self V_self + y_other V_other.
    y_self = np.where(at_from, adm.y_ff[rows], adm.y_tt[rows])
    y_other = np.where(at_from, adm.y_ft[rows], adm.y_tf[rows])
    self_bus = np.where(at_from, adm.from_index[rows], adm.to_index[rows])
    other_bus = np.where(at_from, adm.to_index[rows], adm.from_index[rows])

    v_pmu, v_term, y_term, i_branch, available = [], [], [], [], []
    for config, stage in zip(schedule.configs, schedule.stages):
        k = stage.v_recon
        closed = config.branch_in_service[rows]
        v_pmu.append(k[layout.pmu_bus])
        v_term.append(k[gen_bus])
        y_term.append(stage.y_red[layout.gen_rows])
        i_branch.append(closed[:, None] * (y_self[:, None] * k[self_bus] + y_other[:, None] * k[other_bus]))
        ok = np.ones(layout.n_channels, dtype=bool)
        bolted = config.bolted
        for kind, block in layout.blocks:
            if kind in ("va", "freq", "rocof"):  # no angle at a bolted fault, so no frequency
                ok[block] = ~bolted[layout.pmu_bus]
            elif kind in ("i_mag", "i_ang"):
                ok[block] = closed
        available.append(ok)
    mats = MeasurementMatrices(
        v_pmu=np.stack(v_pmu), v_term=np.stack(v_term), y_term=np.stack(y_term), i_branch=np.stack(i_branch)
    )
    return mats, np.stack(available)
