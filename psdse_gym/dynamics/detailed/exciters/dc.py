"""The DC commutator exciter shared by IEEEX1 and EXDC2 (PSS/E), which differ only in their V_R limits.

Block diagram (PSS/E's IEEEX1 and EXDC2, the IEEE 1979 type 1 / 1981 DC1 and DC2 structure)::

    v_t -> 1/(1+sT_R) -> v_m
    v_err = V_ref + V_S - v_m - v_f
    v_err -> (1+sT_C)/(1+sT_B) -> K_A/(1+sT_A) [non-windup V_RMIN..V_RMAX] -> V_R
    dE_fd/dt = (V_R - K_E E_fd - S_E(E_fd) E_fd) / T_E        (E_fd unlimited)
    v_f = s K_F/(1+sT_F1) E_fd                                 (rate feedback)

IEEEX1's limits are the record's V_RMIN, V_RMAX; EXDC2's are those times the terminal voltage
(``V_T V_RMIN``, ``V_T V_RMAX``: the DC2 regulator is supplied from the generator terminals).
``S_E`` is the quadratic saturation of `psdse_gym.dynamics.detailed.exciters.saturation`.

Two per-unit switches in the parameters describe the model's form: ``v_t_limits`` (the limits
times V_T) and ``speed_multiplied`` (the output is ``omega E_fd``, E_fd the state, as ANDES's
EXDC2 has it). `params_from_dyr` sets PSS/E's forms; `DCExciter.andes_forms` gives the forms
ANDES 2.0 simulates, for comparisons against ANDES only.

K_E = 0 in the record means "self-excited, computed": as PSS/E does, K_E is then set at
initialization so that the initial V_R is a tenth of V_RMAX, ``K_E = V_RMAX / (10 E_fd0) - S_E(E_fd0)``
(the value travels as the fixed reference ``k_e``).

States
======  ==========  =====  =============================================================
k       name        unit   meaning
======  ==========  =====  =============================================================
0       v_m_pu      pu     sensed terminal voltage (T_R lag; unused when T_R = 0)
1       x_ll_pu     pu     lead-lag state (unused when T_B = 0)
2       v_r_pu      pu     regulator output V_R (non-windup limited)
3       efd_pu      pu     field voltage E_fd (the exciter's output)
4       x_f_pu      pu     rate-feedback washout state
======  ==========  =====  =============================================================

Parameters (``.dyr`` record, PSS/E order: TR, KA, TA, TB, TC, VRMAX, VRMIN, KE, TE, KF, TF1,
Switch, E1, SE(E1), E2, SE(E2); all pu on the machine base, times in s)
================  ======  ===========================================================
field             unit    meaning
================  ======  ===========================================================
t_r_s             s       voltage transducer time constant T_R (0: none)
k_a               pu      regulator gain K_A (> 0)
t_a_s             s       regulator time constant T_A (0: algebraic, limits clip)
t_b_s, t_c_s      s       lead-lag lag and lead time constants (T_B = 0 needs T_C = 0)
v_rmax_pu         pu      V_RMAX (> V_RMIN; 0, PSS/E's "computed", is refused)
v_rmin_pu         pu      V_RMIN
k_e               pu      exciter field constant K_E (0: computed at initialization)
t_e_s             s       exciter time constant T_E (> 0)
k_f               pu      rate feedback gain K_F (>= 0)
t_f_s             s       rate feedback time constant T_F1 (> 0)
sat_a_pu          pu      saturation start A
sat_b             1/pu    saturation gain B (0: no saturation)
v_t_limits        bool    V_R limits times V_T (PSS/E: EXDC2 True, IEEEX1 False)
speed_multiplied  bool    output ``omega E_fd`` instead of E_fd (PSS/E: False)
================  ======  ===========================================================
The record's Switch must be 0 (the only value PSS/E data use with these models; nothing
else is implemented).

Initialization from E_fd0 (the machine's), V_T0 and V_S0::

    V_R0   = K_E E_fd0 + S_E(E_fd0) E_fd0         (within the limits, else SimulationError)
    V_ref  = V_T0 + V_R0 / K_A - V_S0
    v_m = V_T0,  x_ll = V_R0 / K_A,  v_r = V_R0,  efd = E_fd0,  x_f = E_fd0

The states after V_ref are set by evaluating the chain forward from V_ref, so that every
derivative is zero at the initial state up to rounding through the small gains 1/T_E.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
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
from psdse_gym.dynamics.detailed.exciters.saturation import (
    quadratic_saturation,
    saturation_voltage,
)
from psdse_gym.errors import SimulationError

FIELDS = ("TR", "KA", "TA", "TB", "TC", "VRMAX", "VRMIN", "KE", "TE", "KF", "TF1", "Switch", "E1", "SE1", "E2", "SE2")


@dataclass(frozen=True, eq=False)
class DCExciterParams:
    """IEEEX1 / EXDC2 parameters, each ``(U,)`` (table in the module docstring); ``labels`` name the units."""

    labels: tuple[str, ...]
    t_r_s: NDArray[np.float64]
    k_a: NDArray[np.float64]
    t_a_s: NDArray[np.float64]
    t_b_s: NDArray[np.float64]
    t_c_s: NDArray[np.float64]
    v_rmax_pu: NDArray[np.float64]
    v_rmin_pu: NDArray[np.float64]
    k_e: NDArray[np.float64]
    t_e_s: NDArray[np.float64]
    k_f: NDArray[np.float64]
    t_f_s: NDArray[np.float64]
    sat_a_pu: NDArray[np.float64]
    sat_b: NDArray[np.float64]
    v_t_limits: NDArray[np.bool_]
    speed_multiplied: NDArray[np.bool_]


class DCExciter(Component):
    """The shared DC exciter; subclasses set ``name`` and whether the V_R limits scale with V_T."""

    kind: ClassVar[str] = "exciter"
    state_names: ClassVar[tuple[str, ...]] = ("v_m_pu", "x_ll_pu", "v_r_pu", "efd_pu", "x_f_pu")
    Params: ClassVar[type] = DCExciterParams
    #: PSS/E's form: True, the V_R limits are ``V_T V_RMIN, V_T V_RMAX`` (EXDC2); False, ``V_RMIN, V_RMAX`` (IEEEX1).
    limits_scale_with_v_t: ClassVar[bool]
    #: ANDES 2.0's forms of the model: (limits times V_T, output times omega).
    andes_form: ClassVar[tuple[bool, bool]]

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> DCExciterParams:
        """Parameters from the records (machine base already: no conversion); see the module docstring."""
        m = cls.name
        f = record_fields(m, records, FIELDS)
        for name in ("TR", "TA", "TB", "TC"):
            require(m, records, name, f[name], f[name] >= 0, "must be non-negative (s)")
        require(m, records, "TC", f["TC"], (f["TB"] > 0) | (f["TC"] == 0),
                "needs TB > 0: a lead without a lag is not realizable")
        require(m, records, "KA", f["KA"], f["KA"] > 0, "must be positive")
        require(m, records, "VRMAX", f["VRMAX"], f["VRMAX"] != 0,
                "(PSS/E's 'compute it from the saturation data') is not supported; give V_RMAX")
        require(m, records, "VRMAX", f["VRMAX"], f["VRMAX"] > f["VRMIN"], "must exceed VRMIN")
        require(m, records, "TE", f["TE"], f["TE"] > 0, "must be positive (s): the exciter is an integrator")
        require(m, records, "KF", f["KF"], f["KF"] >= 0, "must be non-negative")
        require(m, records, "TF1", f["TF1"], f["TF1"] > 0, "must be positive (s): the rate feedback is a washout")
        require(m, records, "Switch", f["Switch"], f["Switch"] == 0, "is not supported (only 0)")
        sat_a, sat_b = quadratic_saturation(m, records, f["E1"], f["SE1"], f["E2"], f["SE2"])
        return DCExciterParams(
            labels=tuple(unit_label(r) for r in records),
            t_r_s=f["TR"], k_a=f["KA"], t_a_s=f["TA"], t_b_s=f["TB"], t_c_s=f["TC"],
            v_rmax_pu=f["VRMAX"], v_rmin_pu=f["VRMIN"], k_e=f["KE"], t_e_s=f["TE"],
            k_f=f["KF"], t_f_s=f["TF1"], sat_a_pu=sat_a, sat_b=sat_b,
            v_t_limits=np.full(len(records), cls.limits_scale_with_v_t), speed_multiplied=np.zeros(len(records), bool),
        )

    @classmethod
    def andes_forms(cls, p: DCExciterParams) -> DCExciterParams:
        """The same units in the forms ANDES 2.0 simulates (for comparisons against ANDES only).

        ANDES's EXDC2 limits V_R to the constants and multiplies its output by the speed; its
        IEEEX1 declares V_T-scaled limits but its limiter keeps the constants (PSS/E's IEEEX1).
        """
        v_t_limits, speed = cls.andes_form
        u = len(p.labels)
        return replace(p, v_t_limits=np.full(u, v_t_limits), speed_multiplied=np.full(u, speed))

    @classmethod
    def _limits(cls, p: DCExciterParams, v_t_pu: NDArray) -> tuple[NDArray, NDArray]:
        scale = np.where(p.v_t_limits, v_t_pu, 1.0)
        return p.v_rmin_pu * scale, p.v_rmax_pu * scale

    @classmethod
    def _error(cls, v_ref: NDArray, v_s: NDArray, v_m: NDArray, v_f: NDArray) -> NDArray:
        """The summing junction ``V_ref + V_S - v_m - v_f`` (one expression for init and derivative)."""
        return v_ref + v_s - v_m - v_f

    @classmethod
    def initialize(cls, p: DCExciterParams, known: Mapping[str, NDArray]):
        efd0 = np.asarray(known["efd_pu"], dtype=float)
        v_t0 = np.asarray(known["v_t_pu"], dtype=float)
        v_s0 = np.asarray(known.get("v_s_pu", np.zeros_like(efd0)), dtype=float)
        auto = p.k_e == 0
        if np.any(auto & (efd0 <= 0)):
            u = int(np.flatnonzero(auto & (efd0 <= 0))[0])
            raise SimulationError(
                f"{p.labels[u]}: K_E = 0 (computed) needs a positive initial E_fd, got {efd0[u]:.6g}"
            )
        sat0 = saturation_voltage(efd0, p.sat_a_pu, p.sat_b)
        k_e = np.where(auto, p.v_rmax_pu / np.where(auto, 10.0 * efd0, 1.0) - sat0 / np.where(auto, efd0, 1.0), p.k_e)
        v_r0 = k_e * efd0 + sat0
        lo, hi = cls._limits(p, v_t0)
        blocks.check_within_limits(p.labels, "V_R", v_r0, lo, hi, "V_R = K_E E_fd + S_E(E_fd) E_fd at the initial E_fd")
        v_ref = v_t0 + v_r0 / p.k_a - v_s0
        # Forward from V_ref through the same expressions the derivative uses.
        v_err = cls._error(v_ref, v_s0, v_t0, 0.0)
        y_ll, _ = blocks.lead_lag(v_err, v_err, p.t_c_s, p.t_b_s)
        x0 = np.stack([v_t0, v_err, p.k_a * y_ll, efd0, efd0], axis=-1)
        return x0, {"v_ref_pu": v_ref, "k_e": k_e}

    @classmethod
    def _chain(cls, p: DCExciterParams, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]):
        """All block outputs and derivatives of the loop, in order."""
        v_t = signals["v_t_pu"]
        v_s = signals.get("v_s_pu", 0.0)
        v_m, d_vm = blocks.lag(x[..., 0], v_t, 1.0, p.t_r_s)
        efd = x[..., 3]
        v_f, d_xf = blocks.washout(x[..., 4], efd, p.k_f, p.t_f_s)
        y_ll, d_ll = blocks.lead_lag(x[..., 1], cls._error(refs["v_ref_pu"], v_s, v_m, v_f), p.t_c_s, p.t_b_s)
        lo, hi = cls._limits(p, v_t)
        v_r, d_vr = blocks.lag_nonwindup(x[..., 2], y_ll, p.k_a, p.t_a_s, lo, hi)
        d_efd = (v_r - refs["k_e"] * efd - saturation_voltage(efd, p.sat_a_pu, p.sat_b)) / p.t_e_s
        return efd, np.stack(np.broadcast_arrays(d_vm, d_ll, d_vr, d_efd, d_xf), axis=-1)

    @classmethod
    def derivative(cls, p: DCExciterParams, x, signals, refs):
        return cls._chain(p, x, signals, refs)[1]

    @classmethod
    def output(cls, p: DCExciterParams, x, signals, refs):
        efd = x[..., 3]
        return {"efd_pu": np.where(p.speed_multiplied, signals["omega_pu"] * efd, efd)}

    @classmethod
    def project(cls, p: DCExciterParams, x: NDArray, signals: Mapping[str, NDArray]) -> NDArray[np.float64]:
        """States ``(B, U, k)`` with V_R put back inside its non-windup limits (after an integration step)."""
        lo, hi = cls._limits(p, signals["v_t_pu"])
        out = np.array(x, copy=True)
        out[..., 2] = blocks.project_nonwindup(out[..., 2], lo, hi)
        return out
