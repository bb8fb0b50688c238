"""EXST1: PSS/E's 1981 IEEE type ST1 excitation system (a potential-source controlled rectifier).

Block diagram::

    v_t -> 1/(1+sT_R) -> v_m
    v_err = clip(V_ref + V_S - v_m - v_f, V_IMIN, V_IMAX)              (windup: a clip)
    v_err -> (1+sT_C)/(1+sT_B) -> K_A/(1+sT_A) -> V_A
    E_fd = clip(V_A, V_T V_RMIN - K_C I_fd, V_T V_RMAX - K_C I_fd)      (windup: a clip)
    v_f = s K_F/(1+sT_F) V_A                                            (rate feedback)

The ceiling follows the terminal voltage V_T (the rectifier is fed from the terminals) less
the commutation drop ``K_C I_fd`` (I_fd the field current in PSS/E's LadIfd convention). Both
limits clip the output only; the regulator's state is not held. The rate feedback reads the
regulator's state V_A (before the output limit).

ANDES's EXST1 uses the ceiling ``V_RMAX - K_C I_fd`` without the V_T factor; the two agree
when V_T = 1 or the ceiling is not reached.

States
======  ==========  =====  ==============================================================
k       name        unit   meaning
======  ==========  =====  ==============================================================
0       v_m_pu      pu     sensed terminal voltage (unused when T_R = 0)
1       x_ll_pu     pu     lead-lag state (unused when T_B = 0)
2       v_a_pu      pu     regulator output V_A (unused when T_A = 0)
3       x_f_pu      pu     rate-feedback washout state
======  ==========  =====  ==============================================================

Parameters (``.dyr`` record, PSS/E order: TR, VIMAX, VIMIN, TC, TB, KA, TA, VRMAX, VRMIN,
KC, KF, TF; machine base, times in s)
=============  ======  ==================================================================
field          unit    meaning
=============  ======  ==================================================================
t_r_s          s       voltage transducer time constant T_R (0: none)
v_imax_pu      pu      V_IMAX, upper limit of the voltage error (> V_IMIN)
v_imin_pu      pu      V_IMIN
t_c_s, t_b_s   s       lead and lag time constants (T_B = 0 needs T_C = 0)
k_a            pu      regulator gain K_A (> 0)
t_a_s          s       regulator time constant T_A (0 only without rate feedback, K_F = 0:
                       otherwise the feedback would be an algebraic loop)
v_rmax_pu      pu      V_RMAX (> V_RMIN), times V_T: the ceiling before the K_C drop
v_rmin_pu      pu      V_RMIN, times V_T: the floor before the K_C drop
k_c            pu      rectifier loading factor K_C (>= 0)
k_f            pu      rate feedback gain K_F (>= 0)
t_f_s          s       rate feedback time constant T_F (> 0 when K_F > 0; unused otherwise)
=============  ======  ==================================================================

Initialization from E_fd0, V_T0, I_fd0, V_S0: E_fd0 within its initial limits, and the error
``E_fd0 / K_A`` within ``[V_IMIN, V_IMAX]`` (else SimulationError);
``V_ref = V_T0 + E_fd0 / K_A - V_S0``; ``v_m = V_T0``, ``x_ll = E_fd0 / K_A``,
``v_a = x_f = E_fd0`` (evaluated forward from V_ref).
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

FIELDS = ("TR", "VIMAX", "VIMIN", "TC", "TB", "KA", "TA", "VRMAX", "VRMIN", "KC", "KF", "TF")


@dataclass(frozen=True, eq=False)
class EXST1Params:
    """EXST1 parameters, each ``(U,)`` (table in the module docstring); ``labels`` name the units."""

    labels: tuple[str, ...]
    t_r_s: NDArray[np.float64]
    v_imax_pu: NDArray[np.float64]
    v_imin_pu: NDArray[np.float64]
    t_c_s: NDArray[np.float64]
    t_b_s: NDArray[np.float64]
    k_a: NDArray[np.float64]
    t_a_s: NDArray[np.float64]
    v_rmax_pu: NDArray[np.float64]
    v_rmin_pu: NDArray[np.float64]
    k_c: NDArray[np.float64]
    k_f: NDArray[np.float64]
    t_f_s: NDArray[np.float64]


class EXST1(Component):
    """IEEE type ST1 static exciter (see the module docstring)."""

    name: ClassVar[str] = "EXST1"
    kind: ClassVar[str] = "exciter"
    state_names: ClassVar[tuple[str, ...]] = ("v_m_pu", "x_ll_pu", "v_a_pu", "x_f_pu")
    Params: ClassVar[type] = EXST1Params

    @classmethod
    def params_from_dyr(cls, records: Sequence, mbase_mva: NDArray, base_mva: float) -> EXST1Params:
        """Parameters from the records (machine base already: no conversion)."""
        m = cls.name
        f = record_fields(m, records, FIELDS)
        for name in ("TR", "TC", "TB", "TA"):
            require(m, records, name, f[name], f[name] >= 0, "must be non-negative (s)")
        require(m, records, "TC", f["TC"], (f["TB"] > 0) | (f["TC"] == 0),
                "needs TB > 0: a lead without a lag is not realizable")
        require(m, records, "VIMAX", f["VIMAX"], f["VIMAX"] > f["VIMIN"], "must exceed VIMIN")
        require(m, records, "KA", f["KA"], f["KA"] > 0, "must be positive")
        require(m, records, "VRMAX", f["VRMAX"], f["VRMAX"] > f["VRMIN"], "must exceed VRMIN")
        require(m, records, "KC", f["KC"], f["KC"] >= 0, "must be non-negative")
        require(m, records, "KF", f["KF"], f["KF"] >= 0, "must be non-negative")
        require(m, records, "TA", f["TA"], (f["TA"] > 0) | (f["KF"] == 0),
                "must be positive (s) when KF > 0: the rate feedback of V_A needs the regulator's lag")
        require(m, records, "TF", f["TF"], (f["TF"] > 0) | (f["KF"] == 0),
                "must be positive (s) when KF > 0: the rate feedback is a washout")
        return EXST1Params(
            labels=tuple(unit_label(r) for r in records),
            t_r_s=f["TR"], v_imax_pu=f["VIMAX"], v_imin_pu=f["VIMIN"], t_c_s=f["TC"], t_b_s=f["TB"],
            k_a=f["KA"], t_a_s=f["TA"], v_rmax_pu=f["VRMAX"], v_rmin_pu=f["VRMIN"], k_c=f["KC"],
            # Without feedback (K_F = 0) the washout's time constant only needs to be a valid divisor.
            k_f=f["KF"], t_f_s=np.where(f["TF"] > 0, f["TF"], 1.0),
        )

    @classmethod
    def _ceiling(cls, p: EXST1Params, v_t: NDArray, i_fd: NDArray) -> tuple[NDArray, NDArray]:
        drop = p.k_c * i_fd
        return v_t * p.v_rmin_pu - drop, v_t * p.v_rmax_pu - drop

    @classmethod
    def initialize(cls, p: EXST1Params, known: Mapping[str, NDArray]):
        efd0 = np.asarray(known["efd_pu"], dtype=float)
        v_t0 = np.asarray(known["v_t_pu"], dtype=float)
        i_fd0 = np.asarray(known["i_fd_pu"], dtype=float)
        v_s0 = np.asarray(known.get("v_s_pu", np.zeros_like(efd0)), dtype=float)
        lo, hi = cls._ceiling(p, v_t0, i_fd0)
        blocks.check_within_limits(p.labels, "E_fd", efd0, lo, hi, "E_fd from the machine's initialization")
        err0 = efd0 / p.k_a
        blocks.check_within_limits(p.labels, "voltage error", err0, p.v_imin_pu, p.v_imax_pu, "E_fd / K_A")
        v_ref = v_t0 + err0 - v_s0
        # Forward from V_ref through the same expressions the derivative uses (v_f = 0 in steady state).
        v_err = blocks.clip_windup(v_ref + v_s0 - v_t0 - 0.0, p.v_imin_pu, p.v_imax_pu)
        y_ll, _ = blocks.lead_lag(v_err, v_err, p.t_c_s, p.t_b_s)
        v_a = p.k_a * y_ll
        return np.stack([v_t0, v_err, v_a, v_a], axis=-1), {"v_ref_pu": v_ref}

    @classmethod
    def _chain(cls, p: EXST1Params, x: NDArray, signals: Mapping[str, NDArray], refs: Mapping[str, NDArray]):
        """E_fd and the state derivatives."""
        v_t = signals["v_t_pu"]
        v_m, d_vm = blocks.lag(x[..., 0], v_t, 1.0, p.t_r_s)
        v_f, d_xf = blocks.washout(x[..., 3], x[..., 2], p.k_f, p.t_f_s)
        v_err = blocks.clip_windup(refs["v_ref_pu"] + signals.get("v_s_pu", 0.0) - v_m - v_f, p.v_imin_pu, p.v_imax_pu)
        y_ll, d_ll = blocks.lead_lag(x[..., 1], v_err, p.t_c_s, p.t_b_s)
        v_a, d_va = blocks.lag(x[..., 2], y_ll, p.k_a, p.t_a_s)
        lo, hi = cls._ceiling(p, v_t, signals["i_fd_pu"])
        efd = blocks.clip_windup(v_a, lo, hi)
        return efd, np.stack(np.broadcast_arrays(d_vm, d_ll, d_va, d_xf), axis=-1)

    @classmethod
    def derivative(cls, p: EXST1Params, x, signals, refs):
        return cls._chain(p, x, signals, refs)[1]

    @classmethod
    def output(cls, p: EXST1Params, x, signals, refs):
        return {"efd_pu": cls._chain(p, x, signals, refs)[0]}

    @classmethod
    def output_and_derivative(cls, p: EXST1Params, x, signals, refs):
        y, dx = cls._chain(p, x, signals, refs)
        return {"efd_pu": y}, dx
