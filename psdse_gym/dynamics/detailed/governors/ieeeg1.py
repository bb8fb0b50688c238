"""IEEEG1: PSS/E's 1981 IEEE type 1 speed-governing model of a steam turbine (one machine).

Block diagram (speed deviation ``dw = omega - 1``, pu)::

    dw -> K (1+sT_2)/(1+sT_1) -> y_ll
    rate = clip((P_0 - y_ll - gate) / T_3, U_C, U_O)                 (valve rate limits: a clip)
    d gate/dt = rate                       [non-windup P_MIN..P_MAX]
    gate -> 1/(1+sT_4) -> x_4 -> 1/(1+sT_5) -> x_5 -> 1/(1+sT_6) -> x_6 -> 1/(1+sT_7) -> x_7
    P_m = K_1 x_4 + K_3 x_5 + K_5 x_6 + K_7 x_7                       (the high-pressure shaft)

T_4 ... T_7 = 0 make those stages pass-throughs, T_1 = 0 the lead-lag (then T_2 must be 0).
The record's second (low-pressure) machine (JBUS, M) is not supported: JBUS must be 0, and
the low-pressure fractions K_2, K_4, K_6, K_8 go to no machine, as in PSS/E without one.
The load reference ``p_ref_pu`` is P_0, the gate position it holds at synchronous speed.

ANDES rescales K_1 ... K_8 to sum to one (and feeds K_2 ... to a second machine); PSS/E and this
module use them as given, so the two agree when ``K_1 + K_3 + K_5 + K_7 = 1`` and no
low-pressure fraction is lost.

States
======  ===========  =====  ==============================================
k       name         unit   meaning
======  ===========  =====  ==============================================
0       x_ll_pu      pu     speed lead-lag state (unused when T_1 = 0)
1       gate_pu      pu     gate (valve) position, non-windup limited
2-5     x_4_pu ...   pu     the four turbine stages' lag states
        x_7_pu
======  ===========  =====  ==============================================

Parameters (``.dyr`` record, PSS/E order: JBUS, M, K, T1, T2, T3, UO, UC, PMAX, PMIN, T4, K1,
K2, T5, K3, K4, T6, K5, K6, T7, K7, K8; pu on the machine base)
==============  ======  ===============================================================
field           unit    meaning
==============  ======  ===============================================================
k_pu            pu      governor gain K = 1/R (pu power per pu speed)
t_1_s, t_2_s    s       lead-lag lag and lead time constants (T_1 = 0 needs T_2 = 0)
t_3_s           s       valve servo time constant T_3 (> 0)
u_o_pu_s        pu/s    maximum valve opening rate U_O (>= 0)
u_c_pu_s        pu/s    maximum valve closing rate U_C (<= 0, < U_O)
p_max_pu        pu      maximum gate position P_MAX (> P_MIN)
p_min_pu        pu      minimum gate position P_MIN
t_4_s ... t_7_s s       turbine stage time constants (>= 0)
k_hp            pu      K_1, K_3, K_5, K_7 stacked ``(U, 4)``: high-pressure fractions
==============  ======  ===============================================================

Initialization from P_m0 at omega = 1: ``gate = P_0 = P_m0 / (K_1 + K_3 + K_5 + K_7)`` within
``[P_MIN, P_MAX]`` (else SimulationError), ``x_4 ... x_7 = P_0``, ``x_ll = 0``.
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

FIELDS = ("JBUS", "M", "K", "T1", "T2", "T3", "UO", "UC", "PMAX", "PMIN", "T4", "K1", "K2", "T5", "K3", "K4",
          "T6", "K5", "K6", "T7", "K7", "K8")


@dataclass(frozen=True, eq=False)
class IEEEG1Params:
    """IEEEG1 parameters, each ``(U,)`` (``k_hp``: ``(U, 4)``); ``labels`` name the units."""

    labels: tuple[str, ...]
    k_pu: NDArray[np.float64]
    t_1_s: NDArray[np.float64]
    t_2_s: NDArray[np.float64]
    t_3_s: NDArray[np.float64]
    u_o_pu_s: NDArray[np.float64]
    u_c_pu_s: NDArray[np.float64]
    p_max_pu: NDArray[np.float64]
    p_min_pu: NDArray[np.float64]
    t_4_s: NDArray[np.float64]
    t_5_s: NDArray[np.float64]
    t_6_s: NDArray[np.float64]
    t_7_s: NDArray[np.float64]
    k_hp: NDArray[np.float64]


class IEEEG1(Component):
    """IEEE type 1 steam turbine-governor on one machine (see the module docstring)."""

    name: ClassVar[str] = "IEEEG1"
    kind: ClassVar[str] = "governor"
    state_names: ClassVar[tuple[str, ...]] = ("x_ll_pu", "gate_pu", "x_4_pu", "x_5_pu", "x_6_pu", "x_7_pu")
    Params: ClassVar[type] = IEEEG1Params

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> IEEEG1Params:
        """Parameters from the records (machine base already: no conversion)."""
        m = cls.name
        f = record_fields(m, records, FIELDS)
        require(m, records, "JBUS", f["JBUS"], f["JBUS"] == 0,
                "is not supported: a low-pressure shaft on a second machine (only JBUS = 0)")
        for name in ("T1", "T2", "T4", "T5", "T6", "T7"):
            require(m, records, name, f[name], f[name] >= 0, "must be non-negative (s)")
        require(m, records, "T2", f["T2"], (f["T1"] > 0) | (f["T2"] == 0),
                "needs T1 > 0: a lead without a lag is not realizable")
        require(m, records, "T3", f["T3"], f["T3"] > 0, "must be positive (s): the valve servo is a lag")
        require(m, records, "UO", f["UO"], f["UO"] >= 0, "must be non-negative (pu/s)")
        require(m, records, "UC", f["UC"], (f["UC"] <= 0) & (f["UC"] < f["UO"]), "must be non-positive and below UO")
        require(m, records, "PMAX", f["PMAX"], f["PMAX"] > f["PMIN"], "must exceed PMIN")
        k_hp = np.stack([f["K1"], f["K3"], f["K5"], f["K7"]], axis=-1)
        require(m, records, "K1+K3+K5+K7", k_hp.sum(axis=-1), k_hp.sum(axis=-1) > 0,
                "must be positive: the machine needs a high-pressure share")
        return IEEEG1Params(
            labels=tuple(unit_label(r) for r in records),
            k_pu=f["K"], t_1_s=f["T1"], t_2_s=f["T2"], t_3_s=f["T3"], u_o_pu_s=f["UO"], u_c_pu_s=f["UC"],
            p_max_pu=f["PMAX"], p_min_pu=f["PMIN"], t_4_s=f["T4"], t_5_s=f["T5"], t_6_s=f["T6"], t_7_s=f["T7"],
            k_hp=k_hp,
        )

    @classmethod
    def initialize(cls, p: IEEEG1Params, known: Mapping[str, NDArray]):
        pm0 = np.asarray(known["pm_pu"], dtype=float)
        gate0 = pm0 / p.k_hp.sum(axis=-1)
        blocks.check_within_limits(p.labels, "gate position", gate0, p.p_min_pu, p.p_max_pu,
                                   "the gate must open to P_m / (K1+K3+K5+K7) from the machine's initialization")
        zero = np.zeros_like(gate0)
        return np.stack([zero, gate0, gate0, gate0, gate0, gate0], axis=-1), {"p_ref_pu": gate0.copy()}

    @classmethod
    def _chain(cls, p: IEEEG1Params, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]):
        """P_m and the state derivatives."""
        dw = signals["omega_pu"] - 1.0
        y_ll, d_ll = blocks.lead_lag(x[..., 0], p.k_pu * dw, p.t_2_s, p.t_1_s)
        gate = blocks.clip_windup(x[..., 1], p.p_min_pu, p.p_max_pu)
        rate = blocks.clip_windup((refs["p_ref_pu"] - y_ll - gate) / p.t_3_s, p.u_c_pu_s, p.u_o_pu_s)
        _, d_gate = blocks.integrator_nonwindup(x[..., 1], rate, 1.0, p.p_min_pu, p.p_max_pu)
        y4, d4 = blocks.lag(x[..., 2], gate, 1.0, p.t_4_s)
        y5, d5 = blocks.lag(x[..., 3], y4, 1.0, p.t_5_s)
        y6, d6 = blocks.lag(x[..., 4], y5, 1.0, p.t_6_s)
        y7, d7 = blocks.lag(x[..., 5], y6, 1.0, p.t_7_s)
        k = p.k_hp
        pm = k[:, 0] * y4 + k[:, 1] * y5 + k[:, 2] * y6 + k[:, 3] * y7
        return pm, np.stack(np.broadcast_arrays(d_ll, d_gate, d4, d5, d6, d7), axis=-1)

    @classmethod
    def derivative(cls, p: IEEEG1Params, x, signals, refs):
        return cls._chain(p, x, signals, refs)[1]

    @classmethod
    def output(cls, p: IEEEG1Params, x, signals, refs):
        return {"pm_pu": cls._chain(p, x, signals, refs)[0]}

    @classmethod
    def output_and_derivative(cls, p: IEEEG1Params, x, signals, refs):
        y, dx = cls._chain(p, x, signals, refs)
        return {"pm_pu": y}, dx

    @classmethod
    def project(cls, p: IEEEG1Params, x: NDArray, signals: Mapping[str, NDArray]) -> NDArray[np.float64]:
        """States ``(B, U, k)`` with the gate put back inside its non-windup limits (after an integration step)."""
        out = np.array(x, copy=True)
        out[..., 1] = blocks.project_nonwindup(out[..., 1], p.p_min_pu, p.p_max_pu)
        return out
