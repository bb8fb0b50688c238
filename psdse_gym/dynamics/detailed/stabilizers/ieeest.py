"""IEEEST: PSS/E's IEEE standard power system stabilizer with its input-signal selector.

Block diagram (input ``u`` chosen by the record's IC)::

    u -> 1/(1 + A_1 s + A_2 s^2) -> (1 + A_5 s + A_6 s^2)/(1 + A_3 s + A_4 s^2)     (filter)
      -> (1+sT_1)/(1+sT_2) -> (1+sT_3)/(1+sT_4) -> K_S sT_5/(1+sT_6)                  (washout)
      -> clip(L_SMIN, L_SMAX) -> V_SS                                             (windup: a clip)
    V_S = V_SS   if (V_CL = 0 or V_T >= V_CL) and (V_CU = 0 or V_T <= V_CU),  else 0

The filter's numerator sits on the second section (as ANDES writes it) unless that section is
of lower order than the numerator and the first is not, when it moves to the first section
(the product is the same transfer function). Zero coefficients lower a section's order;
``T_2 = 0`` (``T_4 = 0``) makes that lead-lag a pass-through and then needs ``T_1 = 0`` (``T_3 = 0``).

Input signals (IC): 1 rotor speed deviation ``omega - 1`` (pu), 3 electrical power ``p_e``
(pu on the machine base), 5 terminal voltage ``v_t`` (pu). Refused with a `CaseError`:
2 (bus frequency deviation: needs a frequency measurement of the bus angle, not one of the
shared signals), 4 (accelerating power: needs P_m, which the governor sets after the
stabilizer in the evaluation order), 6 (dV/dt: needs a derivative filter of the voltage), and a
remote bus (IB != 0). ``V_T`` of the output cutoff is the terminal voltage.

States
======  ============  =====  ================================================
k       name          unit   meaning
======  ============  =====  ================================================
0, 1    x_f1_pu,      pu     filter section 1 (output, its rate)
        x_f1_rate_pu
2, 3    x_f2_pu,      pu     filter section 2 (output, its rate)
        x_f2_rate_pu
4       x_ll1_pu      pu     lead-lag 1 state
5       x_ll2_pu      pu     lead-lag 2 state
6       x_wo_pu       pu     washout state (K_S times lead-lag 2's output)
======  ============  =====  ================================================
("pu" is the unit of the selected input.)

Parameters (``.dyr`` record, PSS/E order: IC, IB, A1, A2, A3, A4, A5, A6, T1, T2, T3, T4, T5,
T6, KS, LSMAX, LSMIN, VCU, VCL)
================  ======  ==========================================================
field             unit    meaning
================  ======  ==========================================================
mode              -       input signal code IC (1, 3 or 5)
a_1_s ... a_4_s2  s, s^2  filter denominators (>= 0)
f1_b1, f1_b2,     s, s^2  the numerator A_5, A_6 as placed on section 1 or 2
f2_b1, f2_b2
t_1_s ... t_4_s   s       lead-lag time constants (>= 0)
t_5_s, t_6_s      s       washout numerator and denominator time constants (> 0)
k_s               pu      stabilizer gain K_S
l_smax_pu         pu      L_SMAX, upper output limit (> L_SMIN)
l_smin_pu         pu      L_SMIN
v_cu_pu, v_cl_pu  pu      output cutoff voltages V_CU, V_CL (0: no cutoff)
================  ======  ==========================================================

Initialization from the input's initial value u_0 (speed 1, P_e0 or V_T0): every filter and
lead-lag state at ``u_0`` (rates 0), the washout's at ``K_S u_0``; the output is then
``clip(0, L_SMIN, L_SMAX)`` (0 unless the limits exclude it), cut off by V_T0 as above. It is
returned as ``v_s_pu`` for the exciter's initialization.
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

FIELDS = ("IC", "IB", "A1", "A2", "A3", "A4", "A5", "A6", "T1", "T2", "T3", "T4", "T5", "T6", "KS", "LSMAX",
          "LSMIN", "VCU", "VCL")

#: Input signal codes (IC) this model implements, and what each one is.
SUPPORTED_INPUTS = {1: "rotor speed deviation (pu)", 3: "electrical power (pu, machine base)",
                    5: "terminal voltage (pu)"}
#: Codes PSS/E defines that are refused, and why.
REFUSED_INPUTS = {
    2: "bus frequency deviation needs a frequency measurement of the bus angle",
    4: "accelerating power needs P_m, which the governor sets after the stabilizer",
    6: "dV/dt needs a derivative filter of the bus voltage",
}


def _order(p: NDArray, q: NDArray) -> NDArray:
    """Order of the polynomial ``1 + p s + q s^2``: 2 if q != 0, 1 if only p != 0, else 0."""
    return np.where(q != 0, 2, np.where(p != 0, 1, 0))


@dataclass(frozen=True, eq=False)
class IEEESTParams:
    """IEEEST parameters, each ``(U,)`` (table in the module docstring); ``labels`` name the units."""

    labels: tuple[str, ...]
    mode: NDArray[np.int64]
    a_1_s: NDArray[np.float64]
    a_2_s2: NDArray[np.float64]
    a_3_s: NDArray[np.float64]
    a_4_s2: NDArray[np.float64]
    f1_b1: NDArray[np.float64]
    f1_b2: NDArray[np.float64]
    f2_b1: NDArray[np.float64]
    f2_b2: NDArray[np.float64]
    t_1_s: NDArray[np.float64]
    t_2_s: NDArray[np.float64]
    t_3_s: NDArray[np.float64]
    t_4_s: NDArray[np.float64]
    t_5_s: NDArray[np.float64]
    t_6_s: NDArray[np.float64]
    k_s: NDArray[np.float64]
    l_smax_pu: NDArray[np.float64]
    l_smin_pu: NDArray[np.float64]
    v_cu_pu: NDArray[np.float64]
    v_cl_pu: NDArray[np.float64]


class IEEEST(Component):
    """IEEE standard stabilizer (see the module docstring)."""

    name: ClassVar[str] = "IEEEST"
    kind: ClassVar[str] = "stabilizer"
    state_names: ClassVar[tuple[str, ...]] = (
        "x_f1_pu", "x_f1_rate_pu", "x_f2_pu", "x_f2_rate_pu", "x_ll1_pu", "x_ll2_pu", "x_wo_pu"
    )
    Params: ClassVar[type] = IEEESTParams

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> IEEESTParams:
        """Parameters from the records (machine base already: no conversion)."""
        m = cls.name
        f = record_fields(m, records, FIELDS)
        ic = f["IC"]
        for code, why in REFUSED_INPUTS.items():
            require(m, records, "IC", ic, ic != code, f"is not supported: {why}; supported are {SUPPORTED_INPUTS}")
        require(m, records, "IC", ic, np.isin(ic, list(SUPPORTED_INPUTS)),
                f"is not an input signal code; supported are {SUPPORTED_INPUTS}")
        require(m, records, "IB", f["IB"], f["IB"] == 0, "is not supported: a remote bus's signal (only IB = 0)")
        for name in ("A1", "A2", "A3", "A4", "T1", "T2", "T3", "T4"):
            require(m, records, name, f[name], f[name] >= 0, "must be non-negative")
        require(m, records, "T1", f["T1"], (f["T2"] > 0) | (f["T1"] == 0), "needs T2 > 0: a lead without a lag")
        require(m, records, "T3", f["T3"], (f["T4"] > 0) | (f["T3"] == 0), "needs T4 > 0: a lead without a lag")
        require(m, records, "T5", f["T5"], f["T5"] > 0,
                "must be positive (s): with T5 = 0 tools differ (ANDES turns the washout into a lag)")
        require(m, records, "T6", f["T6"], f["T6"] > 0, "must be positive (s): the washout needs a lag")
        require(m, records, "LSMAX", f["LSMAX"], f["LSMAX"] > f["LSMIN"], "must exceed LSMIN")
        n1, n2 = _order(f["A1"], f["A2"]), _order(f["A3"], f["A4"])
        n_num = _order(f["A5"], f["A6"])
        require(m, records, "order of 1 + A5 s + A6 s^2", n_num, n_num <= np.maximum(n1, n2),
                "exceeds both filter denominator sections' orders: not realizable as two sections")
        on_first = (n_num > n2) & (n_num <= n1)
        return IEEESTParams(
            labels=tuple(unit_label(r) for r in records),
            mode=ic.astype(np.int64),
            a_1_s=f["A1"], a_2_s2=f["A2"], a_3_s=f["A3"], a_4_s2=f["A4"],
            f1_b1=np.where(on_first, f["A5"], 0.0), f1_b2=np.where(on_first, f["A6"], 0.0),
            f2_b1=np.where(on_first, 0.0, f["A5"]), f2_b2=np.where(on_first, 0.0, f["A6"]),
            t_1_s=f["T1"], t_2_s=f["T2"], t_3_s=f["T3"], t_4_s=f["T4"], t_5_s=f["T5"], t_6_s=f["T6"],
            k_s=f["KS"], l_smax_pu=f["LSMAX"], l_smin_pu=f["LSMIN"], v_cu_pu=f["VCU"], v_cl_pu=f["VCL"],
        )

    @classmethod
    def _input(cls, p: IEEESTParams, signals: Mapping[str, NDArray]) -> NDArray:
        """The selected input signal, ``(B, U)`` (or ``(U,)`` at initialization)."""
        return np.where(
            p.mode == 1, signals["omega_pu"] - 1.0, np.where(p.mode == 3, signals["p_e_pu"], signals["v_t_pu"])
        )

    @classmethod
    def _cutoff(cls, p: IEEESTParams, v_ss: NDArray, v_t: NDArray) -> NDArray:
        inside = ((p.v_cl_pu == 0) | (v_t >= p.v_cl_pu)) & ((p.v_cu_pu == 0) | (v_t <= p.v_cu_pu))
        return np.where(inside, v_ss, 0.0)

    @classmethod
    def initialize(cls, p: IEEESTParams, known: Mapping[str, NDArray]):
        signals = {k: np.asarray(known[k], dtype=float) for k in ("p_e_pu", "v_t_pu")}
        signals["omega_pu"] = np.asarray(known.get("omega_pu", np.ones_like(signals["v_t_pu"])), dtype=float)
        u0 = cls._input(p, signals)
        zero = np.zeros_like(u0)
        x0 = np.stack([u0, zero, u0, zero, u0, u0, p.k_s * u0], axis=-1)
        v_s0 = cls._chain(p, x0, signals)[0]
        return x0, {"v_s_pu": v_s0}

    @classmethod
    def _chain(cls, p: IEEESTParams, x: NDArray, signals: Mapping[str, NDArray]):
        """V_S and the state derivatives."""
        u = cls._input(p, signals)
        y1, d1a, d1b = blocks.second_order(x[..., 0], x[..., 1], u, p.a_1_s, p.a_2_s2, p.f1_b1, p.f1_b2)
        y2, d2a, d2b = blocks.second_order(x[..., 2], x[..., 3], y1, p.a_3_s, p.a_4_s2, p.f2_b1, p.f2_b2)
        y3, d3 = blocks.lead_lag(x[..., 4], y2, p.t_1_s, p.t_2_s)
        y4, d4 = blocks.lead_lag(x[..., 5], y3, p.t_3_s, p.t_4_s)
        y5, d5 = blocks.washout(x[..., 6], p.k_s * y4, p.t_5_s, p.t_6_s)
        v_ss = blocks.clip_windup(y5, p.l_smin_pu, p.l_smax_pu)
        v_s = cls._cutoff(p, v_ss, signals["v_t_pu"])
        return v_s, np.stack(np.broadcast_arrays(d1a, d1b, d2a, d2b, d3, d4, d5), axis=-1)

    @classmethod
    def derivative(cls, p: IEEESTParams, x, signals, refs):
        return cls._chain(p, x, signals)[1]

    @classmethod
    def output(cls, p: IEEESTParams, x, signals, refs):
        return {"v_s_pu": cls._chain(p, x, signals)[0]}

    @classmethod
    def output_and_derivative(cls, p: IEEESTParams, x, signals, refs):
        y, dx = cls._chain(p, x, signals)
        return {"v_s_pu": y}, dx
