"""TGOV1: PSS/E's steam turbine-governor, a droop, a limited valve lag and a reheat lead-lag.

Block diagram (speed deviation ``dw = omega - 1``, pu)::

    u = P_ref - dw / R
    u -> 1/(1+sT_1) [non-windup V_MIN..V_MAX] -> valve
    valve -> (1+sT_2)/(1+sT_3) -> - D_t dw -> P_m

PSS/E writes the reference in speed units (``(P_REF - dw) / R``, P_REF = R P_m0); here it is the
load reference in power units, ``P_ref = P_REF / R``, the same model. ANDES's TGOV1 is the
same (it also holds the valve state non-windup).

States
======  ============  =====  =====================================================
k       name          unit   meaning
======  ============  =====  =====================================================
0       valve_pu      pu     valve position, the T_1 lag's state (non-windup)
1       x_ll_pu       pu     reheat lead-lag state
======  ============  =====  =====================================================

Parameters (``.dyr`` record, PSS/E order: R, T1, VMAX, VMIN, T2, T3, Dt; pu on the machine base)
=============  ======  ====================================================
field          unit    meaning
=============  ======  ====================================================
r_pu           pu      permanent droop R (> 0), pu speed per pu power
t_1_s          s       valve time constant T_1 (> 0)
v_max_pu       pu      V_MAX, maximum valve position (> V_MIN)
v_min_pu       pu      V_MIN, minimum valve position
t_2_s          s       reheat lead time constant T_2 (>= 0)
t_3_s          s       reheat lag time constant T_3 (> 0)
d_t_pu         pu      turbine damping D_t, pu power per pu speed
=============  ======  ====================================================

Initialization from P_m0 (the machine's) at omega = 1: ``V_MIN <= P_m0 <= V_MAX`` (else
SimulationError), ``P_ref = P_m0``, ``valve = x_ll = P_m0``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from psdse_gym.dynamics.detailed import blocks
from psdse_gym.dynamics.detailed.component import (
    Component,
    record_fields,
    require,
    unit_label,
)

FIELDS = ("R", "T1", "VMAX", "VMIN", "T2", "T3", "Dt")


@dataclass(frozen=True, eq=False)
class TGOV1Params:
    """TGOV1 parameters, each ``(U,)`` (table in the module docstring); ``labels`` name the units."""

    labels: tuple[str, ...]
    r_pu: NDArray[np.float64]
    t_1_s: NDArray[np.float64]
    v_max_pu: NDArray[np.float64]
    v_min_pu: NDArray[np.float64]
    t_2_s: NDArray[np.float64]
    t_3_s: NDArray[np.float64]
    d_t_pu: NDArray[np.float64]


class TGOV1(Component):
    """Steam turbine-governor (see the module docstring)."""

    name: ClassVar[str] = "TGOV1"
    kind: ClassVar[str] = "governor"
    state_names: ClassVar[tuple[str, ...]] = ("valve_pu", "x_ll_pu")
    Params: ClassVar[type] = TGOV1Params

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> TGOV1Params:
        """Parameters from the records (machine base already: no conversion)."""
        m = cls.name
        f = record_fields(m, records, FIELDS)
        require(m, records, "R", f["R"], f["R"] > 0, "must be positive (pu)")
        require(m, records, "T1", f["T1"], f["T1"] > 0, "must be positive (s): the valve is a lag")
        require(m, records, "VMAX", f["VMAX"], f["VMAX"] > f["VMIN"], "must exceed VMIN")
        require(m, records, "T2", f["T2"], f["T2"] >= 0, "must be non-negative (s)")
        require(m, records, "T3", f["T3"], f["T3"] > 0, "must be positive (s): the reheater is a lag")
        return TGOV1Params(
            labels=tuple(unit_label(r) for r in records),
            r_pu=f["R"], t_1_s=f["T1"], v_max_pu=f["VMAX"], v_min_pu=f["VMIN"], t_2_s=f["T2"],
            t_3_s=f["T3"], d_t_pu=f["Dt"],
        )

    @classmethod
    def initialize(cls, p: TGOV1Params, known: Mapping[str, NDArray]):
        pm0 = np.asarray(known["pm_pu"], dtype=float)
        blocks.check_within_limits(p.labels, "valve position", pm0, p.v_min_pu, p.v_max_pu,
                                   "the valve must open to P_m from the machine's initialization")
        return np.stack([pm0, pm0], axis=-1), {"p_ref_pu": pm0.copy()}

    @classmethod
    def _chain(cls, p: TGOV1Params, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]):
        """P_m and the state derivatives."""
        dw = signals["omega_pu"] - 1.0
        valve, d_valve = blocks.lag_nonwindup(x[..., 0], refs["p_ref_pu"] - dw / p.r_pu, 1.0, p.t_1_s,
                                              p.v_min_pu, p.v_max_pu)
        y_ll, d_ll = blocks.lead_lag(x[..., 1], valve, p.t_2_s, p.t_3_s)
        return y_ll - p.d_t_pu * dw, np.stack(np.broadcast_arrays(d_valve, d_ll), axis=-1)

    @classmethod
    def derivative(cls, p: TGOV1Params, x, signals, refs):
        return cls._chain(p, x, signals, refs)[1]

    @classmethod
    def output(cls, p: TGOV1Params, x, signals, refs):
        return {"pm_pu": cls._chain(p, x, signals, refs)[0]}

    @classmethod
    def output_and_derivative(cls, p: TGOV1Params, x, signals, refs):
        y, dx = cls._chain(p, x, signals, refs)
        return {"pm_pu": y}, dx

    @classmethod
    def project(cls, p: TGOV1Params, x: NDArray, signals: Mapping[str, NDArray]) -> NDArray[np.float64]:
        """States ``(B, U, k)`` with the valve put back inside its non-windup limits (after an integration step)."""
        out = np.array(x, copy=True)
        out[..., 0] = blocks.project_nonwindup(out[..., 0], p.v_min_pu, p.v_max_pu)
        return out
