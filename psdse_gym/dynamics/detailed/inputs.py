"""Unknown inputs of an estimator model: a unit's field voltage and mechanical power as states.

An estimator with no model of a unit's exciter or governor can still estimate what they put
out: E_fd and P_m as states that do not drift, moved only by the process noise (a random walk
per report, `psdse_gym.detailed_model.UNKNOWN_INPUT_WALK_STD_PU`). This is the augmented-state
form of DSE with unknown inputs; Ghahremani & Kamwa ("Dynamic state estimation in power system
by applying the extended Kalman filter with unknown inputs to phasor measurements", IEEE Trans.
Power Systems 26(4), 2011) estimate the same inputs by least squares between the prediction and
the update instead.

``EFDIN`` (kind exciter) and ``PMIN`` (kind governor) are this package's names, not PSS/E
models: `psdse_gym.detailed_model.estimator_records` writes their records (no values) for the
units whose plant has an exciter / a governor. Both in one module: each is three lines of
model.

States: ``EFDIN.efd_pu`` (E_fd, pu machine base), ``PMIN.pm_pu`` (P_m, pu machine base).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.detailed.component import Component, record_fields, unit_label


@dataclass(frozen=True, eq=False)
class InputParams:
    """No parameters: the units' labels only."""

    labels: tuple[str, ...]


class _Input(Component):
    """A state that is an input of the machine: no drift, output = the state."""

    signal: ClassVar[str]
    Params: ClassVar[type] = InputParams

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> InputParams:
        record_fields(cls.name, records, ())  # a record of this model has no values
        return InputParams(labels=tuple(unit_label(r) for r in records))

    @classmethod
    def initialize(cls, p: InputParams, known: Mapping[str, NDArray]):
        return np.asarray(known[cls.signal], dtype=float)[:, None], {}

    @classmethod
    def derivative(cls, p: InputParams, x: NDArray, signals, refs) -> NDArray:
        return np.zeros_like(x)

    @classmethod
    def output(cls, p: InputParams, x: NDArray, signals, refs) -> dict[str, NDArray]:
        return {cls.signal: x[..., 0]}


class EFDIN(_Input):
    """The field voltage E_fd as a state (see the module docstring)."""

    name: ClassVar[str] = "EFDIN"
    kind: ClassVar[str] = "exciter"
    signal: ClassVar[str] = "efd_pu"
    state_names: ClassVar[tuple[str, ...]] = ("efd_pu",)


class PMIN(_Input):
    """The mechanical power P_m as a state (see the module docstring)."""

    name: ClassVar[str] = "PMIN"
    kind: ClassVar[str] = "governor"
    signal: ClassVar[str] = "pm_pu"
    state_names: ClassVar[tuple[str, ...]] = ("pm_pu",)
