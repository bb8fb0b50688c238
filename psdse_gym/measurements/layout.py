"""Channel layout: which physical quantity each entry of the measurement vector z is.

z is the concatenation of blocks in `CHANNEL_KINDS` order (the paper's order is
P_G, Q_G, V, theta)::

    p_gen  (n_pg)   terminal active power of each generator whose bus has a PMU, pu
    q_gen  (n_pg)   terminal reactive power of those generators, pu
    vm     (n_pmu)  voltage magnitude at each PMU bus, pu
    va     (n_pmu)  voltage angle at each PMU bus, rad (synchronous frame)
    i_mag  (n_ib)   magnitude of the current leaving a PMU bus on each of its branches, pu
    i_ang  (n_ib)   its angle, rad
    freq   (n_pmu)  frequency deviation from nominal at each PMU bus, Hz (`FrequencyChannels`)
    rocof  (n_pmu)  its rate of change, Hz/s

Only the kinds listed in `PMUConfig.channels` are present, and ``freq`` / ``rocof`` where a
`FrequencyChannels` is given (the detailed envs), always last.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.errors import CaseError, MeasurementError
from psdse_gym.measurements.config import ANGLE_KINDS, CHANNEL_KINDS, FREQUENCY_KINDS, FrequencyChannels, PMUConfig


@dataclass(frozen=True, eq=False)
class ChannelLayout:
    """Measurement-vector layout for one case and `PMUConfig`.

    Attributes
    ----------
    pmu_bus
        Bus positions with a PMU, ``(n_pmu,)``.
    gen_rows
        Machine indices (among in-service machines) whose terminal bus has a PMU, ``(n_pg,)``.
    branch_rows, branch_at_from
        Case branch rows of the current channels and whether the PMU is at the branch's
        from end, ``(n_ib,)``.
    blocks
        ``(kind, slice)`` of each present channel kind, in order.
    names
        Human-readable name of each channel, e.g. ``"Va@14"``.
    sigma
        Noise standard deviation of each channel, ``(m,)``.
    is_angle
        Whether each channel is an angle (residuals wrapped), ``(m,)``.
    """

    pmu_bus: NDArray[np.int64]
    gen_rows: NDArray[np.int64]
    branch_rows: NDArray[np.int64]
    branch_at_from: NDArray[np.bool_]
    blocks: tuple[tuple[str, slice], ...]
    names: tuple[str, ...]
    sigma: NDArray[np.float64]
    is_angle: NDArray[np.bool_]

    @property
    def n_channels(self) -> int:
        return len(self.names)

    def block(self, kind: str) -> slice:
        """Slice of channel kind ``kind`` in z; `MeasurementError` if it is not reported."""
        for k, s in self.blocks:
            if k == kind:
                return s
        raise MeasurementError(f"channel kind {kind!r} is not in this layout ({[k for k, _ in self.blocks]})")


def pmu_buses(case: Case, config: PMUConfig) -> NDArray[np.int64]:
    """Bus positions that carry a PMU under ``config.placement``."""
    if config.placement == "all":
        return np.arange(case.n_bus)
    if config.placement == "generators":
        return np.unique(case.machine_bus_index())
    try:
        return case.bus_index(np.array(config.placement))
    except CaseError as exc:
        raise MeasurementError(f"PMU placement: {exc}") from None


def build_layout(case: Case, config: PMUConfig, frequency: FrequencyChannels | None = None) -> ChannelLayout:
    """The channel layout of ``config`` on ``case``, with ``frequency``'s channels last if given."""
    pmu_bus = pmu_buses(case, config)
    has_pmu = np.zeros(case.n_bus, dtype=bool)
    has_pmu[pmu_bus] = True
    machine_bus = case.machine_bus_index()
    gen_rows = np.flatnonzero(has_pmu[machine_bus])
    br = case.branches
    f = case.bus_index(br.from_bus)
    t = case.bus_index(br.to_bus)
    rows_from = np.flatnonzero(br.in_service & has_pmu[f])
    rows_to = np.flatnonzero(br.in_service & has_pmu[t])
    branch_rows = np.concatenate([rows_from, rows_to])
    branch_at_from = np.concatenate([np.ones(len(rows_from), bool), np.zeros(len(rows_to), bool)])

    bus_ids = case.buses.bus_id
    gen_bus_ids = bus_ids[machine_bus[gen_rows]]
    branch_labels = [
        f"{int(br.from_bus[r])}-{int(br.to_bus[r])}" + ("" if at_from else "@to")
        for r, at_from in zip(branch_rows, branch_at_from)
    ]
    labels = {
        "p_gen": [f"P_gen@{b}" for b in gen_bus_ids],
        "q_gen": [f"Q_gen@{b}" for b in gen_bus_ids],
        "vm": [f"Vm@{bus_ids[p]}" for p in pmu_bus],
        "va": [f"Va@{bus_ids[p]}" for p in pmu_bus],
        "i_mag": [f"Imag@{lab}" for lab in branch_labels],
        "i_ang": [f"Iang@{lab}" for lab in branch_labels],
        "freq": [f"dF@{bus_ids[p]}" for p in pmu_bus],
        "rocof": [f"ROCOF@{bus_ids[p]}" for p in pmu_bus],
    }
    kinds = [kind for kind in CHANNEL_KINDS if kind in config.channels]
    kinds += list(frequency.kinds) if frequency is not None else []
    blocks, names, sigma, is_angle = [], [], [], []
    start = 0
    for kind in kinds:
        count = len(labels[kind])
        if count == 0:
            raise MeasurementError(f"channel kind {kind!r} has no channel under placement {config.placement!r}")
        blocks.append((kind, slice(start, start + count)))
        names += labels[kind]
        sigma += [frequency.sigma(kind) if kind in FREQUENCY_KINDS else config.noise_std.of(kind)] * count
        is_angle += [kind in ANGLE_KINDS] * count
        start += count
    return ChannelLayout(
        pmu_bus=pmu_bus,
        gen_rows=gen_rows,
        branch_rows=branch_rows,
        branch_at_from=branch_at_from,
        blocks=tuple(blocks),
        names=tuple(names),
        sigma=np.array(sigma),
        is_angle=np.array(is_angle),
    )
