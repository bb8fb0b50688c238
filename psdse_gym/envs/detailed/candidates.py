"""Candidate networks of a detailed episode without stage telemetry.

As on the classical envs (`psdse_gym.envs.candidates`): when the topology is not telemetered
the estimator's model holds only the pre-disturbance network, and what it may know instead is
the set of networks the sampler can produce (every bolted bus fault and every trippable line of
its draw space). Here they are the estimator model's own network (its records, at the case's
operating point) in each configuration: stage factors and PMU matrices, slot 0 the
pre-disturbance network, then one slot per candidate in `candidate_labels`'s order. They are
the same for every episode (the case's loading is fixed on the detailed envs), so they are
built once per env.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from psdse_gym.cases import Case
from psdse_gym.dynamics.detailed.measurement import detailed_measurement_matrices
from psdse_gym.dynamics.detailed.system import build_detailed_system
from psdse_gym.dynamics.events import Event, Scenario
from psdse_gym.grid.powerflow import PowerFlowResult
from psdse_gym.measurements.layout import ChannelLayout
from psdse_gym.measurements.phasors import MeasurementMatrices


@dataclass(frozen=True, eq=False)
class DetailedCandidates:
    """The candidate networks as `DetailedSystemModel.set_episode` takes them, ``1 + C`` slots.

    Attributes
    ----------
    labels
        ``("pre-disturbance", <candidate label>, ...)``.
    factors
        ``(gu (1+C, 2n, 2R), gw (1+C, 2R, 2n))``: the estimator network's stage factors.
    mats, available
        `MeasurementMatrices` with leading ``(1+C,)``; ``(1+C, m)`` channels that exist.
    """

    labels: tuple[str, ...]
    factors: tuple[NDArray, NDArray]
    mats: MeasurementMatrices
    available: NDArray[np.bool_]

    @property
    def n_slots(self) -> int:
        return len(self.labels)


def detailed_candidates(
    case: Case,
    power_flow: PowerFlowResult,
    records: Sequence,
    events: Sequence[tuple[str, tuple[Event, ...]]],
    layout: ChannelLayout,
) -> DetailedCandidates:
    """The candidate networks ``events`` (``(label, events at t = 0)``) of the estimator model
    built from ``records`` on ``case`` at ``power_flow``, measured through ``layout``."""
    scenarios = [Scenario(tuple(evs)) for _, evs in events]
    system = build_detailed_system(case, scenarios, power_flow, records=records)
    gu, gw = system.network.gu, system.network.gw  # (C, 2, 2n, 2R): the pre-disturbance and the candidate
    factors = (np.concatenate([gu[:1, 0], gu[:, 1]]), np.concatenate([gw[:1, 0], gw[:, 1]]))
    mats, available = [], []
    for c, scenario in enumerate(scenarios):
        m, a = detailed_measurement_matrices(case, system.take(np.array([c])), scenario, power_flow, layout)
        first = 0 if c == 0 else 1  # slot 0 from the first candidate's pre-disturbance stage
        mats.append(m.take((slice(first, 2),)))
        available.append(a[first:2])
    names = [f.name for f in fields(MeasurementMatrices)]
    stacked = MeasurementMatrices(*(np.concatenate([getattr(m, name) for m in mats]) for name in names))
    labels = ("pre-disturbance",) + tuple(label for label, _ in events)
    return DetailedCandidates(labels, factors, stacked, np.concatenate(available))

